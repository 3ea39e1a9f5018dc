//! What one training iteration reports.

use serde::{Deserialize, Serialize};

/// A struct of counters (every field a `usize`), with [`GuardCounts::add`] summing them field by
/// field: the fields are listed once, in the struct.
macro_rules! counters {
    ($(#[$meta:meta])* pub struct $name:ident { $($(#[$fmeta:meta])* pub $field:ident: usize,)* }) => {
        $(#[$meta])*
        pub struct $name {
            $($(#[$fmeta])* pub $field: usize,)*
        }

        impl $name {
            /// Adds `other`'s counts to these (a run's totals from its iterations').
            pub fn add(&mut self, other: &$name) {
                $(self.$field += other.$field;)*
            }
        }
    };
}

counters! {
/// How often each stability guard fired during one iteration.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[non_exhaustive]
pub struct GuardCounts {
    /// Relabelled samples dropped because a log-probability or log-ratio was non-finite.
    pub dropped_non_finite: usize,
    /// Relabelled samples dropped by `hindsight.max_goal_log_ratio`.
    pub dropped_log_ratio: usize,
    /// Relabelled samples dropped by `hindsight.drop_achieved_goals` (goal already achieved
    /// when the step began).
    #[serde(default)]
    pub dropped_achieved: usize,
    /// Relabelled samples left out by `hindsight.end_at_goal` (their relabelled trajectory had
    /// already reached its goal).
    #[serde(default)]
    pub dropped_after_goal: usize,
    /// Relabelled samples not made because their episode piece had reached its own goal
    /// (`hindsight.relabel_failed_only`).
    #[serde(default)]
    pub skipped_succeeded: usize,
    /// Relabelled samples the log-ratio guard would have dropped, kept for their positive
    /// advantage (`hindsight.guard_spares_positive`).
    #[serde(default)]
    pub spared_log_ratio: usize,
    /// Sample evaluations whose log-ratio was clamped (`guards.max_log_ratio`).
    pub log_ratio_clamped: usize,
    /// Sample evaluations bounded by dual-clip.
    pub dual_clipped: usize,
    /// Log-std values clamped back into range after an update.
    pub log_std_clamped: usize,
    /// Minibatch updates skipped because a loss or gradient was non-finite (weights untouched);
    /// with the natural-gradient policy step, also an iteration whose step the line search did
    /// not take (the policy left as it was).
    pub skipped_updates: usize,
    /// 1 if KL early stopping ended this iteration's epochs early.
    pub kl_early_stop: usize,
    /// Envs reset after a failed or non-finite step (`env_faults = Reset`).
    #[serde(default)]
    pub env_resets: usize,
}
}

/// Per-iteration statistics (Stable-Baselines3's names in comments).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[non_exhaustive]
pub struct IterationStats {
    /// 1-based iteration number.
    pub iteration: usize,
    /// Env steps so far (`time/total_timesteps`).
    pub timesteps: u64,
    /// Episodes finished so far.
    pub episodes: u64,
    /// Mean return of the episodes finished in this iteration, under their original goals
    /// (`rollout/ep_rew_mean`); NaN when none finished.
    pub mean_return: f64,
    /// Fraction of this iteration's finished episodes that ended in success (`rollout/success_rate`).
    pub success_rate: f64,
    /// Deterministic-evaluation success rate on fresh episodes (`eval/success_rate`); `None` when
    /// not evaluated this iteration.
    pub eval_success_rate: Option<f64>,
    /// Mean deterministic-evaluation return.
    pub eval_mean_return: Option<f64>,
    /// Mean distance, at the end of this iteration's finished episodes, between the achieved and
    /// the desired goal ([`goal_distance`]); NaN when none finished, and in stats recorded before
    /// it was kept. On a sparse task whose success rate stays near 0 it shows whether the object
    /// ends nearer its target as training goes.
    #[serde(default = "unknown")]
    pub final_distance: f64,
    /// Mean distance between the achieved goal at the reset and at the end of this iteration's
    /// finished episodes: how far the policy moves what the goal measures (the object, on the
    /// Fetch manipulation tasks). NaN when none finished, and in stats recorded before it was kept.
    #[serde(default = "unknown")]
    pub goal_travel: f64,
    /// [`IterationStats::final_distance`] of the deterministic evaluation's episodes.
    #[serde(default)]
    pub eval_final_distance: Option<f64>,
    /// [`IterationStats::goal_travel`] of the deterministic evaluation's episodes.
    #[serde(default)]
    pub eval_goal_travel: Option<f64>,
    /// Share of the deterministic evaluation's episodes that reached their goal at some step, held
    /// at the end or not ([`crate::trainer::Evaluation::reached_rate`]): `eval_success_rate` on
    /// episodes cut at their first success (HTRPO's measure). `None` in stats recorded before it
    /// was kept.
    #[serde(default)]
    pub eval_reached_rate: Option<f64>,
    /// Mean policy (clipped surrogate) loss (`train/policy_gradient_loss`).
    pub policy_loss: f64,
    /// Mean value loss (`train/value_loss`).
    pub value_loss: f64,
    /// Mean policy entropy (`train/entropy_loss` is its negative).
    pub entropy: f64,
    /// Mean approximate KL (`train/approx_kl`).
    pub approx_kl: f64,
    /// Fraction of samples with `|rho - 1| > eps` (`train/clip_fraction`).
    pub clip_fraction: f64,
    /// Explained variance of the critic on the batch (`train/explained_variance`).
    pub explained_variance: f64,
    /// Original samples in the batch.
    pub samples_original: usize,
    /// Relabelled samples kept in the batch (`samples_vicarious` before 0.2, still read).
    #[serde(alias = "samples_vicarious")]
    pub samples_relabelled: usize,
    /// Mean importance weight of the kept relabelled samples (`mean_vicarious_weight` before 0.2,
    /// still read).
    #[serde(alias = "mean_vicarious_weight")]
    pub mean_relabelled_weight: f64,
    /// The effective share of the kept relabelled samples under their importance weights,
    /// `(sum w)^2 / (n * sum w^2)`, in `(0, 1]`: 1 when every weight is equal, near `1/n` when one
    /// sample carries them all (per-decision products that have degenerated). NaN without
    /// relabelled samples or with weights that are all 0; NaN too in stats recorded before it was kept.
    #[serde(default = "unknown")]
    pub relabelled_weight_ess: f64,
    /// How hard the original samples push the policy's spread up: minus the gradient of the
    /// policy loss with respect to a common shift of every log-std, from those samples, averaged
    /// over the minibatch updates (negative: they push it down). Computed from log-probabilities
    /// and entropies as `2 * sum_i dL/dlogp_i * (logp_i + H_i)`, which is exact for a diagonal
    /// Gaussian policy (as the crate's `GaussianPolicy`); NaN for discrete action spaces.
    #[serde(default)]
    pub log_std_push_original: f64,
    /// The same for the relabelled samples (`log_std_push_vicarious` before 0.2, still read).
    #[serde(default, alias = "log_std_push_vicarious")]
    pub log_std_push_relabelled: f64,
    /// Epochs run (fewer than `n_epochs` after a KL early stop).
    pub epochs: usize,
    /// Learning rate used this iteration.
    pub learning_rate: f64,
    /// Entropy coefficient used this iteration (`ent_coef`, annealed with `anneal_ent`); NaN in
    /// stats recorded before it was kept.
    #[serde(default = "unknown")]
    pub ent_coef: f64,
    /// Guard counters.
    pub guards: GuardCounts,
    /// What each env fault reset this iteration (`env_faults = Reset`) was, with where.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub env_faults: Vec<String>,
    /// Seconds since training started.
    pub wall_s: f64,
    /// Seconds this iteration took.
    pub iteration_s: f64,
    /// Seconds of it spent collecting experience (policy inference and env steps).
    pub collect_s: f64,
    /// Seconds of it spent learning: relabelling, recomputation, GAE and the update epochs.
    pub learn_s: f64,
    /// Seconds of it spent in deterministic evaluation.
    pub eval_s: f64,
    /// Resident set size of the process at the end of the iteration, MiB (Linux; `None` elsewhere).
    pub rss_mib: Option<f64>,
    /// Env steps per second over the run so far (`time/fps`).
    pub env_steps_per_s: f64,
}

/// The serde default of a statistic that older records lack.
fn unknown() -> f64 {
    f64::NAN
}

/// The Euclidean distance between two goals of the same length (the Fetch tasks' success test
/// compares it with 0.05). The stats' distance columns use it for every env, whatever its own
/// success test.
pub fn goal_distance(a: &[f64], b: &[f64]) -> f64 {
    debug_assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt()
}

/// The effective share of `n` weighted samples from their weights' sum and sum of squares,
/// `(sum w)^2 / (n * sum w^2)` ([`IterationStats::relabelled_weight_ess`]); NaN for `n = 0` or a
/// zero sum of squares.
pub fn effective_share(n: usize, sum: f64, sum_sq: f64) -> f64 {
    if n == 0 || sum_sq <= 0.0 { f64::NAN } else { sum * sum / (n as f64 * sum_sq) }
}

#[cfg(test)]
mod tests {
    use super::{effective_share, goal_distance};

    #[test]
    fn the_goal_distance_is_euclidean() {
        assert_eq!(goal_distance(&[1.0, 2.0, 3.0], &[4.0, 6.0, 3.0]), 5.0);
        assert_eq!(goal_distance(&[0.5], &[0.5]), 0.0);
        assert_eq!(goal_distance(&[], &[]), 0.0);
        assert_eq!(goal_distance(&[1.0, -1.0], &[-2.0, 3.0]), goal_distance(&[-2.0, 3.0], &[1.0, -1.0]));
    }

    #[test]
    fn the_effective_share_is_one_for_equal_weights_and_one_over_n_for_a_single_one() {
        assert!((effective_share(4, 4.0 * 0.7, 4.0 * 0.49) - 1.0).abs() < 1e-12);
        // one weight of 3, three of 0: a quarter of the samples count
        assert!((effective_share(4, 3.0, 9.0) - 0.25).abs() < 1e-12);
        // weights 1 and 3: (4)^2 / (2 * 10)
        assert!((effective_share(2, 4.0, 10.0) - 0.8).abs() < 1e-12);
        assert!(effective_share(0, 0.0, 0.0).is_nan() && effective_share(3, 0.0, 0.0).is_nan());
    }
}
