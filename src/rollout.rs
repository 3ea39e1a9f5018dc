//! Collecting experience: one actor's steps of one iteration ([`Rollout`]) and the loop that fills
//! it ([`collect`]). Collection is kept apart from learning so that actors can later run on threads.

use crate::config::EnvFaults;
use crate::config::{CorrelatedNoise, NoiseForm};
use crate::env::{EnvSpec, EpisodeStatus, GoalEnv, GoalObs};
use crate::error::{Location, ModelRole, TrainError};
use crate::noise::{carry_deviation, step_held};
use crate::normalize::InputNorm;
use crate::policy::{Inputs, Policy};
use crate::stats::goal_distance;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use std::ops::Range;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// One actor's steps of one iteration, raw (not normalised), row-major.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Rollout {
    /// Observation width.
    pub obs_dim: usize,
    /// Goal width.
    pub goal_dim: usize,
    /// Action width.
    pub action_dim: usize,
    /// `s_t`.
    pub obs: Vec<f64>,
    /// `s_{t+1}`: the last observation of the episode where step `t` ended it.
    pub next_obs: Vec<f64>,
    /// The original goal `g` of step `t`.
    pub desired: Vec<f64>,
    /// `ag_t`, the achieved goal when step `t` began.
    pub achieved: Vec<f64>,
    /// `ag_{t+1}`, the achieved goal after step `t`.
    pub next_achieved: Vec<f64>,
    /// The sampled (unclipped) actions.
    pub actions: Vec<f64>,
    /// `log pi_b(a_t | s_t, g)` under the behaviour policy, as sampled.
    pub logp_behaviour: Vec<f64>,
    /// The env's rewards.
    pub rewards: Vec<f64>,
    /// How each step left its episode.
    pub status: Vec<EpisodeStatus>,
    /// Index of step `t` inside its episode (0 for the first step after a reset).
    pub episode_step: Vec<usize>,
}

/// Which width a per-step field has: one row of `obs_dim`, `goal_dim` or `action_dim` values per
/// step, or one value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Width {
    Obs,
    Goal,
    Action,
    One,
}

/// The per-step `f64` fields of a rollout `$r`, borrowed with `$($b)*` (`&` or `&mut`), each with
/// its name (the checkpoint's) and its [`Width`]: the one list of them.
macro_rules! float_fields {
    ($r:expr, $($b:tt)*) => {
        [
            ("obs", $($b)* $r.obs, Width::Obs),
            ("next_obs", $($b)* $r.next_obs, Width::Obs),
            ("desired", $($b)* $r.desired, Width::Goal),
            ("achieved", $($b)* $r.achieved, Width::Goal),
            ("next_achieved", $($b)* $r.next_achieved, Width::Goal),
            ("actions", $($b)* $r.actions, Width::Action),
            ("logp_behaviour", $($b)* $r.logp_behaviour, Width::One),
            ("rewards", $($b)* $r.rewards, Width::One),
        ]
    };
}

impl Rollout {
    /// An empty rollout for these sizes.
    pub fn new(obs_dim: usize, goal_dim: usize, action_dim: usize) -> Self {
        Rollout { obs_dim, goal_dim, action_dim, ..Default::default() }
    }

    /// Number of steps.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Whether it holds no step.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Removes all steps, keeping the buffers.
    pub fn clear(&mut self) {
        for (_, v, _) in float_fields!(self, &mut) {
            v.clear();
        }
        self.status.clear();
        self.episode_step.clear();
    }

    /// The per-step `f64` fields with their names and widths.
    pub(crate) fn float_fields(&self) -> [(&'static str, &Vec<f64>, Width); 8] {
        float_fields!(self, &)
    }

    /// The same, to fill.
    pub(crate) fn float_fields_mut(&mut self) -> [(&'static str, &mut Vec<f64>, Width); 8] {
        float_fields!(self, &mut)
    }

    /// The shape of a field of width `w` over `n` steps (`[n]` for one value a step).
    pub(crate) fn shape(&self, w: Width, n: usize) -> Vec<usize> {
        match w {
            Width::Obs => vec![n, self.obs_dim],
            Width::Goal => vec![n, self.goal_dim],
            Width::Action => vec![n, self.action_dim],
            Width::One => vec![n],
        }
    }

    /// The episode pieces: maximal runs of steps of one episode, split after every done step.
    pub fn pieces(&self) -> Vec<Range<usize>> {
        let mut out = Vec::new();
        let mut start = 0;
        for (t, s) in self.status.iter().enumerate() {
            if s.is_done() {
                out.push(start..t + 1);
                start = t + 1;
            }
        }
        if start < self.len() {
            out.push(start..self.len());
        }
        out
    }

    /// Rows `range` of a row-major field of width `dim`.
    pub fn rows<'a>(field: &'a [f64], dim: usize, range: &Range<usize>) -> &'a [f64] {
        &field[range.start * dim..range.end * dim]
    }
}

/// A finished episode, as the stats report it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeRecord {
    /// Sum of rewards.
    pub ret: f64,
    /// Number of steps.
    pub length: usize,
    /// Whether the last step was a success (gymnasium's `is_success` at the episode's end).
    pub success: bool,
    /// Distance between the achieved and the desired goal at the episode's end.
    pub final_distance: f64,
    /// Distance between the achieved goal at the episode's reset and at its end.
    pub travel: f64,
}

/// The state an actor carries between iterations: its env's current observation and episode.
#[derive(Debug, Clone)]
pub struct ActorState {
    /// The observation the next action is chosen from.
    pub obs: GoalObs,
    /// Steps taken in the current episode.
    pub episode_step: usize,
    /// Reward summed over the current episode.
    pub episode_return: f64,
    /// The actor's own generator (actions and resets), so results do not depend on scheduling.
    pub rng: ChaCha8Rng,
    /// `rng` as it was just before the current episode's reset: with `episode_actions`, what a
    /// checkpoint needs to bring the env back to its current state.
    pub reset_rng: ChaCha8Rng,
    /// The (clipped) actions the env received in the current episode, row-major.
    pub episode_actions: Vec<f64>,
    /// Whether the current episode began with a reset after an env fault and has not yet
    /// completed a step (a second fault then stops training).
    pub after_fault: bool,
    /// The achieved goal the current episode's reset returned.
    pub start_achieved: Vec<f64>,
    /// The correlated exploration noise of the current episode's last step, one value per action
    /// dimension: the held standard-normal noise (`Marginal`) or the env action's deviation from
    /// the policy's mean (`Conditional`); empty without correlated noise, or before its first step.
    pub noise: Vec<f64>,
}

impl ActorState {
    /// Resets `env` for a new episode from this actor's generator and makes the result its state.
    pub fn start_episode<E: GoalEnv>(&mut self, env: &mut E, at: Location) -> Result<(), TrainError> {
        self.reset_rng.clone_from(&self.rng);
        self.obs = reset_actor(env, &mut self.rng, at)?;
        self.start_achieved.clone_from(&self.obs.achieved_goal);
        self.episode_actions.clear();
        self.episode_step = 0;
        self.episode_return = 0.0;
        Ok(())
    }

    /// A fresh actor on `env`: reset with `rng`, nothing stepped yet.
    pub fn start<E: GoalEnv>(env: &mut E, rng: ChaCha8Rng, at: Location) -> Result<Self, TrainError> {
        let mut actor = ActorState {
            obs: GoalObs::default(),
            episode_step: 0,
            episode_return: 0.0,
            reset_rng: rng.clone(),
            rng,
            episode_actions: Vec::new(),
            after_fault: false,
            start_achieved: Vec::new(),
            noise: Vec::new(),
        };
        actor.start_episode(env, at)?;
        Ok(actor)
    }
}

/// Checks one goal observation against the spec.
pub(crate) fn check_obs(obs: &GoalObs, spec: &EnvSpec, at: Location) -> Result<(), TrainError> {
    for (what, v, n) in [
        ("observation", &obs.observation, spec.obs_dim),
        ("achieved_goal", &obs.achieved_goal, spec.goal_dim),
        ("desired_goal", &obs.desired_goal, spec.goal_dim),
    ] {
        if v.len() != n {
            return Err(TrainError::EnvShape { what, expected: n, got: v.len(), at });
        }
        if v.iter().any(|x| !x.is_finite()) {
            return Err(TrainError::EnvNonFinite { what, at });
        }
    }
    Ok(())
}

/// Resets `env` into a fresh actor state, checking the first observation.
pub fn reset_actor<E: GoalEnv>(env: &mut E, rng: &mut ChaCha8Rng, at: Location) -> Result<GoalObs, TrainError> {
    let obs = env.reset(rng).map_err(|e| TrainError::Env { at, source: Box::new(e) })?;
    check_obs(&obs, env.spec(), at)?;
    Ok(obs)
}

/// One actor's view during [`collect`]: its env, state and outputs, and the action chosen for it.
struct Lane<'a, E> {
    env: &'a mut E,
    actor: &'a mut ActorState,
    out: &'a mut Rollout,
    episodes: &'a mut Vec<EpisodeRecord>,
    action: Vec<f64>,
    clipped: Vec<f64>,
    logp: f64,
    /// Descriptions of the faults this lane recovered from.
    faults: Vec<String>,
}

impl<E: GoalEnv> Lane<'_, E> {
    /// Steps the env with the chosen (clipped) action and records the step; resets after a done.
    fn advance(&mut self, spec: &EnvSpec, at: Location) -> Result<(), TrainError> {
        let (actor, out) = (&mut *self.actor, &mut *self.out);
        let result = self.env.step(&self.clipped).map_err(|e| TrainError::Env { at, source: Box::new(e) })?;
        check_obs(&result.obs, spec, at)?;
        if !result.reward.is_finite() {
            return Err(TrainError::EnvNonFinite { what: "reward", at });
        }
        let mut status = result.status;
        if status == EpisodeStatus::Running && actor.episode_step + 1 >= spec.max_episode_steps {
            status = EpisodeStatus::Truncated; // enforce the spec's time limit
        }
        out.obs.extend_from_slice(&actor.obs.observation);
        out.desired.extend_from_slice(&actor.obs.desired_goal);
        out.achieved.extend_from_slice(&actor.obs.achieved_goal);
        out.next_obs.extend_from_slice(&result.obs.observation);
        out.next_achieved.extend_from_slice(&result.obs.achieved_goal);
        out.actions.extend_from_slice(&self.action);
        out.logp_behaviour.push(self.logp);
        out.rewards.push(result.reward);
        out.status.push(status);
        out.episode_step.push(actor.episode_step);
        actor.episode_return += result.reward;
        actor.episode_step += 1;
        actor.episode_actions.extend_from_slice(&self.clipped);
        actor.after_fault = false;
        if status.is_done() {
            let (achieved, desired) = (&result.obs.achieved_goal, &result.obs.desired_goal);
            self.episodes.push(EpisodeRecord {
                ret: actor.episode_return,
                length: actor.episode_step,
                success: self.env.is_success(achieved, desired),
                final_distance: goal_distance(achieved, desired),
                travel: goal_distance(&actor.start_achieved, achieved),
            });
            actor.start_episode(self.env, at)?;
        } else {
            actor.obs = result.obs;
        }
        Ok(())
    }

    /// One step of this lane: sample, step, and with `EnvFaults::Reset` recover from a fault by
    /// resetting the env and stepping again from the new episode.
    fn step_once<P: Policy + ?Sized>(
        &mut self,
        sampler: &mut Sampler,
        policy: &Mutex<&mut P>,
        norm: &InputNorm,
        spec: &EnvSpec,
        faults: EnvFaults,
        at: Location,
    ) -> Result<(), TrainError> {
        loop {
            // the policy is held for the sampling only (the guard dies with the statement)
            sampler.sample(self, &mut **lock(policy), norm, spec, at)?;
            let recorded = self.out.len();
            let err = match self.advance(spec, at) {
                Ok(()) => return Ok(()),
                Err(e) => e,
            };
            if faults != EnvFaults::Reset || !err.is_env_fault() || self.actor.after_fault {
                return Err(err);
            }
            let step_was_recorded = self.out.len() > recorded; // the reset after a done failed
            // the episode so far ends at its last good step, which bootstraps from its observation
            if !step_was_recorded
                && self.actor.episode_step > 0
                && let Some(last) = self.out.status.last_mut()
                && *last == EpisodeStatus::Running
            {
                *last = EpisodeStatus::Truncated;
            }
            self.faults.push(format!("{at}: {err}"));
            self.actor.start_episode(self.env, at)?;
            self.actor.after_fault = true;
            if step_was_recorded {
                return Ok(());
            }
        }
    }
}

/// Runs `n_steps` steps of every actor with the policy's sampled actions, the actors split in
/// contiguous blocks over `threads` threads (the calling one and `threads - 1` helpers started for
/// this call). Each thread steps its actors one after the other; a thread holds the policy only
/// while it samples one action, from that actor's own generator.
///
/// Rollout `i` (cleared first) receives actor `i`'s steps and `episodes[i]` its finished episodes.
/// The results do not depend on `threads`: an action depends only on the weights, the normaliser,
/// the actor's observation and its generator, never on which thread asked or when. On errors, the
/// first in (step, env index) order is returned, as a single thread would meet it.
///
/// With `faults = EnvFaults::Reset`, a failed env step resets that env instead (see
/// [`EnvFaults`]); the returned list describes each such fault, in (env, step) order. With
/// `noise`, each actor's actions come from its correlated noise
/// ([`crate::config::CorrelatedNoise`]) through [`Policy::sample_with_noise`].
#[allow(clippy::too_many_arguments)]
pub fn collect<E: GoalEnv + Send, P: Policy + Send + ?Sized>(
    envs: &mut [E],
    actors: &mut [ActorState],
    policy: &mut P,
    norm: &InputNorm,
    n_steps: usize,
    iteration: usize,
    outs: &mut [Rollout],
    episodes: &mut [Vec<EpisodeRecord>],
    threads: usize,
    faults: EnvFaults,
    noise: Option<&CorrelatedNoise>,
) -> Result<Vec<String>, TrainError> {
    let Some(first) = envs.first() else { return Ok(Vec::new()) };
    let spec = first.spec().clone();
    let ad = spec.action_dim();
    let mut lanes: Vec<Lane<'_, E>> = envs
        .iter_mut()
        .zip(actors.iter_mut())
        .zip(outs.iter_mut())
        .zip(episodes.iter_mut())
        .map(|(((env, actor), out), episodes)| {
            out.clear();
            Lane {
                env,
                actor,
                out,
                episodes,
                action: vec![0.0; ad],
                clipped: vec![0.0; ad],
                logp: 0.0,
                faults: Vec::new(),
            }
        })
        .collect();
    let block = lanes.len().div_ceil(threads.clamp(1, lanes.len()));
    let policy = Mutex::new(policy);
    // the earliest step at which some actor failed: every thread goes on up to that step, so that
    // all failures a single thread could meet first are found
    let fail_step = AtomicUsize::new(usize::MAX);
    let failures: Mutex<Vec<(usize, usize, TrainError)>> = Mutex::new(Vec::new());
    let run_block = |start: usize, lanes: &mut [Lane<'_, E>]| {
        let mut sampler = Sampler::new(&spec, noise);
        for step in 0..n_steps {
            if step > fail_step.load(Ordering::Acquire) {
                return;
            }
            let mut failed = false;
            for (k, lane) in lanes.iter_mut().enumerate() {
                let at = Location { iteration, env_index: start + k, step };
                if let Err(e) = lane.step_once(&mut sampler, &policy, norm, &spec, faults, at) {
                    let env_index = at.env_index;
                    lock(&failures).push((step, env_index, e));
                    fail_step.fetch_min(step, Ordering::AcqRel);
                    failed = true;
                }
            }
            if failed {
                return;
            }
        }
    };
    std::thread::scope(|scope| {
        let mut blocks = lanes.chunks_mut(block).enumerate();
        let own = blocks.next();
        for (b, chunk) in blocks {
            let run_block = &run_block;
            scope.spawn(move || run_block(b * block, chunk));
        }
        if let Some((_, chunk)) = own {
            run_block(0, chunk);
        }
    });
    let mut failures = failures.into_inner().unwrap_or_else(|p| p.into_inner());
    failures.sort_by_key(|&(step, env_index, _)| (step, env_index));
    match failures.into_iter().next() {
        Some((_, _, e)) => Err(e),
        None => Ok(lanes.into_iter().flat_map(|l| l.faults).collect()),
    }
}

/// The policy's side of a step: normalise an actor's observation, sample, check, clip.
struct Sampler<'n> {
    nobs: Vec<f64>,
    ngoal: Vec<f64>,
    /// The correlated noise, or `None` for the policy's own fresh draws.
    noise: Option<&'n CorrelatedNoise>,
    /// Scratch of one value per action dimension: the fresh draws (`Marginal`) or the policy's
    /// mean (`Conditional`).
    fresh: Vec<f64>,
    /// The env's action before the clip, in the `Conditional` form.
    shifted: Vec<f64>,
}

impl<'n> Sampler<'n> {
    fn new(spec: &EnvSpec, noise: Option<&'n CorrelatedNoise>) -> Self {
        let fresh = vec![0.0; spec.action_dim()];
        let shifted = fresh.clone();
        Sampler { nobs: vec![0.0; spec.obs_dim], ngoal: vec![0.0; spec.goal_dim], noise, fresh, shifted }
    }

    fn sample<E, P: Policy + ?Sized>(
        &mut self,
        lane: &mut Lane<'_, E>,
        policy: &mut P,
        norm: &InputNorm,
        spec: &EnvSpec,
        at: Location,
    ) -> Result<(), TrainError> {
        norm.normalize_obs(&lane.actor.obs.observation, &mut self.nobs);
        norm.goal_rows(&lane.actor.obs.desired_goal, &lane.actor.obs.achieved_goal, &mut self.ngoal);
        let mut logp = [0.0];
        let inputs = Inputs::new(&self.nobs, &self.ngoal, spec.obs_dim, spec.goal_dim);
        let model = |call| move |e| TrainError::model(ModelRole::Policy, call, at.iteration, e);
        let carried = match self.noise {
            Some(noise) if noise.form == NoiseForm::Marginal => {
                step_noise(lane.actor, noise, &mut self.fresh);
                policy
                    .sample_with_noise(inputs, &lane.actor.noise, &mut lane.action, &mut logp)
                    .map_err(model("sample_with_noise"))?;
                None
            }
            Some(noise) => {
                policy.sample(inputs, &mut lane.actor.rng, &mut lane.action, &mut logp).map_err(model("sample"))?;
                policy.mode(inputs, &mut self.fresh).map_err(model("mode"))?;
                Some(noise)
            }
            None => {
                policy.sample(inputs, &mut lane.actor.rng, &mut lane.action, &mut logp).map_err(model("sample"))?;
                None
            }
        };
        if lane.action.iter().any(|a| !a.is_finite()) || !logp[0].is_finite() {
            return Err(TrainError::PolicyNonFinite { at });
        }
        lane.logp = logp[0];
        match carried {
            // the policy's own sample is kept (its density is the ratio's); the env gets it with
            // the carried share of the last deviation
            Some(noise) => {
                let (dims, first) = (noise.dims.as_deref(), lane.actor.episode_step == 0);
                let mean = &self.fresh;
                carry_deviation(noise.rho, dims, first, &mut lane.actor.noise, &lane.action, mean, &mut self.shifted);
                spec.action_space.clip_into(&self.shifted, &mut lane.clipped);
            }
            None => spec.action_space.clip_into(&lane.action, &mut lane.clipped),
        }
        Ok(())
    }
}

/// Moves the actor's noise to this step's ([`step_held`]), from its own generator (`fresh` is
/// scratch of one value per action dimension): fresh at an episode's first step.
fn step_noise(actor: &mut ActorState, noise: &CorrelatedNoise, fresh: &mut [f64]) {
    for z in fresh.iter_mut() {
        *z = StandardNormal.sample(&mut actor.rng);
    }
    step_held(noise.rho, noise.dims.as_deref(), actor.episode_step == 0, &mut actor.noise, fresh);
}

/// Locks a mutex, ignoring poisoning: a panicking thread aborts the whole collection anyway.
fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}
