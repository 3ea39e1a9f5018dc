//! Input normalisation shared by every model: running mean/std of observations and of goals.
//!
//! Goals are normalised with one set of statistics whether they are desired, achieved or
//! hindsight goals (they live in the same space). The statistics are frozen during an iteration's
//! recomputation and update, so that `log pi_old` and the trained policy see the same inputs.

use crate::nn::RunningNorm;

/// Running normalisers for observations and goals (or the identity when disabled).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct InputNorm {
    enabled: bool,
    obs: RunningNorm,
    goal: RunningNorm,
}

impl InputNorm {
    /// Normalisers for `obs_dim`-wide observations and `goal_dim`-wide goals, clipping at `clip`.
    pub fn new(obs_dim: usize, goal_dim: usize, clip: f64, enabled: bool) -> Self {
        let mut obs = RunningNorm::new(obs_dim);
        obs.clip = clip;
        let mut goal = RunningNorm::new(goal_dim);
        goal.clip = clip;
        InputNorm { enabled, obs, goal }
    }

    /// Whether normalisation is on.
    pub fn enabled(&self) -> bool {
        self.enabled
    }

    /// Folds a batch of observation rows and goal rows into the statistics.
    pub fn update(&mut self, obs_rows: &[f64], goal_rows: &[f64]) {
        if self.enabled {
            self.obs.update(obs_rows);
            self.goal.update(goal_rows);
        }
    }

    /// Normalises observation rows.
    pub fn normalize_obs(&self, x: &[f64], out: &mut [f64]) {
        if self.enabled { self.obs.normalize(x, out) } else { out.copy_from_slice(x) }
    }

    /// Normalises goal rows.
    pub fn normalize_goal(&self, x: &[f64], out: &mut [f64]) {
        if self.enabled { self.goal.normalize(x, out) } else { out.copy_from_slice(x) }
    }
}
