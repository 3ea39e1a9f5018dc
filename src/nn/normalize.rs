//! Running mean / variance normalisation (baselines' `RunningMeanStd`).

use crate::checkpoint::{CheckpointError, Persist, Tensors};
use serde::{Deserialize, Serialize};

/// Running per-component mean and variance of `dim`-wide vectors, and the normalisation
/// `clamp((x - mean) / sqrt(var + 1e-8), -clip, clip)` that uses them.
///
/// Starts at `mean = 0`, `var = 1` with a pseudo-count of 1e-4 and merges each batch's moments with
/// the parallel formula of Chan et al., exactly as baselines' `RunningMeanStd`; the variance is the
/// population (biased) one.
///
/// ```
/// use hippo_rl::nn::RunningNorm;
/// let mut norm = RunningNorm::new(2);
/// norm.update(&[1.0, 10.0, 3.0, 30.0]); // two rows
/// let mut out = [0.0; 2];
/// norm.normalize(&[3.0, 30.0], &mut out);
/// assert!((out[0] - 1.0).abs() < 1e-3 && (out[1] - 1.0).abs() < 1e-3);
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunningNorm {
    mean: Vec<f64>,
    var: Vec<f64>,
    count: f64,
    /// Normalised values are clamped to `[-clip, clip]` (default 10).
    pub clip: f64,
}

impl RunningNorm {
    /// The initial pseudo-count (baselines' `epsilon`).
    pub const INITIAL_COUNT: f64 = 1e-4;
    /// Added to the variance before the square root.
    pub const VAR_EPS: f64 = 1e-8;
    /// The default clip.
    pub const DEFAULT_CLIP: f64 = 10.0;

    /// Statistics for `dim`-wide vectors: mean 0, variance 1, count 1e-4, clip 10.
    #[track_caller]
    pub fn new(dim: usize) -> Self {
        assert!(dim > 0, "RunningNorm needs a width of at least 1");
        RunningNorm { mean: vec![0.0; dim], var: vec![1.0; dim], count: Self::INITIAL_COUNT, clip: Self::DEFAULT_CLIP }
    }

    /// The same with another clip (builder style).
    pub fn with_clip(mut self, clip: f64) -> Self {
        self.clip = clip;
        self
    }

    /// Vector width.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Running mean per component.
    pub fn mean(&self) -> &[f64] {
        &self.mean
    }

    /// Running (population) variance per component.
    pub fn var(&self) -> &[f64] {
        &self.var
    }

    /// Number of vectors seen, plus the initial 1e-4.
    pub fn count(&self) -> f64 {
        self.count
    }

    /// Merges a batch of rows (row-major, `k * dim` values, any `k`, including 0).
    #[track_caller]
    pub fn update(&mut self, rows: &[f64]) {
        let d = self.dim();
        assert_eq!(rows.len() % d, 0, "rows length {} is not a multiple of {d}", rows.len());
        let (mean, var, k) = Self::batch_moments(rows, d);
        if k > 0.0 {
            self.update_from_moments(&mean, &var, k);
        }
    }

    /// The mean, population variance and number of the `d`-wide rows `rows` (zeros for none):
    /// what [`RunningNorm::update`] merges.
    pub(crate) fn batch_moments(rows: &[f64], d: usize) -> (Vec<f64>, Vec<f64>, f64) {
        let k = rows.len() / d;
        if k == 0 {
            return (vec![0.0; d], vec![0.0; d], 0.0);
        }
        let mut mean = vec![0.0; d];
        for row in rows.chunks_exact(d) {
            for (m, x) in mean.iter_mut().zip(row) {
                *m += x;
            }
        }
        mean.iter_mut().for_each(|m| *m /= k as f64);
        let mut var = vec![0.0; d];
        for row in rows.chunks_exact(d) {
            for ((v, x), m) in var.iter_mut().zip(row).zip(&mean) {
                *v += (x - m) * (x - m);
            }
        }
        var.iter_mut().for_each(|v| *v /= k as f64);
        (mean, var, k as f64)
    }

    /// Merges a batch given by its mean, population variance and size.
    #[track_caller]
    pub fn update_from_moments(&mut self, batch_mean: &[f64], batch_var: &[f64], batch_count: f64) {
        let d = self.dim();
        assert!(batch_mean.len() == d && batch_var.len() == d, "batch moments must have {d} components");
        let tot = self.count + batch_count;
        for j in 0..d {
            let delta = batch_mean[j] - self.mean[j];
            let m2 =
                self.var[j] * self.count + batch_var[j] * batch_count + delta * delta * self.count * batch_count / tot;
            self.mean[j] += delta * batch_count / tot;
            self.var[j] = m2 / tot;
        }
        self.count = tot;
    }

    /// Normalises rows (row-major, any number of `dim`-wide rows) of `x` into `out`.
    #[track_caller]
    pub fn normalize(&self, x: &[f64], out: &mut [f64]) {
        let d = self.dim();
        assert_eq!(x.len() % d, 0, "input length {} is not a multiple of {d}", x.len());
        assert_eq!(x.len(), out.len(), "input and output lengths differ");
        out.copy_from_slice(x);
        self.normalize_in_place(out);
    }

    /// Normalises rows in place.
    #[track_caller]
    pub fn normalize_in_place(&self, x: &mut [f64]) {
        let d = self.dim();
        assert_eq!(x.len() % d, 0, "input length {} is not a multiple of {d}", x.len());
        for row in x.chunks_exact_mut(d) {
            for (j, v) in row.iter_mut().enumerate() {
                *v = self.normalize_one(j, *v);
            }
        }
    }

    /// Normalises the value `v` of coordinate `j`.
    pub(crate) fn normalize_one(&self, j: usize, v: f64) -> f64 {
        ((v - self.mean[j]) / (self.var[j] + Self::VAR_EPS).sqrt()).clamp(-self.clip, self.clip)
    }

    /// Scales the difference `d` of two values of coordinate `j` as normalising each would (the
    /// means cancel), clipped like a normalised value.
    pub(crate) fn scale_one(&self, j: usize, d: f64) -> f64 {
        (d / (self.var[j] + Self::VAR_EPS).sqrt()).clamp(-self.clip, self.clip)
    }
}

/// Tensors `{prefix}mean`, `{prefix}var` (`[dim]`), `{prefix}count` and `{prefix}clip` (`[1]`).
/// Normalise as `clamp((x - mean) / sqrt(var + 1e-8), -clip, clip)`.
impl Persist for RunningNorm {
    fn save_state(&self, prefix: &str, out: &mut Tensors) -> Result<(), CheckpointError> {
        out.insert_f64(format!("{prefix}mean"), &[self.mean.len()], &self.mean);
        out.insert_f64(format!("{prefix}var"), &[self.var.len()], &self.var);
        out.insert_f64(format!("{prefix}count"), &[1], &[self.count]);
        out.insert_f64(format!("{prefix}clip"), &[1], &[self.clip]);
        Ok(())
    }

    fn load_state(&mut self, prefix: &str, from: &Tensors) -> Result<(), CheckpointError> {
        let d = self.mean.len();
        let mean = from.f64(&format!("{prefix}mean"), &[d])?;
        let var = from.f64(&format!("{prefix}var"), &[d])?;
        let count = from.f64(&format!("{prefix}count"), &[1])?[0];
        let clip = from.f64(&format!("{prefix}clip"), &[1])?[0];
        if var.iter().any(|v| !(v.is_finite() && *v >= 0.0))
            || mean.iter().any(|m| !m.is_finite())
            || !count.is_finite()
            || count <= 0.0
        {
            return Err(CheckpointError::Corrupt(format!(
                "normaliser `{prefix}` has a non-finite mean, a negative variance or a count that is not positive"
            )));
        }
        self.mean.copy_from_slice(mean);
        self.var.copy_from_slice(var);
        self.count = count;
        self.clip = clip;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data(k: usize, d: usize) -> Vec<f64> {
        (0..k * d).map(|i| (i as f64 * 0.731).sin() * (1.0 + (i % d) as f64) + (i % d) as f64).collect()
    }

    #[test]
    fn batches_give_the_moments_of_all_data_and_the_prior() {
        let (k, d) = (257, 3);
        let x = data(k, d);
        let mut norm = RunningNorm::new(d);
        for chunk in x.chunks(d * 40) {
            norm.update(chunk);
        }
        norm.update(&[]);
        let c0 = RunningNorm::INITIAL_COUNT;
        let tot = k as f64 + c0;
        for j in 0..d {
            let col: Vec<f64> = x.iter().skip(j).step_by(d).copied().collect();
            // The prior is a pseudo-sample of weight 1e-4 with mean 0 and variance 1.
            let mean = col.iter().sum::<f64>() / tot;
            let second = (c0 * 1.0 + col.iter().map(|v| v * v).sum::<f64>()) / tot;
            assert!((norm.mean()[j] - mean).abs() < 1e-12, "mean {j}");
            assert!((norm.var()[j] - (second - mean * mean)).abs() < 1e-10, "var {j}");
        }
        assert!((norm.count() - tot).abs() < 1e-9);
        // And agrees with the plain sample moments to within the prior's weight.
        let col0: Vec<f64> = x.iter().step_by(d).copied().collect();
        let m = col0.iter().sum::<f64>() / k as f64;
        assert!((norm.mean()[0] - m).abs() < 1e-5);
    }

    #[test]
    fn one_batch_equals_many() {
        let x = data(100, 2);
        let mut one = RunningNorm::new(2);
        one.update(&x);
        let mut many = RunningNorm::new(2);
        for row in x.chunks(2) {
            many.update(row);
        }
        for j in 0..2 {
            assert!((one.mean()[j] - many.mean()[j]).abs() < 1e-12);
            assert!((one.var()[j] - many.var()[j]).abs() < 1e-10);
        }
    }

    #[test]
    fn normalize_standardises_and_clips() {
        let mut norm = RunningNorm::new(2).with_clip(5.0);
        norm.update_from_moments(&[1.0, -2.0], &[4.0, 0.25], 1e6);
        let x = [3.0, -2.0, 1.0, 100.0];
        let mut out = [0.0; 4];
        norm.normalize(&x, &mut out);
        let expect = [1.0, 0.0, 0.0, 5.0];
        for (o, e) in out.iter().zip(expect) {
            assert!((o - e).abs() < 1e-5, "{o} vs {e}");
        }
        let mut y = x;
        norm.normalize_in_place(&mut y);
        for (a, b) in y.iter().zip(&out) {
            assert!((a - b).abs() < 1e-15);
        }
    }

    #[test]
    fn fresh_norm_is_nearly_identity_and_serde_round_trips() {
        let norm = RunningNorm::new(3);
        let mut out = [0.0; 3];
        norm.normalize(&[0.5, -20.0, 3.0], &mut out);
        assert!((out[0] - 0.5).abs() < 1e-7 && out[1] == -10.0 && (out[2] - 3.0).abs() < 1e-7);
        let mut trained = norm.clone();
        trained.update(&[1.0, 2.0, 3.0]);
        let json = serde_json::to_string(&trained).unwrap();
        let back: RunningNorm = serde_json::from_str(&json).unwrap();
        // serde_json (without its `float_roundtrip` feature) may lose the last bit of a float.
        assert_eq!((back.dim(), back.clip), (3, 10.0));
        let close = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-15 * x.abs().max(1.0));
        assert!(close(back.mean(), trained.mean()) && close(back.var(), trained.var()));
        assert!(close(&[back.count()], &[trained.count()]));
    }
}
