//! The goal-conditioned environment contract ([`GoalEnv`]) and the small types it speaks.
//!
//! The shape follows gymnasium's `GoalEnv`: every step yields an `observation`, the goal the agent
//! `achieved_goal` and the goal it was asked for, `desired_goal`, and the reward is a *pure* function
//! of `(achieved, desired)` ([`GoalEnv::reward`], gymnasium's `compute_reward`). That purity is what lets
//! the pipeline relabel a trajectory with another goal without touching the environment.

use rand::Rng;

/// The action space of an environment.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[non_exhaustive]
pub enum ActionSpace {
    /// A continuous box: actions are `low.len()` reals; the env receives them clipped to `[low, high]`.
    Box {
        /// Lower bound of each action component.
        low: Vec<f64>,
        /// Upper bound of each action component.
        high: Vec<f64>,
    },
    /// `n` discrete actions. An action is passed as a one-element slice holding the index as `f64`.
    Discrete {
        /// Number of actions.
        n: usize,
    },
}

impl ActionSpace {
    /// A box with the same bounds `[low, high]` in each of `dim` components.
    pub fn uniform_box(dim: usize, low: f64, high: f64) -> Self {
        ActionSpace::Box { low: vec![low; dim], high: vec![high; dim] }
    }

    /// Length of the action slice: the box dimension, or 1 for a discrete space.
    pub fn dim(&self) -> usize {
        match self {
            ActionSpace::Box { low, .. } => low.len(),
            ActionSpace::Discrete { .. } => 1,
        }
    }

    /// Clips a continuous action into the box (a discrete action is left as it is).
    pub fn clip_into(&self, action: &[f64], out: &mut [f64]) {
        match self {
            ActionSpace::Box { low, high } => {
                for (((o, &a), &lo), &hi) in out.iter_mut().zip(action).zip(low).zip(high) {
                    *o = a.clamp(lo, hi);
                }
            }
            ActionSpace::Discrete { .. } => out.copy_from_slice(action),
        }
    }
}

/// Static description of an environment: sizes, action space and episode length.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EnvSpec {
    /// Length of `observation`.
    pub obs_dim: usize,
    /// Length of `achieved_goal` and `desired_goal`.
    pub goal_dim: usize,
    /// The action space.
    pub action_space: ActionSpace,
    /// Steps after which an episode is truncated.
    pub max_episode_steps: usize,
    /// The period of each goal coordinate that lives on a circle rather than a line, `None` for
    /// one on the real line; empty (the default) when every coordinate is real. An angle has period
    /// `2π`; a bit, which a flip moves by one either way, has period 2 (its goal space is `Z_2`).
    /// Only [`GoalInput::Relative`](crate::config::GoalInput::Relative) reads it: a periodic
    /// coordinate's offset `g - achieved` is taken the short way round, by
    /// [`periodic_offset`]. Rewards and success are the env's own and do not depend on it.
    #[serde(default)]
    pub goal_periods: Vec<Option<f64>>,
}

impl EnvSpec {
    /// A spec whose goal coordinates are all real (no [`goal_periods`](EnvSpec::goal_periods)).
    pub fn new(obs_dim: usize, goal_dim: usize, action_space: ActionSpace, max_episode_steps: usize) -> Self {
        EnvSpec { obs_dim, goal_dim, action_space, max_episode_steps, goal_periods: Vec::new() }
    }

    /// Declares the period of each goal coordinate (builder style; see
    /// [`goal_periods`](EnvSpec::goal_periods)).
    pub fn with_goal_periods(mut self, periods: Vec<Option<f64>>) -> Self {
        self.goal_periods = periods;
        self
    }

    /// Why the spec is unusable, if it is: zero sizes, or goal periods that are not one per goal
    /// coordinate, finite and positive.
    pub fn problem(&self) -> Option<String> {
        if self.max_episode_steps == 0 || self.obs_dim == 0 || self.goal_dim == 0 {
            return Some("env spec needs obs_dim, goal_dim and max_episode_steps of at least 1".into());
        }
        let n = self.goal_periods.len();
        if n != 0 && n != self.goal_dim {
            return Some(format!(
                "env spec has {n} goal periods for {} goal coordinates (give one each, or none)",
                self.goal_dim
            ));
        }
        if let Some((j, p)) = self
            .goal_periods
            .iter()
            .enumerate()
            .find_map(|(j, p)| p.filter(|p| !(p.is_finite() && *p > 0.0)).map(|p| (j, p)))
        {
            return Some(format!(
                "env spec gives goal coordinate {j} the period {p}; a period must be finite and positive"
            ));
        }
        None
    }

    /// Length of an action slice.
    pub fn action_dim(&self) -> usize {
        self.action_space.dim()
    }
}

/// The offset `d` of a coordinate with period `period`, taken the short way round: the value in
/// `(-period / 2, period / 2]` that differs from `d` by a whole number of periods. For bits (period
/// 2) the offset of `g` from `s` is `g XOR s`; for angles (period `2π`) it lies in `(-π, π]`.
///
/// ```
/// use hippo_rl::env::periodic_offset;
/// assert_eq!(periodic_offset(1.0 - 0.0, 2.0), 1.0);
/// assert_eq!(periodic_offset(0.0 - 1.0, 2.0), 1.0);
/// assert_eq!(periodic_offset(0.0, 2.0), 0.0);
/// let pi = std::f64::consts::PI;
/// assert!((periodic_offset(1.5 * pi, 2.0 * pi) + 0.5 * pi).abs() < 1e-12);
/// ```
pub fn periodic_offset(d: f64, period: f64) -> f64 {
    let r = d.rem_euclid(period);
    if r > 0.5 * period { r - period } else { r }
}

/// How a step left the episode. Only termination zeroes the future; truncation (a time limit)
/// is bootstrapped with the value of the next state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum EpisodeStatus {
    /// The episode goes on.
    Running,
    /// The episode ended in a terminal state: there is no future reward.
    Terminated,
    /// The episode was cut (time limit): the future is estimated with the value function.
    Truncated,
}

impl EpisodeStatus {
    /// Whether the episode is over (terminated or truncated).
    pub fn is_done(self) -> bool {
        !matches!(self, EpisodeStatus::Running)
    }

    /// Whether the value of the next state counts (everything but termination).
    pub fn bootstraps(self) -> bool {
        !matches!(self, EpisodeStatus::Terminated)
    }
}

/// What the agent sees: gymnasium's goal-observation dict as three vectors.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct GoalObs {
    /// The observation proper (`obs_dim` values).
    pub observation: Vec<f64>,
    /// The goal the agent has achieved now (`goal_dim` values).
    pub achieved_goal: Vec<f64>,
    /// The goal the agent is asked for (`goal_dim` values).
    pub desired_goal: Vec<f64>,
}

/// The outcome of one [`GoalEnv::step`].
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// The goal observation after the action. When the episode is done, this is the last
    /// observation of that episode (the pipeline bootstraps from it); call `reset` next.
    pub obs: GoalObs,
    /// The reward, which must equal `reward(&obs.achieved_goal, &obs.desired_goal)`.
    pub reward: f64,
    /// Whether the episode goes on.
    pub status: EpisodeStatus,
}

/// A goal-conditioned environment.
///
/// Implement this for your own task; the pipeline drives it with `reset` and `step` and relabels
/// with [`GoalEnv::reward`]. `hippo_rl::testing` (feature `testing`) checks an implementation.
///
/// ```
/// use hippo_rl::env::{GoalEnv, EpisodeStatus};
/// use hippo_rl::envs::{PointReach, RewardType};
/// use rand::SeedableRng;
///
/// let mut env = PointReach::new(RewardType::Sparse);
/// let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
/// let obs = env.reset(&mut rng).unwrap();
/// let step = env.step(&[0.0, 0.0, 0.0]).unwrap();
/// assert_eq!(step.reward, env.reward(&step.obs.achieved_goal, &step.obs.desired_goal));
/// assert_eq!(step.status, EpisodeStatus::Running);
/// assert_eq!(obs.desired_goal, step.obs.desired_goal);
/// ```
pub trait GoalEnv {
    /// The env's own error type.
    type Error: std::error::Error + Send + Sync + 'static;

    /// Sizes, action space and episode length. Must not change over the env's life.
    fn spec(&self) -> &EnvSpec;

    /// Starts a new episode (drawing a new desired goal from `rng`) and returns its first observation.
    fn reset(&mut self, rng: &mut dyn Rng) -> Result<GoalObs, Self::Error>;

    /// Applies one action (of length `spec().action_dim()`, already clipped to the box).
    fn step(&mut self, action: &[f64]) -> Result<Step, Self::Error>;

    /// The reward for having achieved `achieved` when `desired` was asked for: a pure function,
    /// gymnasium's `compute_reward`. The pipeline calls it to relabel rewards under hindsight goals.
    fn reward(&self, achieved: &[f64], desired: &[f64]) -> f64;

    /// Whether `achieved` counts as reaching `desired` (gymnasium's `info["is_success"]`).
    fn is_success(&self, achieved: &[f64], desired: &[f64]) -> bool;

    /// Whether having achieved `achieved` ends the episode when `desired` was asked for: a pure
    /// function, gymnasium's `compute_terminated`. The default, `false`, is for envs whose goal never
    /// ends an episode (the Fetch tasks, PointReach). An env that stops when the goal is reached
    /// (e.g. [`BitFlip`](crate::envs::BitFlip)) returns `is_success(achieved, desired)`, and its
    /// `step` must then report [`EpisodeStatus::Terminated`] exactly there.
    ///
    /// The pipeline relabels with it: under a hindsight goal `g'`, a step whose achieved goal
    /// reaches `g'` ends the relabelled episode, and a step that ended the episode only because it
    /// reached the original goal does not (its future is bootstrapped). Terminations for other
    /// reasons stay terminations.
    fn terminated(&self, achieved: &[f64], desired: &[f64]) -> bool {
        let _ = (achieved, desired);
        false
    }
}
