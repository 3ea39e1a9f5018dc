//! Input normalisation shared by every model: running mean/std of observations and of goals.
//!
//! Goals are normalised with one set of statistics whether they are desired, achieved or
//! hindsight goals (they live in the same space). The statistics are frozen during an iteration's
//! recomputation and update, so that `log pi_old` and the trained policy see the same inputs.

use crate::checkpoint::{CheckpointError, Persist, Tensors};
use crate::config::GoalInput;
use crate::env::periodic_offset;
use crate::nn::RunningNorm;

/// Running normalisers for observations and goals (or the identity when disabled), and what the
/// networks get in their input's goal slot ([`GoalInput`]).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct InputNorm {
    enabled: bool,
    obs: RunningNorm,
    goal: RunningNorm,
    #[serde(default)]
    goal_input: GoalInput,
    /// The env's goal periods ([`EnvSpec::goal_periods`](crate::env::EnvSpec::goal_periods)):
    /// empty, or one per goal coordinate.
    #[serde(default)]
    goal_periods: Vec<Option<f64>>,
}

impl InputNorm {
    /// Normalisers for `obs_dim`-wide observations and `goal_dim`-wide goals, clipping at `clip`.
    pub fn new(obs_dim: usize, goal_dim: usize, clip: f64, enabled: bool) -> Self {
        let mut obs = RunningNorm::new(obs_dim);
        obs.clip = clip;
        let mut goal = RunningNorm::new(goal_dim);
        goal.clip = clip;
        InputNorm { enabled, obs, goal, goal_input: GoalInput::Desired, goal_periods: Vec::new() }
    }

    /// Feeds the networks `goal_input` in the goal slot (builder style; the default is
    /// [`GoalInput::Desired`]).
    pub fn with_goal_input(mut self, goal_input: GoalInput) -> Self {
        self.goal_input = goal_input;
        self
    }

    /// Takes the [`GoalInput::Relative`] offset of periodic goal coordinates the short way round
    /// (builder style): `periods` is an env's
    /// [`EnvSpec::goal_periods`](crate::env::EnvSpec::goal_periods), empty or one per goal
    /// coordinate (checked by the trainer).
    pub fn with_goal_periods(mut self, periods: &[Option<f64>]) -> Self {
        self.goal_periods = periods.to_vec();
        self
    }

    /// The goal periods the offsets are taken with (empty: every coordinate real).
    pub fn goal_periods(&self) -> &[Option<f64>] {
        &self.goal_periods
    }

    /// What the networks get in the goal slot.
    pub fn goal_input(&self) -> GoalInput {
        self.goal_input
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

    /// Merges a batch of observations given by its moments (see
    /// [`RunningNorm::update_from_moments`]), when normalisation is on.
    pub(crate) fn merge_obs_moments(&mut self, mean: &[f64], var: &[f64], count: f64) {
        if self.enabled {
            self.obs.update_from_moments(mean, var, count);
        }
    }

    /// Merges a batch of goals given by its moments, when normalisation is on.
    pub(crate) fn merge_goal_moments(&mut self, mean: &[f64], var: &[f64], count: f64) {
        if self.enabled {
            self.goal.update_from_moments(mean, var, count);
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

    /// The networks' goal rows for the goals `goals` at steps whose achieved goals are
    /// `achieved` (rows of the same width): the normalised goals, or with
    /// [`GoalInput::Relative`] their offsets from the achieved goals (normalised alike, so the
    /// means cancel). A coordinate with a goal period `p` gets [`periodic_offset`]`(g - a, p)`
    /// instead (normalised: divided by the goals' std of that coordinate, and clipped). Allocates nothing.
    #[track_caller]
    pub fn goal_rows(&self, goals: &[f64], achieved: &[f64], out: &mut [f64]) {
        assert_eq!(goals.len(), achieved.len(), "goal and achieved-goal rows differ in length");
        self.normalize_goal(goals, out);
        if self.goal_input == GoalInput::Relative {
            let d = self.goal.dim();
            let rows = out.chunks_exact_mut(d).zip(goals.chunks_exact(d)).zip(achieved.chunks_exact(d));
            for ((row, g), a) in rows {
                for (j, (o, &x)) in row.iter_mut().zip(a).enumerate() {
                    match self.goal_periods.get(j).copied().flatten() {
                        None => *o -= if self.enabled { self.goal.normalize_one(j, x) } else { x },
                        Some(p) => {
                            let w = periodic_offset(g[j] - x, p);
                            *o = if self.enabled { self.goal.scale_one(j, w) } else { w };
                        }
                    }
                }
            }
        }
    }
}

/// Tensors `{prefix}enabled` and `{prefix}goal_input` (`U8 [1]`: 0 desired, 1 relative; absent
/// in older checkpoints, read as desired), `{prefix}obs.*` and `{prefix}goal.*` (see
/// [`RunningNorm`]).
impl Persist for InputNorm {
    fn save_state(&self, prefix: &str, out: &mut Tensors) -> Result<(), CheckpointError> {
        out.insert_u8(format!("{prefix}enabled"), &[1], &[self.enabled as u8]);
        out.insert_u8(format!("{prefix}goal_input"), &[1], &[(self.goal_input == GoalInput::Relative) as u8]);
        self.obs.save_state(&format!("{prefix}obs."), out)?;
        self.goal.save_state(&format!("{prefix}goal."), out)?;
        Ok(())
    }

    fn load_state(&mut self, prefix: &str, from: &Tensors) -> Result<(), CheckpointError> {
        let mut next = self.clone();
        next.enabled = from.u8(&format!("{prefix}enabled"), &[1])?[0] != 0;
        let key = format!("{prefix}goal_input");
        next.goal_input = match from.get(&key) {
            None => GoalInput::Desired,
            Some(_) => match from.u8(&key, &[1])?[0] {
                0 => GoalInput::Desired,
                1 => GoalInput::Relative,
                v => return Err(CheckpointError::Corrupt(format!("`{key}` is {v}, not 0 or 1"))),
            },
        };
        next.obs.load_state(&format!("{prefix}obs."), from)?;
        next.goal.load_state(&format!("{prefix}goal."), from)?;
        *self = next;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    const GOALS: [f64; 4] = [1.0, 0.0, 3.0, -2.0];
    const ACHIEVED: [f64; 4] = [0.5, 1.0, 3.0, 2.0];

    #[test]
    fn desired_goal_rows_are_the_normalised_goals() {
        for enabled in [false, true] {
            let mut norm = InputNorm::new(1, 2, 10.0, enabled);
            norm.update(&[0.0, 1.0, 2.0], &[0.0, 1.0, 4.0, -1.0, 2.0, 3.0]);
            let (mut a, mut b) = ([0.0; 4], [0.0; 4]);
            norm.goal_rows(&GOALS, &ACHIEVED, &mut a);
            norm.normalize_goal(&GOALS, &mut b);
            assert_eq!(a, b);
        }
    }

    #[test]
    fn relative_goal_rows_are_offsets_scaled_by_the_goal_statistics() {
        let raw = InputNorm::new(1, 2, 10.0, false).with_goal_input(GoalInput::Relative);
        let mut out = [0.0; 4];
        raw.goal_rows(&GOALS, &ACHIEVED, &mut out);
        assert_eq!(out, [0.5, -1.0, 0.0, -4.0]);

        let mut norm = InputNorm::new(1, 2, 10.0, true).with_goal_input(GoalInput::Relative);
        norm.update(&[0.0, 1.0, 2.0], &[0.0, 1.0, 4.0, -1.0, 2.0, 3.0]);
        norm.goal_rows(&GOALS, &ACHIEVED, &mut out);
        let (mut g, mut a) = ([0.0; 4], [0.0; 4]);
        norm.normalize_goal(&GOALS, &mut g);
        norm.normalize_goal(&ACHIEVED, &mut a);
        for j in 0..4 {
            assert_relative_eq!(out[j], g[j] - a[j], epsilon = 1e-12);
        }
        // the means cancel: what is left is the offset over the coordinate's std
        let inv_std = (g[0] - g[2]) / (GOALS[0] - GOALS[2]);
        assert_relative_eq!(out[0], (GOALS[0] - ACHIEVED[0]) * inv_std, epsilon = 1e-12);
    }

    #[test]
    fn periodic_coordinates_take_the_offset_the_short_way_round() {
        // coordinate 0 is real, coordinate 1 has period 4: offsets -1 and 1 (not -3)
        let (goals, achieved) = ([1.0, 0.0, 3.0, -1.0], [0.5, 1.0, 3.0, 2.0]);
        let periods = [None, Some(4.0)];
        let raw = InputNorm::new(1, 2, 10.0, false).with_goal_input(GoalInput::Relative).with_goal_periods(&periods);
        let mut out = [0.0; 4];
        raw.goal_rows(&goals, &achieved, &mut out);
        assert_eq!(out, [0.5, -1.0, 0.0, 1.0]);

        // normalised: the wrapped offset over the coordinate's std, the real one as before
        let mut plain = InputNorm::new(1, 2, 10.0, true).with_goal_input(GoalInput::Relative);
        plain.update(&[0.0, 1.0, 2.0], &[0.0, 1.0, 4.0, -1.0, 2.0, 3.0]);
        let wrapped = plain.clone().with_goal_periods(&periods);
        let (mut a, mut b) = ([0.0; 4], [0.0; 4]);
        plain.goal_rows(&goals, &achieved, &mut a);
        wrapped.goal_rows(&goals, &achieved, &mut b);
        assert_eq!((a[0], a[2]), (b[0], b[2]));
        assert_relative_eq!(b[1], a[1], epsilon = 1e-12); // -1 is its own short way round
        assert_relative_eq!(b[3], a[3] / -3.0, epsilon = 1e-12);

        // bits, period 2: the XOR of goal and state
        let bits =
            InputNorm::new(3, 3, 10.0, false).with_goal_input(GoalInput::Relative).with_goal_periods(&[Some(2.0); 3]);
        let mut x = [0.0; 3];
        bits.goal_rows(&[1.0, 0.0, 1.0], &[0.0, 1.0, 1.0], &mut x);
        assert_eq!(x, [1.0, 1.0, 0.0]);

        // the Desired input ignores the periods
        let desired = InputNorm::new(1, 2, 10.0, false).with_goal_periods(&periods);
        desired.goal_rows(&GOALS, &ACHIEVED, &mut out);
        assert_eq!(out, GOALS);
    }

    #[test]
    fn the_goal_input_is_saved_and_older_files_read_as_desired() {
        let mut norm = InputNorm::new(2, 2, 10.0, true).with_goal_input(GoalInput::Relative);
        norm.update(&[1.0, 2.0], &[3.0, 4.0]);
        let mut t = Tensors::new();
        norm.save_state("n.", &mut t).unwrap();
        let mut back = InputNorm::new(2, 2, 10.0, false);
        back.load_state("n.", &t).unwrap();
        assert_eq!(back.goal_input(), GoalInput::Relative);
        assert!(back.enabled());

        // a file from before the choice existed has no `goal_input` tensor
        let mut old = Tensors::new();
        for name in t.names().filter(|n| *n != "n.goal_input") {
            old.insert(name, t.shape(name).unwrap(), t.get(name).unwrap().data.clone());
        }
        let mut back = InputNorm::new(2, 2, 10.0, false).with_goal_input(GoalInput::Relative);
        back.load_state("n.", &old).unwrap();
        assert_eq!(back.goal_input(), GoalInput::Desired);
    }
}
