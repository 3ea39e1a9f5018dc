//! The diagonal Gaussian policy, with a state-independent log-std (the default) or one that the
//! network outputs per state.

use super::{Adam, Mlp, Precision, Real, fill_inputs};
use crate::checkpoint::{CheckpointError, Persist, Tensors};
use crate::policy::{Inputs, Policy};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use std::convert::Infallible;
use std::f64::consts::PI;

/// `pi(a | s, g) = N(mu(s, g), diag(exp(log_std))^2)`: the mean is an [`Mlp`]
/// (`obs_dim + goal_dim -> hidden -> action_dim`, output gain 0.01) of the row `[obs, goal]`; the
/// log-std is a parameter vector shared by all states (initially 0, see
/// [`GaussianPolicy::with_log_std_init`]).
///
/// - `log pi(a) = -0.5 * sum(((a - mu) / sigma)^2) - sum(log_std) - 0.5 * d * ln(2 pi)`
/// - `H = sum(log_std) + 0.5 * d * (1 + ln(2 pi))`
///
/// One [`Adam`] (eps 1e-5 unless [`GaussianPolicy::with_adam_eps`]) updates all parameters: the
/// MLP's, then `log_std`, which is also the order of [`GaussianPolicy::params`].
///
/// `T` is the precision of the parameters (`f64` unless [`GaussianPolicy::cast`]); the
/// log-probabilities, entropies and their derivatives are computed in `f64` from the network's
/// outputs.
///
/// With [`GaussianPolicy::with_state_dependent_std`] the network has `2 * action_dim` outputs
/// instead: the mean, then `log sigma(s, g)`, clamped into the bounds of the last
/// [`Policy::bound_log_std`] call (initially `[-5, 2]`, the default guards) with no gradient
/// where it was clamped. There is no separate `log_std` vector then.
///
/// [`Policy::backward`] *overwrites* the kept gradient (it is not summed over minibatches);
/// [`Policy::apply_gradients`] and [`Policy::discard_gradients`] clear it, and `apply_gradients`
/// with no gradient kept does nothing. After `apply_gradients` the training forward is stale and a
/// new `forward_train` is needed before the next `backward`.
///
/// ```
/// use hippo_rl::nn::GaussianPolicy;
/// use hippo_rl::policy::{Inputs, Policy};
/// use rand::SeedableRng;
/// let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(0);
/// let mut pi = GaussianPolicy::new(4, 2, 3, &[64, 64], &mut rng).with_log_std_init(-0.5);
/// let (obs, goals) = ([0.1; 8], [0.2; 4]); // two rows
/// let inputs = Inputs::new(&obs, &goals, 4, 2);
/// let (mut a, mut logp) = ([0.0; 6], [0.0; 2]);
/// pi.sample(inputs, &mut rng, &mut a, &mut logp);
/// let (mut lp, mut h) = ([0.0; 2], [0.0; 2]);
/// pi.log_prob(inputs, &a, &mut lp, &mut h).unwrap();
/// assert!((lp[0] - logp[0]).abs() < 1e-12);
/// ```
#[derive(Debug, Clone)]
pub struct GaussianPolicy<T: Real = f64> {
    obs_dim: usize,
    goal_dim: usize,
    action_dim: usize,
    mean: Mlp<T>,
    log_std: Vec<T>,
    log_std_grad: Vec<T>,
    adam: Adam<T>,
    /// `(a - mu) / sigma` of the last `forward_train`, row-major `n x action_dim`.
    z: Vec<f64>,
    /// Rows of the last `forward_train`, while its activations are still valid.
    train_rows: Option<usize>,
    has_grad: bool,
    /// Whether the network outputs the log-std (the last `action_dim` outputs).
    state_std: bool,
    /// State-dependent mode: the clamp bounds of the network's log-std outputs.
    std_bounds: (f64, f64),
    /// State-dependent mode: the clamped log-std of the last `forward_train`, `n x action_dim`.
    train_log_std: Vec<f64>,
    /// State-dependent mode: where that output was outside the bounds (no gradient there).
    train_clamped: Vec<bool>,
    /// State-dependent mode: outputs clamped by training forwards since the last `bound_log_std`.
    clamped_outputs: usize,
}

impl GaussianPolicy {
    /// A policy for `obs_dim`-wide observations and `goal_dim`-wide goals with hidden layers
    /// `hidden` (e.g. `&[64, 64]`), orthogonally initialised from `rng`, log-std 0 and Adam eps
    /// 1e-5.
    #[track_caller]
    pub fn new(obs_dim: usize, goal_dim: usize, action_dim: usize, hidden: &[usize], rng: &mut dyn Rng) -> Self {
        let mean = Mlp::new(obs_dim + goal_dim, hidden, action_dim, 0.01, rng);
        let adam = Adam::new(mean.num_params() + action_dim);
        GaussianPolicy {
            obs_dim,
            goal_dim,
            action_dim,
            mean,
            log_std: vec![0.0; action_dim],
            log_std_grad: vec![0.0; action_dim],
            adam,
            z: Vec::new(),
            train_rows: None,
            has_grad: false,
            state_std: false,
            std_bounds: (-5.0, 2.0),
            train_log_std: Vec::new(),
            train_clamped: Vec::new(),
            clamped_outputs: 0,
        }
    }
}

impl<T: Real> GaussianPolicy<T> {
    /// The same policy in precision `U` (weights, log-std and Adam moments rounded or widened),
    /// e.g. `GaussianPolicy::new(..).cast::<f32>()`. Any kept gradient and training forward are
    /// dropped.
    pub fn cast<U: Real>(&self) -> GaussianPolicy<U> {
        let mut mean = self.mean.cast::<U>();
        mean.zero_grads();
        GaussianPolicy {
            obs_dim: self.obs_dim,
            goal_dim: self.goal_dim,
            action_dim: self.action_dim,
            mean,
            log_std: super::real::cast_slice(&self.log_std),
            log_std_grad: vec![U::from_f64(0.0); self.log_std_grad.len()],
            adam: self.adam.cast(),
            z: Vec::new(),
            train_rows: None,
            has_grad: false,
            state_std: self.state_std,
            std_bounds: self.std_bounds,
            train_log_std: Vec::new(),
            train_clamped: Vec::new(),
            clamped_outputs: 0,
        }
    }

    /// The precision the policy computes in.
    pub fn precision(&self) -> Precision {
        T::PRECISION
    }

    /// Sets every log-std to `log_std` (builder style; the default is 0). With a state-dependent
    /// log-std this sets the bias of the log-std outputs, so that every state starts there.
    pub fn with_log_std_init(self, log_std: f64) -> Self {
        let every = vec![log_std; self.action_dim];
        self.with_log_std_inits(&every)
    }

    /// Sets each action dimension's log-std apart (builder style): `log_std[i]` for dimension `i`,
    /// e.g. a smaller start for a gripper command than for the arm's motion. With a
    /// state-dependent log-std this sets the biases of the log-std outputs.
    ///
    /// # Panics
    /// If `log_std` does not hold `action_dim` values.
    #[track_caller]
    pub fn with_log_std_inits(mut self, log_std: &[f64]) -> Self {
        assert_eq!(log_std.len(), self.action_dim, "one initial log-std per action dimension");
        let values = log_std.iter().map(|&v| T::from_f64(v));
        if self.state_std {
            let n = self.mean.num_params();
            self.mean.params_mut()[n - self.action_dim..].iter_mut().zip(values).for_each(|(p, v)| *p = v);
        } else {
            self.log_std.iter_mut().zip(values).for_each(|(p, v)| *p = v);
        }
        self
    }

    /// Sets the bias of each mean output (builder style): the initial mean of dimension `i` is
    /// `mean[i]` plus the output layer's small start (gain 0.01), e.g. a gripper command that
    /// starts closing. The log-std is unchanged.
    ///
    /// # Panics
    /// If `mean` does not hold `action_dim` values.
    #[track_caller]
    pub fn with_mean_init(mut self, mean: &[f64]) -> Self {
        assert_eq!(mean.len(), self.action_dim, "one initial mean per action dimension");
        let outputs = if self.state_std { 2 * self.action_dim } else { self.action_dim };
        let n = self.mean.num_params();
        let biases = &mut self.mean.params_mut()[n - outputs..n - outputs + self.action_dim];
        biases.iter_mut().zip(mean).for_each(|(b, &m)| *b = T::from_f64(m));
        self
    }

    /// Makes the log-std a function of the state and goal (builder style): the network gains
    /// `action_dim` outputs, `log sigma(s, g)`, with zero weights and the current log-std as their
    /// bias, so the policy is unchanged until it learns. Call it before [`Policy::sample`]; it
    /// resets the optimiser's state. Doing it twice changes nothing.
    pub fn with_state_dependent_std(mut self) -> Self {
        if self.state_std {
            return self;
        }
        let d = self.action_dim;
        let sizes = self.mean.layer_sizes().to_vec();
        let (input, hidden, out) = (sizes[0], &sizes[1..sizes.len() - 1], sizes[sizes.len() - 1]);
        let fan_in = sizes[sizes.len() - 2];
        // Every weight is overwritten below; the generator only fills the new net's shape.
        let mut shape_rng = <rand::rngs::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
        let mut wide = Mlp::new(input, hidden, out + d, 0.01, &mut shape_rng).cast::<T>();
        let old = self.mean.params();
        let last_w = old.len() - out * fan_in - out;
        let mut p = Vec::with_capacity(wide.num_params());
        p.extend_from_slice(&old[..last_w + out * fan_in]);
        p.extend(std::iter::repeat_n(T::from_f64(0.0), d * fan_in));
        p.extend_from_slice(&old[last_w + out * fan_in..]);
        p.extend_from_slice(&self.log_std);
        wide.set_params(&p);
        self.mean = wide;
        self.log_std.clear();
        self.log_std_grad.clear();
        let eps = self.adam.eps;
        self.adam = Adam::zeroed(self.mean.num_params());
        self.adam.eps = eps;
        self.state_std = true;
        self
    }

    /// Whether the log-std is a function of the state (see
    /// [`GaussianPolicy::with_state_dependent_std`]).
    pub fn state_dependent_std(&self) -> bool {
        self.state_std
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

    /// The state-independent log standard deviations, one per action dimension (empty with a
    /// state-dependent log-std).
    pub fn log_std(&self) -> &[T] {
        &self.log_std
    }

    /// Overwrites the log standard deviations (`action_dim` values; none with a state-dependent
    /// log-std).
    #[track_caller]
    pub fn set_log_std(&mut self, log_std: &[T]) {
        self.log_std.copy_from_slice(log_std);
    }

    /// The mean network.
    pub fn mean_net(&self) -> &Mlp<T> {
        &self.mean
    }

    /// The mean network, mutable.
    pub fn mean_net_mut(&mut self) -> &mut Mlp<T> {
        &mut self.mean
    }

    /// The optimiser (its state, e.g. for a checkpoint).
    pub fn adam(&self) -> &Adam<T> {
        &self.adam
    }

    /// The optimiser, mutable (e.g. to restore a checkpoint).
    pub fn adam_mut(&mut self) -> &mut Adam<T> {
        &mut self.adam
    }

    /// Total number of parameters: the MLP's plus `action_dim` log-stds (none with a
    /// state-dependent log-std).
    pub fn num_params(&self) -> usize {
        self.mean.num_params() + self.log_std.len()
    }

    /// All parameters as one vector: [`Mlp::params`] of the mean network, then `log_std`.
    pub fn params(&self) -> Vec<T> {
        let mut p = Vec::with_capacity(self.num_params());
        p.extend_from_slice(self.mean.params());
        p.extend_from_slice(&self.log_std);
        p
    }

    /// Overwrites all parameters from a vector laid out as [`GaussianPolicy::params`].
    #[track_caller]
    pub fn set_params(&mut self, params: &[T]) {
        assert_eq!(params.len(), self.num_params(), "expected {} parameters", self.num_params());
        let (m, s) = params.split_at(self.mean.num_params());
        self.mean.set_params(m);
        self.log_std.copy_from_slice(s);
    }

    /// The kept gradient, laid out as [`GaussianPolicy::params`] (zeros when none is kept).
    pub fn grads(&self) -> Vec<T> {
        let mut g = Vec::with_capacity(self.num_params());
        g.extend_from_slice(self.mean.grads());
        g.extend_from_slice(&self.log_std_grad);
        g
    }

    #[track_caller]
    fn check(&self, inputs: &Inputs<'_>) {
        inputs.assert_widths(self.obs_dim, self.goal_dim, "policy");
    }

    fn log_norm(&self) -> f64 {
        0.5 * self.action_dim as f64 * (2.0 * PI).ln()
    }

    /// `log_prob` and entropy through either pass; for training also keeps `z = (a - mu) / sigma`
    /// (and, with a state-dependent log-std, the clamped log-std of every row).
    #[track_caller]
    fn evaluate(&mut self, inputs: Inputs<'_>, actions: &[f64], logp: &mut [f64], entropy: &mut [f64], train: bool) {
        self.check(&inputs);
        let (n, d) = (inputs.len(), self.action_dim);
        assert_eq!(actions.len(), n * d, "actions must hold {n} rows of {d}");
        assert_eq!(logp.len(), n, "logp must hold {n} values");
        assert_eq!(entropy.len(), n, "entropy must hold {n} values");
        let (log_norm, h_const) = (self.log_norm(), 0.5 * d as f64 * (1.0 + (2.0 * PI).ln()));
        if train {
            self.z.resize(n * d, 0.0);
            if self.state_std {
                self.train_log_std.resize(n * d, 0.0);
                self.train_clamped.resize(n * d, false);
            }
            self.train_rows = None;
        }
        // Field by field, so that the mean network can be borrowed mutably beside it.
        let std = StdSource { state: self.state_std, params: &self.log_std, bounds: self.std_bounds, d };
        let mu = self.mean.forward_filled(n, train, |x| fill_inputs(inputs, x));
        for i in 0..n {
            let (mut sq, mut sum_ls) = (0.0, 0.0);
            for j in 0..d {
                let (ls, clamped) = std.get(mu, i, j);
                let z = (actions[i * d + j] - mu[(i, j)].to_f64()) * (-ls).exp();
                if train {
                    self.z[i * d + j] = z;
                    if std.state {
                        self.train_log_std[i * d + j] = ls;
                        self.train_clamped[i * d + j] = clamped;
                        self.clamped_outputs += usize::from(clamped);
                    }
                }
                sq += z * z;
                sum_ls += ls;
            }
            logp[i] = -0.5 * sq - sum_ls - log_norm;
            entropy[i] = sum_ls + h_const;
        }
        if train {
            self.train_rows = Some(n);
        }
    }
}

/// Where a row's log-std comes from: the parameter vector, or the network's last `d` outputs,
/// clamped into the bounds.
struct StdSource<'a, T: Real> {
    state: bool,
    params: &'a [T],
    bounds: (f64, f64),
    d: usize,
}

impl<T: Real> StdSource<'_, T> {
    /// `(log sigma_ij, whether it was clamped)`.
    fn get(&self, out: faer::MatRef<'_, T>, i: usize, j: usize) -> (f64, bool) {
        if self.state {
            let raw = out[(i, self.d + j)].to_f64();
            let c = raw.clamp(self.bounds.0, self.bounds.1);
            (c, c != raw)
        } else {
            (self.params[j].to_f64(), false)
        }
    }
}

impl<T: Real> GaussianPolicy<T> {
    /// `mu + sigma * eps` for every row, with `eps(k)` the standard-normal draw of action value
    /// `k` (row-major, asked for in that order), and each row's log-probability.
    fn sample_rows(
        &mut self,
        inputs: Inputs<'_>,
        mut eps: impl FnMut(usize) -> f64,
        actions: &mut [f64],
        logp: &mut [f64],
    ) {
        self.check(&inputs);
        let (n, d) = (inputs.len(), self.action_dim);
        assert_eq!(actions.len(), n * d, "actions must hold {n} rows of {d}");
        assert_eq!(logp.len(), n, "logp must hold {n} values");
        let log_norm = self.log_norm();
        let std = StdSource { state: self.state_std, params: &self.log_std, bounds: self.std_bounds, d };
        let mu = self.mean.forward_filled(n, false, |x| fill_inputs(inputs, x));
        for i in 0..n {
            let (mut sq, mut sum_ls) = (0.0, 0.0);
            for j in 0..d {
                let e = eps(i * d + j);
                let (ls, _) = std.get(mu, i, j);
                actions[i * d + j] = mu[(i, j)].to_f64() + ls.exp() * e;
                sq += e * e;
                sum_ls += ls;
            }
            logp[i] = -0.5 * sq - sum_ls - log_norm;
        }
    }
}

impl<T: Real> Policy for GaussianPolicy<T> {
    type Error = Infallible;

    fn action_dim(&self) -> usize {
        self.action_dim
    }

    fn sample(
        &mut self,
        inputs: Inputs<'_>,
        rng: &mut dyn Rng,
        actions: &mut [f64],
        logp: &mut [f64],
    ) -> Result<(), Infallible> {
        self.sample_rows(inputs, |_| StandardNormal.sample(&mut *rng), actions, logp);
        Ok(())
    }

    fn takes_noise(&self) -> bool {
        true
    }

    fn sample_with_noise(
        &mut self,
        inputs: Inputs<'_>,
        noise: &[f64],
        actions: &mut [f64],
        logp: &mut [f64],
    ) -> Result<(), Infallible> {
        let m = inputs.len() * self.action_dim;
        assert_eq!(noise.len(), m, "noise must hold {m} values, one per action value");
        self.sample_rows(inputs, |k| noise[k], actions, logp);
        Ok(())
    }

    fn mode(&mut self, inputs: Inputs<'_>, actions: &mut [f64]) -> Result<(), Infallible> {
        self.check(&inputs);
        let (n, d) = (inputs.len(), self.action_dim);
        assert_eq!(actions.len(), n * d, "actions must hold {n} rows of {d}");
        let mu = self.mean.forward_filled(n, false, |x| fill_inputs(inputs, x));
        for i in 0..n {
            for j in 0..d {
                actions[i * d + j] = mu[(i, j)].to_f64();
            }
        }
        Ok(())
    }

    fn log_prob(
        &mut self,
        inputs: Inputs<'_>,
        actions: &[f64],
        logp: &mut [f64],
        entropy: &mut [f64],
    ) -> Result<(), Infallible> {
        self.evaluate(inputs, actions, logp, entropy, false);
        Ok(())
    }

    fn forward_train(
        &mut self,
        inputs: Inputs<'_>,
        actions: &[f64],
        logp: &mut [f64],
        entropy: &mut [f64],
    ) -> Result<(), Infallible> {
        self.evaluate(inputs, actions, logp, entropy, true);
        Ok(())
    }

    /// Overwrites the kept gradient with that of `sum_i(dlogp_i * logp_i + dentropy_i * H_i)`.
    fn backward(&mut self, dlogp: &[f64], dentropy: &[f64]) -> Result<f64, Infallible> {
        let n = self.train_rows.expect("GaussianPolicy::backward needs a forward_train since the last apply_gradients");
        let d = self.action_dim;
        assert_eq!(dlogp.len(), n, "dlogp must hold {n} values (the last forward_train)");
        assert_eq!(dentropy.len(), n, "dentropy must hold {n} values (the last forward_train)");
        // d logp / d mu_j = z_j / sigma_j; d logp / d log_std_j = z_j^2 - 1; dH / d log_std_j = 1.
        if !self.state_std {
            // per dimension, summed in f64 over the rows, then stored in the network's precision
            let dent: f64 = dentropy.iter().sum();
            for (j, g) in self.log_std_grad.iter_mut().enumerate() {
                let mut sum = dent;
                for (zi, &c) in self.z.chunks_exact(d).zip(dlogp) {
                    sum += c * (zi[j] * zi[j] - 1.0);
                }
                *g = T::from_f64(sum);
            }
        }
        let (z, log_std, row_ls, clamped, state) =
            (&self.z, &self.log_std, &self.train_log_std, &self.train_clamped, self.state_std);
        self.mean.backward_filled_replacing(|mut dmu| {
            for j in 0..d {
                for i in 0..n {
                    let k = i * d + j;
                    let ls = if state { row_ls[k] } else { log_std[j].to_f64() };
                    dmu[(i, j)] = T::from_f64(dlogp[i] * z[k] * (-ls).exp());
                    if state {
                        let g = if clamped[k] { 0.0 } else { dlogp[i] * (z[k] * z[k] - 1.0) + dentropy[i] };
                        dmu[(i, d + j)] = T::from_f64(g);
                    }
                }
            }
        });
        self.has_grad = true;
        Ok(self.mean.grad_sq_norm() + T::sum_sq(&self.log_std_grad))
    }

    fn apply_gradients(&mut self, scale: f64, lr: f64) -> Result<(), Infallible> {
        if !self.has_grad {
            return Ok(());
        }
        let scale = T::from_f64(scale);
        for g in self.mean.grads_mut().iter_mut().chain(self.log_std_grad.iter_mut()) {
            *g *= scale;
        }
        let (p, g) = self.mean.params_and_grads_mut();
        self.adam.step_parts(&mut [(p, g), (&mut self.log_std, &self.log_std_grad)], lr);
        self.discard_gradients();
        self.train_rows = None;
        Ok(())
    }

    fn discard_gradients(&mut self) {
        self.mean.zero_grads();
        self.log_std_grad.fill(T::from_f64(0.0));
        self.has_grad = false;
    }

    /// [`GaussianPolicy::num_params`]: the layout of [`GaussianPolicy::params`].
    fn gradient_len(&self) -> Option<usize> {
        Some(self.num_params())
    }

    fn read_gradient(&self, out: &mut [f64]) -> Result<(), Infallible> {
        super::read_flat(&[self.mean.grads(), &self.log_std_grad], out);
        Ok(())
    }

    fn write_gradient(&mut self, g: &[f64]) -> Result<(), Infallible> {
        super::write_flat(g, &mut [self.mean.grads_mut(), &mut self.log_std_grad]);
        self.has_grad = true;
        Ok(())
    }

    fn has_flat_params(&self) -> bool {
        true
    }

    fn read_params(&self, out: &mut [f64]) -> Result<(), Infallible> {
        super::read_flat(&[self.mean.params(), &self.log_std], out);
        Ok(())
    }

    fn write_params(&mut self, p: &[f64]) -> Result<(), Infallible> {
        super::write_flat(p, &mut [self.mean.params_mut(), &mut self.log_std]);
        Ok(())
    }

    /// With a state-dependent log-std: sets the clamp bounds of the network's log-std outputs and
    /// returns how many of the last training forward's values lay outside them.
    fn bound_log_std(&mut self, min: f64, max: f64) -> Result<usize, Infallible> {
        if self.state_std {
            self.std_bounds = (min, max);
            return Ok(std::mem::take(&mut self.clamped_outputs));
        }
        let mut clamped = 0;
        for s in &mut self.log_std {
            let v = s.to_f64();
            let c = v.clamp(min, max);
            if c != v {
                *s = T::from_f64(c);
                clamped += 1;
            }
        }
        Ok(clamped)
    }
}

/// Tensors `{prefix}mean.layers.{l}.weight` / `.bias` (the mean network, see [`Mlp`]; with a
/// state-dependent log-std its last layer has `2 * action_dim` outputs), `{prefix}log_std`
/// (`[action_dim]`, only with a state-independent log-std; with a state-dependent one
/// `{prefix}log_std_bounds`, `[2]`) and `{prefix}adam.*` (see [`Adam`]; moments in the order of
/// [`GaussianPolicy::params`]).
impl<T: Real> Persist for GaussianPolicy<T> {
    fn save_state(&self, prefix: &str, out: &mut Tensors) -> Result<(), CheckpointError> {
        self.mean.save_state(&format!("{prefix}mean."), out)?;
        if self.state_std {
            out.insert_f64(format!("{prefix}log_std_bounds"), &[2], &[self.std_bounds.0, self.std_bounds.1]);
        } else {
            T::insert_tensor(out, format!("{prefix}log_std"), &[self.action_dim], &self.log_std);
        }
        self.adam.save_state(&format!("{prefix}adam."), out)?;
        Ok(())
    }

    fn load_state(&mut self, prefix: &str, from: &Tensors) -> Result<(), CheckpointError> {
        let mut next = self.clone();
        next.mean.load_state(&format!("{prefix}mean."), from)?;
        if self.state_std {
            let b = from.f64(&format!("{prefix}log_std_bounds"), &[2])?;
            next.std_bounds = (b[0], b[1]);
        } else {
            next.log_std.copy_from_slice(T::read_tensor(from, &format!("{prefix}log_std"), &[self.action_dim])?);
        }
        next.adam.load_state(&format!("{prefix}adam."), from)?;
        next.log_std_grad.fill(T::from_f64(0.0));
        next.train_rows = None;
        next.has_grad = false;
        *self = next;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use rand::SeedableRng;
    use rand::rngs::ChaCha8Rng;

    fn policy() -> GaussianPolicy {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut pi = GaussianPolicy::new(3, 2, 2, &[8], &mut rng);
        pi.set_log_std(&[-0.3, 0.4]);
        pi
    }

    #[test]
    fn log_prob_and_entropy_match_a_hand_computation() {
        let mut pi = policy();
        let (obs, goals) = ([0.5, -1.0, 2.0], [0.1, 0.2]);
        let inputs = Inputs::new(&obs, &goals, 3, 2);
        let mut mu = [0.0; 2];
        pi.mode(inputs, &mut mu);
        let a = [0.7, -0.2];
        let (s0, s1) = (f64::exp(-0.3), f64::exp(0.4));
        let expect =
            -0.5 * (((a[0] - mu[0]) / s0).powi(2) + ((a[1] - mu[1]) / s1).powi(2)) - (-0.3 + 0.4) - (2.0 * PI).ln();
        let (mut lp, mut h) = ([0.0], [0.0]);
        pi.log_prob(inputs, &a, &mut lp, &mut h).unwrap();
        assert!((lp[0] - expect).abs() < 1e-12, "{} vs {expect}", lp[0]);
        // Entropy of N(mu, s^2) per dimension: 0.5 * ln(2 pi e s^2).
        let h_expect = 0.5 * (2.0 * PI * std::f64::consts::E * s0 * s0).ln()
            + 0.5 * (2.0 * PI * std::f64::consts::E * s1 * s1).ln();
        assert!((h[0] - h_expect).abs() < 1e-12);
        let (mut lp2, mut h2) = ([0.0], [0.0]);
        pi.forward_train(inputs, &a, &mut lp2, &mut h2);
        assert_eq!((lp, h), (lp2, h2));
    }

    #[test]
    fn mode_is_the_mean_and_initial_means_are_small() {
        let mut pi = policy();
        let obs = [1.0, 1.0, 1.0];
        let inputs = Inputs::new(&obs, &[0.0, 0.0], 3, 2);
        let mut mu = [0.0; 2];
        pi.mode(inputs, &mut mu);
        let mut y = [0.0; 2];
        pi.mean_net_mut().forward_rows(&[1.0, 1.0, 1.0, 0.0, 0.0], &mut y);
        assert_eq!(mu, y);
        // Output gain 0.01 and |tanh| < 1 over 8 hidden units.
        assert!(mu.iter().all(|m| m.abs() < 0.01 * 8f64.sqrt()));
    }

    #[test]
    fn samples_have_the_right_moments_and_logp() {
        let mut pi = policy();
        let n = 20_000;
        let obs = vec![0.3; n * 3];
        let goals = vec![-0.4; n * 2];
        let inputs = Inputs::new(&obs, &goals, 3, 2);
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let (mut a, mut lp) = (vec![0.0; n * 2], vec![0.0; n]);
        pi.sample(inputs, &mut rng, &mut a, &mut lp);
        let mut mu = vec![0.0; n * 2];
        pi.mode(inputs, &mut mu);
        for (j, ls) in [-0.3f64, 0.4].into_iter().enumerate() {
            let mean = (0..n).map(|i| a[i * 2 + j] - mu[i * 2 + j]).sum::<f64>() / n as f64;
            let var = (0..n).map(|i| (a[i * 2 + j] - mu[i * 2 + j]).powi(2)).sum::<f64>() / n as f64;
            let sigma2 = (2.0 * ls).exp();
            assert!(mean.abs() < 4.0 * (sigma2 / n as f64).sqrt(), "mean {mean}");
            assert!((var / sigma2 - 1.0).abs() < 0.05, "var {var} vs {sigma2}");
        }
        let (mut lp2, mut h) = (vec![0.0; n], vec![0.0; n]);
        pi.log_prob(inputs, &a, &mut lp2, &mut h);
        for (x, y) in lp.iter().zip(&lp2) {
            assert!((x - y).abs() < 1e-10);
        }
    }

    #[test]
    fn given_noise_gives_the_mean_plus_sigma_times_it_and_the_same_draws_as_sample() {
        let mut pi = policy();
        let (obs, goals) = ([0.3, -0.1, 0.8, 1.0, 0.0, -2.0], [0.2, 0.5, -0.4, 0.1]);
        let inputs = Inputs::new(&obs, &goals, 3, 2);
        assert!(pi.takes_noise());
        let noise = [0.5, -1.5, 2.0, 0.25];
        let (mut a, mut lp) = ([0.0; 4], [0.0; 2]);
        pi.sample_with_noise(inputs, &noise, &mut a, &mut lp).unwrap();
        let mut mu = [0.0; 4];
        pi.mode(inputs, &mut mu);
        for (k, ls) in [-0.3f64, 0.4, -0.3, 0.4].into_iter().enumerate() {
            assert!((a[k] - (mu[k] + ls.exp() * noise[k])).abs() < 1e-12, "action {k}");
        }
        let (mut lp2, mut h) = ([0.0; 2], [0.0; 2]);
        pi.log_prob(inputs, &a, &mut lp2, &mut h).unwrap();
        for (x, y) in lp.iter().zip(&lp2) {
            assert!((x - y).abs() < 1e-10, "{x} vs {y}");
        }
        // sample is sample_with_noise on the generator's draws, taken in row-major order
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let drawn: Vec<f64> = (0..4).map(|_| StandardNormal.sample(&mut rng)).collect();
        let (mut b, mut lpb) = ([0.0; 4], [0.0; 2]);
        pi.sample(inputs, &mut ChaCha8Rng::seed_from_u64(5), &mut b, &mut lpb).unwrap();
        pi.sample_with_noise(inputs, &drawn, &mut a, &mut lp).unwrap();
        assert_eq!((a, lp), (b, lpb));
        let wrong = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            pi.sample_with_noise(inputs, &noise[..3], &mut a, &mut lp).unwrap()
        }));
        assert!(wrong.is_err(), "noise of the wrong length is refused");
    }

    #[test]
    fn bound_log_std_clamps_and_counts() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let mut pi = GaussianPolicy::new(1, 1, 4, &[4], &mut rng);
        pi.set_log_std(&[-30.0, 0.0, 1.5, 5.0]);
        assert_eq!(pi.bound_log_std(-20.0, 2.0).unwrap(), 2);
        assert_eq!(pi.log_std(), &[-20.0, 0.0, 1.5, 2.0]);
        assert_eq!(pi.bound_log_std(-20.0, 2.0).unwrap(), 0);
    }

    #[test]
    fn each_dimension_starts_at_its_own_log_std() {
        let values = [-0.5, 0.3, -3.0];
        let d = values.len();
        for state_dependent in [false, true] {
            let mut rng = ChaCha8Rng::seed_from_u64(15);
            let mut pi = GaussianPolicy::new(2, 1, d, &[4], &mut rng);
            if state_dependent {
                pi = pi.with_state_dependent_std();
            }
            let mut pi = pi.with_log_std_inits(&values);
            let inputs = Inputs::new(&[0.4, -1.2], &[0.7], 2, 1);
            let mut mode = vec![0.0; d];
            pi.mode(inputs, &mut mode).unwrap();
            let (mut lp0, mut h) = ([0.0], [0.0]);
            pi.log_prob(inputs, &mode, &mut lp0, &mut h).unwrap();
            let h_expected = values.iter().sum::<f64>() + 0.5 * d as f64 * (1.0 + (2.0 * std::f64::consts::PI).ln());
            assert_relative_eq!(h[0], h_expected, epsilon = 1e-12);
            // one unit off the mean along dimension i costs 0.5 / sigma_i^2 of log-probability
            for (i, v) in values.iter().enumerate() {
                let mut a = mode.clone();
                a[i] += 1.0;
                let mut lp = [0.0];
                pi.log_prob(inputs, &a, &mut lp, &mut h).unwrap();
                assert_relative_eq!(lp0[0] - lp[0], 0.5 * (-2.0 * v).exp(), max_relative = 1e-10);
            }
        }
    }

    #[test]
    fn the_initial_mean_starts_at_its_bias() {
        let mean = [0.0, -0.3, 0.8];
        for state_dependent in [false, true] {
            let mut rng = ChaCha8Rng::seed_from_u64(17);
            let mut pi = GaussianPolicy::new(2, 1, 3, &[4], &mut rng);
            if state_dependent {
                pi = pi.with_state_dependent_std();
            }
            let mut plain = pi.clone().with_log_std_inits(&[-1.0, 0.0, 0.5]);
            let mut shifted = pi.with_mean_init(&mean).with_log_std_inits(&[-1.0, 0.0, 0.5]);
            let inputs = Inputs::new(&[0.4, -1.2, 2.0, 0.1], &[0.7, -0.2], 2, 1);
            let (mut a, mut b) = ([0.0; 6], [0.0; 6]);
            plain.mode(inputs, &mut a).unwrap();
            shifted.mode(inputs, &mut b).unwrap();
            for (row, (x, y)) in a.chunks(3).zip(b.chunks(3)).enumerate() {
                for i in 0..3 {
                    assert_relative_eq!(y[i] - x[i], mean[i], epsilon = 1e-12);
                }
                assert!(x.iter().all(|m| m.abs() < 0.05), "row {row}: {x:?}");
            }
            // the spread is the log-std's alone
            let (mut h1, mut h2, mut lp) = ([0.0; 2], [0.0; 2], [0.0; 2]);
            plain.log_prob(inputs, &a, &mut lp, &mut h1).unwrap();
            shifted.log_prob(inputs, &b, &mut lp, &mut h2).unwrap();
            assert_relative_eq!(h1[0], h2[0], epsilon = 1e-12);
        }
    }

    #[test]
    #[should_panic(expected = "one initial log-std per action dimension")]
    fn per_dimension_log_stds_must_match_the_action() {
        let mut rng = ChaCha8Rng::seed_from_u64(16);
        let _ = GaussianPolicy::new(2, 1, 3, &[4], &mut rng).with_log_std_inits(&[0.0, 1.0]);
    }

    #[test]
    fn builders_set_log_std_and_eps() {
        let mut rng = ChaCha8Rng::seed_from_u64(14);
        let pi = GaussianPolicy::new(2, 1, 3, &[4], &mut rng).with_log_std_init(-0.5).with_adam_eps(1e-8);
        assert_eq!(pi.log_std(), &[-0.5; 3]);
        assert_eq!(pi.adam().eps, 1e-8);
        assert_eq!(pi.adam().len(), pi.num_params());
        assert_eq!(pi.params().len(), pi.num_params());
    }

    #[test]
    fn a_step_raises_the_log_prob_of_the_action() {
        let mut pi = policy();
        let (obs, goals) = ([0.5, -1.0, 2.0, 0.0, 0.3, 0.3], [0.1, 0.2, 0.0, 0.0]);
        let inputs = Inputs::new(&obs, &goals, 3, 2);
        let a = [1.0, -1.0, 0.5, 0.5];
        let (mut lp, mut h) = ([0.0; 2], [0.0; 2]);
        pi.forward_train(inputs, &a, &mut lp, &mut h);
        let before: f64 = lp.iter().sum();
        // Loss = -mean(logp).
        pi.backward(&[-0.5, -0.5], &[0.0, 0.0]).unwrap();
        pi.apply_gradients(1.0, 1e-2);
        pi.log_prob(inputs, &a, &mut lp, &mut h).unwrap();
        assert!(lp.iter().sum::<f64>() > before);
    }

    #[test]
    fn a_state_dependent_policy_round_trips_and_does_not_load_into_a_parameter_one() {
        let mut rng = ChaCha8Rng::seed_from_u64(15);
        let mut pi = GaussianPolicy::new(3, 2, 2, &[8], &mut rng).with_state_dependent_std().with_log_std_init(-0.7);
        let p: Vec<f64> = pi.params().iter().enumerate().map(|(i, w)| w + 0.01 * (i % 7) as f64).collect();
        pi.set_params(&p);
        pi.bound_log_std(-3.0, 1.0).unwrap();
        let mut ts = Tensors::new();
        pi.save_state("p.", &mut ts).unwrap();
        let mut back = GaussianPolicy::new(3, 2, 2, &[8], &mut rng).with_state_dependent_std();
        back.load_state("p.", &ts).unwrap();
        assert_eq!(back.params(), pi.params());
        assert_eq!(back.std_bounds, (-3.0, 1.0));
        let mut plain = GaussianPolicy::new(3, 2, 2, &[8], &mut rng);
        assert!(plain.load_state("p.", &ts).is_err());
        // The log-std differs between states once its weights are not zero.
        let (obs, goals) = ([0.5, -1.0, 2.0, -2.0, 0.3, 0.9], [0.1, 0.2, -0.4, 0.0]);
        let (mut lp, mut h) = ([0.0; 2], [0.0; 2]);
        pi.log_prob(Inputs::new(&obs, &goals, 3, 2), &[0.0; 4], &mut lp, &mut h);
        assert!((h[0] - h[1]).abs() > 1e-6, "entropies {h:?}");
    }

    #[test]
    #[should_panic(expected = "needs a forward_train")]
    fn backward_after_apply_needs_a_new_forward() {
        let mut pi = policy();
        let inputs = Inputs::new(&[0.0; 3], &[0.0; 2], 3, 2);
        let (mut lp, mut h) = ([0.0], [0.0]);
        pi.forward_train(inputs, &[0.0, 0.0], &mut lp, &mut h);
        pi.backward(&[1.0], &[0.0]).unwrap();
        pi.apply_gradients(1.0, 1e-3);
        pi.backward(&[1.0], &[0.0]).unwrap();
    }
}
