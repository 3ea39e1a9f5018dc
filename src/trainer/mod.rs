//! The HIPPO iteration, top to bottom: `collect -> relabel -> recompute -> gae -> update`.
//!
//! [`Trainer::train_iteration`] reads like the spec's Algorithm 3 (and 4, with extended replay);
//! each step is a well-named function in this module or a pure one in [`crate::gae`],
//! [`crate::relabel`], [`crate::importance`] and [`crate::ppo`].

use crate::config::{Algo, CheckedConfig, FutureReturn, NoiseForm, PolicyStep};
use crate::env::{EnvSpec, EpisodeStatus, GoalEnv};
use crate::error::{Location, ModelRole, TrainError};
use crate::gae::{bootstrap_points, gae, returns_from};
use crate::importance::{importance_weights_of_kept, rare_goal_weights};
use crate::normalize::InputNorm;
use crate::observe::Observer;
use crate::policy::{Inputs, Policy, ValueFn};
use crate::ppo::{
    SurrogateParams, SurrogateStats, clipped_surrogate, entropy_loss, explained_variance, log_std_push, value_loss,
};
use crate::relabel::GoalStrategy;
use crate::rollout::{ActorState, EpisodeRecord, Rollout, collect, reset_actor};
use crate::stats::{GuardCounts, IterationStats, goal_distance};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use std::collections::VecDeque;

mod checkpoint;
mod data_parallel;
mod hindsight;
mod natural_step;
mod run;
use data_parallel::{GradientExchange, MinibatchFigures};
pub use run::{Checkpointing, RunEnd, RunOptions, StopFlag, StopWhen};
use std::time::Instant;

/// The samples of one update, row-major, inputs already normalised.
#[derive(Debug, Default, Clone)]
struct Batch {
    obs: Vec<f64>,
    goals: Vec<f64>,
    actions: Vec<f64>,
    logp_old: Vec<f64>,
    values_old: Vec<f64>,
    adv: Vec<f64>,
    returns: Vec<f64>,
    weight: Vec<f64>,
    relabelled: Vec<bool>,
}

impl Batch {
    fn clear(&mut self) {
        for v in [
            &mut self.obs,
            &mut self.goals,
            &mut self.actions,
            &mut self.logp_old,
            &mut self.values_old,
            &mut self.adv,
            &mut self.returns,
            &mut self.weight,
        ] {
            v.clear();
        }
        self.relabelled.clear();
    }

    fn len(&self) -> usize {
        self.logp_old.len()
    }

    /// Appends one sample.
    fn push(&mut self, row: Row<'_>) {
        self.obs.extend_from_slice(row.obs);
        self.goals.extend_from_slice(row.goals);
        self.actions.extend_from_slice(row.actions);
        self.logp_old.push(row.logp_old);
        self.values_old.push(row.value_old);
        self.adv.push(row.adv);
        self.returns.push(row.ret);
        self.weight.push(row.weight);
        self.relabelled.push(row.relabelled);
    }

    /// Sample `i`, for observation, goal and action widths `dims`.
    fn row(&self, i: usize, (od, gd, ad): (usize, usize, usize)) -> Row<'_> {
        Row {
            obs: &self.obs[i * od..(i + 1) * od],
            goals: &self.goals[i * gd..(i + 1) * gd],
            actions: &self.actions[i * ad..(i + 1) * ad],
            logp_old: self.logp_old[i],
            value_old: self.values_old[i],
            adv: self.adv[i],
            ret: self.returns[i],
            weight: self.weight[i],
            relabelled: self.relabelled[i],
        }
    }

    /// Makes this batch the rows `rows` of `from` (a minibatch).
    fn gather(&mut self, from: &Batch, rows: &[usize], dims: (usize, usize, usize)) {
        self.clear();
        for &i in rows {
            self.push(from.row(i, dims));
        }
    }
}

/// One sample of a [`Batch`], borrowed.
struct Row<'a> {
    obs: &'a [f64],
    goals: &'a [f64],
    actions: &'a [f64],
    logp_old: f64,
    value_old: f64,
    adv: f64,
    ret: f64,
    weight: f64,
    relabelled: bool,
}

/// One goal assignment of a rollout recomputed under the pre-update models: the ratio
/// recomputation and the advantages.
struct Recomputed {
    goals: Vec<f64>,
    logp: Vec<f64>,
    values: Vec<f64>,
    adv: Vec<f64>,
    returns: Vec<f64>,
}

/// The learning side: models, normaliser, the update batch, and the threads it may use.
struct Learner<P, V> {
    policy: P,
    value: V,
    norm: InputNorm,
    batch: Batch,
    spec: EnvSpec,
    /// `None`: everything on the calling thread.
    pool: Option<std::sync::Arc<rayon::ThreadPool>>,
    /// The data-parallel group (see [`Trainer::with_collective`]); `None`: this process alone.
    group: Option<data_parallel::Group>,
    /// The lengths of the batch's sections, in order: the original samples, then the relabelled
    /// samples of this iteration's rollouts and of each replayed iteration's (see
    /// [`data_parallel::MinibatchPlan`]).
    sections: Vec<usize>,
}

/// Runs `a` and `b`, on two of `pool`'s threads when there is a pool. The two never share
/// mutable state, so the results are the same either way.
fn join<A: Send, B: Send>(
    pool: Option<&rayon::ThreadPool>,
    a: impl FnOnce() -> A + Send,
    b: impl FnOnce() -> B + Send,
) -> (A, B) {
    match pool {
        Some(p) => p.join(a, b),
        None => (a(), b()),
    }
}

impl<P, V> Learner<P, V> {
    /// A learner of `policy` and `value` on envs of `spec`, alone and on the calling thread, with
    /// an empty batch.
    fn new(policy: P, value: V, norm: InputNorm, spec: EnvSpec) -> Self {
        Learner { policy, value, norm, batch: Batch::default(), spec, pool: None, group: None, sections: Vec::new() }
    }
}

impl<P: Policy + Send, V: ValueFn + Send> Learner<P, V> {
    /// Recomputes `log pi_old(a|s,g')` and `V(s,g')` for every step of `r` under `goals` (raw),
    /// then runs GAE with the given rewards and statuses.
    #[allow(clippy::too_many_arguments)]
    fn recompute(
        &mut self,
        r: &Rollout,
        norm_obs: &[f64],
        goals_raw: &[f64],
        rewards: &[f64],
        status: &[EpisodeStatus],
        cfg: &CheckedConfig,
        iteration: usize,
    ) -> Result<Recomputed, TrainError> {
        let (od, gd, n) = (r.obs_dim, r.goal_dim, r.len());
        let mut goals = vec![0.0; goals_raw.len()];
        self.norm.goal_rows(goals_raw, &r.achieved, &mut goals);
        let inputs = Inputs::new(norm_obs, &goals, od, gd);
        let (policy, value) = (&mut self.policy, &mut self.value);
        let (logp, values) = join(
            self.pool.as_deref(),
            || {
                let (mut logp, mut ent) = (vec![0.0; n], vec![0.0; n]);
                policy.log_prob(inputs, &r.actions, &mut logp, &mut ent).map(|()| logp)
            },
            || {
                let mut values = vec![0.0; n];
                value.value(inputs, &mut values).map(|()| values)
            },
        );
        let logp = logp.map_err(|e| TrainError::model(ModelRole::Policy, "log_prob", iteration, e))?;
        let values = values.map_err(|e| TrainError::model(ModelRole::Critic, "value", iteration, e))?;
        // V(s_{t+1}, g'_t) only where GAE reads it
        let points: Vec<(usize, usize)> = bootstrap_points(status).into_iter().map(|t| (t, t)).collect();
        let bv = self.values_after(r, goals_raw, &points, iteration)?;
        let mut next_values = vec![0.0; n];
        for (&(t, _), v) in points.iter().zip(bv) {
            next_values[t] = v;
        }
        if values.iter().chain(&next_values).any(|v| !v.is_finite()) {
            return Err(TrainError::ModelNonFinite { what: "value V(s, g)", iteration });
        }
        let mut adv = vec![0.0; n];
        gae(rewards, &values, &next_values, status, cfg.gamma, cfg.gae_lambda, &mut adv);
        let mut returns = vec![0.0; n];
        returns_from(&adv, &values, &mut returns);
        Ok(Recomputed { goals, logp, values, adv, returns })
    }

    /// `hindsight.future_return: ToEnd`: each relabelled step's reward becomes the return of the
    /// way its episode took to the end of its piece under the step's goal
    /// ([`hindsight::ways_to_end`]), completed with the critic's `V(s, g')` after the way where it
    /// does not end in a termination, and the step terminates.
    #[allow(clippy::too_many_arguments)]
    fn returns_to_end<E: GoalEnv>(
        &mut self,
        r: &Rollout,
        pieces: &[std::ops::Range<usize>],
        goals: &[f64],
        gamma: f64,
        env: &E,
        iteration: usize,
        rewards: &mut [f64],
        status: &mut [EpisodeStatus],
    ) -> Result<(), TrainError> {
        let ways = hindsight::ways_to_end(r, pieces, goals, gamma, env);
        let (at, discounts): (Vec<(usize, usize)>, Vec<f64>) =
            ways.iter().enumerate().filter_map(|(t, w)| w.1.map(|(row, discount)| ((row, t), discount))).unzip();
        let values = self.values_after(r, goals, &at, iteration)?;
        if values.iter().any(|v| !v.is_finite()) {
            return Err(TrainError::ModelNonFinite { what: "value V(s, g)", iteration });
        }
        for (t, w) in ways.iter().enumerate() {
            rewards[t] = w.0;
            status[t] = EpisodeStatus::Terminated;
        }
        for ((&(_, t), discount), v) in at.iter().zip(discounts).zip(values) {
            rewards[t] += discount * v;
        }
        Ok(())
    }

    /// The critic's `V(s_{j+1}, g'_t)` for each `(j, t)` of `at`: the observation after step `j`
    /// (its achieved goal for a relative goal input) with the goal of step `t` (rows of
    /// `goals_raw`). One call of the critic; empty for an empty `at`.
    fn values_after(
        &mut self,
        r: &Rollout,
        goals_raw: &[f64],
        at: &[(usize, usize)],
        iteration: usize,
    ) -> Result<Vec<f64>, TrainError> {
        let (od, gd) = (r.obs_dim, r.goal_dim);
        let mut values = vec![0.0; at.len()];
        if at.is_empty() {
            return Ok(values);
        }
        let (mut bo, mut bg) = (vec![0.0; at.len() * od], vec![0.0; at.len() * gd]);
        for (k, &(j, t)) in at.iter().enumerate() {
            self.norm.normalize_obs(&r.next_obs[j * od..(j + 1) * od], &mut bo[k * od..(k + 1) * od]);
            let (goal, achieved) = (&goals_raw[t * gd..(t + 1) * gd], &r.next_achieved[j * gd..(j + 1) * gd]);
            self.norm.goal_rows(goal, achieved, &mut bg[k * gd..(k + 1) * gd]);
        }
        self.value
            .value(Inputs::new(&bo, &bg, od, gd), &mut values)
            .map_err(|e| TrainError::model(ModelRole::Critic, "value", iteration, e))?;
        Ok(values)
    }

    fn normalized_obs(&self, r: &Rollout) -> Vec<f64> {
        let mut out = vec![0.0; r.obs.len()];
        self.norm.normalize_obs(&r.obs, &mut out);
        out
    }

    /// Appends step `t` of `r` with its recomputed values to the batch.
    fn push(&mut self, r: &Rollout, norm_obs: &[f64], e: &Recomputed, t: usize, weight: f64, relabelled: bool) {
        let (od, gd, ad) = (r.obs_dim, r.goal_dim, r.action_dim);
        self.batch.push(Row {
            obs: &norm_obs[t * od..(t + 1) * od],
            goals: &e.goals[t * gd..(t + 1) * gd],
            actions: &r.actions[t * ad..(t + 1) * ad],
            logp_old: e.logp[t],
            value_old: e.values[t],
            adv: e.adv[t],
            ret: e.returns[t],
            weight,
            relabelled,
        });
    }

    /// Original samples: the rollout under its own goals, into the batch unless HIPPO's
    /// `hindsight.keep_original` is off (and, with `hindsight.drop_unseen_goals`, but those whose
    /// goal no step of the rollout achieved; with `hindsight.drop_solved_starts`, but those of
    /// episodes that began at their goal). `travel` is this iteration's travel-bonus scale (0 for
    /// none) and cap. Returns `log pi_old(a|s,g)`.
    #[allow(clippy::too_many_arguments)]
    fn add_original<E: GoalEnv>(
        &mut self,
        r: &Rollout,
        env: &E,
        cfg: &CheckedConfig,
        it: usize,
        travel: (f64, f64),
        counts: &mut GuardCounts,
    ) -> Result<Vec<f64>, TrainError> {
        let norm_obs = self.normalized_obs(r);
        let formed = match cfg.algo {
            Algo::Hippo => hindsight::formed_rewards(r, &r.desired, cfg.hindsight.reward_form, env),
            _ => None,
        };
        // the env's rewards are copied only where a bonus changes them
        let mut rewards = formed.map_or(std::borrow::Cow::Borrowed(&r.rewards[..]), std::borrow::Cow::Owned);
        if travel.0 != 0.0 {
            crate::bonus::travel_bonus(&r.achieved, &r.next_achieved, r.goal_dim, travel.0, travel.1, rewards.to_mut());
        }
        let e = self.recompute(r, &norm_obs, &r.desired, &rewards, &r.status, cfg, it)?;
        let keep = cfg.algo != Algo::Hippo || cfg.hindsight.keep_original;
        let hippo = cfg.algo == Algo::Hippo;
        let seen = match hippo && cfg.hindsight.drop_unseen_goals {
            true => hindsight::seen_goals(r, env),
            false => vec![true; r.len()],
        };
        let solved = match hippo && cfg.hindsight.drop_solved_starts {
            true => hindsight::solved_starts(r, env),
            false => vec![false; r.len()],
        };
        for (t, (&seen, &solved)) in seen.iter().zip(&solved).enumerate() {
            if !keep || !seen || solved {
                continue;
            }
            if e.logp[t].is_finite() {
                self.push(r, &norm_obs, &e, t, 1.0, false);
            } else {
                counts.dropped_non_finite += 1;
            }
        }
        Ok(e.logp)
    }

    /// Relabelled samples: `r` with hindsight goals (one copy per call; `shared` is the copy's goal
    /// for `GoalStrategy::Shared`; `travel` the travel bonus's scale and cap, as for the original
    /// samples).
    #[allow(clippy::too_many_arguments)]
    fn add_relabelled<E: GoalEnv>(
        &mut self,
        r: &Rollout,
        shared: Option<&[f64]>,
        logp_orig: Option<&[f64]>,
        env: &E,
        cfg: &CheckedConfig,
        it: usize,
        travel: (f64, f64),
        rng: &mut dyn Rng,
        counts: &mut GuardCounts,
    ) -> Result<(usize, f64, f64), TrainError> {
        let (gd, n) = (r.goal_dim, r.len());
        let h = &cfg.hindsight;
        let norm_obs = self.normalized_obs(r);
        let pieces = r.pieces();
        let no = || vec![false; n];
        let (goals, closes) = hindsight::hindsight_goals(r, &pieces, h.strategy, shared, rng);
        let (rewards, mut status) = hindsight::relabelled_outcome(r, &goals, &closes, h, env);
        let mut rewards = hindsight::formed_rewards(r, &goals, h.reward_form, env).unwrap_or(rewards);
        let after_goal = if h.end_at_goal {
            hindsight::ended_at_goal(r, &pieces, &goals, &closes, h.end_at_rest, env, &mut status)
        } else {
            no()
        };
        if h.future_return == FutureReturn::ToArrival {
            hindsight::returns_to_arrival(r, &pieces, &goals, h.reward_form, cfg.gamma, env, &mut rewards, &mut status);
        }
        if h.future_return == FutureReturn::ToEnd {
            self.returns_to_end(r, &pieces, &goals, cfg.gamma, env, it, &mut rewards, &mut status)?;
        }
        crate::bonus::travel_bonus(&r.achieved, &r.next_achieved, gd, travel.0, travel.1, &mut rewards);
        // ratio recomputation and GAE under g'
        let e = self.recompute(r, &norm_obs, &goals, &rewards, &status, cfg, it)?;
        let logp_orig = match logp_orig {
            Some(l) => l.to_vec(),
            None => {
                let mut ng = vec![0.0; r.desired.len()];
                self.norm.goal_rows(&r.desired, &r.achieved, &mut ng);
                let mut l = vec![0.0; n];
                let mut ent = vec![0.0; n];
                self.policy
                    .log_prob(Inputs::new(&norm_obs, &ng, r.obs_dim, gd), &r.actions, &mut l, &mut ent)
                    .map_err(|e| TrainError::model(ModelRole::Policy, "log_prob", it, e))?;
                l
            }
        };
        let succeeded = if h.relabel_failed_only { hindsight::of_succeeded_pieces(r, &pieces, env) } else { no() };
        let achieved = if h.drop_achieved_goals { hindsight::achieved_at_start(r, &goals, env) } else { no() };
        // the weights are normalised over the samples these filters keep (the guard's come after)
        let kept_mask: Vec<bool> = (0..n).map(|t| !(succeeded[t] || achieved[t] || after_goal[t])).collect();
        let log_ratio: Vec<f64> = e.logp.iter().zip(&r.logp_behaviour).map(|(a, b)| a - b).collect();
        let mut weights = vec![1.0; n];
        importance_weights_of_kept(h.importance, &log_ratio, &pieces, &r.episode_step, &kept_mask, &mut weights);
        if let Some(rare) = h.rare_goals {
            rare_goal_weights(&goals, gd, &kept_mask, rare.cell, rare.max_weight, &mut weights);
        }
        let (mut kept, mut wsum, mut w2sum) = (0, 0.0, 0.0);
        for t in 0..n {
            match hindsight::verdict(
                succeeded[t],
                achieved[t],
                after_goal[t],
                e.logp[t],
                logp_orig[t],
                e.adv[t],
                weights[t],
                h,
            ) {
                Ok(spared) => {
                    counts.spared_log_ratio += spared as usize;
                    self.push(r, &norm_obs, &e, t, weights[t], true);
                    kept += 1;
                    wsum += weights[t];
                    w2sum += weights[t] * weights[t];
                }
                Err((reason, spared)) => {
                    counts.spared_log_ratio += spared as usize;
                    reason.count(counts);
                }
            }
        }
        Ok((kept, wsum, w2sum))
    }

    /// Both halves of a minibatch step, or the first error after dropping both models' kept
    /// gradients (the other model may hold one of this minibatch).
    fn both_or_discard<A, B>(
        &mut self,
        a: Result<A, TrainError>,
        b: Result<B, TrainError>,
    ) -> Result<(A, B), TrainError> {
        match (a, b) {
            (Ok(a), Ok(b)) => Ok((a, b)),
            (Err(e), _) | (_, Err(e)) => {
                self.policy.discard_gradients();
                self.value.discard_gradients();
                Err(e)
            }
        }
    }

    /// `K` epochs of minibatch updates on the batch, of the critic and (with `train_policy`) the
    /// policy. Returns the number of samples the update was over, job-wide (the batch's own
    /// length without a collective).
    #[allow(clippy::too_many_arguments)]
    fn update(
        &mut self,
        cfg: &CheckedConfig,
        lr: f64,
        ent_coef: f64,
        it: usize,
        rng: &mut dyn Rng,
        st: &mut IterationStats,
        train_policy: bool,
    ) -> Result<usize, TrainError> {
        let n = self.batch.len();
        debug_assert_eq!(self.sections.iter().sum::<usize>(), n, "the batch's sections cover it");
        let plan = self.minibatch_plan(cfg, &self.sections, it)?;
        if plan.total == 0 {
            return Ok(0);
        }
        let policy_err = |call| move |e| TrainError::model(ModelRole::Policy, call, it, e);
        let critic_err = |call| move |e| TrainError::model(ModelRole::Critic, call, it, e);
        let (od, gd, ad) = (self.spec.obs_dim, self.spec.goal_dim, self.spec.action_dim());
        let mb = plan.size();
        let params = SurrogateParams {
            clip_range: cfg.clip_range,
            dual_clip: cfg.guards.dual_clip,
            max_log_ratio: cfg.guards.max_log_ratio,
        };
        let mut order: Vec<usize> = (0..plan.total).collect();
        let mut chunk = Vec::with_capacity(mb);
        let mut m = Batch::default();
        let mut exchange = GradientExchange::default();
        // the spread push of each group (see `IterationStats::log_std_push_original`)
        let gaussian = matches!(self.spec.action_space, crate::env::ActionSpace::Box { .. });
        let (mut push, mut push_seen, mut updates) = ([0.0f64; 2], [false; 2], 0usize);
        let (mut logp, mut ent, mut v) = (vec![0.0; mb], vec![0.0; mb], vec![0.0; mb]);
        let (mut dlogp, mut dent, mut dv) = (vec![0.0; mb], vec![0.0; mb], vec![0.0; mb]);
        let (mut sum_pl, mut sum_vl, mut sum_ent, mut sum_kl, mut clipped, mut seen) =
            (0.0, 0.0, 0.0, 0.0, 0.0, 0usize);
        st.epochs = 0;
        for _epoch in 0..cfg.n_epochs {
            self.shuffle_epoch(&mut order, rng, it)?;
            let (mut epoch_kl, mut epoch_mbs) = (0.0, 0usize);
            for j in 0..plan.count {
                plan.chunk(&order, j, &mut chunk);
                let k = chunk.len();
                m.gather(&self.batch, &chunk, (od, gd, ad));
                if cfg.normalize_advantages {
                    self.normalize_minibatch_advantages(&mut m, cfg.hindsight.normalize_relabelled_apart, it)?;
                }
                let inputs = Inputs::new(&m.obs, &m.goals, od, gd);
                let (lp, en, vv) = (&mut logp[..k], &mut ent[..k], &mut v[..k]);
                let (dlp, den, dvv) = (&mut dlogp[..k], &mut dent[..k], &mut dv[..k]);
                // the policy's and the critic's halves are independent up to the gradient norm
                let (policy, value) = (&mut self.policy, &mut self.value);
                let (m_act, m_lpo, m_adv, m_w, m_vo, m_ret) =
                    (&m.actions, &m.logp_old, &m.adv, &m.weight, &m.values_old, &m.returns);
                // a rank with no sample in this minibatch still takes part in the exchange
                let (pol, val) = if k == 0 {
                    (Ok((SurrogateStats::default(), 0.0)), Ok((0.0, 0.0)))
                } else {
                    join(
                        self.pool.as_deref(),
                        || {
                            if !train_policy {
                                return Ok((SurrogateStats::default(), 0.0));
                            }
                            policy.forward_train(inputs, m_act, lp, en).map_err(policy_err("forward_train"))?;
                            let s = clipped_surrogate(lp, m_lpo, m_adv, m_w, &params, dlp);
                            let el = entropy_loss(en, ent_coef, den);
                            let finite = s.loss.is_finite() && el.is_finite() && s.approx_kl.is_finite();
                            let g = if finite {
                                policy.backward(dlp, den).map_err(policy_err("backward"))?
                            } else {
                                f64::NAN
                            };
                            Ok((s, g))
                        },
                        || {
                            value.forward_train(inputs, vv).map_err(critic_err("forward_train"))?;
                            let vl = value_loss(vv, m_vo, m_ret, cfg.clip_range_vf, cfg.vf_coef, dvv);
                            let g = if vl.is_finite() {
                                value.backward(dvv).map_err(critic_err("backward"))?
                            } else {
                                f64::NAN
                            };
                            Ok::<_, TrainError>((vl, g))
                        },
                    )
                };
                let ((s, gp), (vl, gv)) = self.both_or_discard(pol, val)?;
                st.guards.log_ratio_clamped += s.log_ratio_clamped;
                st.guards.dual_clipped += s.dual_clipped;
                let local = MinibatchFigures {
                    loss: s.loss,
                    value_loss: vl,
                    approx_kl: s.approx_kl,
                    entropy_sum: en.iter().sum::<f64>(),
                    clipped: s.clipped as f64,
                    g2: gp + gv,
                };
                let job = self.average_gradients(&mut exchange, &plan, j, k, local, it);
                let job = self.both_or_discard(job, Ok(()))?.0;
                if !job.g2.is_finite() {
                    // nothing non-finite reaches the weights (on any rank: the decision is job-wide)
                    self.policy.discard_gradients();
                    self.value.discard_gradients();
                    st.guards.skipped_updates += 1;
                    continue;
                }
                let norm = job.g2.sqrt();
                let scale = if norm > cfg.max_grad_norm { cfg.max_grad_norm / norm } else { 1.0 };
                let (policy, value) = (&mut self.policy, &mut self.value);
                let (clamped, applied) = join(
                    self.pool.as_deref(),
                    || {
                        if !train_policy {
                            return Ok(0);
                        }
                        policy.apply_gradients(scale, lr).map_err(policy_err("apply_gradients"))?;
                        policy
                            .bound_log_std(cfg.guards.log_std_min, cfg.guards.log_std_max)
                            .map_err(policy_err("bound_log_std"))
                    },
                    || value.apply_gradients(scale, lr).map_err(critic_err("apply_gradients")),
                );
                let (clamped, ()) = self.both_or_discard(clamped, applied)?;
                st.guards.log_std_clamped += clamped;
                if gaussian && k > 0 && train_policy {
                    for (i, &vic) in m.relabelled.iter().enumerate() {
                        push[vic as usize] += log_std_push(&dlp[i..=i], &lp[i..=i], &en[i..=i]);
                        push_seen[vic as usize] = true;
                    }
                    updates += 1;
                }
                let job_k = plan.job_len(j);
                sum_pl += job.loss * job_k as f64;
                sum_vl += job.value_loss * job_k as f64;
                sum_ent += job.entropy_sum;
                sum_kl += job.approx_kl * job_k as f64;
                clipped += job.clipped;
                seen += job_k;
                epoch_kl += job.approx_kl;
                epoch_mbs += 1;
            }
            st.epochs += 1;
            if let Some(target) = cfg.guards.target_kl
                && epoch_mbs > 0
                && epoch_kl / epoch_mbs as f64 > target
            {
                st.guards.kl_early_stop = 1;
                break;
            }
        }
        let seen_f = seen.max(1) as f64;
        st.policy_loss = sum_pl / seen_f;
        st.value_loss = sum_vl / seen_f;
        st.entropy = sum_ent / seen_f;
        st.approx_kl = sum_kl / seen_f;
        st.clip_fraction = clipped / seen_f;
        st.explained_variance = explained_variance(&self.batch.values_old, &self.batch.returns);
        let mean_push = |g: usize| if push_seen[g] { push[g] / updates as f64 } else { f64::NAN };
        (st.log_std_push_original, st.log_std_push_relabelled) = (mean_push(0), mean_push(1));
        Ok(plan.total)
    }
}

/// What a deterministic evaluation measured, averaged over its episodes.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub struct Evaluation {
    /// Share of the episodes that ended in success.
    pub success_rate: f64,
    /// Mean return.
    pub mean_return: f64,
    /// Mean distance between the achieved and the desired goal at the episodes' ends
    /// ([`crate::stats::goal_distance`]).
    pub final_distance: f64,
    /// Mean distance between the achieved goal at the reset and at the end.
    pub goal_travel: f64,
    /// Share of the episodes whose achieved goal was within the env's threshold of the desired goal
    /// after some step ([`EvalEpisode::first_success`]), held at the end or not: the success of
    /// episodes cut at their first success (HTRPO's measure). At least `success_rate`.
    pub reached_rate: f64,
}

/// One episode of an evaluation ([`evaluate_each`], or [`evaluate_each_sampled`] with sampled actions).
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct EvalEpisode {
    /// Whether it ended in success.
    pub success: bool,
    /// Its return.
    pub ret: f64,
    /// The desired goal.
    pub desired_goal: Vec<f64>,
    /// The achieved goal its reset returned.
    pub start_achieved: Vec<f64>,
    /// The achieved goal at its end.
    pub final_achieved: Vec<f64>,
    /// The first step (from 0) after which the achieved goal was within the env's threshold of the
    /// desired goal ([`GoalEnv::is_success`]), if any: an episode that reached its goal at some step,
    /// as an episode cut at its first success counts it (HTRPO's measure), whether or not the goal
    /// was still held at the end.
    pub first_success: Option<usize>,
    /// Each coordinate's highest value over the achieved goals of the reset and every step, e.g.
    /// how high an object was lifted at any time.
    pub highest_achieved: Vec<f64>,
    /// The observation of the reset and after every step (one more than the steps taken): where,
    /// say, a gripper went, which the goals alone do not say.
    pub observations: Vec<Vec<f64>>,
    /// The policy's action at every step, before the env's bounds clip it: how often a policy's
    /// mean has run past the bounds, where its noise no longer changes what the env does.
    pub actions: Vec<Vec<f64>>,
}

/// What an evaluation runs: how many episodes, for which iteration (in errors), acting how.
#[derive(Clone, Copy)]
struct EvalPlan<'a> {
    episodes: usize,
    iteration: usize,
    acting: Acting<'a>,
}

/// How an evaluation's policy acts.
#[derive(Clone, Copy)]
enum Acting<'a> {
    /// The mean action ([`Policy::mode`]).
    Mode,
    /// A sampled action ([`Policy::sample`]), as the rollouts act.
    Sample,
    /// A sampled action with the noise held over the episode's steps like this
    /// ([`Policy::sample_with_noise`]), as the rollouts act with `correlated_noise`.
    Held(&'a crate::config::CorrelatedNoise),
}

/// Runs deterministic (mean-action) episodes on `env` and averages what they did; every figure is
/// NaN for 0 episodes.
pub fn evaluate<E: GoalEnv, P: Policy + ?Sized>(
    env: &mut E,
    policy: &mut P,
    norm: &InputNorm,
    episodes: usize,
    rng: &mut ChaCha8Rng,
    iteration: usize,
) -> Result<Evaluation, TrainError> {
    evaluation(env, policy, norm, rng, EvalPlan { episodes, iteration, acting: Acting::Mode }, None)
}

/// [`evaluate`], and each episode's goals and outcome, in the order they ran.
pub fn evaluate_each<E: GoalEnv, P: Policy + ?Sized>(
    env: &mut E,
    policy: &mut P,
    norm: &InputNorm,
    episodes: usize,
    rng: &mut ChaCha8Rng,
    iteration: usize,
) -> Result<(Evaluation, Vec<EvalEpisode>), TrainError> {
    evaluation_each(env, policy, norm, rng, EvalPlan { episodes, iteration, acting: Acting::Mode })
}

/// [`evaluate_each`] with the policy's sampled actions instead of its mean, as the training
/// rollouts act: what exploration reaches (how often an object is lifted at all, say) rather than
/// what the policy does. The episodes' goals are those of [`evaluate_each`] with the same `rng`;
/// the actions' noise comes from a stream of their own.
pub fn evaluate_each_sampled<E: GoalEnv, P: Policy + ?Sized>(
    env: &mut E,
    policy: &mut P,
    norm: &InputNorm,
    episodes: usize,
    rng: &mut ChaCha8Rng,
    iteration: usize,
) -> Result<(Evaluation, Vec<EvalEpisode>), TrainError> {
    evaluation_each(env, policy, norm, rng, EvalPlan { episodes, iteration, acting: Acting::Sample })
}

/// [`evaluate_each_sampled`] with the noise held over each episode's steps as `noise` holds it
/// in the training rollouts ([`CorrelatedNoise`](crate::config::CorrelatedNoise)): what a run
/// trained with `correlated_noise` explores. The goals are those of [`evaluate_each`] with the same
/// `rng`. A policy without [`Policy::sample_with_noise`] is a [`TrainError::Setup`].
pub fn evaluate_each_with_noise<E: GoalEnv, P: Policy + ?Sized>(
    env: &mut E,
    policy: &mut P,
    norm: &InputNorm,
    episodes: usize,
    rng: &mut ChaCha8Rng,
    iteration: usize,
    noise: &crate::config::CorrelatedNoise,
) -> Result<(Evaluation, Vec<EvalEpisode>), TrainError> {
    check_noise(noise, policy)?;
    evaluation_each(env, policy, norm, rng, EvalPlan { episodes, iteration, acting: Acting::Held(noise) })
}

/// [`evaluation`] keeping each episode.
fn evaluation_each<E: GoalEnv, P: Policy + ?Sized>(
    env: &mut E,
    policy: &mut P,
    norm: &InputNorm,
    rng: &mut ChaCha8Rng,
    plan: EvalPlan<'_>,
) -> Result<(Evaluation, Vec<EvalEpisode>), TrainError> {
    let mut each = Vec::with_capacity(plan.episodes);
    let e = evaluation(env, policy, norm, rng, plan, Some(&mut each))?;
    Ok((e, each))
}

fn evaluation<E: GoalEnv, P: Policy + ?Sized>(
    env: &mut E,
    policy: &mut P,
    norm: &InputNorm,
    rng: &mut ChaCha8Rng,
    plan: EvalPlan<'_>,
    mut each: Option<&mut Vec<EvalEpisode>>,
) -> Result<Evaluation, TrainError> {
    let EvalPlan { episodes, iteration, acting } = plan;
    let spec = env.spec().clone();
    let (od, gd, ad) = (spec.obs_dim, spec.goal_dim, spec.action_dim());
    let (mut nobs, mut ngoal, mut act, mut clipped) = (vec![0.0; od], vec![0.0; gd], vec![0.0; ad], vec![0.0; ad]);
    // the actions' noise on a stream of its own, so that the goals are those of a deterministic run
    let mut noise = rng.clone();
    noise.set_stream(1);
    let mut logp = [0.0];
    let (mut held, mut fresh, mut sample) = (vec![0.0; ad], vec![0.0; ad], vec![0.0; ad]);
    let (mut successes, mut reached, mut total, mut distance, mut travel) = (0usize, 0usize, 0.0, 0.0, 0.0);
    for ep in 0..episodes {
        let at = Location { iteration, env_index: Location::EVAL_ENV, step: 0 };
        let mut obs = reset_actor(env, rng, at)?;
        let start = obs.achieved_goal.clone();
        let mut highest = start.clone();
        let mut seen = each.is_some().then(|| vec![obs.observation.clone()]);
        let mut taken = each.is_some().then(Vec::new);
        let mut ret = 0.0;
        let mut first_success = None;
        for step in 0..spec.max_episode_steps {
            norm.normalize_obs(&obs.observation, &mut nobs);
            norm.goal_rows(&obs.desired_goal, &obs.achieved_goal, &mut ngoal);
            let inputs = Inputs::new(&nobs, &ngoal, od, gd);
            let (acted, call) = match acting {
                Acting::Mode => (policy.mode(inputs, &mut act), "mode"),
                Acting::Sample => (policy.sample(inputs, &mut noise, &mut act, &mut logp), "sample"),
                Acting::Held(c) if c.form == NoiseForm::Marginal => {
                    fresh.iter_mut().for_each(|z| *z = StandardNormal.sample(&mut noise));
                    crate::noise::step_held(c.rho, c.dims.as_deref(), step == 0, &mut held, &fresh);
                    (policy.sample_with_noise(inputs, &held, &mut act, &mut logp), "sample_with_noise")
                }
                Acting::Held(_) => match policy.sample(inputs, &mut noise, &mut act, &mut logp) {
                    Ok(()) => (policy.mode(inputs, &mut fresh), "mode"),
                    failed => (failed, "sample"),
                },
            };
            acted.map_err(|e| TrainError::model(ModelRole::Policy, call, iteration, e))?;
            match acting {
                Acting::Held(c) if c.form == NoiseForm::Conditional => {
                    // the env's action carries the last deviation; `act` becomes it
                    sample.copy_from_slice(&act);
                    crate::noise::carry_deviation(
                        c.rho,
                        c.dims.as_deref(),
                        step == 0,
                        &mut held,
                        &sample,
                        &fresh,
                        &mut act,
                    );
                }
                _ => {}
            }
            spec.action_space.clip_into(&act, &mut clipped);
            if let Some(taken) = taken.as_mut() {
                taken.push(act.clone());
            }
            let at = Location { iteration, env_index: Location::EVAL_ENV, step: ep * spec.max_episode_steps + step };
            let s = env.step(&clipped).map_err(|e| TrainError::Env { at, source: Box::new(e) })?;
            crate::rollout::check_obs(&s.obs, &spec, at)?;
            total += s.reward;
            ret += s.reward;
            highest.iter_mut().zip(&s.obs.achieved_goal).for_each(|(h, &a)| *h = h.max(a));
            if let Some(seen) = seen.as_mut() {
                seen.push(s.obs.observation.clone());
            }
            if first_success.is_none() && env.is_success(&s.obs.achieved_goal, &s.obs.desired_goal) {
                first_success = Some(step);
            }
            let done = s.status.is_done() || step + 1 == spec.max_episode_steps;
            if done {
                let success = env.is_success(&s.obs.achieved_goal, &s.obs.desired_goal);
                successes += success as usize;
                reached += first_success.is_some() as usize;
                distance += goal_distance(&s.obs.achieved_goal, &s.obs.desired_goal);
                travel += goal_distance(&start, &s.obs.achieved_goal);
                if let Some(each) = each.as_deref_mut() {
                    each.push(EvalEpisode {
                        success,
                        ret,
                        desired_goal: s.obs.desired_goal.clone(),
                        start_achieved: start,
                        final_achieved: s.obs.achieved_goal.clone(),
                        first_success,
                        highest_achieved: std::mem::take(&mut highest),
                        observations: seen.take().unwrap_or_default(),
                        actions: taken.take().unwrap_or_default(),
                    });
                }
                break;
            }
            obs = s.obs;
        }
    }
    let n = episodes as f64;
    Ok(Evaluation {
        success_rate: successes as f64 / n,
        mean_return: total / n,
        final_distance: distance / n,
        goal_travel: travel / n,
        reached_rate: reached as f64 / n,
    })
}

/// Trains a policy and a critic on `N` envs (actors) with PPO or HIPPO.
///
/// ```no_run
/// use hippo_rl::{config::HippoConfig, envs::{PointReach, RewardType}, nn::{GaussianPolicy, ValueNet}, trainer::Trainer};
/// use rand::SeedableRng;
/// let cfg = HippoConfig { total_timesteps: 100_000, ..HippoConfig::default() }.check().unwrap();
/// let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
/// let env = PointReach::new(RewardType::Sparse);
/// let policy = GaussianPolicy::new(6, 3, 3, &[64, 64], &mut rng);
/// let value = ValueNet::new(6, 3, &[64, 64], &mut rng);
/// let mut trainer = Trainer::new(cfg, vec![env.clone()], Some(env), policy, value).unwrap();
/// let stats = trainer.train_iteration().unwrap();
/// println!("{}", stats.success_rate);
/// ```
pub struct Trainer<E: GoalEnv, P: Policy, V: ValueFn> {
    cfg: CheckedConfig,
    envs: Vec<E>,
    actors: Vec<ActorState>,
    eval_env: Option<E>,
    eval_rng: ChaCha8Rng,
    learner: Learner<P, V>,
    rng: ChaCha8Rng,
    /// Each actor's generator for relabelling its rollouts (see `data_parallel::relabel_stream`;
    /// the job's actor 0 relabels with `rng`).
    relabel_rngs: Vec<ChaCha8Rng>,
    rollouts: Vec<Rollout>,
    replay: VecDeque<Vec<Rollout>>,
    iteration: usize,
    timesteps: u64,
    episodes: u64,
    started: Option<Instant>,
    wall_before: f64,
    /// The learning rate before the anneal (see [`Trainer::base_learning_rate`]).
    lr_base: f64,
    /// The rank this trainer was of, as `(rank, ranks, job_envs)`, when it was restored from the
    /// checkpoint of a data-parallel job ([`Trainer::with_collective`] must then join it again).
    restored_group: Option<(usize, usize, usize)>,
}

/// Checks that the envs agree on one usable spec that fits the policy; returns the spec.
fn check_setup<E: GoalEnv, P: Policy>(envs: &[E], eval_env: Option<&E>, policy: &P) -> Result<EnvSpec, TrainError> {
    let spec = envs.first().ok_or_else(|| TrainError::Setup("at least one env is needed".into()))?.spec().clone();
    // first, so that a NaN period reads as that, not as a spec unequal to itself
    if let Some(problem) = spec.problem() {
        return Err(TrainError::Setup(problem));
    }
    let names = (0..envs.len()).map(|i| format!("env {i}")).chain(eval_env.iter().map(|_| "the evaluation env".into()));
    for (name, e) in names.zip(envs.iter().chain(eval_env)) {
        if *e.spec() != spec {
            return Err(TrainError::Setup(format!("{name} has a different spec from env 0: all envs must be alike")));
        }
    }
    if policy.action_dim() != spec.action_dim() {
        return Err(TrainError::Setup(format!(
            "the policy's action_dim is {} but the env's is {}",
            policy.action_dim(),
            spec.action_dim()
        )));
    }
    Ok(spec)
}

/// That the policy can do what the config asks of it: its noise and its policy step.
fn check_policy_can<P: Policy>(cfg: &CheckedConfig, policy: &P) -> Result<(), TrainError> {
    if let Some(noise) = &cfg.correlated_noise {
        check_noise(noise, policy)?;
    }
    match cfg.policy_step {
        PolicyStep::NaturalGradient(_) => {
            natural_step::unsupported(policy).map_or(Ok(()), |m| Err(TrainError::Setup(m)))
        }
        _ => Ok(()),
    }
}

/// That the policy can act with this held noise, on dimensions its action has.
fn check_noise<P: Policy + ?Sized>(noise: &crate::config::CorrelatedNoise, policy: &P) -> Result<(), TrainError> {
    if noise.form == NoiseForm::Marginal && !policy.takes_noise() {
        return Err(TrainError::Setup(
            "correlated_noise in its Marginal form needs a policy that implements `takes_noise` and \
             `sample_with_noise` (of `Policy`); the Conditional form needs neither"
                .to_string(),
        ));
    }
    let action_dim = policy.action_dim();
    match noise.dims.iter().flatten().find(|&&j| j >= action_dim) {
        Some(j) => Err(TrainError::Setup(format!(
            "correlated_noise.dims names action dimension {j}, and the action has {action_dim} (0 to {})",
            action_dim.saturating_sub(1)
        ))),
        None => Ok(()),
    }
}

/// Seed of stream `k` of a run: distinct generators for the trainer, each actor and evaluation.
fn stream_seed(seed: u64, k: u64) -> u64 {
    // splitmix64 of (seed, k): well-spread seeds for nearby inputs
    let mut z = seed ^ k.wrapping_mul(0x9E37_79B9_7F4A_7C15).wrapping_add(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl<E: GoalEnv + Send, P: Policy + Send, V: ValueFn + Send> Trainer<E, P, V> {
    /// A trainer over `envs` (one actor each, all with the same spec), evaluating on `eval_env`.
    /// Resets every env.
    pub fn new(
        cfg: CheckedConfig,
        mut envs: Vec<E>,
        eval_env: Option<E>,
        policy: P,
        value: V,
    ) -> Result<Self, TrainError> {
        let spec = check_setup(&envs, eval_env.as_ref(), &policy)?;
        check_policy_can(&cfg, &policy)?;
        let mut actors = Vec::with_capacity(envs.len());
        for (i, env) in envs.iter_mut().enumerate() {
            let rng = ChaCha8Rng::seed_from_u64(stream_seed(cfg.seed, data_parallel::actor_stream(i)));
            actors.push(ActorState::start(env, rng, Location { iteration: 0, env_index: i, step: 0 })?);
        }
        let norm = InputNorm::new(spec.obs_dim, spec.goal_dim, cfg.input_clip, cfg.normalize_inputs)
            .with_goal_input(cfg.goal_input)
            .with_goal_periods(&spec.goal_periods);
        let rng = ChaCha8Rng::seed_from_u64(stream_seed(cfg.seed, 0));
        let eval_rng = ChaCha8Rng::seed_from_u64(stream_seed(cfg.seed, 1));
        let learner = Learner::new(policy, value, norm, spec);
        Ok(Self::assemble(cfg, envs, actors, eval_env, learner, rng, eval_rng))
    }

    /// A trainer from its parts, before its first iteration (no replay, counters at 0).
    fn assemble(
        cfg: CheckedConfig,
        envs: Vec<E>,
        actors: Vec<ActorState>,
        eval_env: Option<E>,
        learner: Learner<P, V>,
        rng: ChaCha8Rng,
        eval_rng: ChaCha8Rng,
    ) -> Self {
        let spec = &learner.spec;
        let rollouts = envs.iter().map(|_| Rollout::new(spec.obs_dim, spec.goal_dim, spec.action_dim())).collect();
        let lr_base = cfg.learning_rate;
        let relabel_rngs = data_parallel::relabel_generators(cfg.seed, 0, envs.len());
        Trainer {
            learner,
            rollouts,
            cfg,
            envs,
            actors,
            eval_env,
            eval_rng,
            rng,
            relabel_rngs,
            replay: VecDeque::new(),
            iteration: 0,
            timesteps: 0,
            episodes: 0,
            started: None,
            wall_before: 0.0,
            lr_base,
            restored_group: None,
        }
    }

    /// Runs the envs' steps, and the policy's and the critic's halves of learning, on `threads`
    /// threads. The default, 1, runs everything on the calling thread.
    ///
    /// Results are bit-identical whatever the number of threads: each actor draws from its own
    /// generator, an action depends only on the weights, the normaliser and that actor's state
    /// (threads take turns on the policy to sample), and the two networks' passes share no state.
    /// (The number of envs, by contrast, changes the run.)
    pub fn with_threads(mut self, threads: usize) -> Result<Self, TrainError> {
        self.learner.pool = match threads {
            0 => return Err(TrainError::Setup("threads must be at least 1".into())),
            1 => None,
            n => Some(std::sync::Arc::new(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(n)
                    .thread_name(|i| format!("hippo-rl-{i}"))
                    .build()
                    .map_err(|e| TrainError::Setup(format!("cannot start {n} threads: {e}")))?,
            )),
        };
        Ok(self)
    }

    /// Threads the trainer runs on (see [`Trainer::with_threads`]).
    pub fn threads(&self) -> usize {
        self.learner.pool.as_ref().map_or(1, |p| p.current_num_threads())
    }

    /// The config.
    pub fn config(&self) -> &CheckedConfig {
        &self.cfg
    }

    /// The policy.
    pub fn policy(&self) -> &P {
        &self.learner.policy
    }

    /// The policy, mutably.
    pub fn policy_mut(&mut self) -> &mut P {
        &mut self.learner.policy
    }

    /// The critic.
    pub fn value_fn(&self) -> &V {
        &self.learner.value
    }

    /// The input normaliser (needed to run the policy outside the trainer).
    pub fn input_norm(&self) -> &InputNorm {
        &self.learner.norm
    }

    /// Env steps so far.
    pub fn timesteps(&self) -> u64 {
        self.timesteps
    }

    /// Iterations done so far.
    pub fn iteration(&self) -> usize {
        self.iteration
    }

    /// Number of envs (actors).
    pub fn n_envs(&self) -> usize {
        self.envs.len()
    }

    /// Iterations the config's `total_timesteps` amounts to.
    pub fn planned_iterations(&self) -> usize {
        let per = (self.cfg.n_steps * self.job_envs()) as u64;
        self.cfg.total_timesteps.div_ceil(per) as usize
    }

    /// The learning rate of the current iteration: the base rate (the config's, or where it has
    /// adapted to, see [`crate::config::AdaptiveLr`]) with the linear anneal.
    fn learning_rate(&self) -> f64 {
        if !self.cfg.anneal_lr {
            return self.lr_base;
        }
        crate::schedule::linear_anneal(self.lr_base, self.iteration, self.planned_iterations())
    }

    /// The entropy coefficient of the current iteration: the config's `ent_coef`, annealed
    /// linearly to 0 at the end of the run with `anneal_ent` (from `anneal_ent_from` of the run on).
    pub fn ent_coef(&self) -> f64 {
        if !self.cfg.anneal_ent {
            return self.cfg.ent_coef;
        }
        let (v, planned) = (self.cfg.ent_coef, self.planned_iterations());
        crate::schedule::delayed_anneal(v, self.iteration, planned, self.cfg.anneal_ent_from)
    }

    /// The travel bonus's scale this iteration ([`crate::bonus::travel_scale`]); 0 without one.
    pub fn travel_scale(&self) -> f64 {
        self.cfg
            .travel_bonus
            .as_ref()
            .map_or(0.0, |b| crate::bonus::travel_scale(b, self.iteration, self.planned_iterations()))
    }

    /// The base learning rate before the anneal: the config's `learning_rate` unless
    /// [`crate::config::AdaptiveLr`] has moved it.
    pub fn base_learning_rate(&self) -> f64 {
        self.lr_base
    }

    /// One iteration: collect, relabel, recompute, GAE, update, evaluate.
    pub fn train_iteration(&mut self) -> Result<IterationStats, TrainError> {
        if let Some((rank, ranks, _)) = self.restored_group
            && ranks > 1
            && self.learner.group.is_none()
        {
            return Err(TrainError::Setup(format!(
                "this trainer was restored from rank {rank} of a data-parallel job of {ranks}: join a group of \
                 {ranks} again with with_collective before training"
            )));
        }
        // with threads, the whole iteration runs inside the pool: its serial parts on one worker,
        // so that no idle worker competes with them for a core
        match self.learner.pool.clone() {
            Some(pool) => pool.install(|| self.iteration_body()),
            None => self.iteration_body(),
        }
    }

    fn iteration_body(&mut self) -> Result<IterationStats, TrainError> {
        let t0 = Instant::now();
        let started = *self.started.get_or_insert(t0);
        self.iteration += 1;
        let it = self.iteration;
        let cfg = self.cfg.clone();
        let mut st = IterationStats { iteration: it, ..Default::default() };

        // 1. collect T steps per actor
        let mut per_actor: Vec<Vec<EpisodeRecord>> = vec![Vec::new(); self.envs.len()];
        let threads = self.threads();
        st.env_faults = collect(
            &mut self.envs,
            &mut self.actors,
            &mut self.learner.policy,
            &self.learner.norm,
            cfg.n_steps,
            it,
            &mut self.rollouts,
            &mut per_actor,
            threads,
            cfg.env_faults,
            cfg.correlated_noise.as_ref(),
        )?;
        st.guards.env_resets = st.env_faults.len();
        let finished: Vec<EpisodeRecord> = per_actor.into_iter().flatten().collect();
        let t_learn = Instant::now();
        st.collect_s = (t_learn - t0).as_secs_f64();
        self.timesteps += (cfg.n_steps * self.job_envs()) as u64;
        self.episodes += finished.len() as u64;
        self.learner.update_input_norm(&self.rollouts, it)?;

        self.learn(&cfg, it, &mut st)?;

        // extended replay keeps the last n iterations' trajectories
        if cfg.algo == Algo::Hippo && cfg.hindsight.replay_iterations > 0 {
            let mut keep = if self.replay.len() >= cfg.hindsight.replay_iterations {
                self.replay.pop_front().unwrap_or_default()
            } else {
                Vec::new()
            };
            keep.clone_from(&self.rollouts);
            self.replay.push_back(keep);
        }

        st.learn_s = t_learn.elapsed().as_secs_f64();

        // report
        st.timesteps = self.timesteps;
        st.episodes = self.episodes;
        // means over the finished episodes (NaN when none finished)
        let k = finished.len() as f64;
        let mean = |f: fn(&EpisodeRecord) -> f64| finished.iter().map(f).sum::<f64>() / k;
        st.mean_return = mean(|e| e.ret);
        st.success_rate = mean(|e| e.success as u8 as f64);
        st.final_distance = mean(|e| e.final_distance);
        st.goal_travel = mean(|e| e.travel);
        // the first iteration, every `eval_every`-th, and the last planned one (so that a run's
        // final evaluation is of its final policy)
        if cfg.eval_episodes > 0
            && (it.is_multiple_of(cfg.eval_every) || it == 1 || it == self.planned_iterations())
            && let Some(env) = self.eval_env.as_mut()
        {
            let t_eval = Instant::now();
            let e =
                evaluate(env, &mut self.learner.policy, &self.learner.norm, cfg.eval_episodes, &mut self.eval_rng, it)?;
            st.eval_success_rate = Some(e.success_rate);
            st.eval_mean_return = Some(e.mean_return);
            st.eval_final_distance = Some(e.final_distance);
            st.eval_goal_travel = Some(e.goal_travel);
            st.eval_reached_rate = Some(e.reached_rate);
            st.eval_s = t_eval.elapsed().as_secs_f64();
        }
        let now = Instant::now();
        st.iteration_s = (now - t0).as_secs_f64();
        st.wall_s = self.wall_before + (now - started).as_secs_f64();
        st.env_steps_per_s = self.timesteps as f64 / st.wall_s.max(1e-9);
        st.rss_mib = crate::memory::resident_mib();
        Ok(st)
    }

    /// Steps 2-5 of an iteration on the current rollouts: original samples, relabelled ones (this
    /// iteration's and the replayed ones), ratio recomputation and GAE, then the update epochs.
    fn learn(&mut self, cfg: &CheckedConfig, it: usize, st: &mut IterationStats) -> Result<(), TrainError> {
        self.learner.batch.clear();
        self.learner.sections.clear();
        let mut logp_orig = Vec::with_capacity(self.rollouts.len());
        let travel = (self.travel_scale(), cfg.travel_bonus.map_or(0.0, |b| b.max_step));
        for r in &self.rollouts {
            logp_orig.push(self.learner.add_original(r, &self.envs[0], cfg, it, travel, &mut st.guards)?);
        }
        st.samples_original = self.learner.batch.len();
        self.learner.sections.push(st.samples_original);
        let relabel = cfg.hindsight.relabel_until.is_none_or(|until| self.timesteps <= until);
        if cfg.algo == Algo::Hippo && relabel {
            let (mut kept, mut wsum, mut w2sum) = (0usize, 0.0, 0.0);
            let first = self.first_env();
            let env = &self.envs[0];
            let strategy = cfg.hindsight.strategy;
            // one section per iteration of rollouts, this one's first, each in actor order
            let fresh: Vec<(&Rollout, Option<&[f64]>)> =
                self.rollouts.iter().zip(logp_orig.iter().map(|l| Some(l.as_slice()))).collect();
            let old = self.replay.iter().map(|slot| slot.iter().map(|r| (r, None)).collect::<Vec<_>>());
            for section in std::iter::once(fresh).chain(old) {
                let before = self.learner.batch.len();
                for (a, (r, lo)) in section.into_iter().enumerate() {
                    let rng = if first + a == 0 { &mut self.rng } else { &mut self.relabel_rngs[a] };
                    let shared = hindsight::shared_goals(r, strategy, rng);
                    let copies: Vec<Option<&[f64]>> = match strategy {
                        GoalStrategy::Shared { .. } if shared.is_empty() => vec![None],
                        GoalStrategy::Shared { .. } => shared.chunks_exact(r.goal_dim).map(Some).collect(),
                        _ => vec![None; strategy.copies()],
                    };
                    for goal in copies {
                        let (k, w, w2) =
                            self.learner.add_relabelled(r, goal, lo, env, cfg, it, travel, rng, &mut st.guards)?;
                        kept += k;
                        wsum += w;
                        w2sum += w2;
                    }
                }
                self.learner.sections.push(self.learner.batch.len() - before);
            }
            st.samples_relabelled = kept;
            st.mean_relabelled_weight = if kept > 0 { wsum / kept as f64 } else { f64::NAN };
            st.relabelled_weight_ess = crate::stats::effective_share(kept, wsum, w2sum);
        } else if cfg.algo == Algo::Hippo {
            st.mean_relabelled_weight = f64::NAN;
            st.relabelled_weight_ess = f64::NAN;
        }

        // 5. optimise
        let lr = self.learning_rate();
        st.learning_rate = lr;
        let ent_coef = self.ent_coef();
        st.ent_coef = ent_coef;
        let samples = match &cfg.policy_step {
            PolicyStep::Clipped => self.learner.update(cfg, lr, ent_coef, it, &mut self.rng, st, true)?,
            PolicyStep::NaturalGradient(ng) => {
                let samples = self.learner.update(cfg, lr, ent_coef, it, &mut self.rng, st, false)?;
                self.learner.natural_step(cfg, ng, ent_coef, it, st)?;
                samples
            }
        };
        if let Some(a) = &cfg.adaptive_lr
            && samples > 0
        {
            self.lr_base = crate::schedule::adapt_to_kl(self.lr_base, st.approx_kl, a, a.max_for(cfg.learning_rate));
        }

        Ok(())
    }

    /// Runs the learning half of an iteration again (relabelling, recomputation, GAE and the
    /// update epochs) on the rollouts the last iteration collected, without collecting, and
    /// returns its stats (no rollout or evaluation fields). For benchmarks: the models are updated
    /// as by one more iteration, the replay and the counters are left as they are.
    ///
    /// Errors with [`TrainError::Setup`] before the first iteration (there is nothing to learn on).
    pub fn relearn_last_rollouts(&mut self) -> Result<IterationStats, TrainError> {
        if self.iteration == 0 || self.rollouts.iter().all(Rollout::is_empty) {
            return Err(TrainError::Setup("relearn_last_rollouts needs an iteration run by this trainer".into()));
        }
        let cfg = self.cfg.clone();
        let it = self.iteration;
        let mut st =
            IterationStats { iteration: it, timesteps: self.timesteps, episodes: self.episodes, ..Default::default() };
        let t0 = Instant::now();
        match self.learner.pool.clone() {
            Some(pool) => pool.install(|| self.learn(&cfg, it, &mut st))?,
            None => self.learn(&cfg, it, &mut st)?,
        }
        st.learn_s = t0.elapsed().as_secs_f64();
        st.iteration_s = st.learn_s;
        Ok(st)
    }

    /// Runs `iterations` iterations, handing each one's stats to `observer`; returns them all.
    pub fn run(&mut self, iterations: usize, observer: &mut dyn Observer) -> Result<Vec<IterationStats>, TrainError> {
        let mut all = Vec::with_capacity(iterations);
        for _ in 0..iterations {
            let st = self.train_iteration()?;
            observer.observe(&st)?;
            all.push(st);
        }
        observer.finish(all.last())?;
        Ok(all)
    }
}
