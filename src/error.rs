//! The trainer's error type.

use crate::config::ConfigError;

/// Where in a run something went wrong.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub struct Location {
    /// Iteration (1-based) during which it happened.
    pub iteration: usize,
    /// Index of the env (actor) involved.
    pub env_index: usize,
    /// Step of the rollout (per actor).
    pub step: usize,
}

impl Location {
    /// The `env_index` of the evaluation env.
    pub const EVAL_ENV: usize = usize::MAX;

    /// Step `step` of env `env_index` in iteration `iteration` (1-based).
    pub fn new(iteration: usize, env_index: usize, step: usize) -> Self {
        Location { iteration, env_index, step }
    }
}

impl std::fmt::Display for Location {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.env_index == Location::EVAL_ENV {
            write!(f, "iteration {}, evaluation env, step {}", self.iteration, self.step)
        } else {
            write!(f, "iteration {}, env {}, step {}", self.iteration, self.env_index, self.step)
        }
    }
}

/// Which of the two models a [`TrainError::Model`] came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum ModelRole {
    /// The [`crate::policy::Policy`].
    Policy,
    /// The [`crate::policy::ValueFn`].
    Critic,
}

impl std::fmt::Display for ModelRole {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ModelRole::Policy => "policy",
            ModelRole::Critic => "critic",
        })
    }
}

/// Everything that can stop training.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrainError {
    /// The configuration is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The env returned an error.
    #[error(
        "env error at {at}: {source} (fix the env, or set `env_faults` to `Reset` to reset a failing env and go on)"
    )]
    Env {
        /// Where.
        at: Location,
        /// The env's own error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// The env gave a vector of the wrong length.
    #[error("env gave `{what}` of length {got} at {at}, but its spec says {expected}: fix the env or its spec")]
    EnvShape {
        /// Which vector.
        what: &'static str,
        /// Length from the spec.
        expected: usize,
        /// Length received.
        got: usize,
        /// Where.
        at: Location,
    },
    /// The env gave a NaN or infinity.
    #[error(
        "env gave a non-finite `{what}` at {at}: the env must return finite values (or set `env_faults` to `Reset` to reset it and go on)"
    )]
    EnvNonFinite {
        /// Which value.
        what: &'static str,
        /// Where.
        at: Location,
    },
    /// The model gave a NaN or infinity where it must not.
    #[error(
        "model gave a non-finite `{what}` in iteration {iteration}: check the policy/value implementation or lower the learning rate"
    )]
    ModelNonFinite {
        /// Which value.
        what: &'static str,
        /// Iteration.
        iteration: usize,
    },
    /// A model call returned the model's own error.
    ///
    /// The iteration it happened in is abandoned: its samples are dropped, and the models keep
    /// whatever updates that iteration had already applied (minibatch steps before the failing
    /// one). The trainer stays usable: the next [`crate::Trainer::train_iteration`] collects afresh
    /// from the actors' current states, so a caller may retry after a transient fault (or reload
    /// the last checkpoint for a run that must not contain the partial update).
    #[error("the {model} failed in `{call}` during iteration {iteration}: {source}")]
    Model {
        /// Which model.
        model: ModelRole,
        /// The trait method that failed, e.g. `"backward"`.
        call: &'static str,
        /// Iteration (1-based).
        iteration: usize,
        /// The model's own error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// The policy sampled a non-finite action or log-probability.
    #[error(
        "the policy sampled a non-finite action or log-probability at {at}: check the policy implementation, or lower the learning rate if its weights diverged"
    )]
    PolicyNonFinite {
        /// Where.
        at: Location,
    },
    /// A checkpoint could not be saved or loaded.
    #[error(transparent)]
    Checkpoint(#[from] crate::checkpoint::CheckpointError),
    /// Envs disagree on their spec or do not fit the models.
    #[error("setup: {0}")]
    Setup(String),
    /// A collective operation between the ranks of a data-parallel run failed (see
    /// [`crate::Trainer::with_collective`]).
    #[error("collective operation in iteration {iteration}: {source}")]
    Collective {
        /// Iteration (1-based; 0 before the first).
        iteration: usize,
        /// What went wrong.
        #[source]
        source: crate::collective::CollectiveError,
    },
    /// Writing an output failed.
    #[error("i/o on {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
}

impl TrainError {
    /// Whether this is a fault of an env's step that `env_faults = Reset` may recover from: the
    /// env's own error or a non-finite value (never a shape error, which is a bug).
    pub fn is_env_fault(&self) -> bool {
        matches!(self, TrainError::Env { .. } | TrainError::EnvNonFinite { .. })
    }

    /// Wraps a model's own error as [`TrainError::Model`].
    pub fn model(
        model: ModelRole,
        call: &'static str,
        iteration: usize,
        source: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        TrainError::Model { model, call, iteration, source: Box::new(source) }
    }
}
