//! The MLP critic.

use super::{Adam, Mlp, Precision, Real, fill_inputs};
use crate::checkpoint::{CheckpointError, Persist, Tensors};
use crate::policy::{Inputs, ValueFn};
use rand::Rng;
use std::convert::Infallible;

/// `V(s, g)`: an [`Mlp`] `obs_dim + goal_dim -> hidden -> 1` (output gain 1.0) of the row
/// `[obs, goal]`, with its own [`Adam`] (eps 1e-5 unless [`ValueNet::with_adam_eps`]).
///
/// `T` is the network's precision (`f64` unless [`ValueNet::cast`]); values and their
/// derivatives cross the [`ValueFn`] trait as `f64`.
///
/// [`ValueFn::backward`] *overwrites* the kept gradient; [`ValueFn::apply_gradients`] and
/// [`ValueFn::discard_gradients`] clear it, and `apply_gradients` with no gradient kept does
/// nothing. After `apply_gradients` a new `forward_train` is needed before the next `backward`.
///
/// ```
/// use hippo_rl::nn::ValueNet;
/// use hippo_rl::policy::{Inputs, ValueFn};
/// use rand::SeedableRng;
/// let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(0);
/// let mut v = ValueNet::new(4, 2, &[64, 64], &mut rng);
/// let (obs, goals) = ([0.1; 8], [0.2; 4]);
/// let mut out = [0.0; 2];
/// v.value(Inputs::new(&obs, &goals, 4, 2), &mut out);
/// assert_eq!(out[0], out[1]);
/// ```
#[derive(Debug, Clone)]
pub struct ValueNet<T: Real = f64> {
    obs_dim: usize,
    goal_dim: usize,
    net: Mlp<T>,
    adam: Adam<T>,
    /// Rows of the last `forward_train`, while its activations are still valid.
    train_rows: Option<usize>,
    has_grad: bool,
}

impl ValueNet {
    /// A critic for `obs_dim`-wide observations and `goal_dim`-wide goals with hidden layers
    /// `hidden` (e.g. `&[64, 64]`), orthogonally initialised from `rng`, Adam eps 1e-5.
    #[track_caller]
    pub fn new(obs_dim: usize, goal_dim: usize, hidden: &[usize], rng: &mut dyn Rng) -> Self {
        let net = Mlp::new(obs_dim + goal_dim, hidden, 1, 1.0, rng);
        let adam = Adam::new(net.num_params());
        ValueNet { obs_dim, goal_dim, net, adam, train_rows: None, has_grad: false }
    }
}

impl<T: Real> ValueNet<T> {
    /// The same critic in precision `U` (weights and Adam moments rounded or widened), e.g.
    /// `ValueNet::new(..).cast::<f32>()`. Any kept gradient and training forward are dropped.
    pub fn cast<U: Real>(&self) -> ValueNet<U> {
        let mut net = self.net.cast::<U>();
        net.zero_grads();
        ValueNet {
            obs_dim: self.obs_dim,
            goal_dim: self.goal_dim,
            net,
            adam: self.adam.cast(),
            train_rows: None,
            has_grad: false,
        }
    }

    /// The precision the critic computes in.
    pub fn precision(&self) -> Precision {
        T::PRECISION
    }

    /// Uses `eps` in Adam's denominator (builder style; the default is 1e-5).
    pub fn with_adam_eps(mut self, eps: f64) -> Self {
        self.adam.eps = eps;
        self
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Goal width.
    pub fn goal_dim(&self) -> usize {
        self.goal_dim
    }

    /// The network.
    pub fn net(&self) -> &Mlp<T> {
        &self.net
    }

    /// The network, mutable.
    pub fn net_mut(&mut self) -> &mut Mlp<T> {
        &mut self.net
    }

    /// The optimiser (its state, e.g. for a checkpoint).
    pub fn adam(&self) -> &Adam<T> {
        &self.adam
    }

    /// The optimiser, mutable (e.g. to restore a checkpoint).
    pub fn adam_mut(&mut self) -> &mut Adam<T> {
        &mut self.adam
    }

    /// Number of parameters.
    pub fn num_params(&self) -> usize {
        self.net.num_params()
    }

    /// All parameters, flat ([`Mlp::params`]).
    pub fn params(&self) -> &[T] {
        self.net.params()
    }

    /// Overwrites all parameters from a flat vector.
    #[track_caller]
    pub fn set_params(&mut self, params: &[T]) {
        self.net.set_params(params);
    }

    /// The kept gradient, laid out as [`ValueNet::params`] (zeros when none is kept).
    pub fn grads(&self) -> &[T] {
        self.net.grads()
    }

    #[track_caller]
    fn run(&mut self, inputs: Inputs<'_>, out: &mut [f64], train: bool) {
        inputs.assert_widths(self.obs_dim, self.goal_dim, "critic");
        let n = inputs.len();
        assert_eq!(out.len(), n, "out must hold {n} values");
        if train {
            self.train_rows = None;
        }
        let v = self.net.forward_filled(n, train, |x| fill_inputs(inputs, x));
        for (i, o) in out.iter_mut().enumerate() {
            *o = v[(i, 0)].to_f64();
        }
        if train {
            self.train_rows = Some(n);
        }
    }
}

impl<T: Real> ValueFn for ValueNet<T> {
    type Error = Infallible;

    fn value(&mut self, inputs: Inputs<'_>, out: &mut [f64]) -> Result<(), Infallible> {
        self.run(inputs, out, false);
        Ok(())
    }

    fn forward_train(&mut self, inputs: Inputs<'_>, out: &mut [f64]) -> Result<(), Infallible> {
        self.run(inputs, out, true);
        Ok(())
    }

    /// Overwrites the kept gradient with that of `sum_i(dvalue_i * V_i)`.
    fn backward(&mut self, dvalue: &[f64]) -> Result<f64, Infallible> {
        let n = self.train_rows.expect("ValueNet::backward needs a forward_train since the last apply_gradients");
        assert_eq!(dvalue.len(), n, "dvalue must hold {n} values (the last forward_train)");
        self.net.backward_filled_replacing(|mut d| {
            for (i, &g) in dvalue.iter().enumerate() {
                d[(i, 0)] = T::from_f64(g);
            }
        });
        self.has_grad = true;
        Ok(self.net.grad_sq_norm())
    }

    fn apply_gradients(&mut self, scale: f64, lr: f64) -> Result<(), Infallible> {
        if !self.has_grad {
            return Ok(());
        }
        self.net.scaled_adam_step(&mut self.adam, scale, lr);
        self.discard_gradients();
        self.train_rows = None;
        Ok(())
    }

    fn discard_gradients(&mut self) {
        self.net.zero_grads();
        self.has_grad = false;
    }

    /// The network's [`Mlp::num_params`], in the layout of [`Mlp::params`].
    fn gradient_len(&self) -> Option<usize> {
        Some(self.net.num_params())
    }

    fn read_gradient(&self, out: &mut [f64]) -> Result<(), Infallible> {
        super::read_flat(&[self.net.grads()], out);
        Ok(())
    }

    fn write_gradient(&mut self, g: &[f64]) -> Result<(), Infallible> {
        super::write_flat(g, &mut [self.net.grads_mut()]);
        self.has_grad = true;
        Ok(())
    }
}

/// Tensors `{prefix}net.layers.{l}.weight` / `.bias` (see [`Mlp`]) and `{prefix}adam.*`.
impl<T: Real> Persist for ValueNet<T> {
    fn save_state(&self, prefix: &str, out: &mut Tensors) -> Result<(), CheckpointError> {
        self.net.save_state(&format!("{prefix}net."), out)?;
        self.adam.save_state(&format!("{prefix}adam."), out)?;
        Ok(())
    }

    fn load_state(&mut self, prefix: &str, from: &Tensors) -> Result<(), CheckpointError> {
        let mut next = self.clone();
        next.net.load_state(&format!("{prefix}net."), from)?;
        next.adam.load_state(&format!("{prefix}adam."), from)?;
        next.train_rows = None;
        next.has_grad = false;
        *self = next;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::ChaCha8Rng;

    #[test]
    fn value_equals_the_mlp_on_the_concatenated_row() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let mut v = ValueNet::new(2, 3, &[6, 6], &mut rng);
        let (obs, goals) = ([0.5, -0.5, 1.0, 2.0], [0.1, 0.2, 0.3, -0.1, -0.2, -0.3]);
        let mut out = [0.0; 2];
        v.value(Inputs::new(&obs, &goals, 2, 3), &mut out);
        let rows = [0.5, -0.5, 0.1, 0.2, 0.3, 1.0, 2.0, -0.1, -0.2, -0.3];
        let mut y = [0.0; 2];
        v.net_mut().forward_rows(&rows, &mut y);
        assert_eq!(out, y);
    }

    #[test]
    fn empty_batches_are_fine() {
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        let mut v = ValueNet::new(2, 1, &[4], &mut rng);
        let inputs = Inputs::new(&[], &[], 2, 1);
        v.value(inputs, &mut []);
        v.forward_train(inputs, &mut []);
        assert_eq!(v.backward(&[]).unwrap(), 0.0);
    }

    #[test]
    fn regression_steps_reduce_the_error() {
        let mut rng = ChaCha8Rng::seed_from_u64(22);
        let mut v = ValueNet::new(1, 1, &[16], &mut rng);
        let obs: Vec<f64> = (0..32).map(|i| i as f64 / 16.0 - 1.0).collect();
        let goals = vec![0.5; 32];
        let target: Vec<f64> = obs.iter().map(|x| 3.0 * x).collect();
        let inputs = Inputs::new(&obs, &goals, 1, 1);
        let mut out = vec![0.0; 32];
        let mse = |out: &[f64]| out.iter().zip(&target).map(|(o, t)| (o - t).powi(2)).sum::<f64>() / 32.0;
        v.value(inputs, &mut out);
        let start = mse(&out);
        for _ in 0..200 {
            v.forward_train(inputs, &mut out);
            let d: Vec<f64> = out.iter().zip(&target).map(|(o, t)| 2.0 * (o - t) / 32.0).collect();
            v.backward(&d).unwrap();
            v.apply_gradients(1.0, 1e-2);
        }
        v.value(inputs, &mut out);
        assert!(mse(&out) < 0.1 * start, "{} vs {start}", mse(&out));
    }
}
