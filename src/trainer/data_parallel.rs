//! The trainer's collective steps (see [`Trainer::with_collective`] and `docs/distributed.md`):
//! each is a small function that, without a collective, does exactly what a lone trainer does.
//!
//! Every rank makes the same sequence of collective calls: two all-gathers of the batch's section
//! lengths per update, one broadcast of rank 0's order of the job's samples per epoch, two sums
//! per minibatch for the advantages (when they are normalised) and one for the gradients and the
//! minibatch's figures, and one all-gather of the normaliser's moments per iteration.

use super::{Batch, Learner, Trainer, stream_seed};
use crate::collective::{Collective, CollectiveError};
use crate::config::CheckedConfig;
use crate::env::GoalEnv;
use crate::error::{Location, ModelRole, TrainError};
use crate::nn::RunningNorm;
use crate::policy::{Policy, ValueFn};
use crate::rollout::{ActorState, Rollout};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

/// The stream index of the job's actor `i` (numbered over the ranks in rank order): `2 + i`, a
/// lone trainer's, so that rank 0 keeps its streams and a job whose ranks have `N_r` envs draws
/// what a lone trainer with `sum_r N_r` envs would.
pub(super) fn actor_stream(i: usize) -> u64 {
    2 + i as u64
}

/// The stream index of the generator that the job's actor `i` relabels its rollouts with, for
/// `i > 0` (actor 0 relabels with the trainer's generator, stream 0, as a lone trainer with one
/// actor always has): far from every actor's and the evaluation's, so that where an actor runs,
/// in which process, never changes what its relabelling draws.
pub(super) fn relabel_stream(i: usize) -> u64 {
    (1 << 41) + i as u64
}

/// A trainer's data-parallel group.
#[derive(Debug, Clone)]
pub(super) struct Group {
    pub(super) c: Arc<dyn Collective + Send + Sync>,
    /// Envs (actors) of the whole job.
    pub(super) job_envs: usize,
    /// The job's number of this rank's first actor (the envs of the ranks before it).
    pub(super) first_env: usize,
}

fn collective_err(iteration: usize) -> impl Fn(CollectiveError) -> TrainError {
    move |source| TrainError::Collective { iteration, source }
}

/// How an update's epochs split the job's samples into minibatches, the same on every rank.
///
/// The job's samples are numbered in the order of one trainer with all the job's actors: each
/// *section* of the batch (the original samples, then the relabelled samples of this
/// iteration's rollouts, then those of each replayed iteration) holds every rank's share in rank
/// order, as that trainer holds its actors' in actor order. Each epoch, rank 0 shuffles these
/// numbers with its generator (a lone trainer's shuffle of its own batch) and every rank takes
/// that order; minibatch `j` is the `j`-th run of `mb` numbers of it, where `mb` is
/// [`crate::config::Minibatch::size_for`] the job's sample count, and each rank trains on the rows
/// of it that it holds. So a job's minibatches are those of one trainer with all its actors, and
/// with one rank they are the lone trainer's, bit for bit.
#[derive(Debug, Clone)]
pub(super) struct MinibatchPlan {
    /// The job's minibatch size.
    mb: usize,
    /// For each of the job's samples, in the job's order, this rank's row of it (`usize::MAX`:
    /// another rank's).
    rows: Vec<usize>,
    /// Minibatches per epoch.
    pub(super) count: usize,
    /// Samples of the job.
    pub(super) total: usize,
}

impl MinibatchPlan {
    /// The plan for ranks whose batches have the section lengths `sections[r]` (every rank as
    /// many sections), seen from rank `rank`.
    pub(super) fn new(cfg: &CheckedConfig, sections: &[Vec<usize>], rank: usize) -> Self {
        let total: usize = sections.iter().flatten().sum();
        let mb = cfg.minibatch.size_for(total).max(1);
        let mut rows = Vec::with_capacity(total);
        let mut mine = 0;
        for s in 0..sections.first().map_or(0, Vec::len) {
            for (r, lens) in sections.iter().enumerate() {
                if r == rank {
                    rows.extend(mine..mine + lens[s]);
                    mine += lens[s];
                } else {
                    rows.extend(std::iter::repeat_n(usize::MAX, lens[s]));
                }
            }
        }
        MinibatchPlan { mb, rows, count: total.div_ceil(mb), total }
    }

    /// The most rows of one minibatch.
    pub(super) fn size(&self) -> usize {
        self.mb
    }

    /// The job's samples of minibatch `j` of an epoch's `order` (of the job's numbers).
    fn job_chunk<'a>(&self, order: &'a [usize], j: usize) -> &'a [usize] {
        &order[(j * self.mb).min(self.total)..((j + 1) * self.mb).min(self.total)]
    }

    /// This rank's rows of minibatch `j` of the epoch's `order`, in that order, into `out`.
    pub(super) fn chunk(&self, order: &[usize], j: usize, out: &mut Vec<usize>) {
        out.clear();
        out.extend(self.job_chunk(order, j).iter().map(|&u| self.rows[u]).filter(|&l| l != usize::MAX));
    }

    /// Samples of minibatch `j` over every rank.
    pub(super) fn job_len(&self, j: usize) -> usize {
        ((j + 1) * self.mb).min(self.total) - (j * self.mb).min(self.total)
    }

    /// The share `k / K` of minibatch `j` that a rank holding `k` of its rows has (exactly 1 with
    /// one rank).
    fn weight(&self, j: usize, k: usize) -> f64 {
        let job = self.job_len(j);
        if job == 0 { 0.0 } else { k as f64 / job as f64 }
    }
}

/// One minibatch's figures on one rank, or (after [`Learner::average_gradients`]) over the job.
#[derive(Debug, Clone, Copy)]
pub(super) struct MinibatchFigures {
    /// Policy loss (a mean over the minibatch).
    pub(super) loss: f64,
    /// Value loss (a mean).
    pub(super) value_loss: f64,
    /// Approximate KL (a mean).
    pub(super) approx_kl: f64,
    /// Sum of the samples' entropies.
    pub(super) entropy_sum: f64,
    /// Samples whose ratio was clipped.
    pub(super) clipped: f64,
    /// Squared norm of the gradient (non-finite: skip the minibatch).
    pub(super) g2: f64,
}

/// The buffers of the gradient exchange, kept between minibatches.
#[derive(Debug, Default)]
pub(super) struct GradientExchange {
    local: Vec<f64>,
    sum: Vec<f64>,
}

/// Figures sent after the two gradients: weighted loss, value loss, KL; entropy sum, clipped
/// count, and whether this rank's minibatch was non-finite.
const FIGURES: usize = 6;

impl<P: Policy + Send, V: ValueFn + Send> Learner<P, V> {
    /// The minibatch plan of an update over this rank's batch, whose sections (see
    /// [`MinibatchPlan`]) have the lengths `sections` (two all-gathers in a group).
    pub(super) fn minibatch_plan(
        &self,
        cfg: &CheckedConfig,
        sections: &[usize],
        it: usize,
    ) -> Result<MinibatchPlan, TrainError> {
        let Some(c) = self.group.as_ref().map(|g| g.c.as_ref()) else {
            return Ok(MinibatchPlan::new(cfg, &[sections.to_vec()], 0));
        };
        let mut counts = vec![0.0; c.size()];
        c.all_gather(&[sections.len() as f64], &mut counts).map_err(collective_err(it))?;
        if let Some(r) = counts.iter().position(|&k| k != sections.len() as f64) {
            return Err(TrainError::Setup(format!(
                "rank {r}'s batch has {} sections, rank {}'s {}: every rank must run the same config",
                counts[r],
                c.rank(),
                sections.len()
            )));
        }
        let local: Vec<f64> = sections.iter().map(|&l| l as f64).collect();
        let mut all = vec![0.0; local.len() * c.size()];
        c.all_gather(&local, &mut all).map_err(collective_err(it))?;
        let lens: Vec<Vec<usize>> =
            all.chunks(local.len().max(1)).take(c.size()).map(|r| r.iter().map(|&l| l as usize).collect()).collect();
        Ok(MinibatchPlan::new(cfg, &lens, c.rank()))
    }

    /// Shuffles an epoch's `order` of the job's samples: alone with `rng`; in a group, rank 0 with
    /// its `rng`, and every rank takes rank 0's order.
    pub(super) fn shuffle_epoch(&self, order: &mut [usize], rng: &mut dyn Rng, it: usize) -> Result<(), TrainError> {
        let Some(c) = self.group.as_ref().map(|g| g.c.as_ref()) else {
            order.shuffle(rng);
            return Ok(());
        };
        if c.rank() == 0 {
            order.shuffle(rng);
        }
        let mut buf: Vec<f64> = order.iter().map(|&u| u as f64).collect();
        c.broadcast(&mut buf).map_err(collective_err(it))?;
        for (o, b) in order.iter_mut().zip(&buf) {
            *o = *b as usize;
        }
        Ok(())
    }

    /// Normalises the minibatch's advantages (per group with `apart`) to mean 0 and standard
    /// deviation 1 over the job's minibatch: with one rank, [`crate::ppo::normalize_advantages`]
    /// (or `normalize_advantages_by_group`) to the bit.
    pub(super) fn normalize_minibatch_advantages(
        &self,
        m: &mut Batch,
        apart: bool,
        it: usize,
    ) -> Result<(), TrainError> {
        let Some(c) = self.group.as_ref().map(|g| g.c.as_ref()) else {
            if apart {
                crate::ppo::normalize_advantages_by_group(&mut m.adv, &m.relabelled);
            } else {
                crate::ppo::normalize_advantages(&mut m.adv);
            }
            return Ok(());
        };
        let groups: &[Option<bool>] = if apart { &[Some(false), Some(true)] } else { &[None] };
        let in_group = |g: Option<bool>, i: usize| g.is_none_or(|g| m.relabelled[i] == g);
        // the same two passes as `normalize_advantages`, each sum completed over the job
        let mut local = Vec::with_capacity(2 * groups.len());
        for &g in groups {
            let sum = m.adv.iter().enumerate().filter(|&(i, _)| in_group(g, i)).map(|(_, a)| a).sum::<f64>();
            let count = (0..m.adv.len()).filter(|&i| in_group(g, i)).count();
            local.extend([sum, count as f64]);
        }
        let mut job = vec![0.0; local.len()];
        c.gather_sum_in_rank_order(&local, &mut job).map_err(collective_err(it))?;
        let means: Vec<(f64, f64)> = job.chunks_exact(2).map(|s| (s[0] / s[1], s[1])).collect();
        let local: Vec<f64> = groups
            .iter()
            .zip(&means)
            .map(|(&g, &(mean, _))| {
                let sq = m.adv.iter().enumerate().filter(|&(i, _)| in_group(g, i)).map(|(_, a)| (a - mean).powi(2));
                sq.sum::<f64>()
            })
            .collect();
        let mut job = vec![0.0; local.len()];
        c.gather_sum_in_rank_order(&local, &mut job).map_err(collective_err(it))?;
        for ((&g, &(mean, count)), &sq) in groups.iter().zip(&means).zip(&job) {
            if count < 2.0 {
                continue;
            }
            let inv = 1.0 / ((sq / count).sqrt() + 1e-8);
            for (i, a) in m.adv.iter_mut().enumerate() {
                if in_group(g, i) {
                    *a = (*a - mean) * inv;
                }
            }
        }
        Ok(())
    }

    /// Replaces both models' kept gradients of minibatch `j` by their job-wide average
    /// `sum_r (k_r / K) g_r` (the gradient of the loss over the job's minibatch) and returns the
    /// job's figures: means weighted alike, sums summed, and the squared norm of the averaged
    /// gradient, non-finite on every rank when any rank's minibatch was. Without a collective,
    /// `local` as it is; with one rank, the gradients are left as they are (they are their own
    /// average) and the figures come back to the bit.
    pub(super) fn average_gradients(
        &mut self,
        ex: &mut GradientExchange,
        plan: &MinibatchPlan,
        j: usize,
        k: usize,
        local: MinibatchFigures,
        it: usize,
    ) -> Result<MinibatchFigures, TrainError> {
        let Some(c) = self.group.as_ref().map(|g| Arc::clone(&g.c)) else { return Ok(local) };
        let w = plan.weight(j, k);
        let bad = !local.g2.is_finite();
        let (np, nv) = if c.size() > 1 { self.gradient_lens()? } else { (0, 0) };
        ex.local.clear();
        ex.local.resize(np + nv + FIGURES, 0.0);
        if np + nv > 0 && !bad && w > 0.0 {
            let (gp, gv) = ex.local[..np + nv].split_at_mut(np);
            self.policy.read_gradient(gp).map_err(|e| TrainError::model(ModelRole::Policy, "read_gradient", it, e))?;
            self.value.read_gradient(gv).map_err(|e| TrainError::model(ModelRole::Critic, "read_gradient", it, e))?;
            ex.local[..np + nv].iter_mut().for_each(|g| *g *= w);
        }
        let fig = &mut ex.local[np + nv..];
        let (loss, vl, kl) = if bad { (0.0, 0.0, 0.0) } else { (local.loss, local.value_loss, local.approx_kl) };
        fig.copy_from_slice(&[w * loss, w * vl, w * kl, local.entropy_sum, local.clipped, bad as u8 as f64]);
        ex.sum.resize(ex.local.len(), 0.0);
        c.gather_sum_in_rank_order(&ex.local, &mut ex.sum).map_err(collective_err(it))?;
        let fig = &ex.sum[np + nv..];
        let any_bad = fig[5] > 0.0;
        let g2 = if any_bad {
            f64::NAN
        } else if c.size() == 1 {
            local.g2
        } else {
            let (gp, gv) = ex.sum[..np + nv].split_at(np);
            self.policy
                .write_gradient(gp)
                .map_err(|e| TrainError::model(ModelRole::Policy, "write_gradient", it, e))?;
            self.value.write_gradient(gv).map_err(|e| TrainError::model(ModelRole::Critic, "write_gradient", it, e))?;
            gp.iter().chain(gv).map(|g| g * g).sum()
        };
        Ok(MinibatchFigures {
            loss: fig[0],
            value_loss: fig[1],
            approx_kl: fig[2],
            entropy_sum: fig[3],
            clipped: fig[4],
            g2,
        })
    }

    /// The flat gradient lengths of the policy and the critic (checked when the group was given).
    fn gradient_lens(&self) -> Result<(usize, usize), TrainError> {
        match (self.policy.gradient_len(), self.value.gradient_len()) {
            (Some(p), Some(v)) => Ok((p, v)),
            _ => Err(TrainError::Setup(missing_gradient_methods())),
        }
    }

    /// Folds this iteration's rollouts into the input normaliser: alone, as it always did; in a
    /// group, every rank's batches in rank order (each rank's in its own order), so that every
    /// rank holds the same statistics, those of all the job's samples.
    pub(super) fn update_input_norm(&mut self, rollouts: &[Rollout], it: usize) -> Result<(), TrainError> {
        let Some(c) = self.group.as_ref().map(|g| Arc::clone(&g.c)) else {
            for r in rollouts {
                self.norm.update(&r.obs, &r.desired);
                self.norm.update(&[], &r.next_achieved);
            }
            return Ok(());
        };
        if !self.norm.enabled() {
            return Ok(());
        }
        let (od, gd) = (self.spec.obs_dim, self.spec.goal_dim);
        // this rank's batches: [count, mean.., var..] each, observations then goals
        let obs: Vec<&[f64]> = rollouts.iter().map(|r| r.obs.as_slice()).collect();
        let goals: Vec<&[f64]> =
            rollouts.iter().flat_map(|r| [r.desired.as_slice(), r.next_achieved.as_slice()]).collect();
        let mut local = vec![obs.len() as f64, goals.len() as f64];
        for (rows, d) in obs.iter().map(|r| (r, od)).chain(goals.iter().map(|r| (r, gd))) {
            let (mean, var, k) = RunningNorm::batch_moments(rows, d);
            local.push(k);
            local.extend(mean);
            local.extend(var);
        }
        // the ranks' lengths may differ (other numbers of envs): gather them, then pad
        let mut lens = vec![0.0; c.size()];
        c.all_gather(&[local.len() as f64], &mut lens).map_err(collective_err(it))?;
        let width = lens.iter().fold(0.0f64, |a, &b| a.max(b)) as usize;
        local.resize(width, 0.0);
        let mut all = vec![0.0; width * c.size()];
        c.all_gather(&local, &mut all).map_err(collective_err(it))?;
        for part in all.chunks_exact(width.max(1)) {
            let (n_obs, n_goals) = (part[0] as usize, part[1] as usize);
            let mut at = 2;
            for b in 0..n_obs + n_goals {
                let d = if b < n_obs { od } else { gd };
                let (k, mean, var) = (part[at], &part[at + 1..at + 1 + d], &part[at + 1 + d..at + 1 + 2 * d]);
                at += 1 + 2 * d;
                if k > 0.0 {
                    if b < n_obs {
                        self.norm.merge_obs_moments(mean, var, k);
                    } else {
                        self.norm.merge_goal_moments(mean, var, k);
                    }
                }
            }
        }
        Ok(())
    }
}

/// The relabelling generators of `n` actors numbered from `first` in the job (see
/// [`relabel_stream`]; the job's actor 0 keeps one too, never drawn from).
pub(super) fn relabel_generators(seed: u64, first: usize, n: usize) -> Vec<ChaCha8Rng> {
    (first..first + n).map(|i| ChaCha8Rng::seed_from_u64(stream_seed(seed, relabel_stream(i)))).collect()
}

/// The refusal of a model without the flat-gradient methods.
fn missing_gradient_methods() -> String {
    "data-parallel training needs the policy and the critic to implement `gradient_len`, \
     `read_gradient` and `write_gradient` (of `Policy` and `ValueFn`); one of them returns None \
     from `gradient_len`"
        .into()
}

impl<E: GoalEnv + Send, P: Policy + Send, V: ValueFn + Send> Trainer<E, P, V> {
    /// Makes this trainer one rank of a data-parallel run over `group` (see
    /// [`crate::collective`] and `docs/distributed.md`); call it on every rank, before the first
    /// iteration, each on its own thread or process. Every rank runs the same config with models
    /// built alike (the same seed); then:
    ///
    /// - the job's actors are numbered over the ranks in rank order and each draws from its own
    ///   stream: rank 0 keeps a lone trainer's, and ranks with `N_r` envs collect what a lone
    ///   trainer with `sum_r N_r` envs would;
    /// - each actor relabels its rollouts with a generator of its own, whichever rank it is on
    ///   (the job's actor 0 with the trainer's, as a lone trainer's actor 0), and every rank takes
    ///   the minibatches that rank 0 draws over the job's samples, numbered as one trainer with
    ///   all the job's actors numbers its own: so a job learns what that trainer learns, to
    ///   rounding;
    /// - the input normaliser's statistics are those of every rank's samples;
    /// - each minibatch step averages the policy's and the critic's gradients over the ranks,
    ///   weighted by each rank's share of the minibatch and summed in rank order, so that it is
    ///   the gradient of the loss over the job's minibatch, bit-identical on every rank;
    ///   advantages are normalised over the job's minibatch, the gradient norm for clipping is the
    ///   averaged gradient's, and a non-finite minibatch on any rank is skipped by every rank;
    /// - the KL early stop, the adaptive learning rate and the logged losses, KL, entropy and
    ///   clip fraction use the job's figures; [`Trainer::timesteps`] and the schedules count the
    ///   job's env steps.
    ///
    /// So every rank keeps the same weights. With a group of one rank (e.g.
    /// [`crate::collective::Local`]) the run is the lone trainer's, bit for bit. (What stays
    /// per rank: the rollout figures, such as `mean_return`, the guard counters other than
    /// `skipped_updates` and `kl_early_stop`, `explained_variance` and the log-std pushes.)
    ///
    /// A trainer restored from the checkpoint of a rank ([`Trainer::from_checkpoint`]) rejoins
    /// its job: it must be the same rank of a group of the same size, with the job's envs as many
    /// as they were, and its actors keep their saved states (each rank resumes from its own
    /// checkpoint, all of the same iteration). Such a trainer refuses to train until it has
    /// rejoined.
    ///
    /// This is a collective call (the ranks exchange their sizes). Errors with
    /// [`TrainError::Setup`] after the first iteration (but for a rejoining trainer), for a restored
    /// rank of another rank or job size, when the ranks' model sizes differ, or, in
    /// a group of more than one rank, when the policy or the critic does not implement
    /// [`Policy::gradient_len`], [`Policy::read_gradient`] and [`Policy::write_gradient`] (and the
    /// same of [`ValueFn`]); refusing before any exchange when the model itself lacks them.
    pub fn with_collective(mut self, group: Arc<dyn Collective + Send + Sync>) -> Result<Self, TrainError> {
        // a trainer restored from a rank's checkpoint rejoins its job: same rank, same size
        let rejoining = match self.restored_group {
            Some((rank, ranks, _)) if rank == group.rank() && ranks == group.size() => true,
            Some((rank, ranks, _)) => {
                return Err(TrainError::Setup(format!(
                    "this checkpoint is rank {rank} of a job of {ranks} processes; it cannot be resumed as rank {} \
                     of {}: resume the job with {ranks} processes",
                    group.rank(),
                    group.size()
                )));
            }
            None if self.iteration > 0 => {
                return Err(TrainError::Setup("with_collective must be called before the first iteration".into()));
            }
            None => false,
        };
        if group.size() > 1 && matches!(self.cfg.policy_step, crate::config::PolicyStep::NaturalGradient(_)) {
            return Err(TrainError::Setup(
                "policy_step NaturalGradient does not take part in data-parallel training yet: run it in one process"
                    .into(),
            ));
        }
        let (policy_len, value_len) = (self.learner.policy.gradient_len(), self.learner.value.gradient_len());
        if group.size() > 1 && (policy_len.is_none() || value_len.is_none()) {
            return Err(TrainError::Setup(missing_gradient_methods()));
        }
        let mine = [self.envs.len() as f64, policy_len.unwrap_or(0) as f64, value_len.unwrap_or(0) as f64];
        let mut all = vec![0.0; 3 * group.size()];
        group.all_gather(&mine, &mut all).map_err(collective_err(0))?;
        if let Some(r) = all.chunks_exact(3).position(|a| a[1..] != mine[1..]) {
            return Err(TrainError::Setup(format!(
                "rank {r} has gradients of (policy, critic) = {:?} values, rank {} has {:?}: every rank needs the \
                 same models",
                &all[3 * r + 1..3 * r + 3],
                group.rank(),
                &mine[1..]
            )));
        }
        let rank = group.rank();
        let first: usize = all.chunks_exact(3).take(rank).map(|a| a[0] as usize).sum();
        let job_envs: usize = all.chunks_exact(3).map(|a| a[0] as usize).sum();
        if let Some((_, _, saved)) = self.restored_group
            && saved != job_envs
        {
            return Err(TrainError::Setup(format!(
                "this checkpoint's job had {saved} envs in all, this one has {job_envs}: resume every rank with the envs it had"
            )));
        }
        // a rejoining rank's actors and generators come from its checkpoint, already on the job's streams
        if first > 0 && !rejoining {
            for (i, (env, actor)) in self.envs.iter_mut().zip(&mut self.actors).enumerate() {
                let rng = ChaCha8Rng::seed_from_u64(stream_seed(self.cfg.seed, actor_stream(first + i)));
                *actor = ActorState::start(env, rng, Location { iteration: 0, env_index: i, step: 0 })?;
            }
            self.relabel_rngs = relabel_generators(self.cfg.seed, first, self.envs.len());
        }
        self.learner.group = Some(Group { c: group, job_envs, first_env: first });
        Ok(self)
    }

    /// The data-parallel group this trainer is a rank of, if any (see [`Trainer::with_collective`]).
    pub fn collective(&self) -> Option<&(dyn Collective + Send + Sync)> {
        self.learner.group.as_ref().map(|g| g.c.as_ref())
    }

    /// Envs of the whole job: this trainer's, or every rank's in a group.
    pub(super) fn job_envs(&self) -> usize {
        self.learner.group.as_ref().map_or(self.envs.len(), |g| g.job_envs)
    }

    /// The job's number of this trainer's first actor: 0 alone or on rank 0.
    pub(super) fn first_env(&self) -> usize {
        self.learner.group.as_ref().map_or(0, |g| g.first_env)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{HippoConfig, Minibatch};

    fn plan(minibatch: Minibatch, sections: &[&[usize]], rank: usize) -> MinibatchPlan {
        let cfg = HippoConfig { minibatch, ..HippoConfig::default() }.check().unwrap();
        let sections: Vec<Vec<usize>> = sections.iter().map(|s| s.to_vec()).collect();
        MinibatchPlan::new(&cfg, &sections, rank)
    }

    fn chunks(p: &MinibatchPlan, order: &[usize]) -> Vec<Vec<usize>> {
        let mut out = Vec::new();
        (0..p.count)
            .map(|j| {
                p.chunk(order, j, &mut out);
                out.clone()
            })
            .collect()
    }

    #[test]
    fn one_rank_keeps_the_lone_minibatches() {
        for (minibatch, n) in [(Minibatch::Size(4), 9), (Minibatch::Count(4), 9), (Minibatch::Size(64), 10)] {
            // however the batch is cut into sections
            for sections in [vec![n], vec![2, n - 2], vec![n, 0, 0]] {
                let p = plan(minibatch, &[&sections], 0);
                let mut order: Vec<usize> = (0..n).collect();
                order.shuffle(&mut ChaCha8Rng::seed_from_u64(n as u64));
                let lone: Vec<Vec<usize>> = order.chunks(minibatch.size_for(n)).map(<[usize]>::to_vec).collect();
                assert_eq!(chunks(&p, &order), lone, "{minibatch:?}");
                assert!((0..p.count).all(|j| p.weight(j, lone[j].len()) == 1.0));
            }
        }
    }

    #[test]
    fn the_job_numbers_its_samples_section_by_section_and_rank_by_rank() {
        // rank 0: 3 original samples and 2 relabelled; rank 1: 2 and 4. The job's order is
        // originals 0 0 0 1 1, then relabelled 0 0 1 1 1 1, as one trainer with both ranks' actors
        let (a, b) =
            (plan(Minibatch::Size(4), &[&[3, 2], &[2, 4]], 0), plan(Minibatch::Size(4), &[&[3, 2], &[2, 4]], 1));
        let order: Vec<usize> = (0..11).collect();
        assert_eq!((a.count, a.total, a.size()), (3, 11, 4));
        assert_eq!(chunks(&a, &order), [vec![0, 1, 2], vec![3, 4], vec![]]);
        assert_eq!(chunks(&b, &order), [vec![0], vec![1, 2], vec![3, 4, 5]]);
        assert_eq!((0..3).map(|j| a.job_len(j)).collect::<Vec<_>>(), [4, 4, 3]);
        assert_eq!((a.weight(0, 3), b.weight(0, 1), a.weight(2, 0), b.weight(2, 3)), (0.75, 0.25, 0.0, 1.0));
        // any order: every sample of every rank is in exactly one minibatch, at its place
        let mut order = order;
        order.shuffle(&mut ChaCha8Rng::seed_from_u64(1));
        let (ca, cb) = (chunks(&a, &order), chunks(&b, &order));
        for j in 0..3 {
            assert_eq!(ca[j].len() + cb[j].len(), a.job_len(j));
        }
        let mut seen: Vec<usize> = ca.concat();
        seen.sort_unstable();
        assert_eq!(seen, [0, 1, 2, 3, 4]);
        let mut seen: Vec<usize> = cb.concat();
        seen.sort_unstable();
        assert_eq!(seen, [0, 1, 2, 3, 4, 5]);
        // a rank with no samples takes part with empty minibatches
        let p = plan(Minibatch::Count(4), &[&[0], &[12]], 0);
        assert_eq!(p.count, 4);
        assert!(chunks(&p, &(0..12).collect::<Vec<_>>()).iter().all(Vec::is_empty));
    }

    #[test]
    fn the_lone_streams_are_kept_and_relabelling_streams_are_apart() {
        assert_eq!(actor_stream(3), 5);
        let relabel: Vec<u64> = (0..1000).map(relabel_stream).collect();
        assert!((0..1000).all(|i| !relabel.contains(&actor_stream(i)) && !relabel.contains(&(i as u64))));
        let g = relabel_generators(3, 2, 2);
        assert_eq!(g, relabel_generators(3, 0, 4)[2..], "an actor's generator is its job number's");
    }
}
