//! # hippo-rl
//!
//! HIPPO — *Hindsight in Proximal Policy Optimization* — for goal-conditioned, on-policy
//! reinforcement learning: PPO that also learns from its trajectories relabelled with the goals
//! they actually achieved. See the README and `docs/algorithm.md`.
//!
//! Modules, in the order an iteration uses them:
//! - [`mod@env`]: the [`env::GoalEnv`] contract; [`envs`]: ready-made envs ([`envs::PointReach`]).
//! - [`policy`]: the [`policy::Policy`] / [`policy::ValueFn`] contract and its gradient protocol;
//!   [`nn`]: reference networks on faer.
//! - [`noise`]: exploration noise held over steps; [`relabel`]: hindsight goals and rewards; [`bonus`]: exploration bonuses on them; [`gae`]: advantages;
//!   [`importance`]: weights and the log-ratio guard; [`ppo`]: the losses and their gradients.
//! - [`config`]: the validated configuration; [`schedule`]: the learning rate's; [`trainer`]: collection, the iteration and the loop; [`stats`] and
//!   [`observe`]: what a run reports; [`memory`]: the process's resident set for them.
//! - [`checkpoint`]: the whole training state as a safetensors file, and resuming from it
//!   ([`trainer::Trainer::save_checkpoint`], [`trainer::Trainer::load_checkpoint`]); [`error`]:
//!   what can stop training.
#![warn(missing_docs)]

pub mod bonus;
pub mod checkpoint;
pub mod collective;
pub mod config;
pub mod env;
pub mod envs;
pub mod error;
pub mod gae;
pub mod importance;
pub mod memory;
pub mod natural;
pub mod nn;
pub mod noise;
pub mod normalize;
pub mod observe;
pub mod policy;
pub mod ppo;
pub mod relabel;
pub(crate) mod rollout;
pub mod schedule;
pub mod stats;
#[cfg(feature = "testing")]
pub mod testing;
pub mod trainer;

pub use config::{Algo, GoalInput, HippoConfig};
pub use env::{EpisodeStatus, GoalEnv};
pub use error::TrainError;
pub use policy::{Policy, ValueFn};
pub use trainer::Trainer;

/// The README's code examples, compiled as doctests.
#[doc = include_str!("../README.md")]
#[cfg(doctest)]
pub struct ReadmeDoctests;
