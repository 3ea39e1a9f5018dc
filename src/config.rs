//! Training configuration: one serde struct with the paper's values as defaults, validated once by
//! [`HippoConfig::check`] into a [`CheckedConfig`] that the trainer accepts.

use crate::relabel::{GoalStrategy, SegmentEnd};
use serde::{Deserialize, Serialize};

/// PPO, or PPO with hindsight (HIPPO). PPO runs the same code path with no relabelled samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
#[non_exhaustive]
pub enum Algo {
    /// Plain PPO.
    Ppo,
    /// PPO plus relabelled samples.
    Hippo,
}

impl std::fmt::Display for Algo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Algo::Ppo => "ppo",
            Algo::Hippo => "hippo",
        })
    }
}

/// The two readings of the paper's "minibatch size 32".
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum Minibatch {
    /// Minibatches of `n` samples (Stable-Baselines3's `batch_size`).
    Size(usize),
    /// `n` minibatches per epoch, whatever the batch size (baselines' `nminibatches`; the paper's
    /// settings are baselines' defaults, so `Count(32)` is the default: 64 samples out of 2048).
    Count(usize),
}

impl Minibatch {
    /// Minibatch size for a batch of `total` samples (at least 1).
    pub fn size_for(&self, total: usize) -> usize {
        match *self {
            Minibatch::Size(n) => n.min(total).max(1),
            Minibatch::Count(n) => total.div_ceil(n.max(1)).max(1),
        }
    }
}

/// Importance correction of relabelled samples for the behaviour policy that really drew the actions.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum ImportanceCorrection {
    /// The paper's implicit weighting: every sample has weight 1.
    None,
    /// Per step `min(max, pi_old(a|s,g') / pi_b(a|s,g))`, computed in log space, no gradient.
    Truncated {
        /// Upper bound of the weight.
        max: f64,
    },
    /// Per-decision product of those ratios along the episode, normalised across episodes at each
    /// time step (HPG / HTRPO style).
    PerDecisionWeighted,
}

/// The reward that HIPPO's samples are trained with ([`HindsightConfig::reward_form`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[non_exhaustive]
pub enum RewardForm {
    /// The env's own reward, `env.reward(ag_{t+1}, g)` (the paper).
    #[default]
    Env,
    /// HTRPO's sparse reward ([`crate::relabel::steps_left_rewards`]): 0 on every step, except a
    /// step that reaches its goal (`env.is_success(ag_{t+1}, g)`), which earns the steps left in
    /// its episode, `T - s` (`T` the env's `max_episode_steps`, `s` the step's index in its
    /// episode from 0). A trajectory that never reaches its goal has return 0; one that does, the
    /// sooner the more. Meant with [`HindsightConfig::end_at_goal`] (and, for the original samples,
    /// an env whose episodes end at their first success), where only a trajectory's first success
    /// is in the batch.
    StepsLeft,
}

/// The return a relabelled step of a one-step segment (`Future` goals) is trained on
/// ([`HindsightConfig::future_return`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[non_exhaustive]
pub enum FutureReturn {
    /// The step's own reward under its goal, `r(ag_{t+1}, g')`, then its segment end (the paper's
    /// one-step segment): an action whose effect reaches `g'` only some steps later (a strike that
    /// sends an object sliding, a grasp before a lift) earns what any other action there earns.
    #[default]
    OneStep,
    /// The discounted return of the way the episode took from the step to the first later step
    /// that reaches the step's goal ([`crate::relabel::return_to_arrival`], with the rewards in
    /// `reward_form`), and the step terminates: a `Future` goal is where the episode went, so it
    /// is always reached, and the return says how soon. A Monte Carlo return, with no critic
    /// between the step and the arrival.
    ToArrival,
    /// The discounted return of the way the episode took from the step to the end of its piece,
    /// under the step's goal (the env's rewards), with the critic's `V(s, g')` after the piece's
    /// last step where the episode goes on or was cut by its time limit, and the step terminates
    /// ([`crate::relabel::return_to_end`]). It stops early at a step where the env would end the
    /// episode under that goal ([`GoalEnv::terminated`](crate::env::GoalEnv::terminated)). Where
    /// `ToArrival` counts the way to the first arrival, this counts every step the goal is held
    /// after it: a puck that slides through `g'` and on earns the one step it was there, one that
    /// stops on it earns the rest of the episode. A Monte Carlo return, with the critic only at
    /// the piece's end. Not with `end_at_goal` (which ends the way at the arrival) nor with the
    /// `StepsLeft` reward form.
    ToEnd,
}

/// What training does when an env's step fails or gives a non-finite value (a simulation that
/// went unstable, say).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[non_exhaustive]
pub enum EnvFaults {
    /// Stop with [`TrainError::Env`](crate::error::TrainError::Env) or
    /// [`TrainError::EnvNonFinite`](crate::error::TrainError::EnvNonFinite), naming the iteration,
    /// env and step.
    #[default]
    Stop,
    /// Reset that env and go on: its last recorded step is marked truncated (it bootstraps from
    /// the last good observation), the failed step is not recorded, and the actor steps again
    /// from the fresh episode. Counted in `env_resets` and described in the iteration's
    /// `env_faults`. A fault on the first step after such a reset stops training all the same.
    Reset,
}

/// Hindsight settings (ignored by PPO).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HindsightConfig {
    /// How hindsight goals are chosen. Default: the paper's segments of `h = 10`.
    pub strategy: GoalStrategy,
    /// How a segment's end is treated by the GAE of the relabelled samples. Default: `Bootstrap` (with the
    /// `Truncated` correction below; see `docs/experiments.md`, "The segment end, the critic, and what
    /// limits the speed"). The paper's preset [`HippoConfig::paper`] keeps `Terminal`.
    pub segment_end: SegmentEnd,
    /// Extended replay: relabel the trajectories of the last `n` iterations too (the paper's
    /// "hindsight iterations horizon"). 0 = plain HIPPO.
    pub replay_iterations: usize,
    /// Importance correction of relabelled samples. Default: `Truncated { max: 1.0 }`; the paper's
    /// preset [`HippoConfig::paper`] keeps `None` (weight 1).
    pub importance: ImportanceCorrection,
    /// Drop a relabelled sample when `log pi_old(a|s,g') < log pi_old(a|s,g) - bound`: its action
    /// is too unlikely under the hindsight goal to carry a useful ratio. `None` keeps them all
    /// (non-finite ones are always dropped).
    pub max_goal_log_ratio: Option<f64>,
    /// Drop a relabelled step whose hindsight goal was already achieved when the step began
    /// (`env.is_success(ag_t, g')`): such a step only says "stay", and where the achieved goal
    /// rarely moves (an object not yet touched) these trivial goals are most of the relabelled
    /// batch. Counted in the stats as `dropped_achieved`. `false` keeps them (the paper).
    pub drop_achieved_goals: bool,
    /// Relabel only in iterations whose collection ends at or before this many env steps; later
    /// updates have original samples only (plain PPO from there on). Counted in the stats: such an
    /// iteration has `samples_relabelled = 0`. `None` relabels throughout (the paper).
    pub relabel_until: Option<u64>,
    /// Relabel only the pieces of episodes that had not reached their own goal by the piece's last
    /// step (`!env.is_success(ag_T, g)`); a piece that succeeded gives original samples only.
    /// Counted as `skipped_succeeded` (relabelled samples not made). `false` relabels every piece
    /// (the paper).
    pub relabel_failed_only: bool,
    /// Normalise the advantages of the relabelled samples apart from the original ones: within each
    /// minibatch, each group to mean 0 and standard deviation 1 (with `normalize_advantages`).
    /// `false` normalises the mixed minibatch as one (the paper, and PPO's usual practice).
    /// Configs written before 0.2 name it `normalize_vicarious_apart`, which still reads.
    #[serde(alias = "normalize_vicarious_apart")]
    pub normalize_relabelled_apart: bool,
    /// With `max_goal_log_ratio`, keep a relabelled sample that the guard would drop when its
    /// advantage under `g'` is positive: an action the policy does not take yet under the
    /// hindsight goal, but should. Only the samples that would push an unlikely action further
    /// down are dropped. Counted as `spared_log_ratio`. `false` drops them all (the paper's guard).
    pub guard_spares_positive: bool,
    /// End each relabelled trajectory where it first reaches its hindsight goal, as HTRPO does
    /// with its hindsight episodes: the step whose next achieved goal reaches `g'`
    /// (`env.is_success(ag_{t+1}, g')`) terminates (no value after it), and the later steps of its
    /// segment, which share that goal, are left out (counted as `dropped_after_goal`). The return
    /// of a relabelled step is then that of the shortest way to `g'` that the episode took, even for
    /// an env whose goal does not end its episodes (Fetch); without it an object that passes
    /// through `g'` and leaves again earns rewards on both sides. With `Future` goals (each step its
    /// own segment) only the first effect applies. `false` (the paper) lets the trajectory run on.
    #[serde(default)]
    pub end_at_goal: bool,
    /// With [`HindsightConfig::end_at_goal`], the arrivals that end a relabelled trajectory are
    /// only those where the achieved goal has come to rest: the step's achieved goal moved by at
    /// most this distance (Euclidean, in the goal's units) from `ag_t` to `ag_{t+1}`
    /// ([`crate::relabel::at_rest`]). An object that passes through `g'` on its way elsewhere (a
    /// puck sliding on) does not end its trajectory there: the step bootstraps, and the steps after
    /// it earn what they earn. For tasks judged where the object stops (`Fetch*-v4` FetchSlide).
    /// `None` (the default): every arrival ends it.
    #[serde(default)]
    pub end_at_rest: Option<f64>,
    /// Train on the original samples (the rollout under its own goals) beside the relabelled ones.
    /// `false` trains on the relabelled samples only, as HTRPO does (`using_original_data: False`
    /// in its configs); the original samples still give the behaviour's log-probabilities, and
    /// PPO, which has no relabelled samples, ignores the setting. `true` (the paper).
    pub keep_original: bool,
    /// Leave out the original samples whose goal no step of their rollout achieved (by the env's
    /// `is_success` against every `ag_{t+1}` of the rollout): goals out of what the policy reaches
    /// yet, such as FetchPickAndPlace's goals in the air before any block is lifted, whose
    /// samples only ever fail. The relabelled samples are untouched, and the original ones still
    /// give the behaviour's log-probabilities. PPO ignores it. `false` (the default, the paper).
    #[serde(default)]
    pub drop_unseen_goals: bool,
    /// Leave out the original samples of the episodes whose goal was already achieved when they
    /// began (`env.is_success(ag_0, g)`, ag_0 taken at the piece's first step, where an episode
    /// began in the rollout before): starts the task counts as solved by doing nothing, such as
    /// FetchPickAndPlace's goals within 5 cm of the block. Their samples teach one thing, to leave
    /// the object where it is, and while the object is rarely moved on purpose that lesson can
    /// outweigh the relabelled samples that reward moving it. The relabelled samples are untouched.
    /// `samples_original` counts the ones kept; PPO ignores it. `false` (the default, the paper).
    #[serde(default)]
    pub drop_solved_starts: bool,
    /// Raise the weights of the relabelled samples whose hindsight goal is rare among the kept
    /// ones of their copy ([`crate::importance::rare_goal_weights`]): goals the rollouts reach
    /// seldom (a block lifted into the air once in a rollout of pushes) would otherwise count as
    /// little as they occur. Applied after the importance correction; the cubes count the samples
    /// that the filters before the log-ratio guard keep. The per-iteration
    /// `mean_relabelled_weight` includes it. `None` (the default, the paper).
    #[serde(default)]
    pub rare_goals: Option<RareGoals>,
    /// The reward of the samples HIPPO trains on, original and relabelled: the env's own (`Env`,
    /// the paper) or HTRPO's `StepsLeft`. PPO always has the env's.
    pub reward_form: RewardForm,
    /// With `Future` goals, what a relabelled step's return is: its own reward under its goal
    /// (`OneStep`, the paper) or the return of the way to the first arrival at its goal
    /// (`ToArrival`), or to the end of its piece (`ToEnd`). Only `Future` takes these two: the
    /// other strategies' segments already run over several steps.
    pub future_return: FutureReturn,
}

impl HindsightConfig {
    /// The hindsight of the paper as this crate first implemented it: segments of `h = 10`,
    /// `Terminal` segment ends (what the authors' code did) and no importance correction (weight 1),
    /// with the relabel guard on. [`HippoConfig::paper`] and [`HippoConfig::fetch_manipulation`] use it.
    pub fn paper() -> Self {
        HindsightConfig {
            segment_end: SegmentEnd::Terminal,
            importance: ImportanceCorrection::None,
            ..HindsightConfig::default()
        }
    }
}

impl Default for HindsightConfig {
    fn default() -> Self {
        HindsightConfig {
            strategy: GoalStrategy::Segment { horizon: 10 },
            segment_end: SegmentEnd::Bootstrap,
            replay_iterations: 0,
            importance: ImportanceCorrection::Truncated { max: 1.0 },
            max_goal_log_ratio: Some(5.0),
            drop_achieved_goals: false,
            relabel_until: None,
            relabel_failed_only: false,
            normalize_relabelled_apart: false,
            guard_spares_positive: false,
            end_at_goal: false,
            end_at_rest: None,
            keep_original: true,
            drop_unseen_goals: false,
            drop_solved_starts: false,
            rare_goals: None,
            reward_form: RewardForm::Env,
            future_return: FutureReturn::OneStep,
        }
    }
}

/// `hindsight.rare_goals`: the cube side that counts goals as neighbours and the most a rare
/// goal's weight is raised ([`crate::importance::rare_goal_weights`]). As JSON, with its
/// defaults: `{"cell": 0.05, "max_weight": 10.0}` (a cube of the Fetch tasks' 5 cm success
/// distance).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RareGoals {
    /// The side of the cubes, in the goal's units.
    pub cell: f64,
    /// The largest factor a weight is multiplied by, at least 1.
    pub max_weight: f64,
}

impl Default for RareGoals {
    fn default() -> Self {
        RareGoals { cell: 0.05, max_weight: 10.0 }
    }
}

/// Adapting the learning rate to a target KL divergence, iteration by iteration
/// ([`crate::schedule::adapt_to_kl`]): after each update, the base learning rate is divided by
/// `factor` when the update's mean approximate KL was above `2 * target_kl`, and multiplied by it
/// when below `target_kl / 2`, within `[min_lr, max_lr]`. The rate applied is the base times the
/// linear anneal (with `anneal_lr`). It starts at `learning_rate`. As JSON, with its defaults:
/// `{"target_kl": 0.02, "factor": 1.5, "min_lr": 1e-6, "max_lr": null}`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdaptiveLr {
    /// The mean approximate KL of an update to aim for.
    pub target_kl: f64,
    /// The step of each change, above 1.
    pub factor: f64,
    /// The lowest base learning rate.
    pub min_lr: f64,
    /// The highest base learning rate; `None` for `learning_rate`, so that it only ever falls
    /// below its start.
    pub max_lr: Option<f64>,
}

impl AdaptiveLr {
    /// The highest base rate for a run that starts at `learning_rate`: `max_lr`, or that start.
    pub fn max_for(&self, learning_rate: f64) -> f64 {
        self.max_lr.unwrap_or(learning_rate)
    }
}

impl Default for AdaptiveLr {
    fn default() -> Self {
        AdaptiveLr { target_kl: 0.02, factor: 1.5, min_lr: 1e-6, max_lr: None }
    }
}

/// A reward for moving the achieved goal ([`crate::bonus::travel_bonus`]): every step the trainer
/// learns from (original and relabelled, PPO's and HIPPO's) gets `scale * min(|ag_{t+1} - ag_t|,
/// max_step)` added to its reward, for tasks whose object rarely moves under exploration
/// (FetchPickAndPlace, where the gripper starts 20 cm above the block). The cap keeps a fall (an
/// object knocked off the table) from earning more than moving it does. It changes what is
/// optimal, so it is meant to be annealed: with `anneal_from` it holds for that fraction of the run
/// and then falls linearly to 0 at the end, and the policy ends on the task's own reward. What a
/// run reports (training success and return, evaluations) is the env's reward, without it. As
/// JSON, with its defaults: `{"scale": 20.0, "max_step": 0.01, "anneal_from": 0.5}` (`anneal_from`
/// may be `null`: a constant bonus).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TravelBonus {
    /// The bonus per unit of distance the achieved goal moves in one step (positive).
    pub scale: f64,
    /// The most distance one step's bonus counts (positive; the goal's units, m on Fetch).
    pub max_step: f64,
    /// The fraction of the run (of its planned iterations) with the full bonus before it anneals
    /// linearly to 0 at the end; in `[0, 1)`. `None` keeps it constant.
    pub anneal_from: Option<f64>,
}

impl Default for TravelBonus {
    fn default() -> Self {
        TravelBonus { scale: 20.0, max_step: 0.01, anneal_from: Some(0.5) }
    }
}

/// Exploration noise correlated over an episode's steps ([`crate::noise::next_noise`]): each
/// actor keeps one standard-normal draw per action dimension, drawn fresh at its episode's first
/// step and then moved as `eps_t = rho * eps_{t-1} + sqrt(1 - rho^2) * z_t` (`z_t` fresh), and the
/// policy acts on it ([`crate::policy::Policy::sample_with_noise`]; a Gaussian policy takes
/// `mu + sigma * eps_t`). Every step's noise is still exactly standard normal, so the log-probability
/// recorded for PPO's ratio is the policy's own; what changes is that a push in one direction is
/// held for some `1 / (1 - rho)` steps instead of one. `dims` holds only some action dimensions'
/// noise (e.g. `[3]`, a Fetch gripper's fingers). `form` says how the update sees the held noise
/// ([`NoiseForm`]; the above is `Marginal`, the default). Evaluation with the mean is untouched.
/// As JSON, with its defaults: `{"rho": 0.9, "dims": null, "form": "Marginal"}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct CorrelatedNoise {
    /// How much of the last step's noise each step keeps, in `[0, 1)` (0: fresh noise every step).
    pub rho: f64,
    /// The action dimensions whose noise is held (each below the action's width, none twice); the
    /// others get fresh noise every step. `None` holds every dimension.
    pub dims: Option<Vec<usize>>,
    /// How the held noise meets the policy's density ([`NoiseForm`]).
    pub form: NoiseForm,
}

impl Default for CorrelatedNoise {
    fn default() -> Self {
        CorrelatedNoise { rho: 0.9, dims: None, form: NoiseForm::Marginal }
    }
}

impl CorrelatedNoise {
    /// Every dimension held with `rho`, in the `Marginal` form.
    pub fn new(rho: f64) -> Self {
        CorrelatedNoise { rho, ..Self::default() }
    }

    /// Holds only these action dimensions.
    pub fn on_dims(mut self, dims: &[usize]) -> Self {
        self.dims = Some(dims.to_vec());
        self
    }

    /// In this form.
    pub fn with_form(mut self, form: NoiseForm) -> Self {
        self.form = form;
        self
    }
}

/// `correlated_noise.form`: which density of the held noise the update's ratios use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum NoiseForm {
    /// The noise itself is held (`eps_t = rho * eps_{t-1} + sqrt(1 - rho^2) * z_t`, each step
    /// exactly standard normal) and the action is `mu + sigma * eps_t`; the ratios use that
    /// per-step density, as if the steps' noise were drawn independently, which held noise is not:
    /// the log-std's gradient counts an excursion on every step it lasts. Needs
    /// [`Policy::sample_with_noise`](crate::policy::Policy::sample_with_noise).
    Marginal,
    /// The policy draws fresh (`a'_t = mu + sigma * z_t`, its own density, which the ratios use)
    /// and the env receives `a'_t + rho * d_{t-1}`, with `d_{t-1}` the last action's deviation from
    /// the policy's mean then ([`crate::noise::carry_deviation`]): the carried shift is part of the
    /// step's state, so each ratio is exact given it and the update credits each step with its own
    /// fresh draw. The deviations spread as `sigma / sqrt(1 - rho^2)`. Any policy can take it (one
    /// more [`Policy::mode`](crate::policy::Policy::mode) call a step).
    Conditional,
}

/// How the policy steps on each iteration's batch.
///
/// As JSON: `"Clipped"` (the default), or `{"NaturalGradient": {"max_kl": 2e-5}}` with any of
/// [`NaturalGradient`]'s fields (the others keep their defaults).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[non_exhaustive]
pub enum PolicyStep {
    /// PPO's: `n_epochs` epochs of minibatch steps on the clipped surrogate, with Adam, the policy
    /// and the critic together (the paper).
    #[default]
    Clipped,
    /// TRPO's: one natural-gradient step per iteration on the whole batch, of a size set by a
    /// bound on the KL, found by conjugate gradients and a backtracking line search (as HTRPO
    /// updates its policy; `crate::natural`). The critic keeps its `n_epochs` epochs of minibatch
    /// steps with Adam. The policy needs [`Policy::has_flat_params`](crate::policy::Policy::has_flat_params)
    /// and the flat gradient; data-parallel training does not take it yet.
    NaturalGradient(NaturalGradient),
}

/// The settings of [`PolicyStep::NaturalGradient`]. As JSON, with its defaults:
/// `{"max_kl": 0.01, "cg_iters": 10, "damping": 0.001, "backtracks": 10, "accept_ratio": 0.1}`.
///
/// The KL is measured as HTRPO's estimate, in its own units here: `sum_i w_i (log pi(a_i) - log
/// pi_old(a_i))^2 / 2`, over the batch's samples (their actions and goals, original and relabelled), with
/// `w_i` the samples' importance weights normalised to sum to 1, and its curvature at `pi_old`
/// (the weighted Fisher matrix of the batch's log-probabilities) is the step's metric.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct NaturalGradient {
    /// The bound on the KL of a step.
    pub max_kl: f64,
    /// Conjugate-gradient iterations for the step's direction.
    pub cg_iters: usize,
    /// Added to the metric's diagonal (`F + damping * I`), so that it can be inverted.
    pub damping: f64,
    /// Halvings of the step the line search may try before it leaves the policy as it was.
    pub backtracks: usize,
    /// A step is taken when its surrogate gain is at least this fraction of the gain its
    /// gradient predicts (and positive), with its KL within `1.5 * max_kl`.
    pub accept_ratio: f64,
}

impl NaturalGradient {
    /// The defaults with a KL bound of `max_kl`.
    pub fn with_max_kl(max_kl: f64) -> Self {
        NaturalGradient { max_kl, ..NaturalGradient::default() }
    }
}

impl Default for NaturalGradient {
    fn default() -> Self {
        NaturalGradient { max_kl: 0.01, cg_iters: 10, damping: 1e-3, backtracks: 10, accept_ratio: 0.1 }
    }
}

/// Stability guards (see the spec's "Stability" section). Each one's firing count is in the
/// per-iteration stats.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GuardConfig {
    /// `|log rho|` is clamped to this before `exp` in the surrogate.
    pub max_log_ratio: f64,
    /// Dual-clip constant for negative advantages (`c = 3` is usual); `None` disables it.
    pub dual_clip: Option<f64>,
    /// Lower bound of the policy's log-std parameters.
    pub log_std_min: f64,
    /// Upper bound of the policy's log-std parameters.
    pub log_std_max: f64,
    /// Stop an iteration's epochs early once an epoch's mean approximate KL exceeds this.
    pub target_kl: Option<f64>,
}

impl Default for GuardConfig {
    fn default() -> Self {
        GuardConfig { max_log_ratio: 20.0, dual_clip: Some(3.0), log_std_min: -5.0, log_std_max: 2.0, target_kl: None }
    }
}

/// What the policy and the critic see in the goal slot of their input `[obs, goal]`.
///
/// Both have the same width, so networks are built the same way for either. `Relative` carries
/// the same information whenever the achieved goal is a function of the observation (in a
/// goal env it always is), and spares the networks from having to learn the pairing of each goal
/// coordinate with the observation entries it is compared to. A goal coordinate with a period
/// ([`EnvSpec::goal_periods`](crate::env::EnvSpec::goal_periods)) gets its offset the short way
/// round: in bit flipping (period 2) that is the XOR of each state bit with its goal bit, the bits
/// still to flip. Hindsight goals are offset in the same way, by the achieved goal of the step they
/// are fed with. The bit-flip preset ([`HippoConfig::bit_flip`]) uses `Relative`; the default and
/// the other presets use `Desired`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[non_exhaustive]
pub enum GoalInput {
    /// The goal, `g` (normalised when `normalize_inputs` is on).
    #[default]
    Desired,
    /// The goal's offset from the achieved goal, `g - achieved` (with `normalize_inputs`, the
    /// difference of the two normalised with the goals' statistics: `(g - achieved) / std`),
    /// taken with [`periodic_offset`](crate::env::periodic_offset) for a periodic coordinate.
    Relative,
}

/// Everything a training run needs to know, with the paper's values (baselines `ppo2` mujoco
/// defaults) as defaults.
///
/// ```
/// use hippo_rl::config::HippoConfig;
/// let cfg: HippoConfig = serde_json::from_str(r#"{ "algo": "ppo", "n_epochs": 4 }"#).unwrap();
/// assert!(cfg.check().is_ok());
/// let bad = HippoConfig { n_steps: 0, ..HippoConfig::default() };
/// assert_eq!(bad.check().unwrap_err().to_string(), "invalid config `n_steps`: 0 must be at least 1");
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HippoConfig {
    /// PPO or HIPPO.
    pub algo: Algo,
    /// Seed of every random draw of the run.
    pub seed: u64,
    /// Rollout steps per actor per iteration (`T`).
    pub n_steps: usize,
    /// Total env steps of the run; the learning rate anneals linearly to 0 over it.
    pub total_timesteps: u64,
    /// Discount factor.
    pub gamma: f64,
    /// GAE parameter.
    pub gae_lambda: f64,
    /// Clip range `eps`.
    pub clip_range: f64,
    /// Value-function clip range (around the old value); `None` for the plain squared error.
    pub clip_range_vf: Option<f64>,
    /// Entropy coefficient `c2`.
    pub ent_coef: f64,
    /// Anneal the entropy coefficient linearly to 0 over `total_timesteps`, as `anneal_lr` does the
    /// learning rate: the bonus explores early and leaves a sharp policy for the deterministic
    /// evaluation at the end. Off by default (and without effect when `ent_coef` is 0).
    pub anneal_ent: bool,
    /// With `anneal_ent`, the fraction of the run (of its planned iterations) over which the bonus
    /// stays at `ent_coef` before it starts to fall; it then falls linearly to 0 at the end of the
    /// run. 0 (the default) anneals over the whole run; 0.6 keeps the full bonus for the first 60 %
    /// and anneals over the last 40 %. In `[0, 1)`.
    pub anneal_ent_from: f64,
    /// Value-loss coefficient `c1`.
    pub vf_coef: f64,
    /// Epochs `K` over each iteration's batch.
    pub n_epochs: usize,
    /// Minibatching.
    pub minibatch: Minibatch,
    /// Adam learning rate at the start.
    pub learning_rate: f64,
    /// Anneal the learning rate linearly to 0 over `total_timesteps`.
    pub anneal_lr: bool,
    /// Adapt the learning rate to a target KL ([`AdaptiveLr`]); `None` keeps it as scheduled.
    pub adaptive_lr: Option<AdaptiveLr>,
    /// How the policy steps: PPO's clipped minibatch epochs (the default) or one natural-gradient
    /// step per iteration ([`PolicyStep`]).
    pub policy_step: PolicyStep,
    /// Global gradient-norm clip over policy and critic together.
    pub max_grad_norm: f64,
    /// Normalise each minibatch's advantages.
    pub normalize_advantages: bool,
    /// Normalise observations and goals with running mean/std.
    pub normalize_inputs: bool,
    /// Clip of normalised inputs.
    pub input_clip: f64,
    /// What the networks get in the goal slot of their input: the desired goal (the default), or
    /// its offset from the achieved goal.
    pub goal_input: GoalInput,
    /// Deterministic evaluation episodes per evaluation (0 = no evaluation).
    pub eval_episodes: usize,
    /// Evaluate every this many iterations (and always on the first and on the last planned one,
    /// `ceil(total_timesteps / (n_steps * envs))`, so that a run ends with an evaluation of its
    /// final policy).
    pub eval_every: usize,
    /// Hindsight settings.
    pub hindsight: HindsightConfig,
    /// Stability guards.
    pub guards: GuardConfig,
    /// What to do when an env step fails or gives a non-finite value.
    pub env_faults: EnvFaults,
    /// A reward for moving the achieved goal, added to what the trainer learns from
    /// ([`TravelBonus`]); `None` (the default) learns from the env's rewards alone.
    pub travel_bonus: Option<TravelBonus>,
    /// Exploration noise correlated over an episode's steps ([`CorrelatedNoise`]); `None` (the
    /// default) draws fresh noise every step.
    pub correlated_noise: Option<CorrelatedNoise>,
}

impl Default for HippoConfig {
    fn default() -> Self {
        HippoConfig {
            algo: Algo::Hippo,
            seed: 0,
            n_steps: 2048,
            total_timesteps: 1_000_000,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip_range: 0.2,
            clip_range_vf: Some(0.2),
            ent_coef: 0.0,
            anneal_ent: false,
            anneal_ent_from: 0.0,
            vf_coef: 0.5,
            n_epochs: 10,
            minibatch: Minibatch::Count(32),
            learning_rate: 3e-4,
            anneal_lr: true,
            adaptive_lr: None,
            policy_step: PolicyStep::Clipped,
            max_grad_norm: 0.5,
            normalize_advantages: true,
            normalize_inputs: true,
            input_clip: 10.0,
            goal_input: GoalInput::Desired,
            eval_episodes: 10,
            eval_every: 1,
            hindsight: HindsightConfig::default(),
            guards: GuardConfig::default(),
            env_faults: EnvFaults::Stop,
            travel_bonus: None,
            correlated_noise: None,
        }
    }
}

/// A config value that does not make sense; the message names the field and what it must be.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("invalid config `{field}`: {message}")]
#[non_exhaustive]
pub struct ConfigError {
    /// The field, as spelled in JSON (`hindsight.strategy.horizon`, ...).
    pub field: &'static str,
    /// What is wrong and what it must be.
    pub message: String,
}

fn err(field: &'static str, message: impl Into<String>) -> ConfigError {
    ConfigError { field, message: message.into() }
}

fn at_least(field: &'static str, v: usize, min: usize) -> Result<(), ConfigError> {
    if v < min { Err(err(field, format!("{v} must be at least {min}"))) } else { Ok(()) }
}

fn in_range(field: &'static str, v: f64, lo: f64, hi: f64, lo_open: bool) -> Result<(), ConfigError> {
    let ok = v.is_finite() && (if lo_open { v > lo } else { v >= lo }) && v <= hi;
    if ok {
        Ok(())
    } else {
        let open = if lo_open { "(" } else { "[" };
        Err(err(field, format!("{v} must be in {open}{lo}, {hi}]")))
    }
}

fn positive(field: &'static str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 { Ok(()) } else { Err(err(field, format!("{v} must be a positive finite number"))) }
}

/// A [`HippoConfig`] that passed [`HippoConfig::check`]; the trainer only takes this.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedConfig(HippoConfig);

impl std::ops::Deref for CheckedConfig {
    type Target = HippoConfig;
    fn deref(&self) -> &HippoConfig {
        &self.0
    }
}

impl CheckedConfig {
    /// The validated config.
    pub fn get(&self) -> &HippoConfig {
        &self.0
    }
}

impl HippoConfig {
    /// The paper's settings (baselines' `ppo2` MuJoCo defaults with the paper's hindsight,
    /// [`HindsightConfig::paper`]): the crate's defaults until the change that the CHANGELOG records,
    /// named so that the original result stays reproducible. It differs from [`HippoConfig::default`] only in
    /// `hindsight.segment_end` (`Terminal`) and `hindsight.importance` (`None`). As JSON:
    /// `{"hindsight": {"segment_end": "Terminal", "importance": "None"}}`.
    pub fn paper() -> Self {
        HippoConfig { hindsight: HindsightConfig::paper(), ..HippoConfig::default() }
    }

    /// The first preset that solved sparse FetchPush, kept for its runs and for PPO's (the
    /// manipulation grid's PPO runs use it); [`HippoConfig::fetch`] solves FetchPush sooner (see
    /// `docs/results-manipulation.md`). It is the paper's
    /// settings ([`HippoConfig::paper`]: `Terminal` segment ends, no importance correction) with
    /// HER's `future` goals (`k = 4`), relabelled steps whose goal was already achieved dropped
    /// ([`HindsightConfig::drop_achieved_goals`]), and 50 evaluation episodes every 8 iterations.
    /// Use it with a Gaussian policy whose log-std starts at -0.5
    /// (`GaussianPolicy::with_log_std_init(-0.5)`; the examples' `--log-std-init -0.5`). As JSON:
    /// `{"eval_episodes": 50, "eval_every": 8, "hindsight": {"strategy": {"Future": {"k": 4}},
    /// "segment_end": "Terminal", "importance": "None", "drop_achieved_goals": true}}`.
    pub fn fetch_manipulation() -> Self {
        HippoConfig {
            eval_episodes: 50,
            eval_every: 8,
            hindsight: HindsightConfig {
                strategy: GoalStrategy::Future { k: 4 },
                drop_achieved_goals: true,
                ..HindsightConfig::paper()
            },
            ..HippoConfig::default()
        }
    }

    /// The preset of FetchPush, and the base of FetchSlide's and FetchPickAndPlace's
    /// ([`HippoConfig::fetch_slide`], [`HippoConfig::fetch_pick_and_place`]):
    /// [`HippoConfig::fetch_manipulation`] with `Bootstrap` segment ends and
    /// [`HindsightConfig::end_at_goal`]. A relabelled step that does not reach its goal `g'`
    /// bootstraps from the critic, `r + gamma V(s', g')`, and one that reaches it ends there, so the
    /// critic carries the arrival back to the steps before it (a TD target, as HER's critic learns
    /// it). On sparse FetchPush it passes 0.9 sooner than `fetch_manipulation()`; on FetchSlide and
    /// FetchPickAndPlace neither preset solves the task (docs/results-manipulation.md); on sparse
    /// FetchReach it passes 0.9 by 4,096 steps. Use it with a log-std that starts at -0.5, as
    /// the other preset. As JSON: `{"eval_episodes": 50, "eval_every": 8, "hindsight": {"strategy":
    /// {"Future": {"k": 4}}, "segment_end": "Bootstrap", "importance": "None",
    /// "drop_achieved_goals": true, "end_at_goal": true}}`.
    pub fn fetch() -> Self {
        let mut c = HippoConfig::fetch_manipulation();
        c.hindsight.segment_end = SegmentEnd::Bootstrap;
        c.hindsight.end_at_goal = true;
        c
    }

    /// The preset of FetchSlide: [`HippoConfig::fetch`] without `end_at_goal`, with the learning
    /// rate adapted to a KL of 0.03 per update ([`AdaptiveLr`]) and 4,096 env steps per update.
    /// `Fetch*-v4` judges FetchSlide by where the puck stops; with `end_at_goal` a relabelled
    /// trajectory succeeds as soon as the puck passes through `g'`, and its policies learn to send
    /// the puck too far. Without it, a step that reaches `g'` bootstraps, and a puck that slides on
    /// earns -1 again. The batch of 4,096 steps (32 minibatches of 128) doubled the deterministic
    /// success at 2M steps against 2,048 (0.40-0.47 on 200 episodes over 3 seeds, against
    /// 0.15-0.36). Meant for 3 x 256 networks in `f32` (the `fetch` example's default for the task)
    /// and a log-std that starts at -0.5: at 64 x 64 the policies miss the goal's direction by about
    /// 20 degrees. On sparse FetchSlide it is the one setting here that learns the task at all
    /// (docs/results-manipulation.md), still short of the 0.8 target; on FetchPush it is far slower
    /// than `fetch()` (best evaluation 0.15 by 1M steps on the seed tried, where `fetch()` passes
    /// 0.9; docs/experiments.md, "Manipulation (issue 33), fifteenth").
    /// As JSON: `{"n_steps": 4096, "eval_episodes": 50, "eval_every": 8, "adaptive_lr":
    /// {"target_kl": 0.03}, "hindsight": {"strategy": {"Future": {"k": 4}}, "segment_end":
    /// "Bootstrap", "importance": "None", "drop_achieved_goals": true}}`.
    pub fn fetch_slide() -> Self {
        let mut c = HippoConfig::fetch();
        c.hindsight.end_at_goal = false;
        c.adaptive_lr = Some(AdaptiveLr { target_kl: 0.03, ..AdaptiveLr::default() });
        c.n_steps = 4096;
        c
    }

    /// The preset of FetchPickAndPlace: [`HippoConfig::fetch`] with 4,096 env steps per update and
    /// the goal's offset as the networks' goal input ([`GoalInput::Relative`]: `g - ag`, the
    /// block's way to its goal). With 2,048 steps per update two seeds of seven stop touching the
    /// block in their first 0.5M steps, their gripper leaving it for the edge of the workspace, and
    /// learn nothing; with 4,096 (32 minibatches, so each update averages twice the samples) those
    /// seeds keep the contact and learn the goals on the table, but seed 2, which learned them at
    /// 2,048, knocks the block away instead (docs/experiments.md, "Manipulation (issue 33),
    /// twenty-second"). The goals in the air are not learned yet; it is the best setting found for
    /// the task, not a solution. Meant for 64 x 64 networks and a policy that starts with a log-std of -0.5
    /// on the arm's commands and -3 on the gripper's, its mean closing the fingers
    /// (`--log-std-init -0.5,-0.5,-0.5,-3 --mean-init 0,0,0,-0.05`, what `--task pick-and-place`
    /// brings). As JSON: `{"n_steps": 4096, "eval_episodes": 50, "eval_every": 8, "goal_input":
    /// "Relative", "hindsight": {"strategy": {"Future": {"k": 4}}, "segment_end": "Bootstrap",
    /// "importance": "None", "drop_achieved_goals": true, "end_at_goal": true}}`.
    pub fn fetch_pick_and_place() -> Self {
        let mut c = HippoConfig::fetch();
        c.n_steps = 4096;
        c.goal_input = GoalInput::Relative;
        c
    }

    /// The preset of the bit-flip grid (see `docs/results-bit-flip.md` and `docs/experiments.md`,
    /// "Bit flipping"): HTRPO's batch and step sizes for bit flipping (512-step iterations, learning
    /// rate 1e-3, `gamma = 0.98`), a learning rate that **adapts to a KL of 0.02** per update
    /// ([`AdaptiveLr`]; from 1e-3 it falls to about 3e-4 at 50 bits, where 1e-3 takes steps of KL
    /// 0.2-1 and never learns, and stays near 1e-3 at 16), HER's `future` goals (`k = 4`), **no importance correction**
    /// (weight 1: truncated weights scale down exactly the relabelled samples whose action the
    /// policy does not yet take under `g'`, and learning stalls), **no input normalisation** (the
    /// 0/1 bits go in as they are: the running normaliser's -1/+1 inputs learn far worse), **an
    /// entropy bonus of 0.05** (`ent_coef`; without it the policy commits to wrong bits from random
    /// starts: 32 random-start bits end at 0.11-0.31 evaluation success in 300k steps at 128 x 128,
    /// 0.66-0.73 with it, and pass 0.9 on 3 of 3 seeds at 256 x 256), and 50 evaluation episodes
    /// every 4 iterations; the crate's defaults otherwise (see `docs/experiments.md`, "Bit
    /// flipping"). As JSON: `{"n_steps": 512, "learning_rate": 0.001, "gamma": 0.98, "adaptive_lr":
    /// {"target_kl": 0.02}, "normalize_inputs": false, "eval_episodes": 50, "eval_every": 4,
    /// "hindsight": {"strategy": {"Future": {"k": 4}}, "importance": "None"}, "ent_coef": 0.05,
    /// "goal_input": "Relative"}`.
    ///
    /// The networks are not part of a config: the `bit_flip` example and the bit-flip grid use 256 x
    /// 256 (with the goal as input, random starts needed the width; with the offset, 128 x 128
    /// passed 0.9 on 50 random-start bits in 10k steps too, on the one seed tried).
    ///
    /// **The offset as the goal input** (`goal_input`: [`GoalInput::Relative`]): `BitFlip`'s bits
    /// have period 2, so the networks get `g XOR s`, which is linear in what to flip. With it 50
    /// random-start bits pass 0.9 in about 8k steps, where with the goal as input they stayed below
    /// 0.6 after 500k (`docs/experiments.md`, "Bit flipping, twelfth").
    pub fn bit_flip() -> Self {
        HippoConfig {
            n_steps: 512,
            learning_rate: 1e-3,
            gamma: 0.98,
            adaptive_lr: Some(AdaptiveLr { target_kl: 0.02, ..AdaptiveLr::default() }),
            normalize_inputs: false,
            ent_coef: 0.05,
            goal_input: GoalInput::Relative,
            eval_episodes: 50,
            eval_every: 4,
            hindsight: HindsightConfig {
                strategy: GoalStrategy::Future { k: 4 },
                importance: ImportanceCorrection::None,
                ..HindsightConfig::default()
            },
            ..HippoConfig::default()
        }
    }

    /// Validates every field once.
    pub fn check(&self) -> Result<CheckedConfig, ConfigError> {
        at_least("n_steps", self.n_steps, 1)?;
        if self.total_timesteps == 0 {
            return Err(err("total_timesteps", "0 must be at least 1"));
        }
        in_range("gamma", self.gamma, 0.0, 1.0, false)?;
        in_range("gae_lambda", self.gae_lambda, 0.0, 1.0, false)?;
        positive("clip_range", self.clip_range)?;
        if self.clip_range >= 1.0 {
            return Err(err("clip_range", format!("{} must be below 1", self.clip_range)));
        }
        if let Some(c) = self.clip_range_vf {
            positive("clip_range_vf", c)?;
        }
        if !(self.ent_coef.is_finite() && self.ent_coef >= 0.0) {
            return Err(err("ent_coef", format!("{} must be a non-negative finite number", self.ent_coef)));
        }
        if !(self.anneal_ent_from.is_finite() && (0.0..1.0).contains(&self.anneal_ent_from)) {
            return Err(err("anneal_ent_from", format!("{} must be in [0, 1)", self.anneal_ent_from)));
        }
        if !(self.vf_coef.is_finite() && self.vf_coef >= 0.0) {
            return Err(err("vf_coef", format!("{} must be a non-negative finite number", self.vf_coef)));
        }
        at_least("n_epochs", self.n_epochs, 1)?;
        match self.minibatch {
            Minibatch::Size(n) => at_least("minibatch.Size", n, 1)?,
            Minibatch::Count(n) => at_least("minibatch.Count", n, 1)?,
        }
        positive("learning_rate", self.learning_rate)?;
        if let Some(a) = &self.adaptive_lr {
            positive("adaptive_lr.target_kl", a.target_kl)?;
            if !(a.factor.is_finite() && a.factor > 1.0) {
                return Err(err("adaptive_lr.factor", format!("{} must be a finite number above 1", a.factor)));
            }
            positive("adaptive_lr.min_lr", a.min_lr)?;
            let max = a.max_for(self.learning_rate);
            positive("adaptive_lr.max_lr", max)?;
            if !(a.min_lr <= self.learning_rate && self.learning_rate <= max) {
                return Err(err(
                    "adaptive_lr",
                    format!(
                        "learning_rate {} must lie within [min_lr, max_lr] = [{}, {max}]",
                        self.learning_rate, a.min_lr
                    ),
                ));
            }
        }
        if let Some(r) = &self.hindsight.rare_goals {
            positive("hindsight.rare_goals.cell", r.cell)?;
            if !(r.max_weight.is_finite() && r.max_weight >= 1.0) {
                return Err(err(
                    "hindsight.rare_goals.max_weight",
                    format!("{} must be finite and at least 1", r.max_weight),
                ));
            }
        }
        if let Some(b) = &self.travel_bonus {
            positive("travel_bonus.scale", b.scale)?;
            positive("travel_bonus.max_step", b.max_step)?;
            if let Some(f) = b.anneal_from
                && !(f.is_finite() && (0.0..1.0).contains(&f))
            {
                return Err(err("travel_bonus.anneal_from", format!("{f} must be in [0, 1)")));
            }
        }
        if let Some(c) = &self.correlated_noise
            && !(c.rho.is_finite() && (0.0..1.0).contains(&c.rho))
        {
            return Err(err("correlated_noise.rho", format!("{} must be in [0, 1)", c.rho)));
        }
        if let Some(dims) = self.correlated_noise.as_ref().and_then(|c| c.dims.as_ref()) {
            let mut sorted = dims.clone();
            sorted.sort_unstable();
            sorted.dedup();
            if dims.is_empty() || sorted.len() != dims.len() {
                return Err(err(
                    "correlated_noise.dims",
                    format!("{dims:?} must name at least one action dimension, none twice (null holds them all)"),
                ));
            }
        }
        if let PolicyStep::NaturalGradient(ng) = &self.policy_step {
            positive("policy_step.NaturalGradient.max_kl", ng.max_kl)?;
            at_least("policy_step.NaturalGradient.cg_iters", ng.cg_iters, 1)?;
            at_least("policy_step.NaturalGradient.backtracks", ng.backtracks, 1)?;
            if !(ng.damping.is_finite() && ng.damping >= 0.0) {
                return Err(err(
                    "policy_step.NaturalGradient.damping",
                    format!("{} must be a non-negative finite number", ng.damping),
                ));
            }
            in_range("policy_step.NaturalGradient.accept_ratio", ng.accept_ratio, 0.0, 1.0, false)?;
            if self.adaptive_lr.is_some() {
                return Err(err(
                    "adaptive_lr",
                    "adapts the clipped step's learning rate to its KL; with policy_step NaturalGradient the \
                     step's KL is max_kl: leave adaptive_lr out",
                ));
            }
        }
        positive("max_grad_norm", self.max_grad_norm)?;
        positive("input_clip", self.input_clip)?;
        at_least("eval_every", self.eval_every, 1)?;
        let h = &self.hindsight;
        match h.strategy {
            GoalStrategy::Segment { horizon } => at_least("hindsight.strategy.Segment.horizon", horizon, 1)?,
            GoalStrategy::Future { k } => at_least("hindsight.strategy.Future.k", k, 1)?,
            GoalStrategy::Spread { k, pool } => {
                at_least("hindsight.strategy.Spread.k", k, 1)?;
                at_least("hindsight.strategy.Spread.pool", pool, 1)?;
            }
            GoalStrategy::Shared { goals } => at_least("hindsight.strategy.Shared.goals", goals, 1)?,
            GoalStrategy::Final | GoalStrategy::Original | GoalStrategy::Closest => {}
        }
        if h.future_return != FutureReturn::OneStep && !matches!(h.strategy, GoalStrategy::Future { .. }) {
            return Err(err(
                "hindsight.future_return",
                format!(
                    "{:?} is the return of a one-step segment, which only Future goals make; {:?} goals' segments \
                     already run over several steps: leave it OneStep",
                    h.future_return, h.strategy
                ),
            ));
        }
        if h.future_return == FutureReturn::ToEnd && h.end_at_goal {
            return Err(err(
                "hindsight.future_return",
                "ToEnd runs each relabelled step's return past its goal to the end of the piece, and end_at_goal \
                 ends it at the goal: use ToArrival with end_at_goal, or set \"end_at_goal\": false"
                    .to_string(),
            ));
        }
        if h.future_return == FutureReturn::ToEnd && h.reward_form != RewardForm::Env {
            return Err(err(
                "hindsight.future_return",
                format!(
                    "ToEnd sums the env's own rewards, and reward_form is {:?}: leave reward_form Env",
                    h.reward_form
                ),
            ));
        }
        if let Some(tol) = h.end_at_rest {
            positive("hindsight.end_at_rest", tol)?;
            if !h.end_at_goal {
                return Err(err(
                    "hindsight.end_at_rest",
                    format!(
                        "{tol} says which arrivals end a relabelled trajectory, and without end_at_goal none does: set \
                         \"end_at_goal\": true, or leave end_at_rest out"
                    ),
                ));
            }
        }
        if let ImportanceCorrection::Truncated { max } = h.importance {
            positive("hindsight.importance.Truncated.max", max)?;
        }
        if let Some(b) = h.max_goal_log_ratio {
            positive("hindsight.max_goal_log_ratio", b)?;
        }
        let g = &self.guards;
        positive("guards.max_log_ratio", g.max_log_ratio)?;
        if let Some(c) = g.dual_clip
            && !(c.is_finite() && c > 1.0)
        {
            return Err(err("guards.dual_clip", format!("{c} must be a finite number above 1")));
        }
        if !(g.log_std_min.is_finite() && g.log_std_max.is_finite() && g.log_std_min < g.log_std_max) {
            return Err(err(
                "guards.log_std_min",
                format!("[{}, {}] must be a finite range with min < max", g.log_std_min, g.log_std_max),
            ));
        }
        if let Some(k) = g.target_kl {
            positive("guards.target_kl", k)?;
        }
        Ok(CheckedConfig(self.clone()))
    }

    /// Reads a JSON config (unknown fields are an error) and checks it.
    pub fn from_json(text: &str) -> Result<CheckedConfig, ConfigError> {
        let cfg: HippoConfig = serde_json::from_str(text).map_err(|e| err("<json>", e.to_string()))?;
        cfg.check()
    }
}
