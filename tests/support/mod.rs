//! Helpers shared by the integration tests (`mod support;` in each): comparing runs, and the
//! learning tests' measures.

use hippo_rl::observe::{CSV_COLUMNS, CSV_WALL_CLOCK_COLUMNS};

#[allow(dead_code)] // used by the tests of data-parallel training only
pub mod data_parallel;
use std::path::Path;

/// A `metrics.csv` without its wall-clock columns: what two runs of the same seed must share.
#[allow(dead_code)] // used by the tests that compare runs only
pub fn arithmetic_columns(path: &Path) -> Vec<Vec<String>> {
    let keep: Vec<bool> = CSV_COLUMNS.iter().map(|c| !CSV_WALL_CLOCK_COLUMNS.contains(c)).collect();
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| l.split(',').zip(&keep).filter(|(_, k)| **k).map(|(c, _)| c.to_string()).collect())
        .collect()
}

/// Mean deterministic-evaluation success over the last three iterations of a learning test's run.
#[allow(dead_code)] // used by the learning tests only
pub fn final_eval(stats: &[hippo_rl::stats::IterationStats]) -> f64 {
    let last: Vec<f64> = stats.iter().rev().take(3).map(|s| s.eval_success_rate.unwrap()).collect();
    last.iter().sum::<f64>() / last.len() as f64
}

/// The env steps at which evaluation success first reached 0.9, if it did.
#[allow(dead_code)] // used by the learning tests only
pub fn first_eval_0_9(stats: &[hippo_rl::stats::IterationStats]) -> Option<u64> {
    stats.iter().find(|s| s.eval_success_rate.unwrap() >= 0.9).map(|s| s.timesteps)
}

/// `BitFlip` with its goal periods removed: its goal coordinates are treated as reals, so a
/// relative goal input is `g - s` in `{-1, 0, 1}` instead of `g XOR s`.
#[allow(dead_code)] // used by the goal-input tests only
#[derive(Clone)]
pub struct LineBits(pub hippo_rl::envs::BitFlip, pub hippo_rl::env::EnvSpec);

#[allow(dead_code)]
impl LineBits {
    pub fn new(n: usize) -> Self {
        use hippo_rl::env::GoalEnv;
        let inner = hippo_rl::envs::BitFlip::new(n).unwrap();
        let spec = inner.spec().clone().with_goal_periods(Vec::new());
        LineBits(inner, spec)
    }
}

impl hippo_rl::env::GoalEnv for LineBits {
    type Error = hippo_rl::envs::BitFlipError;
    fn spec(&self) -> &hippo_rl::env::EnvSpec {
        &self.1
    }
    fn reset(&mut self, rng: &mut dyn rand::Rng) -> Result<hippo_rl::env::GoalObs, Self::Error> {
        self.0.reset(rng)
    }
    fn step(&mut self, action: &[f64]) -> Result<hippo_rl::env::Step, Self::Error> {
        self.0.step(action)
    }
    fn reward(&self, achieved: &[f64], desired: &[f64]) -> f64 {
        self.0.reward(achieved, desired)
    }
    fn is_success(&self, achieved: &[f64], desired: &[f64]) -> bool {
        self.0.is_success(achieved, desired)
    }
}
