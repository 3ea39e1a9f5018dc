//! Saving the whole training state to a [`Checkpoint`] and resuming from one.
//!
//! What is saved: the models' weights and optimiser state ([`Persist`]), the input normaliser,
//! the trainer's and evaluation's generators, every actor's generator and episode so far, the
//! extended-replay rollouts, the counters and the config. Envs are not asked for their state:
//! each actor's episode is replayed on resume (a reset from the generator saved before it, then
//! the saved actions), which brings any env whose reset and steps are deterministic back to
//! exactly where it was. The resumed observation must equal the saved one bit for bit.

use super::{Learner, Trainer};
use crate::checkpoint::{Checkpoint, CheckpointError, Persist, Tensors};
use crate::config::{Algo, HippoConfig};
use crate::env::{EnvSpec, EpisodeStatus, GoalEnv, GoalObs};
use crate::normalize::InputNorm;
use crate::policy::{Policy, ValueFn};
use crate::rollout::{ActorState, Rollout};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, VecDeque};
use std::path::Path;

/// The metadata key of the trainer's JSON state.
const TRAINER_KEY: &str = "trainer";

#[derive(Serialize, Deserialize)]
struct SavedActor {
    episode_step: usize,
    episode_return: f64,
    rng: ChaCha8Rng,
    reset_rng: ChaCha8Rng,
    after_fault: bool,
    /// The actor's relabelling generator; absent in checkpoints written before actors had one,
    /// which resume with a fresh one (the job's actor 0 never draws from it).
    #[serde(default)]
    relabel_rng: Option<ChaCha8Rng>,
    /// The actor's correlated exploration noise (`correlated_noise`); empty without it, and in
    /// checkpoints written before it existed.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    noise: Vec<f64>,
}

/// Everything that is not a tensor, as JSON in the metadata.
#[derive(Serialize, Deserialize)]
struct TrainerState {
    config: HippoConfig,
    spec: EnvSpec,
    n_envs: usize,
    iteration: usize,
    timesteps: u64,
    episodes: u64,
    wall_s: f64,
    rng: ChaCha8Rng,
    eval_rng: ChaCha8Rng,
    actors: Vec<SavedActor>,
    replay_slots: usize,
    /// The base learning rate ([`Trainer::base_learning_rate`]); absent in checkpoints written
    /// before `adaptive_lr` existed, which read as the config's `learning_rate`.
    #[serde(default)]
    lr_base: Option<f64>,
    /// The data-parallel job this trainer was a rank of; absent for a lone trainer (and in
    /// checkpoints written before data-parallel training existed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    group: Option<SavedGroup>,
}

/// A rank's place in its job, as a checkpoint records it.
#[derive(Serialize, Deserialize, Clone, Copy)]
struct SavedGroup {
    rank: usize,
    ranks: usize,
    job_envs: usize,
}

fn status_code(s: EpisodeStatus) -> u8 {
    match s {
        EpisodeStatus::Running => 0,
        EpisodeStatus::Terminated => 1,
        EpisodeStatus::Truncated => 2,
    }
}

fn status_from(code: u8) -> Option<EpisodeStatus> {
    match code {
        0 => Some(EpisodeStatus::Running),
        1 => Some(EpisodeStatus::Terminated),
        2 => Some(EpisodeStatus::Truncated),
        _ => None,
    }
}

fn save_rollout(r: &Rollout, prefix: &str, out: &mut Tensors) {
    let n = r.len();
    for (name, v, w) in r.float_fields() {
        out.insert_f64(format!("{prefix}{name}"), &r.shape(w, n), v);
    }
    let status: Vec<u8> = r.status.iter().map(|&s| status_code(s)).collect();
    out.insert_u8(format!("{prefix}status"), &[n], &status);
    let steps: Vec<u64> = r.episode_step.iter().map(|&s| s as u64).collect();
    out.insert_u64(format!("{prefix}episode_step"), &[n], &steps);
}

/// Reads a rollout back and checks that it is one collection could have made.
fn load_rollout(prefix: &str, spec: &EnvSpec, from: &Tensors) -> Result<Rollout, CheckpointError> {
    let (od, gd, ad) = (spec.obs_dim, spec.goal_dim, spec.action_dim());
    let rewards_name = format!("{prefix}rewards");
    let n = match from.shape(&rewards_name)? {
        &[n] => n,
        other => return Err(CheckpointError::Corrupt(format!("`{rewards_name}` has shape {other:?}"))),
    };
    let mut r = Rollout::new(od, gd, ad);
    // Files written before `Rollout::achieved` lack it; their runs cannot have
    // `drop_achieved_goals` (the only reader) on, so the step's next achieved goal stands in.
    let legacy = from.get(&format!("{prefix}achieved")).is_none();
    let shapes = r.float_fields().map(|(_, _, w)| r.shape(w, n));
    for ((name, v, _), shape) in r.float_fields_mut().into_iter().zip(&shapes) {
        if !(legacy && name == "achieved") {
            *v = from.f64(&format!("{prefix}{name}"), shape)?.to_vec();
        }
    }
    if legacy {
        r.achieved = r.next_achieved.clone();
    }
    let status = from.u8(&format!("{prefix}status"), &[n])?;
    r.status = status
        .iter()
        .map(|&c| status_from(c).ok_or_else(|| CheckpointError::Corrupt(format!("`{prefix}status` has code {c}"))))
        .collect::<Result<_, _>>()?;
    let steps = from.u64(&format!("{prefix}episode_step"), &[n])?;
    for (t, &s) in steps.iter().enumerate() {
        let expected = if t == 0 {
            s
        } else if r.status[t - 1].is_done() {
            0
        } else {
            steps[t - 1].saturating_add(1)
        };
        if s != expected || s >= spec.max_episode_steps as u64 {
            return Err(CheckpointError::Corrupt(format!("`{prefix}episode_step` is not a sequence of episodes")));
        }
        r.episode_step.push(s as usize);
    }
    let finite = r.float_fields().iter().all(|(_, v, _)| v.iter().all(|x| x.is_finite()));
    if !finite {
        return Err(CheckpointError::Corrupt(format!("rollout `{prefix}` holds a non-finite value")));
    }
    Ok(r)
}

fn corrupt_json(e: serde_json::Error) -> CheckpointError {
    CheckpointError::Corrupt(format!("the `{TRAINER_KEY}` metadata does not parse: {e}"))
}

/// Brings `env` to the saved state of actor `i` by replaying its episode; returns the actor.
fn restore_actor<E: GoalEnv>(
    env: &mut E,
    i: usize,
    saved: SavedActor,
    obs: GoalObs,
    actions: &[f64],
    spec: &EnvSpec,
) -> Result<ActorState, CheckpointError> {
    let fail = |reason: String| CheckpointError::EnvRestore { env_index: i, reason };
    let mut rng = saved.reset_rng.clone();
    let mut now = env.reset(&mut rng).map_err(|e| fail(format!("its reset failed: {e}")))?;
    let start_achieved = now.achieved_goal.clone();
    for (k, a) in actions.chunks_exact(spec.action_dim().max(1)).enumerate() {
        let step = env.step(a).map_err(|e| fail(format!("replaying step {k} of its episode failed: {e}")))?;
        if step.status.is_done() && k + 1 < saved.episode_step {
            return Err(fail(format!("its episode ended at step {k} while being replayed")));
        }
        now = step.obs;
    }
    let same = |a: &[f64], b: &[f64]| a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits());
    if !(same(&now.observation, &obs.observation)
        && same(&now.achieved_goal, &obs.achieved_goal)
        && same(&now.desired_goal, &obs.desired_goal))
    {
        return Err(fail(format!(
            "after its reset and the {} saved steps its observation differs from the saved one: the env is not \
             deterministic given the generator its reset receives (keep all randomness in that generator), or \
             it is not the env the checkpoint was saved from",
            saved.episode_step
        )));
    }
    Ok(ActorState {
        obs,
        episode_step: saved.episode_step,
        episode_return: saved.episode_return,
        rng: saved.rng,
        reset_rng: saved.reset_rng,
        episode_actions: actions.to_vec(),
        after_fault: saved.after_fault,
        start_achieved,
        noise: saved.noise,
    })
}

impl<E, P, V> Trainer<E, P, V>
where
    E: GoalEnv + Send,
    P: Policy + Persist + Send,
    V: ValueFn + Persist + Send,
{
    /// The whole training state as a [`Checkpoint`], with `user` entries added to its metadata
    /// (as `user.{key}`; e.g. the env's name, for the program that loads it).
    pub fn checkpoint(&self, user: &BTreeMap<String, String>) -> Result<Checkpoint, CheckpointError> {
        let spec = self.learner.spec.clone();
        let mut t = Tensors::new();
        self.learner.policy.save_state("policy.", &mut t)?;
        self.learner.value.save_state("value.", &mut t)?;
        self.learner.norm.save_state("norm.", &mut t)?;
        let mut actors = Vec::with_capacity(self.actors.len());
        for (i, (a, relabel)) in self.actors.iter().zip(&self.relabel_rngs).enumerate() {
            t.insert_f64(format!("actors.{i}.observation"), &[spec.obs_dim], &a.obs.observation);
            t.insert_f64(format!("actors.{i}.achieved_goal"), &[spec.goal_dim], &a.obs.achieved_goal);
            t.insert_f64(format!("actors.{i}.desired_goal"), &[spec.goal_dim], &a.obs.desired_goal);
            t.insert_f64(
                format!("actors.{i}.episode_actions"),
                &[a.episode_step, spec.action_dim()],
                &a.episode_actions,
            );
            actors.push(SavedActor {
                episode_step: a.episode_step,
                episode_return: a.episode_return,
                rng: a.rng.clone(),
                reset_rng: a.reset_rng.clone(),
                after_fault: a.after_fault,
                relabel_rng: Some(relabel.clone()),
                noise: a.noise.clone(),
            });
        }
        for (s, slot) in self.replay.iter().enumerate() {
            for (i, r) in slot.iter().enumerate() {
                save_rollout(r, &format!("replay.{s}.{i}."), &mut t);
            }
        }
        let wall_s = self.wall_before + self.started.map_or(0.0, |s| s.elapsed().as_secs_f64());
        let state = TrainerState {
            config: self.cfg.get().clone(),
            spec,
            n_envs: self.envs.len(),
            iteration: self.iteration,
            timesteps: self.timesteps,
            episodes: self.episodes,
            wall_s,
            rng: self.rng.clone(),
            eval_rng: self.eval_rng.clone(),
            actors,
            replay_slots: self.replay.len(),
            lr_base: Some(self.lr_base),
            group: self.learner.group.as_ref().map(|g| SavedGroup {
                rank: g.c.rank(),
                ranks: g.c.size(),
                job_envs: g.job_envs,
            }),
        };
        let mut meta: BTreeMap<String, String> = user.iter().map(|(k, v)| (format!("user.{k}"), v.clone())).collect();
        let json = serde_json::to_string(&state)
            .map_err(|e| CheckpointError::Corrupt(format!("the trainer state does not serialise: {e}")))?;
        meta.insert(TRAINER_KEY.into(), json);
        Ok(Checkpoint::new(t, meta))
    }

    /// Writes [`Trainer::checkpoint`] to `path` atomically: a crash while writing leaves the
    /// previous file as it was.
    pub fn save_checkpoint(
        &self,
        path: impl AsRef<Path>,
        user: &BTreeMap<String, String>,
    ) -> Result<(), CheckpointError> {
        self.checkpoint(user)?.write(path)
    }

    /// A trainer that goes on exactly where the one that saved `ck` was: the same next iteration,
    /// bit for bit, as if it had never stopped.
    ///
    /// `envs`, `eval_env`, `policy` and `value` must be built as for the saving run (same kinds,
    /// sizes and env settings; their state is overwritten). Each env is brought back to its
    /// actor's state by replaying the current episode (see the module docs). Threads are set with
    /// [`Trainer::with_threads`] as usual; they never change results.
    ///
    /// # Errors
    /// [`CheckpointError::Mismatch`] if the envs or models do not fit the checkpoint,
    /// [`CheckpointError::Shape`] / [`CheckpointError::MissingTensor`] for a model of other
    /// sizes, [`CheckpointError::Corrupt`] for contents that contradict each other, and
    /// [`CheckpointError::EnvRestore`] if an env cannot be replayed to its saved state.
    pub fn from_checkpoint(
        ck: &Checkpoint,
        mut envs: Vec<E>,
        eval_env: Option<E>,
        mut policy: P,
        mut value: V,
    ) -> Result<Self, CheckpointError> {
        let state: TrainerState = serde_json::from_str(ck.meta(TRAINER_KEY)?).map_err(corrupt_json)?;
        let cfg = state.config.check().map_err(|e| CheckpointError::Corrupt(format!("its config: {e}")))?;
        let spec = super::check_setup(&envs, eval_env.as_ref(), &policy)
            .map_err(|e| CheckpointError::Mismatch(e.to_string()))?;
        super::check_policy_can(&cfg, &policy).map_err(|e| CheckpointError::Mismatch(e.to_string()))?;
        if envs.len() != state.n_envs {
            return Err(CheckpointError::Mismatch(format!(
                "it was saved with {} envs, {} were given: resume with as many envs (actors) as the run had",
                state.n_envs,
                envs.len()
            )));
        }
        if spec != state.spec {
            return Err(CheckpointError::Mismatch(format!(
                "its env spec is {:?}, the given envs' is {spec:?}: resume on the env it was trained on",
                state.spec
            )));
        }
        let t = &ck.tensors;
        if state.actors.len() != state.n_envs {
            return Err(CheckpointError::Corrupt(format!("{} actors for {} envs", state.actors.len(), state.n_envs)));
        }
        if let Some(g) = state.group
            && (g.rank >= g.ranks || g.job_envs < state.n_envs)
        {
            return Err(CheckpointError::Corrupt(format!(
                "rank {} of a job of {} with {} envs in all, {} of them here",
                g.rank, g.ranks, g.job_envs, state.n_envs
            )));
        }
        // a job's iterations count the steps of every rank's envs
        let job_envs = state.group.map_or(state.n_envs, |g| g.job_envs);
        let per_iteration = (cfg.n_steps as u64).saturating_mul(job_envs as u64);
        if per_iteration.checked_mul(state.iteration as u64) != Some(state.timesteps) {
            return Err(CheckpointError::Corrupt(format!(
                "{} timesteps after {} iterations of {per_iteration}",
                state.timesteps, state.iteration
            )));
        }
        let max_slots = if cfg.algo == Algo::Hippo { cfg.hindsight.replay_iterations } else { 0 };
        if state.replay_slots > max_slots.min(state.iteration) {
            return Err(CheckpointError::Corrupt(format!(
                "{} replay slots for a config that keeps {max_slots}",
                state.replay_slots
            )));
        }
        if !state.wall_s.is_finite() {
            return Err(CheckpointError::Corrupt("the wall-clock time is not finite".into()));
        }
        let lr_base = state.lr_base.unwrap_or(cfg.learning_rate);
        if !(lr_base.is_finite() && lr_base > 0.0) {
            return Err(CheckpointError::Corrupt(format!("a base learning rate of {lr_base}")));
        }

        // tensors first: nothing is touched until everything has been read and checked
        let mut norm = InputNorm::new(spec.obs_dim, spec.goal_dim, cfg.input_clip, cfg.normalize_inputs)
            .with_goal_periods(&spec.goal_periods);
        norm.load_state("norm.", t)?;
        if norm.goal_input() != cfg.goal_input {
            return Err(CheckpointError::Corrupt(format!(
                "the input normaliser feeds {:?} goals, the config {:?}",
                norm.goal_input(),
                cfg.goal_input
            )));
        }
        let mut replay = VecDeque::with_capacity(state.replay_slots);
        for s in 0..state.replay_slots {
            let slot = (0..state.n_envs)
                .map(|i| load_rollout(&format!("replay.{s}.{i}."), &spec, t))
                .collect::<Result<Vec<_>, _>>()?;
            replay.push_back(slot);
        }
        let mut saved_obs = Vec::with_capacity(state.n_envs);
        for (i, a) in state.actors.iter().enumerate() {
            if a.episode_step >= spec.max_episode_steps {
                return Err(CheckpointError::Corrupt(format!("actor {i} is at episode step {}", a.episode_step)));
            }
            let obs = GoalObs {
                observation: t.f64(&format!("actors.{i}.observation"), &[spec.obs_dim])?.to_vec(),
                achieved_goal: t.f64(&format!("actors.{i}.achieved_goal"), &[spec.goal_dim])?.to_vec(),
                desired_goal: t.f64(&format!("actors.{i}.desired_goal"), &[spec.goal_dim])?.to_vec(),
            };
            let actions = t.f64(&format!("actors.{i}.episode_actions"), &[a.episode_step, spec.action_dim()])?;
            saved_obs.push((obs, actions));
        }
        policy.load_state("policy.", t)?;
        value.load_state("value.", t)?;

        let mut actors = Vec::with_capacity(state.n_envs);
        let mut relabel_rngs = Vec::with_capacity(state.n_envs);
        for (i, ((env, mut saved), (obs, actions))) in envs.iter_mut().zip(state.actors).zip(saved_obs).enumerate() {
            relabel_rngs.push(saved.relabel_rng.take());
            actors.push(restore_actor(env, i, saved, obs, actions, &spec)?);
        }
        let learner = Learner::new(policy, value, norm, spec);
        let mut t = Trainer::assemble(cfg, envs, actors, eval_env, learner, state.rng, state.eval_rng);
        t.replay = replay;
        for (kept, saved) in t.relabel_rngs.iter_mut().zip(relabel_rngs) {
            if let Some(rng) = saved {
                *kept = rng;
            }
        }
        t.iteration = state.iteration;
        t.timesteps = state.timesteps;
        t.episodes = state.episodes;
        t.wall_before = state.wall_s;
        t.lr_base = lr_base;
        t.restored_group = state.group.map(|g| (g.rank, g.ranks, g.job_envs));
        Ok(t)
    }

    /// [`Trainer::from_checkpoint`] on the file at `path`; errors name the file.
    pub fn load_checkpoint(
        path: impl AsRef<Path>,
        envs: Vec<E>,
        eval_env: Option<E>,
        policy: P,
        value: V,
    ) -> Result<Self, CheckpointError> {
        let path = path.as_ref();
        let ck = Checkpoint::read(path)?;
        Self::from_checkpoint(&ck, envs, eval_env, policy, value).map_err(|e| e.in_file(path))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::ActionSpace;

    /// Two episodes' worth of steps, every value distinct.
    fn rollout() -> Rollout {
        let (od, gd, ad, n) = (3, 2, 1, 5);
        let mut r = Rollout::new(od, gd, ad);
        let mut x = 0.0;
        let mut next = |k: usize| -> Vec<f64> {
            (0..k)
                .map(|_| {
                    x += 0.25;
                    x
                })
                .collect()
        };
        (r.obs, r.next_obs) = (next(n * od), next(n * od));
        (r.desired, r.achieved, r.next_achieved) = (next(n * gd), next(n * gd), next(n * gd));
        (r.actions, r.logp_behaviour, r.rewards) = (next(n * ad), next(n), next(n));
        r.status = vec![
            EpisodeStatus::Running,
            EpisodeStatus::Terminated,
            EpisodeStatus::Running,
            EpisodeStatus::Running,
            EpisodeStatus::Truncated,
        ];
        r.episode_step = vec![3, 4, 0, 1, 2];
        r
    }

    fn spec() -> EnvSpec {
        EnvSpec::new(3, 2, ActionSpace::Box { low: vec![-1.0], high: vec![1.0] }, 10)
    }

    #[test]
    fn a_rollout_reads_back_as_saved() {
        let r = rollout();
        let mut t = Tensors::new();
        save_rollout(&r, "r.", &mut t);
        assert_eq!(t.len(), 10, "8 value fields, statuses and episode steps");
        assert_eq!(t.shape("r.obs").unwrap(), &[5, 3]);
        assert_eq!(t.shape("r.rewards").unwrap(), &[5]);
        assert_eq!(load_rollout("r.", &spec(), &t).unwrap(), r);
        // a checkpoint from before `achieved` was kept: the next achieved goal stands in
        let mut old = Tensors::new();
        for name in t.names().filter(|n| *n != "r.achieved") {
            let x = t.get(name).unwrap();
            old.insert(name, &x.shape.clone(), x.data.clone());
        }
        let back = load_rollout("r.", &spec(), &old).unwrap();
        assert_eq!(back.achieved, r.next_achieved);
        assert_eq!(Rollout { achieved: r.next_achieved.clone(), ..r.clone() }, back);
        // a non-finite value is refused, in any field
        for field in 0..8 {
            let mut bad = r.clone();
            bad.float_fields_mut()[field].1[0] = f64::NAN;
            let mut t = Tensors::new();
            save_rollout(&bad, "r.", &mut t);
            assert!(load_rollout("r.", &spec(), &t).is_err(), "field {field}");
        }
    }
}
