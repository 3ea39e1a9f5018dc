//! The Adam optimiser over flat parameter storage.

use super::real::{AdamStep, Real, adam_update, cast_slice};
use crate::checkpoint::{CheckpointError, Persist, Tensors};
use serde::{Deserialize, Serialize};

/// Adam (Kingma & Ba, Algorithm 1, as `torch.optim.Adam`) over a flat parameter vector.
///
/// With `t` the step count, each step does
/// `m = b1*m + (1-b1)*g`, `v = b2*v + (1-b2)*g^2`,
/// `p -= lr * (m / (1-b1^t)) / (sqrt(v / (1-b2^t)) + eps)`.
/// The parameters may live in several slices (e.g. an MLP's weights and a log-std vector) that
/// together form one vector of [`Adam::len`] values: see [`Adam::step_parts`]. Gradient clipping is
/// the caller's business: scale the gradient before the step.
///
/// `T` is the type of the parameters and of the moments (`f64`, or `f32` for an `f32` network,
/// see [`Adam::cast`]); the hyper-parameters are `f64` either way.
///
/// ```
/// use hippo_rl::nn::Adam;
/// let mut adam = Adam::new(2);
/// let mut p = [1.0, 1.0];
/// adam.step(&mut p, &[0.5, -2.0], 0.1);
/// // The first step moves every parameter by about lr against the sign of its gradient.
/// assert!((p[0] - 0.9).abs() < 1e-3 && (p[1] - 1.1).abs() < 1e-3);
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(bound(serialize = "T: Serialize", deserialize = "T: Deserialize<'de>"))]
pub struct Adam<T: Real = f64> {
    /// Decay of the first-moment estimate (default 0.9).
    pub beta1: f64,
    /// Decay of the second-moment estimate (default 0.999).
    pub beta2: f64,
    /// Added to the denominator (default 1e-5, the PPO value; torch's default is 1e-8).
    pub eps: f64,
    t: u64,
    m: Vec<T>,
    v: Vec<T>,
}

impl Adam {
    /// The default `eps`: 1e-5, as baselines' PPO.
    pub const DEFAULT_EPS: f64 = 1e-5;

    /// An optimiser for `len` `f64` parameters with betas 0.9 / 0.999 and `eps` 1e-5.
    pub fn new(len: usize) -> Self {
        Self::zeroed(len)
    }
}

impl<T: Real> Adam<T> {
    /// An optimiser for `len` parameters of type `T`, betas 0.9 / 0.999, `eps` 1e-5.
    pub fn zeroed(len: usize) -> Self {
        let zero = T::from_f64(0.0);
        Adam { beta1: 0.9, beta2: 0.999, eps: Adam::DEFAULT_EPS, t: 0, m: vec![zero; len], v: vec![zero; len] }
    }

    /// The same optimiser state in precision `U` (the moments rounded or widened).
    pub fn cast<U: Real>(&self) -> Adam<U> {
        let (m, v) = (cast_slice(&self.m), cast_slice(&self.v));
        Adam { beta1: self.beta1, beta2: self.beta2, eps: self.eps, t: self.t, m, v }
    }

    /// The same with another `eps`.
    pub fn with_eps(mut self, eps: f64) -> Self {
        self.eps = eps;
        self
    }

    /// Number of parameters this optimiser updates.
    pub fn len(&self) -> usize {
        self.m.len()
    }

    /// Whether it updates no parameter at all.
    pub fn is_empty(&self) -> bool {
        self.m.is_empty()
    }

    /// Number of steps taken so far (the `t` of the bias correction).
    pub fn steps(&self) -> u64 {
        self.t
    }

    /// Forgets the moment estimates and the step count.
    pub fn reset(&mut self) {
        self.t = 0;
        self.m.fill(T::from_f64(0.0));
        self.v.fill(T::from_f64(0.0));
    }

    /// One step over a single flat parameter slice and its gradient (both [`Adam::len`] long).
    #[track_caller]
    pub fn step(&mut self, params: &mut [T], grads: &[T], lr: f64) {
        self.step_parts(&mut [(params, grads)], lr);
    }

    /// One step over a parameter vector stored in several `(params, grads)` slices, taken in order
    /// as consecutive pieces of the one vector; their lengths must add up to [`Adam::len`].
    #[track_caller]
    pub fn step_parts(&mut self, parts: &mut [(&mut [T], &[T])], lr: f64) {
        let total: usize = parts.iter().map(|(p, _)| p.len()).sum();
        assert_eq!(total, self.len(), "Adam was built for {} parameters, got {total}", self.len());
        self.t += 1;
        let t = i32::try_from(self.t).unwrap_or(i32::MAX);
        let bc1 = 1.0 - self.beta1.powi(t);
        let bc2_sqrt = (1.0 - self.beta2.powi(t)).sqrt();
        let c = AdamStep { b1: self.beta1, b2: self.beta2, eps: self.eps, step_size: lr / bc1, bc2_sqrt };
        let mut off = 0;
        for (p, g) in parts.iter_mut() {
            assert_eq!(p.len(), g.len(), "parameter and gradient slices differ in length");
            let m = &mut self.m[off..off + p.len()];
            let v = &mut self.v[off..off + p.len()];
            adam_update(p, g, m, v, c);
            off += p.len();
        }
    }
}

/// Tensors `{prefix}m` and `{prefix}v` (the moments, `[len]`, in the parameter order of the
/// model, `F64` or `F32` as `T`), `{prefix}step` (`U64 [1]`) and `{prefix}hyper` (`F64`,
/// `[beta1, beta2, eps]`).
impl<T: Real> Persist for Adam<T> {
    fn save_state(&self, prefix: &str, out: &mut Tensors) -> Result<(), CheckpointError> {
        T::insert_tensor(out, format!("{prefix}m"), &[self.m.len()], &self.m);
        T::insert_tensor(out, format!("{prefix}v"), &[self.v.len()], &self.v);
        out.insert_u64(format!("{prefix}step"), &[1], &[self.t]);
        out.insert_f64(format!("{prefix}hyper"), &[3], &[self.beta1, self.beta2, self.eps]);
        Ok(())
    }

    fn load_state(&mut self, prefix: &str, from: &Tensors) -> Result<(), CheckpointError> {
        let n = self.m.len();
        let m = T::read_tensor(from, &format!("{prefix}m"), &[n])?;
        let v = T::read_tensor(from, &format!("{prefix}v"), &[n])?;
        let t = from.scalar_u64(&format!("{prefix}step"))?;
        let h = from.f64(&format!("{prefix}hyper"), &[3])?;
        self.m.copy_from_slice(m);
        self.v.copy_from_slice(v);
        self.t = t;
        (self.beta1, self.beta2, self.eps) = (h[0], h[1], h[2]);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_step_moves_by_lr_against_the_gradient_sign() {
        let mut adam = Adam::new(4);
        let mut p = [0.0, 1.0, -1.0, 2.0];
        let g = [3.0, -0.2, 1e-1, -50.0];
        adam.step(&mut p, &g, 0.01);
        let expect = [-0.01, 1.01, -1.01, 2.01];
        for ((p, e), g) in p.iter().zip(expect).zip(g) {
            // |update| = lr * |g| / (|g| + eps): within lr*eps/|g| of lr.
            assert!((p - e).abs() <= 0.01 * 1e-5 / f64::abs(g) + 1e-15, "{p} vs {e}");
        }
        assert_eq!(adam.steps(), 1);
    }

    #[test]
    fn zero_gradient_on_first_step_moves_nothing() {
        let mut adam = Adam::new(3);
        let mut p = [0.5, -0.5, 2.0];
        adam.step(&mut p, &[0.0; 3], 1.0);
        assert_eq!(p, [0.5, -0.5, 2.0]);
    }

    #[test]
    fn parts_equal_one_flat_step() {
        let g = [0.3, -1.0, 2.0, 0.01, -0.7];
        let mut flat = Adam::new(5);
        let mut split = Adam::new(5);
        let mut p1 = [1.0, 2.0, 3.0, 4.0, 5.0];
        let mut p2 = p1;
        for _ in 0..3 {
            flat.step(&mut p1, &g, 0.1);
            let (a, b) = p2.split_at_mut(2);
            split.step_parts(&mut [(a, &g[..2]), (b, &g[2..])], 0.1);
        }
        assert_eq!(p1, p2);
        assert_eq!(flat, split);
    }

    #[test]
    fn minimises_a_quadratic() {
        let mut adam = Adam::new(2);
        let mut p = [3.0, -2.0];
        for _ in 0..2000 {
            let g = [2.0 * (p[0] - 1.0), 2.0 * (p[1] + 0.5)];
            adam.step(&mut p, &g, 0.01);
        }
        assert!((p[0] - 1.0).abs() < 1e-2 && (p[1] + 0.5).abs() < 1e-2, "{p:?}");
    }

    #[test]
    #[should_panic(expected = "Adam was built for 3 parameters")]
    fn wrong_length_panics() {
        Adam::new(3).step(&mut [0.0; 2], &[0.0; 2], 0.1);
    }
}
