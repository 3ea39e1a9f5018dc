//! # hippo-rl
//!
//! HIPPO — *Hindsight in Proximal Policy Optimization* — for goal-conditioned, on-policy
//! reinforcement learning. See the README and `docs/algorithm.md`.
#![warn(missing_docs)]

pub mod env;
pub mod envs;
pub mod nn;
pub mod policy;
