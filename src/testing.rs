//! Checkers and proptest strategies for your own [`GoalEnv`] implementations (feature `testing`).
//!
//! The pipeline relies on a few properties of an env that the type system cannot check: the
//! reward of every step equals the pure [`GoalEnv::reward`] of its achieved and desired goal (so
//! relabelling recomputes the same numbers), reaching a goal exactly counts as success, episodes
//! end within [`EnvSpec::max_episode_steps`], sizes match the [`EnvSpec`], values are finite, and
//! a seed determines the whole trajectory. [`check_env`] drives an env with many seeds and random
//! in-bounds actions and reports the first violation with the seed that reproduces it
//! ([`check_env_seed`]).
//!
//! ```
//! use hippo_rl::envs::{PointReach, RewardType};
//! use hippo_rl::testing::{check_env, CheckConfig};
//!
//! let config = CheckConfig::default().with_cases(16).with_bad_action_length_check(true);
//! check_env(|| PointReach::new(RewardType::Sparse), &config).unwrap();
//! check_env(|| PointReach::new(RewardType::Dense).with_goal_range(0.15), &config).unwrap();
//! ```
//!
//! The strategies ([`goal_vec`], [`action_for`]) are for your own `proptest!` tests:
//!
//! ```
//! use hippo_rl::env::{ActionSpace, GoalEnv};
//! use hippo_rl::envs::{PointReach, RewardType};
//! use hippo_rl::testing::{action_for, goal_vec};
//! use proptest::prelude::*;
//!
//! let env = PointReach::new(RewardType::Dense);
//! let space = ActionSpace::uniform_box(3, -1.0, 1.0);
//! proptest!(|(goal in goal_vec(3, 0.3), action in action_for(&space))| {
//!     let mut env = env.clone();
//!     env.reset_with_goal(&goal).unwrap();
//!     let step = env.step(&action).unwrap();
//!     prop_assert_eq!(step.reward, env.reward(&step.obs.achieved_goal, &goal));
//! });
//! ```
//!
//! # Sections
//!
//! - [Env contract](#env-contract): [`check_env`], [`check_env_seed`], [`CheckConfig`],
//!   [`EnvCheckError`].
//! - Strategies and sampling: [`goal_vec`], [`action_for`], [`random_action`].
//! - Relabelling checkers: [`check_relabelling`].
//!
//! # Env contract
//!
//! For each seed, [`check_env_seed`] makes an env with `make_env`, resets it with a
//! [`ChaCha8Rng`] seeded from the seed, and plays [`CheckConfig::episodes_per_case`] episodes
//! with random actions from a second `ChaCha8Rng` (drawn uniformly in the box, with a share of
//! actions exactly on the bounds; uniformly among discrete actions). It checks:
//!
//! - the spec is sane (box bounds of equal length with `low <= high`, `n > 0`,
//!   `max_episode_steps > 0`) and never changes;
//! - every observation, achieved goal and desired goal has the spec's length and finite values;
//! - every step's reward is finite and equals `env.reward(&obs.achieved_goal, &obs.desired_goal)`
//!   within [`CheckConfig::reward_tolerance`], and `reward` is pure (same result twice);
//! - `is_success(ag, ag)` and `is_success(g, g)` hold, and `reward(ag, ag) >= reward(ag, g)`:
//!   the achieved goal itself gets the best reward (what hindsight relabelling relies on);
//! - relabelled rewards `reward(ag_t, ag_{t-1})` are finite;
//! - every episode has a non-`Running` status no later than `max_episode_steps`, and a step whose
//!   `terminated(ag, g)` holds has the status `Terminated`;
//! - optionally ([`CheckConfig::require_constant_goal`], on by default) the desired goal does
//!   not change within an episode;
//! - determinism ([`CheckConfig::check_determinism`], on by default): a second env from
//!   `make_env`, and the first env reset again, replay the same seed bit for bit;
//! - optionally ([`CheckConfig::bad_action_length_check`], off by default: the trait does not
//!   demand it) a step with an action of the wrong length returns `Err` rather than panicking.
//!
//! A panic inside the env is caught and reported as a failure of that seed.

use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed, TestCaseError, TestError, TestRunner};
use rand::rngs::ChaCha8Rng;
use rand::{Rng, RngExt, SeedableRng};

use crate::env::{ActionSpace, EnvSpec, EpisodeStatus, GoalEnv, GoalObs};

/// Constant mixed into a case's seed to seed the action rng (so actions and resets use
/// independent streams).
const ACTION_SEED_MIX: u64 = 0x9E37_79B9_7F4A_7C15;

// ================================================================================================
// Env contract
// ================================================================================================

/// Settings of [`check_env`] and [`check_env_seed`].
///
/// Construct it with [`CheckConfig::default`] and the `with_*` methods (or set the public fields).
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct CheckConfig {
    /// Number of seeds [`check_env`] tries (proptest cases). Default 64.
    pub cases: u32,
    /// Episodes played per seed, on the same env. Default 2.
    pub episodes_per_case: usize,
    /// Largest allowed `|step.reward - env.reward(ag, g)|` (and slack of the
    /// `reward(ag, ag) >= reward(ag, g)` check). Default `1e-12`; `0.0` demands equality.
    pub reward_tolerance: f64,
    /// Seed of proptest's own rng, which draws the per-case seeds. Default 0, so a run of
    /// [`check_env`] is reproducible.
    pub runner_seed: u64,
    /// Probability that an action component of a finite box is set exactly to its low or high
    /// bound rather than drawn uniformly. Default 0.1.
    pub boundary_action_prob: f64,
    /// Require the desired goal to stay the same within an episode. Default `true`.
    pub require_constant_goal: bool,
    /// Require bit-for-bit equal trajectories from a fresh env and from the same env reset
    /// again, for the same seed. Default `true`.
    pub check_determinism: bool,
    /// Require `step` with an action one component too long (and, if the action dimension is
    /// positive, one too short) to return `Err`. Default `false`.
    pub bad_action_length_check: bool,
}

impl Default for CheckConfig {
    fn default() -> Self {
        CheckConfig {
            cases: 64,
            episodes_per_case: 2,
            reward_tolerance: 1e-12,
            runner_seed: 0,
            boundary_action_prob: 0.1,
            require_constant_goal: true,
            check_determinism: true,
            bad_action_length_check: false,
        }
    }
}

impl CheckConfig {
    /// Sets [`cases`](Self::cases).
    pub fn with_cases(mut self, cases: u32) -> Self {
        self.cases = cases;
        self
    }

    /// Sets [`episodes_per_case`](Self::episodes_per_case).
    pub fn with_episodes_per_case(mut self, episodes: usize) -> Self {
        self.episodes_per_case = episodes;
        self
    }

    /// Sets [`reward_tolerance`](Self::reward_tolerance).
    pub fn with_reward_tolerance(mut self, tolerance: f64) -> Self {
        self.reward_tolerance = tolerance;
        self
    }

    /// Sets [`runner_seed`](Self::runner_seed).
    pub fn with_runner_seed(mut self, seed: u64) -> Self {
        self.runner_seed = seed;
        self
    }

    /// Sets [`boundary_action_prob`](Self::boundary_action_prob).
    pub fn with_boundary_action_prob(mut self, p: f64) -> Self {
        self.boundary_action_prob = p;
        self
    }

    /// Sets [`require_constant_goal`](Self::require_constant_goal).
    pub fn with_constant_goal_check(mut self, on: bool) -> Self {
        self.require_constant_goal = on;
        self
    }

    /// Sets [`check_determinism`](Self::check_determinism).
    pub fn with_determinism_check(mut self, on: bool) -> Self {
        self.check_determinism = on;
        self
    }

    /// Sets [`bad_action_length_check`](Self::bad_action_length_check).
    pub fn with_bad_action_length_check(mut self, on: bool) -> Self {
        self.bad_action_length_check = on;
        self
    }
}

/// Why [`check_env`] or [`check_env_seed`] failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum EnvCheckError {
    /// The env's [`EnvSpec`] is malformed.
    #[error("env check: invalid EnvSpec: {0}")]
    Spec(String),
    /// The env broke the contract for this seed; [`check_env_seed`] with the same seed and
    /// config reproduces it.
    #[error("env check failed for seed {seed} (reproduce with check_env_seed(.., {seed}, ..)): {message}")]
    Failed {
        /// The seed of the failing case.
        seed: u64,
        /// What went wrong, and where (episode, step).
        message: String,
    },
    /// The check could not run (for example a bad [`CheckConfig`]).
    #[error("env check aborted: {0}")]
    Aborted(String),
}

/// Checks the [`GoalEnv`] contract for [`CheckConfig::cases`] seeds drawn by proptest (see the
/// [module docs](self#env-contract) for the list of properties). `make_env` must build a fresh,
/// identically configured env each call.
///
/// Returns the first violation found, with its seed.
pub fn check_env<E: GoalEnv>(make_env: impl Fn() -> E, config: &CheckConfig) -> Result<(), EnvCheckError> {
    check_config(config)?;
    check_spec(make_env().spec())?;
    let proptest_config = Config {
        cases: config.cases,
        failure_persistence: None,
        rng_seed: RngSeed::Fixed(config.runner_seed),
        ..Config::default()
    };
    let mut runner = TestRunner::new(proptest_config);
    let result =
        runner.run(&any::<u64>().no_shrink(), |seed| run_case(&make_env, seed, config).map_err(TestCaseError::fail));
    match result {
        Ok(()) => Ok(()),
        Err(TestError::Fail(reason, seed)) => {
            Err(EnvCheckError::Failed { seed, message: reason.message().to_string() })
        }
        Err(TestError::Abort(reason)) => Err(EnvCheckError::Aborted(reason.message().to_string())),
    }
}

/// Runs the checks of [`check_env`] for one seed (to reproduce a reported failure, or to test
/// chosen seeds). A panic inside the env propagates.
pub fn check_env_seed<E: GoalEnv>(
    make_env: impl Fn() -> E,
    seed: u64,
    config: &CheckConfig,
) -> Result<(), EnvCheckError> {
    check_config(config)?;
    check_spec(make_env().spec())?;
    run_case(&make_env, seed, config).map_err(|message| EnvCheckError::Failed { seed, message })
}

fn check_config(config: &CheckConfig) -> Result<(), EnvCheckError> {
    if config.reward_tolerance.is_nan() || config.reward_tolerance < 0.0 {
        return Err(EnvCheckError::Aborted(format!("reward_tolerance must be >= 0, got {}", config.reward_tolerance)));
    }
    if !(0.0..=1.0).contains(&config.boundary_action_prob) {
        return Err(EnvCheckError::Aborted(format!(
            "boundary_action_prob must be in [0, 1], got {}",
            config.boundary_action_prob
        )));
    }
    Ok(())
}

fn check_spec(spec: &EnvSpec) -> Result<(), EnvCheckError> {
    let bad = |m: String| Err(EnvCheckError::Spec(m));
    if let Some(problem) = spec.problem() {
        return bad(problem);
    }
    match &spec.action_space {
        ActionSpace::Box { low, high } => {
            if low.len() != high.len() {
                return bad(format!("box low has {} components, high {}", low.len(), high.len()));
            }
            for (i, (&lo, &hi)) in low.iter().zip(high).enumerate() {
                if lo.is_nan() || hi.is_nan() || lo > hi {
                    return bad(format!("box component {i} has bounds [{lo}, {hi}]"));
                }
            }
        }
        ActionSpace::Discrete { n } => {
            if *n == 0 {
                return bad("discrete action space with n = 0".into());
            }
        }
    }
    Ok(())
}

/// One recorded event of a trajectory: the observation after a reset (`reward`/`status` None)
/// or after a step.
#[derive(Debug, Clone, PartialEq)]
struct Event {
    episode: usize,
    step: usize,
    obs: GoalObs,
    reward: Option<f64>,
    status: Option<EpisodeStatus>,
}

fn bits_eq(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

fn event_eq(a: &Event, b: &Event) -> Option<&'static str> {
    if !bits_eq(&a.obs.observation, &b.obs.observation) {
        return Some("observation");
    }
    if !bits_eq(&a.obs.achieved_goal, &b.obs.achieved_goal) {
        return Some("achieved_goal");
    }
    if !bits_eq(&a.obs.desired_goal, &b.obs.desired_goal) {
        return Some("desired_goal");
    }
    if a.reward.map(f64::to_bits) != b.reward.map(f64::to_bits) {
        return Some("reward");
    }
    if a.status != b.status {
        return Some("status");
    }
    None
}

fn where_(episode: usize, step: usize) -> String {
    if step == 0 { format!("episode {episode}, after reset") } else { format!("episode {episode}, step {step}") }
}

fn check_vec(name: &str, v: &[f64], dim: usize, at: &str) -> Result<(), String> {
    if v.len() != dim {
        return Err(format!("{at}: {name} has length {}, the spec says {dim}", v.len()));
    }
    if let Some((i, x)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        return Err(format!("{at}: {name}[{i}] is not finite ({x})"));
    }
    Ok(())
}

fn check_obs<E: GoalEnv>(env: &E, spec: &EnvSpec, obs: &GoalObs, tol: f64, at: &str) -> Result<(), String> {
    check_vec("observation", &obs.observation, spec.obs_dim, at)?;
    check_vec("achieved_goal", &obs.achieved_goal, spec.goal_dim, at)?;
    check_vec("desired_goal", &obs.desired_goal, spec.goal_dim, at)?;
    let (ag, g) = (&obs.achieved_goal, &obs.desired_goal);
    if !env.is_success(ag, ag) {
        return Err(format!("{at}: is_success(achieved_goal, achieved_goal) is false for {ag:?}"));
    }
    if !env.is_success(g, g) {
        return Err(format!("{at}: is_success(desired_goal, desired_goal) is false for {g:?}"));
    }
    let r_self = env.reward(ag, ag);
    let r = env.reward(ag, g);
    if !r_self.is_finite() || !r.is_finite() {
        return Err(format!("{at}: reward(ag, ag) = {r_self}, reward(ag, g) = {r}: not finite"));
    }
    if r_self < r - tol {
        return Err(format!(
            "{at}: reward(ag, ag) = {r_self} is below reward(ag, g) = {r}: reaching the goal exactly \
             must give the best reward"
        ));
    }
    Ok(())
}

/// Plays `episodes_per_case` episodes of `env` from `seed`, checking every observation, and
/// returns the trajectory.
fn record<E: GoalEnv>(env: &mut E, spec: &EnvSpec, seed: u64, config: &CheckConfig) -> Result<Vec<Event>, String> {
    let tol = config.reward_tolerance;
    let mut env_rng = ChaCha8Rng::seed_from_u64(seed);
    let mut action_rng = ChaCha8Rng::seed_from_u64(seed ^ ACTION_SEED_MIX);
    let mut action = vec![0.0; spec.action_dim()];
    let mut events = Vec::new();
    for episode in 0..config.episodes_per_case {
        let at = where_(episode, 0);
        let obs = env.reset(&mut env_rng).map_err(|e| format!("{at}: reset returned Err: {e}"))?;
        check_obs(env, spec, &obs, tol, &at)?;
        let goal = obs.desired_goal.clone();
        let mut prev_ag = obs.achieved_goal.clone();
        events.push(Event { episode, step: 0, obs, reward: None, status: None });
        let mut step_index = 0;
        loop {
            step_index += 1;
            let at = where_(episode, step_index);
            sample_action(&spec.action_space, &mut action_rng, config.boundary_action_prob, &mut action);
            let step = env.step(&action).map_err(|e| format!("{at}: step({action:?}) returned Err: {e}"))?;
            if env.spec() != spec {
                return Err(format!("{at}: the spec changed to {:?}", env.spec()));
            }
            check_obs(env, spec, &step.obs, tol, &at)?;
            let (ag, g) = (&step.obs.achieved_goal, &step.obs.desired_goal);
            let expected = env.reward(ag, g);
            let again = env.reward(ag, g);
            if expected.to_bits() != again.to_bits() {
                return Err(format!("{at}: reward(ag, g) is not pure: {expected} then {again} for the same goals"));
            }
            if !step.reward.is_finite() {
                return Err(format!("{at}: step reward is not finite ({})", step.reward));
            }
            if step.reward != expected && (step.reward - expected).abs() > tol {
                return Err(format!(
                    "{at}: step reward {} differs from reward(achieved_goal, desired_goal) = \
                     {expected} (tolerance {tol}): relabelling would not reproduce it",
                    step.reward
                ));
            }
            let relabelled = env.reward(ag, &prev_ag);
            if !relabelled.is_finite() {
                return Err(format!("{at}: relabelled reward(ag_t, ag_(t-1)) is not finite ({relabelled})"));
            }
            if config.require_constant_goal && !bits_eq(g, &goal) {
                return Err(format!("{at}: desired_goal changed within the episode from {goal:?} to {g:?}"));
            }
            if env.terminated(ag, g) && step.status != EpisodeStatus::Terminated {
                return Err(format!(
                    "{at}: terminated(achieved_goal, desired_goal) is true but the step's status is {:?}: \
                     relabelling would end episodes the env goes on with",
                    step.status
                ));
            }
            prev_ag.clone_from(ag);
            let status = step.status;
            events.push(Event {
                episode,
                step: step_index,
                obs: step.obs,
                reward: Some(step.reward),
                status: Some(status),
            });
            if status.is_done() {
                break;
            }
            if step_index >= spec.max_episode_steps {
                return Err(format!(
                    "{at}: status is still Running after max_episode_steps = {} steps",
                    spec.max_episode_steps
                ));
            }
        }
    }
    Ok(events)
}

fn compare(reference: &[Event], other: &[Event], what: &str) -> Result<(), String> {
    for (a, b) in reference.iter().zip(other) {
        if let Some(field) = event_eq(a, b) {
            return Err(format!(
                "not deterministic: {what} gave a different {field} at {} ({:?} vs {:?})",
                where_(a.episode, a.step),
                a,
                b
            ));
        }
    }
    if reference.len() != other.len() {
        return Err(format!("not deterministic: {what} gave {} events instead of {}", other.len(), reference.len()));
    }
    Ok(())
}

fn run_case<E: GoalEnv>(make_env: &impl Fn() -> E, seed: u64, config: &CheckConfig) -> Result<(), String> {
    let mut env = make_env();
    let spec = env.spec().clone();
    let reference = record(&mut env, &spec, seed, config)?;
    if config.check_determinism {
        let mut fresh = make_env();
        if fresh.spec() != &spec {
            return Err(format!("make_env built envs with different specs: {spec:?} and {:?}", fresh.spec()));
        }
        let second = record(&mut fresh, &spec, seed, config)?;
        compare(&reference, &second, "a second env from make_env with the same seed")?;
        let third = record(&mut env, &spec, seed, config)?;
        compare(&reference, &third, "the same env, reset again with the same seed,")?;
    }
    if config.bad_action_length_check {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let dim = spec.action_dim();
        let mut lengths = vec![dim + 1];
        if dim > 0 {
            lengths.push(dim - 1);
        }
        for len in lengths {
            env.reset(&mut rng).map_err(|e| format!("reset returned Err: {e}"))?;
            let action = vec![0.0; len];
            if env.step(&action).is_ok() {
                return Err(format!(
                    "step accepted an action of length {len} (the spec says {dim}); it must return Err"
                ));
            }
        }
    }
    Ok(())
}

// ================================================================================================
// Strategies and sampling
// ================================================================================================

/// A proptest strategy for goal vectors of length `dim`, each component uniform in
/// `[-range, range]`.
///
/// # Panics
/// If `range` is negative or not finite.
pub fn goal_vec(dim: usize, range: f64) -> impl Strategy<Value = Vec<f64>> {
    assert!(range.is_finite() && range >= 0.0, "goal_vec: range must be finite and >= 0, got {range}");
    proptest::collection::vec(bounded(-range, range), dim)
}

/// A strategy for one real in `[lo, hi]` (both finite, `lo <= hi`), with the bounds themselves
/// drawn now and then.
fn bounded(lo: f64, hi: f64) -> BoxedStrategy<f64> {
    if lo == hi { Just(lo).boxed() } else { prop_oneof![8 => lo..=hi, 1 => Just(lo), 1 => Just(hi)].boxed() }
}

/// A proptest strategy for valid actions of `space`: for a box, each component in
/// `[low, high]` (uniform, with the bounds themselves now and then; an infinite bound is replaced
/// by ±1000 for drawing); for `Discrete { n }`, a one-element vector holding an index in `0..n`.
///
/// # Panics
/// If the box bounds have different lengths, a bound is NaN, `low > high`, or `n == 0`.
pub fn action_for(space: &ActionSpace) -> impl Strategy<Value = Vec<f64>> + use<> {
    match space {
        ActionSpace::Box { low, high } => {
            assert_eq!(low.len(), high.len(), "action_for: box bounds of different lengths");
            let components: Vec<BoxedStrategy<f64>> = low
                .iter()
                .zip(high)
                .map(|(&lo, &hi)| {
                    assert!(lo <= hi, "action_for: box bounds [{lo}, {hi}]");
                    bounded(lo.max(-1e3).min(hi), hi.min(1e3).max(lo))
                })
                .collect();
            components.boxed()
        }
        &ActionSpace::Discrete { n } => {
            assert!(n > 0, "action_for: discrete action space with n = 0");
            (0..n).prop_map(|i| vec![i as f64]).boxed()
        }
    }
}

/// Draws a random valid action of `space` from `rng`: each component of a box uniform in
/// `[low, high]` (a component with an infinite bound is drawn uniformly in `[-1, 1]` and clipped
/// into its bounds); a uniform index (as a one-element vector) for a discrete space.
pub fn random_action(space: &ActionSpace, rng: &mut dyn Rng) -> Vec<f64> {
    let mut action = vec![0.0; space.dim()];
    sample_action(space, rng, 0.0, &mut action);
    action
}

fn sample_action(space: &ActionSpace, rng: &mut dyn Rng, boundary_prob: f64, out: &mut [f64]) {
    match space {
        ActionSpace::Box { low, high } => {
            for ((o, &lo), &hi) in out.iter_mut().zip(low).zip(high) {
                *o = if lo.is_finite() && hi.is_finite() {
                    if boundary_prob > 0.0 && rng.random::<f64>() < boundary_prob {
                        if rng.random::<bool>() { lo } else { hi }
                    } else {
                        (lo + (hi - lo) * rng.random::<f64>()).clamp(lo, hi)
                    }
                } else {
                    (2.0 * rng.random::<f64>() - 1.0).clamp(lo, hi)
                };
            }
        }
        &ActionSpace::Discrete { n } => {
            out[0] = rng.random_range(0..n) as f64;
        }
    }
}

// ================================================================================================
// Relabelling checkers
// ================================================================================================
//
// Checks of the relabelling maths on trajectories of the user's own env: the pieces the trainer
// relabels are built here exactly as the trainer builds them (`Rollout::pieces`, the functions of
// `crate::relabel`), so a failure points at the env's reward, its goals or its statuses.

/// Plays random episodes of the env (seeds drawn as in [`check_env`]) and checks the relabelling
/// maths on them for `strategy`:
///
/// - relabelling with the original goals gives back the env's own rewards (the identity);
/// - every relabelled reward is `reward(ag_{t+1}, g'_t)`, and every hindsight goal is an
///   achieved goal of the same episode at or after step `t + 1` (for `Spread` and `Shared`, of the
///   episode: the pool is drawn from the episode alone here, from the whole rollout in the trainer);
/// - for `Segment`, `Final` and `Closest`: the goal is constant inside a segment and equals the achieved
///   goal at the segment's end, where the step counts as a success;
/// - the relabelled statuses keep every termination and never run past an episode's end.
///
/// ```
/// use hippo_rl::envs::{PointReach, RewardType};
/// use hippo_rl::relabel::GoalStrategy;
/// use hippo_rl::testing::{check_relabelling, CheckConfig};
///
/// let config = CheckConfig::default().with_cases(8);
/// for strategy in [
///     GoalStrategy::Segment { horizon: 10 },
///     GoalStrategy::Final,
///     GoalStrategy::Future { k: 2 },
///     GoalStrategy::Spread { k: 2, pool: 16 },
///     GoalStrategy::Shared { goals: 16 },
///     GoalStrategy::Closest,
/// ] {
///     check_relabelling(|| PointReach::new(RewardType::Sparse), strategy, &config).unwrap();
/// }
/// ```
pub fn check_relabelling<E: GoalEnv>(
    make_env: impl Fn() -> E,
    strategy: crate::relabel::GoalStrategy,
    config: &CheckConfig,
) -> Result<(), EnvCheckError> {
    let mut seeds = ChaCha8Rng::seed_from_u64(config.runner_seed ^ 0x5245_4c41_4245_4c00);
    for _ in 0..config.cases {
        let seed: u64 = seeds.random();
        relabel_case(&make_env, strategy, seed, config).map_err(|message| EnvCheckError::Failed { seed, message })?;
    }
    Ok(())
}

fn relabel_case<E: GoalEnv>(
    make_env: &impl Fn() -> E,
    strategy: crate::relabel::GoalStrategy,
    seed: u64,
    config: &CheckConfig,
) -> Result<(), String> {
    use crate::relabel::{
        GoalStrategy, SegmentEnd, closest_goals, constant_goals, final_goals, future_goals, relabel_rewards,
        relabelled_status, segment_goals, spread_goals,
    };
    let mut env = make_env();
    let spec = env.spec().clone();
    let gd = spec.goal_dim;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut act_rng = ChaCha8Rng::seed_from_u64(seed ^ 0xAC7);
    for episode in 0..config.episodes_per_case.max(1) {
        env.reset(&mut rng).map_err(|e| format!("reset failed: {e}"))?;
        let (mut next_ag, mut desired, mut rewards, mut status) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for _ in 0..spec.max_episode_steps {
            let a = random_action(&spec.action_space, &mut act_rng);
            let s = env.step(&a).map_err(|e| format!("step failed: {e}"))?;
            if s.obs.achieved_goal.len() != gd || s.obs.desired_goal.len() != gd {
                return Err(format!("episode {episode}: goal length differs from the spec's {gd}"));
            }
            next_ag.extend_from_slice(&s.obs.achieved_goal);
            desired.extend_from_slice(&s.obs.desired_goal);
            rewards.push(s.reward);
            status.push(s.status);
            if s.status.is_done() {
                break;
            }
        }
        let n = rewards.len();
        let ends = status.last().is_some_and(|s| s.is_done());
        // the identity
        let mut r = vec![0.0; n];
        relabel_rewards(&next_ag, &desired, gd, |a, d| env.reward(a, d), &mut r);
        for t in 0..n {
            if (r[t] - rewards[t]).abs() > config.reward_tolerance || r[t].is_nan() != rewards[t].is_nan() {
                return Err(format!(
                    "episode {episode}, step {t}: relabelling with the original goal gives {} but the env's reward was {}",
                    r[t], rewards[t]
                ));
            }
        }
        if strategy == GoalStrategy::Original {
            continue; // the control keeps the original goals: the identity above is all there is
        }
        // hindsight goals
        let mut goals = vec![0.0; n * gd];
        let mut closes = vec![false; n];
        match strategy {
            GoalStrategy::Segment { horizon } => {
                segment_goals(&next_ag, gd, horizon.max(1), 0, ends, &mut goals, &mut closes)
            }
            GoalStrategy::Final => final_goals(&next_ag, gd, ends, &mut goals, &mut closes),
            GoalStrategy::Future { .. } => future_goals(&next_ag, gd, &mut rng, &mut goals, &mut closes),
            GoalStrategy::Spread { pool, .. } | GoalStrategy::Shared { goals: pool } => {
                // the pool of this episode alone (the trainer's spans the whole rollout)
                let pool = spread_goals(&next_ag, &desired, gd, pool, &mut rng);
                let i = rng.random_range(0..pool.len() / gd);
                constant_goals(&pool[i * gd..(i + 1) * gd], ends, &mut goals, &mut closes)
            }
            GoalStrategy::Closest => closest_goals(&next_ag, &desired, gd, ends, &mut goals, &mut closes),
            GoalStrategy::Original => unreachable!("handled above"),
        }
        let from_anywhere = matches!(strategy, GoalStrategy::Spread { .. } | GoalStrategy::Shared { .. });
        relabel_rewards(&next_ag, &goals, gd, |a, d| env.reward(a, d), &mut r);
        for t in 0..n {
            let g = &goals[t * gd..(t + 1) * gd];
            let ag = &next_ag[t * gd..(t + 1) * gd];
            let expected = env.reward(ag, g);
            if r[t] != expected && !(r[t].is_nan() && expected.is_nan()) {
                return Err(format!(
                    "episode {episode}, step {t}: relabelled reward {} is not reward(ag_t+1, g') = {expected}",
                    r[t]
                ));
            }
            let from = if from_anywhere { 0 } else { t };
            if !(from..n).any(|u| &next_ag[u * gd..(u + 1) * gd] == g) {
                return Err(format!(
                    "episode {episode}, step {t}: hindsight goal {g:?} is no achieved goal at or after step {}",
                    t + 1
                ));
            }
        }
        if !matches!(strategy, GoalStrategy::Future { .. } | GoalStrategy::Spread { .. } | GoalStrategy::Shared { .. })
        {
            let mut t = 0;
            while t < n {
                let end = (t..n).find(|&u| closes[u]).unwrap_or(n - 1);
                let g_end = &next_ag[end * gd..(end + 1) * gd];
                for u in t..=end {
                    if &goals[u * gd..(u + 1) * gd] != g_end {
                        return Err(format!(
                            "episode {episode}, step {u}: the goal changes inside the segment ending at step {end}"
                        ));
                    }
                }
                if !env.is_success(g_end, g_end) {
                    return Err(format!(
                        "episode {episode}, step {end}: reaching the segment's own goal {g_end:?} is not a success"
                    ));
                }
                t = end + 1;
            }
        }
        for end in [SegmentEnd::Bootstrap, SegmentEnd::Terminal] {
            let mut vs = vec![crate::env::EpisodeStatus::Running; n];
            relabelled_status(&status, &closes, end, &mut vs);
            for t in 0..n {
                if status[t] == crate::env::EpisodeStatus::Terminated && vs[t] != status[t] {
                    return Err(format!("episode {episode}, step {t}: a termination became {:?}", vs[t]));
                }
                if status[t].is_done() && !vs[t].is_done() {
                    return Err(format!(
                        "episode {episode}, step {t}: the relabelled trajectory runs past the episode's end"
                    ));
                }
            }
        }
    }
    Ok(())
}
