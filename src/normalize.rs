//! Input normalisation shared by every model: running mean/std of observations and of goals.
//!
//! Goals are normalised with one set of statistics whether they are desired, achieved or
//! hindsight goals (they live in the same space). The statistics are frozen during an iteration's
//! recomputation and update, so that `log pi_old` and the trained policy see the same inputs.

use crate::checkpoint::{CheckpointError, Persist, Tensors};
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

/// Tensors `{prefix}enabled` (`U8 [1]`), `{prefix}obs.*` and `{prefix}goal.*` (see
/// [`RunningNorm`]).
impl Persist for InputNorm {
    fn save_state(&self, prefix: &str, out: &mut Tensors) {
        out.insert_u8(format!("{prefix}enabled"), &[1], &[self.enabled as u8]);
        self.obs.save_state(&format!("{prefix}obs."), out);
        self.goal.save_state(&format!("{prefix}goal."), out);
    }

    fn load_state(&mut self, prefix: &str, from: &Tensors) -> Result<(), CheckpointError> {
        let mut next = self.clone();
        next.enabled = from.u8(&format!("{prefix}enabled"), &[1])?[0] != 0;
        next.obs.load_state(&format!("{prefix}obs."), from)?;
        next.goal.load_state(&format!("{prefix}goal."), from)?;
        *self = next;
        Ok(())
    }
}
