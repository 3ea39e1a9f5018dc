//! Collecting experience: one actor's steps of one iteration ([`Rollout`]) and the loop that fills
//! it ([`collect`]). Collection is kept apart from learning so that actors can later run on threads.

use crate::env::{EnvSpec, EpisodeStatus, GoalEnv, GoalObs};
use crate::error::{Location, TrainError};
use crate::normalize::InputNorm;
use crate::policy::{Inputs, Policy};
use rand_chacha::ChaCha8Rng;
use std::ops::Range;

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
        for v in [
            &mut self.obs,
            &mut self.next_obs,
            &mut self.desired,
            &mut self.next_achieved,
            &mut self.actions,
            &mut self.logp_behaviour,
            &mut self.rewards,
        ] {
            v.clear();
        }
        self.status.clear();
        self.episode_step.clear();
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

/// Runs `n_steps` steps of one actor with the policy's sampled actions, appending to `out`
/// (cleared first) and pushing every finished episode into `episodes`.
#[allow(clippy::too_many_arguments)]
pub fn collect<E: GoalEnv, P: Policy + ?Sized>(
    env: &mut E,
    actor: &mut ActorState,
    policy: &mut P,
    norm: &InputNorm,
    n_steps: usize,
    iteration: usize,
    env_index: usize,
    out: &mut Rollout,
    episodes: &mut Vec<EpisodeRecord>,
) -> Result<(), TrainError> {
    let spec = env.spec().clone();
    let (od, gd, ad) = (spec.obs_dim, spec.goal_dim, spec.action_dim());
    out.clear();
    let mut nobs = vec![0.0; od];
    let mut ngoal = vec![0.0; gd];
    let mut action = vec![0.0; ad];
    let mut clipped = vec![0.0; ad];
    let mut logp = [0.0];
    for step in 0..n_steps {
        let at = Location { iteration, env_index, step };
        norm.normalize_obs(&actor.obs.observation, &mut nobs);
        norm.normalize_goal(&actor.obs.desired_goal, &mut ngoal);
        policy.sample(Inputs::new(&nobs, &ngoal, od, gd), &mut actor.rng, &mut action, &mut logp);
        if action.iter().any(|a| !a.is_finite()) || !logp[0].is_finite() {
            return Err(TrainError::ModelNonFinite { what: "sampled action or its log-probability", iteration });
        }
        spec.action_space.clip_into(&action, &mut clipped);
        let result = env.step(&clipped).map_err(|e| TrainError::Env { at, source: Box::new(e) })?;
        check_obs(&result.obs, &spec, at)?;
        if !result.reward.is_finite() {
            return Err(TrainError::EnvNonFinite { what: "reward", at });
        }
        let mut status = result.status;
        if status == EpisodeStatus::Running && actor.episode_step + 1 >= spec.max_episode_steps {
            status = EpisodeStatus::Truncated; // enforce the spec's time limit
        }
        out.obs.extend_from_slice(&actor.obs.observation);
        out.desired.extend_from_slice(&actor.obs.desired_goal);
        out.next_obs.extend_from_slice(&result.obs.observation);
        out.next_achieved.extend_from_slice(&result.obs.achieved_goal);
        out.actions.extend_from_slice(&action);
        out.logp_behaviour.push(logp[0]);
        out.rewards.push(result.reward);
        out.status.push(status);
        out.episode_step.push(actor.episode_step);
        actor.episode_return += result.reward;
        actor.episode_step += 1;
        if status.is_done() {
            episodes.push(EpisodeRecord {
                ret: actor.episode_return,
                length: actor.episode_step,
                success: env.is_success(&result.obs.achieved_goal, &result.obs.desired_goal),
            });
            actor.obs = reset_actor(env, &mut actor.rng, at)?;
            actor.episode_step = 0;
            actor.episode_return = 0.0;
        } else {
            actor.obs = result.obs;
        }
    }
    Ok(())
}
