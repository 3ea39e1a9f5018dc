//! [`PointReach`]: a dependency-free, FetchReach-shaped 3-d reaching task.

use rand::{Rng, RngExt};

use super::RewardType;
use crate::env::{ActionSpace, EnvSpec, EpisodeStatus, GoalEnv, GoalObs, Step};

/// Dimension of the position, the action and the goal.
const DIM: usize = 3;
/// Length of the observation: position (3) then velocity (3).
const OBS_DIM: usize = 2 * DIM;
/// How many goals [`GoalEnv::reset`] draws before giving up when near goals are rejected.
const MAX_GOAL_ATTEMPTS: usize = 1000;

/// Errors of [`PointReach`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PointReachError {
    /// The action slice does not have 3 components.
    #[error("PointReach: action has length {got}, expected {expected}")]
    ActionLength {
        /// The expected length (3).
        expected: usize,
        /// The length passed.
        got: usize,
    },
    /// An action component is NaN or infinite.
    #[error("PointReach: action component {index} is not finite ({value})")]
    NonFiniteAction {
        /// Index of the first offending component.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// The goal passed to [`PointReach::reset_with_goal`] does not have 3 components.
    #[error("PointReach: goal has length {got}, expected {expected}")]
    GoalLength {
        /// The expected length (3).
        expected: usize,
        /// The length passed.
        got: usize,
    },
    /// The goal passed to [`PointReach::reset_with_goal`] has a NaN or infinite component.
    #[error("PointReach: goal component {index} is not finite ({value})")]
    NonFiniteGoal {
        /// Index of the first offending component.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// The goal passed to [`PointReach::reset_with_goal`] lies outside the workspace box, so
    /// the end-effector could never reach it.
    #[error("PointReach: goal component {index} = {value} lies outside the workspace [-{half_width}, {half_width}]")]
    GoalOutsideWorkspace {
        /// Index of the first offending component.
        index: usize,
        /// Its value.
        value: f64,
        /// The workspace half-width.
        half_width: f64,
    },
    /// With [`PointReach::with_reject_near_goals`], no goal far enough from the start was drawn
    /// in the allowed number of attempts (the goal range is too small for the threshold).
    #[error(
        "PointReach: no goal at least {threshold} from the start in {attempts} draws (goal_range {goal_range} too small)"
    )]
    GoalSampling {
        /// Number of draws made.
        attempts: usize,
        /// The distance threshold.
        threshold: f64,
        /// The goal range.
        goal_range: f64,
    },
    /// `step` was called before the first `reset`.
    #[error("PointReach: step called before reset")]
    NotReset,
    /// `step` was called after the episode had ended (call `reset`).
    #[error("PointReach: step called after the episode ended at step {steps}; call reset")]
    EpisodeOver {
        /// Length of the finished episode.
        steps: usize,
    },
}

/// A point-mass imitation of gymnasium-robotics' `FetchReach-v4`, with no physics engine.
///
/// # Task
///
/// An end-effector lives at a 3-d position inside the workspace box
/// `[-w, w]^3` (`w` = [`workspace_half_width`](Self::workspace_half_width), 0.6 by default),
/// centred on the start position, the origin. An action is 3 reals in `[-1, 1]` (a box; the env
/// clips it again, as FetchReach does). Each step:
///
/// 1. the *commanded target* is `c = clip(p + 0.05 * a, -w, w)` (FetchReach's mocap target,
///    at most 5 cm per step);
/// 2. the end-effector follows with a first-order lag: `p' = p + k * (c - p)`, with the follow
///    gain `k` ([`follow_gain`](Self::follow_gain), 0.8 by default, in `(0, 1]`). Since `p'`
///    is a convex combination of `p` and `c`, both in the box, the end-effector never leaves the
///    box and never overshoots the commanded target;
/// 3. the velocity is the per-step displacement `v' = p' - p` (FetchReach's `grip_velp` is
///    likewise a velocity times `dt`).
///
/// The dynamics are deterministic; only `reset` draws from the rng.
///
/// - observation (6): `[p (3), v (3)]`; achieved goal (3): `p`; desired goal (3): the target.
/// - reward ([`GoalEnv::reward`], `d = ||achieved - desired||_2`, threshold 0.05 by default):
///   sparse `-1.0` if `d > threshold` else `0.0`; dense `-d`. Success: `d < threshold`.
///   (FetchReach's sparse reward is `-0.0` rather than `0.0` for a hit; they compare equal.)
/// - episodes last [`max_episode_steps`](Self::with_max_episode_steps) = 50 steps and end by
///   truncation only: the status is [`EpisodeStatus::Running`] before step 50 and
///   [`EpisodeStatus::Truncated`] at step 50, never `Terminated`. Stepping after that (or
///   before the first reset) is an error; call `reset`.
///
/// # Reset
///
/// The end-effector starts at the origin (plus, if [`with_start_noise`](Self::with_start_noise)
/// is set, a uniform offset of that half-width per component) with zero velocity. The goal is
/// drawn uniformly in the cube of half-width [`goal_range`](Self::goal_range) around the
/// origin (FetchReach's `target_range`, 0.15 there), clipped into the workspace; with
/// [`with_reject_near_goals`](Self::with_reject_near_goals) goals closer than the threshold to
/// the start position are redrawn. With no start noise and no rejection a reset makes exactly 3
/// draws from the rng (`random::<f64>()` each), as FetchReach does.
/// [`reset_with_goal`](Self::reset_with_goal) sets a chosen goal instead.
///
/// # Why the goal range matters
///
/// The default goal range is **0.3**, twice FetchReach's 0.15, and the workspace (half-width 0.6)
/// is larger than the goal region. A random policy moves the end-effector by at most
/// `0.8 * 0.05 = 0.04` per step and by a random walk of about `0.023` per component per step, so
/// after 50 steps it has spread only about `0.16` per component around the start, while a goal
/// is, on average, `~0.29` from the start at range 0.3 (`~0.15` at 0.15). Hitting a ball of
/// radius 0.05 around a far goal by chance is therefore rare, which makes the sparse reward
/// genuinely hard for plain PPO and gives hindsight relabelling something to do. A small range
/// (0.15 or less) makes the sparse task easy enough that random exploration already finds the
/// goal fairly often. The right value for a benchmark is a matter of learning runs.
///
/// # Speed
///
/// The state is a few fixed-size arrays; a step allocates only the three vectors of the
/// returned [`Step`].
///
/// # Example
///
/// ```
/// use hippo_rl::env::{EpisodeStatus, GoalEnv};
/// use hippo_rl::envs::{PointReach, RewardType};
///
/// let mut env = PointReach::new(RewardType::Sparse).with_goal_range(0.15);
/// // Put the goal 0.1 away along x and push towards it: each full push moves 0.8 * 0.05 = 0.04.
/// env.reset_with_goal(&[0.1, 0.0, 0.0]).unwrap();
/// env.step(&[1.0, 0.0, 0.0]).unwrap();
/// let step = env.step(&[1.0, 0.0, 0.0]).unwrap();
/// assert!((step.obs.achieved_goal[0] - 0.08).abs() < 1e-12);
/// assert!(env.is_success(&step.obs.achieved_goal, &step.obs.desired_goal));
/// assert_eq!(step.reward, 0.0);
/// assert_eq!(step.status, EpisodeStatus::Running);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct PointReach {
    spec: EnvSpec,
    reward_type: RewardType,
    goal_range: f64,
    distance_threshold: f64,
    workspace_half_width: f64,
    follow_gain: f64,
    start_noise: f64,
    reject_near_goals: bool,
    pos: [f64; DIM],
    vel: [f64; DIM],
    goal: [f64; DIM],
    elapsed: usize,
    /// `None` before the first reset; `Some(true)` once the episode has ended.
    done: Option<bool>,
}

impl Default for PointReach {
    /// `PointReach::new(RewardType::Sparse)`.
    fn default() -> Self {
        Self::new(RewardType::Sparse)
    }
}

fn assert_finite_nonneg(name: &str, value: f64) {
    assert!(value.is_finite() && value >= 0.0, "PointReach: {name} must be finite and >= 0, got {value}");
}

impl PointReach {
    /// Default goal range: the half-width of the goal cube around the start.
    pub const DEFAULT_GOAL_RANGE: f64 = 0.3;
    /// Default distance threshold (FetchReach's `distance_threshold`).
    pub const DEFAULT_DISTANCE_THRESHOLD: f64 = 0.05;
    /// Default workspace half-width.
    pub const DEFAULT_WORKSPACE_HALF_WIDTH: f64 = 0.6;
    /// Default follow gain of the first-order lag.
    pub const DEFAULT_FOLLOW_GAIN: f64 = 0.8;
    /// Default episode length (FetchReach's `max_episode_steps`).
    pub const DEFAULT_MAX_EPISODE_STEPS: usize = 50;
    /// Scale from an action in `[-1, 1]` to a commanded displacement (FetchReach's 0.05).
    pub const ACTION_SCALE: f64 = 0.05;

    /// A new env with the given reward and the defaults: goal range 0.3, threshold 0.05,
    /// workspace half-width 0.6, follow gain 0.8, no start noise, no goal rejection, 50 steps.
    /// Call [`GoalEnv::reset`] (or [`reset_with_goal`](Self::reset_with_goal)) before stepping.
    pub fn new(reward_type: RewardType) -> Self {
        PointReach {
            spec: EnvSpec::new(OBS_DIM, DIM, ActionSpace::uniform_box(DIM, -1.0, 1.0), Self::DEFAULT_MAX_EPISODE_STEPS),
            reward_type,
            goal_range: Self::DEFAULT_GOAL_RANGE,
            distance_threshold: Self::DEFAULT_DISTANCE_THRESHOLD,
            workspace_half_width: Self::DEFAULT_WORKSPACE_HALF_WIDTH,
            follow_gain: Self::DEFAULT_FOLLOW_GAIN,
            start_noise: 0.0,
            reject_near_goals: false,
            pos: [0.0; DIM],
            vel: [0.0; DIM],
            goal: [0.0; DIM],
            elapsed: 0,
            done: None,
        }
    }

    /// Sets the goal range: goals are drawn uniformly in `[-r, r]^3` around the start (then
    /// clipped into the workspace, which matters only if `r` exceeds its half-width).
    ///
    /// # Panics
    /// If `r` is negative or not finite.
    pub fn with_goal_range(mut self, r: f64) -> Self {
        assert_finite_nonneg("goal_range", r);
        self.goal_range = r;
        self
    }

    /// Sets the distance threshold of the sparse reward and of success.
    ///
    /// # Panics
    /// If `threshold` is negative or not finite.
    pub fn with_distance_threshold(mut self, threshold: f64) -> Self {
        assert_finite_nonneg("distance_threshold", threshold);
        self.distance_threshold = threshold;
        self
    }

    /// Sets the workspace half-width `w`: the end-effector stays in `[-w, w]^3`.
    ///
    /// # Panics
    /// If `w` is not finite or not positive.
    pub fn with_workspace_half_width(mut self, w: f64) -> Self {
        assert!(w.is_finite() && w > 0.0, "PointReach: workspace_half_width must be finite and > 0, got {w}");
        self.workspace_half_width = w;
        self
    }

    /// Sets the follow gain `k` of the lag: each step the end-effector moves the fraction `k` of
    /// the way to the commanded target (1 = no lag).
    ///
    /// # Panics
    /// If `k` is not in `(0, 1]`.
    pub fn with_follow_gain(mut self, k: f64) -> Self {
        assert!(k > 0.0 && k <= 1.0, "PointReach: follow_gain must be in (0, 1], got {k}");
        self.follow_gain = k;
        self
    }

    /// Sets the start noise: on `reset` each start coordinate gets a uniform offset in
    /// `[-noise, noise]` (0 by default: a fixed start, as in FetchReach). It is clipped so the
    /// start stays in the workspace.
    ///
    /// # Panics
    /// If `noise` is negative or not finite.
    pub fn with_start_noise(mut self, noise: f64) -> Self {
        assert_finite_nonneg("start_noise", noise);
        self.start_noise = noise;
        self
    }

    /// Whether `reset` redraws goals that would already count as reached at the start
    /// (distance below the threshold). Off by default, as in FetchReach.
    pub fn with_reject_near_goals(mut self, reject: bool) -> Self {
        self.reject_near_goals = reject;
        self
    }

    /// Sets the episode length (50 by default).
    ///
    /// # Panics
    /// If `steps` is 0.
    pub fn with_max_episode_steps(mut self, steps: usize) -> Self {
        assert!(steps > 0, "PointReach: max_episode_steps must be > 0");
        self.spec.max_episode_steps = steps;
        self
    }

    /// The reward type.
    pub fn reward_type(&self) -> RewardType {
        self.reward_type
    }

    /// The goal range (half-width of the goal cube around the start).
    pub fn goal_range(&self) -> f64 {
        self.goal_range
    }

    /// The distance threshold of the sparse reward and of success.
    pub fn distance_threshold(&self) -> f64 {
        self.distance_threshold
    }

    /// The workspace half-width.
    pub fn workspace_half_width(&self) -> f64 {
        self.workspace_half_width
    }

    /// The follow gain of the lag.
    pub fn follow_gain(&self) -> f64 {
        self.follow_gain
    }

    /// The start noise half-width.
    pub fn start_noise(&self) -> f64 {
        self.start_noise
    }

    /// Whether near goals are redrawn on reset.
    pub fn reject_near_goals(&self) -> bool {
        self.reject_near_goals
    }

    /// The current end-effector position (the achieved goal).
    pub fn position(&self) -> [f64; 3] {
        self.pos
    }

    /// The current velocity (the displacement of the last step; zero after a reset).
    pub fn velocity(&self) -> [f64; 3] {
        self.vel
    }

    /// The current desired goal.
    pub fn goal(&self) -> [f64; 3] {
        self.goal
    }

    /// Steps taken in the current episode.
    pub fn elapsed_steps(&self) -> usize {
        self.elapsed
    }

    /// Starts a new episode with the end-effector exactly at the start (no start noise) and the
    /// given desired goal; draws nothing. The goal must have 3 finite components inside the
    /// workspace box.
    pub fn reset_with_goal(&mut self, goal: &[f64]) -> Result<GoalObs, PointReachError> {
        if goal.len() != DIM {
            return Err(PointReachError::GoalLength { expected: DIM, got: goal.len() });
        }
        let w = self.workspace_half_width;
        for (index, &value) in goal.iter().enumerate() {
            if !value.is_finite() {
                return Err(PointReachError::NonFiniteGoal { index, value });
            }
            if value.abs() > w {
                return Err(PointReachError::GoalOutsideWorkspace { index, value, half_width: w });
            }
        }
        self.pos = [0.0; DIM];
        self.vel = [0.0; DIM];
        self.goal.copy_from_slice(goal);
        self.elapsed = 0;
        self.done = Some(false);
        Ok(self.goal_obs())
    }

    fn goal_obs(&self) -> GoalObs {
        let mut observation = Vec::with_capacity(OBS_DIM);
        observation.extend_from_slice(&self.pos);
        observation.extend_from_slice(&self.vel);
        GoalObs { observation, achieved_goal: self.pos.to_vec(), desired_goal: self.goal.to_vec() }
    }
}

impl GoalEnv for PointReach {
    type Error = PointReachError;

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, rng: &mut dyn Rng) -> Result<GoalObs, PointReachError> {
        let w = self.workspace_half_width;
        let mut start = [0.0; DIM];
        if self.start_noise > 0.0 {
            for s in &mut start {
                *s = (self.start_noise * (2.0 * rng.random::<f64>() - 1.0)).clamp(-w, w);
            }
        }
        let r = self.goal_range;
        let mut goal = [0.0; DIM];
        let mut attempts = 0;
        loop {
            for g in &mut goal {
                *g = (r * (2.0 * rng.random::<f64>() - 1.0)).clamp(-w, w);
            }
            attempts += 1;
            if !self.reject_near_goals || !self.is_success(&start, &goal) {
                break;
            }
            if attempts >= MAX_GOAL_ATTEMPTS {
                return Err(PointReachError::GoalSampling {
                    attempts,
                    threshold: self.distance_threshold,
                    goal_range: r,
                });
            }
        }
        self.pos = start;
        self.vel = [0.0; DIM];
        self.goal = goal;
        self.elapsed = 0;
        self.done = Some(false);
        Ok(self.goal_obs())
    }

    fn step(&mut self, action: &[f64]) -> Result<Step, PointReachError> {
        if action.len() != DIM {
            return Err(PointReachError::ActionLength { expected: DIM, got: action.len() });
        }
        if let Some((index, &value)) = action.iter().enumerate().find(|(_, a)| !a.is_finite()) {
            return Err(PointReachError::NonFiniteAction { index, value });
        }
        match self.done {
            None => return Err(PointReachError::NotReset),
            Some(true) => return Err(PointReachError::EpisodeOver { steps: self.elapsed }),
            Some(false) => {}
        }
        let w = self.workspace_half_width;
        let k = self.follow_gain;
        for ((p, v), &a) in self.pos.iter_mut().zip(&mut self.vel).zip(action) {
            let commanded = (*p + Self::ACTION_SCALE * a.clamp(-1.0, 1.0)).clamp(-w, w);
            let new = (*p + k * (commanded - *p)).clamp(-w, w);
            *v = new - *p;
            *p = new;
        }
        self.elapsed += 1;
        let status = if self.elapsed >= self.spec.max_episode_steps {
            self.done = Some(true);
            EpisodeStatus::Truncated
        } else {
            EpisodeStatus::Running
        };
        let obs = self.goal_obs();
        let reward = self.reward(&obs.achieved_goal, &obs.desired_goal);
        Ok(Step { obs, reward, status })
    }

    fn reward(&self, achieved: &[f64], desired: &[f64]) -> f64 {
        let d = super::goal_distance(achieved, desired);
        match self.reward_type {
            RewardType::Sparse => {
                if d > self.distance_threshold {
                    -1.0
                } else {
                    0.0
                }
            }
            RewardType::Dense => -d,
        }
    }

    fn is_success(&self, achieved: &[f64], desired: &[f64]) -> bool {
        super::goal_distance(achieved, desired) < self.distance_threshold
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn is_send_clone_debug() {
        fn assert_traits<T: Send + Sync + Clone + std::fmt::Debug + 'static>() {}
        assert_traits::<PointReach>();
        assert_traits::<PointReachError>();
    }
}
