//! The categorical (softmax) policy over `n` discrete actions.

use super::{Adam, Mlp, Precision, Real, fill_inputs};
use crate::checkpoint::{CheckpointError, Persist, Tensors};
use crate::policy::{Inputs, Policy};
use rand::{Rng, RngExt};
use std::convert::Infallible;

/// `pi(a | s, g) = softmax(l(s, g))_a` over `n_actions` discrete actions: the logits `l` are an
/// [`Mlp`] (`obs_dim + goal_dim -> hidden -> n_actions`, output gain 0.01, so the initial policy
/// is close to uniform) of the row `[obs, goal]`.
///
/// An action is one `f64` holding the index (as
/// [`ActionSpace::Discrete`](crate::env::ActionSpace::Discrete)), so [`Policy::action_dim`] is 1.
///
/// - `log pi(a) = l_a - log(sum_k exp(l_k))`, computed with the max subtracted (log-sum-exp);
///   an action that is not an integer in `0..n_actions` (negative, fractional, too large, NaN)
///   has `log pi = -inf`
/// - `H = -sum_k p_k log p_k`
/// - `d log pi(a) / d l_k = [k == a] - p_k`, `dH / d l_k = -p_k (log p_k + H)`
///
/// One [`Adam`] (eps 1e-5 unless [`CategoricalPolicy::with_adam_eps`]) updates the MLP's
/// parameters, which are all of [`CategoricalPolicy::params`]. `T` is the network's precision
/// (`f64` unless [`CategoricalPolicy::cast`]); the softmax and its derivatives are computed in
/// `f64` from the network's logits.
///
/// [`Policy::backward`] *overwrites* the kept gradient (it is not summed over minibatches);
/// [`Policy::apply_gradients`] and [`Policy::discard_gradients`] clear it, and `apply_gradients`
/// with no gradient kept does nothing. After `apply_gradients` the training forward is stale and a
/// new `forward_train` is needed before the next `backward`. A row whose action is invalid adds
/// only its entropy term to the gradient (its `log pi` is the constant `-inf`).
///
/// ```
/// use hippo_rl::nn::CategoricalPolicy;
/// use hippo_rl::policy::{Inputs, Policy};
/// use rand::SeedableRng;
/// let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(0);
/// let mut pi = CategoricalPolicy::new(4, 2, 3, &[64, 64], &mut rng);
/// assert_eq!(pi.action_dim(), 1);
/// let (obs, goals) = ([0.1; 8], [0.2; 4]); // two rows
/// let inputs = Inputs::new(&obs, &goals, 4, 2);
/// let (mut a, mut logp) = ([0.0; 2], [0.0; 2]);
/// pi.sample(inputs, &mut rng, &mut a, &mut logp);
/// assert!(a.iter().all(|&i| i == 0.0 || i == 1.0 || i == 2.0));
/// let (mut lp, mut h) = ([0.0; 2], [0.0; 2]);
/// pi.log_prob(inputs, &a, &mut lp, &mut h);
/// assert!((lp[0] - logp[0]).abs() < 1e-12);
/// // Nearly uniform at initialisation.
/// assert!((h[0] - 3f64.ln()).abs() < 1e-2);
/// pi.log_prob(inputs, &[3.0, 0.5], &mut lp, &mut h);
/// assert_eq!(lp, [f64::NEG_INFINITY; 2]);
/// ```
#[derive(Debug, Clone)]
pub struct CategoricalPolicy<T: Real = f64> {
    obs_dim: usize,
    goal_dim: usize,
    n_actions: usize,
    logits: Mlp<T>,
    adam: Adam<T>,
    /// One row of log-probabilities, for the passes that keep nothing.
    scratch: Vec<f64>,
    /// Log-probabilities of the last `forward_train`, row-major `n x n_actions`.
    log_probs: Vec<f64>,
    /// Entropies of the last `forward_train`.
    entropy: Vec<f64>,
    /// Action indices of the last `forward_train` (`None` where invalid).
    actions: Vec<Option<usize>>,
    /// Rows of the last `forward_train`, while its activations are still valid.
    train_rows: Option<usize>,
    has_grad: bool,
}

/// The index an action value stands for, if it is an integer in `0..n`.
fn action_index(a: f64, n: usize) -> Option<usize> {
    // NaN fails both comparisons.
    (a >= 0.0 && a < n as f64 && a.fract() == 0.0).then_some(a as usize)
}

/// Overwrites the logits `z` with their log-softmax (stably, with the max subtracted) and returns
/// the entropy.
fn log_softmax_in_place(z: &mut [f64]) -> f64 {
    let m = z.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let s: f64 = z.iter().map(|&l| (l - m).exp()).sum();
    let lse = m + s.ln();
    let mut h = 0.0;
    for l in z.iter_mut() {
        *l -= lse;
        h -= l.exp() * *l;
    }
    h
}

impl CategoricalPolicy {
    /// A policy for `obs_dim`-wide observations and `goal_dim`-wide goals over `n_actions`
    /// actions with hidden layers `hidden` (e.g. `&[64, 64]`), orthogonally initialised from
    /// `rng`, Adam eps 1e-5. Panics if `n_actions` is 0.
    #[track_caller]
    pub fn new(obs_dim: usize, goal_dim: usize, n_actions: usize, hidden: &[usize], rng: &mut dyn Rng) -> Self {
        assert!(n_actions > 0, "a categorical policy needs at least one action");
        let logits = Mlp::new(obs_dim + goal_dim, hidden, n_actions, 0.01, rng);
        let adam = Adam::new(logits.num_params());
        CategoricalPolicy {
            obs_dim,
            goal_dim,
            n_actions,
            logits,
            adam,
            scratch: vec![0.0; n_actions],
            log_probs: Vec::new(),
            entropy: Vec::new(),
            actions: Vec::new(),
            train_rows: None,
            has_grad: false,
        }
    }
}

impl<T: Real> CategoricalPolicy<T> {
    /// The same policy in precision `U` (weights and Adam moments rounded or widened), e.g.
    /// `CategoricalPolicy::new(..).cast::<f32>()`. Any kept gradient and training forward are
    /// dropped.
    pub fn cast<U: Real>(&self) -> CategoricalPolicy<U> {
        let mut logits = self.logits.cast::<U>();
        logits.zero_grads();
        CategoricalPolicy {
            obs_dim: self.obs_dim,
            goal_dim: self.goal_dim,
            n_actions: self.n_actions,
            logits,
            adam: self.adam.cast(),
            scratch: self.scratch.clone(),
            log_probs: Vec::new(),
            entropy: Vec::new(),
            actions: Vec::new(),
            train_rows: None,
            has_grad: false,
        }
    }

    /// The precision the policy computes in.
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

    /// Number of actions.
    pub fn n_actions(&self) -> usize {
        self.n_actions
    }

    /// The logits network.
    pub fn logits_net(&self) -> &Mlp<T> {
        &self.logits
    }

    /// The logits network, mutable.
    pub fn logits_net_mut(&mut self) -> &mut Mlp<T> {
        &mut self.logits
    }

    /// The optimiser (its state, e.g. for a checkpoint).
    pub fn adam(&self) -> &Adam<T> {
        &self.adam
    }

    /// The optimiser, mutable (e.g. to restore a checkpoint).
    pub fn adam_mut(&mut self) -> &mut Adam<T> {
        &mut self.adam
    }

    /// Total number of parameters (the MLP's).
    pub fn num_params(&self) -> usize {
        self.logits.num_params()
    }

    /// All parameters, flat ([`Mlp::params`] of the logits network).
    pub fn params(&self) -> &[T] {
        self.logits.params()
    }

    /// Overwrites all parameters from a vector laid out as [`CategoricalPolicy::params`].
    #[track_caller]
    pub fn set_params(&mut self, params: &[T]) {
        self.logits.set_params(params);
    }

    /// The kept gradient, laid out as [`CategoricalPolicy::params`] (zeros when none is kept).
    pub fn grads(&self) -> &[T] {
        self.logits.grads()
    }

    /// The action probabilities `softmax(l(s_i, g_i))` of each row, row-major into `probs`
    /// (`n * n_actions` values).
    #[track_caller]
    pub fn probs(&mut self, inputs: Inputs<'_>, probs: &mut [f64]) {
        self.check(&inputs);
        let (n, k) = (inputs.len(), self.n_actions);
        assert_eq!(probs.len(), n * k, "probs must hold {n} rows of {k}");
        let z = self.logits.forward_filled(n, false, |x| fill_inputs(inputs, x));
        for (i, row) in probs.chunks_exact_mut(k).enumerate() {
            for (j, p) in row.iter_mut().enumerate() {
                *p = z[(i, j)].to_f64();
            }
            log_softmax_in_place(row);
            for p in row {
                *p = p.exp();
            }
        }
    }

    #[track_caller]
    fn check(&self, inputs: &Inputs<'_>) {
        inputs.assert_widths(self.obs_dim, self.goal_dim, "policy");
    }

    /// `log_prob` and entropy through either pass; for training also keeps the log-probabilities,
    /// entropies and action indices.
    #[track_caller]
    fn evaluate(&mut self, inputs: Inputs<'_>, actions: &[f64], logp: &mut [f64], entropy: &mut [f64], train: bool) {
        self.check(&inputs);
        let (n, k) = (inputs.len(), self.n_actions);
        assert_eq!(actions.len(), n, "actions must hold {n} rows of 1");
        assert_eq!(logp.len(), n, "logp must hold {n} values");
        assert_eq!(entropy.len(), n, "entropy must hold {n} values");
        if train {
            self.log_probs.resize(n * k, 0.0);
            self.entropy.resize(n, 0.0);
            self.actions.resize(n, None);
            self.train_rows = None;
        }
        let z = self.logits.forward_filled(n, train, |x| fill_inputs(inputs, x));
        for i in 0..n {
            let row = if train { &mut self.log_probs[i * k..(i + 1) * k] } else { &mut self.scratch[..] };
            for (j, l) in row.iter_mut().enumerate() {
                *l = z[(i, j)].to_f64();
            }
            let h = log_softmax_in_place(row);
            let a = action_index(actions[i], k);
            logp[i] = a.map_or(f64::NEG_INFINITY, |a| row[a]);
            entropy[i] = h;
            if train {
                self.entropy[i] = h;
                self.actions[i] = a;
            }
        }
        if train {
            self.train_rows = Some(n);
        }
    }
}

impl<T: Real> Policy for CategoricalPolicy<T> {
    type Error = Infallible;

    fn action_dim(&self) -> usize {
        1
    }

    /// Draws each index by inverse CDF on one uniform draw from `rng`.
    fn sample(
        &mut self,
        inputs: Inputs<'_>,
        rng: &mut dyn Rng,
        actions: &mut [f64],
        logp: &mut [f64],
    ) -> Result<(), Infallible> {
        self.check(&inputs);
        let (n, k) = (inputs.len(), self.n_actions);
        assert_eq!(actions.len(), n, "actions must hold {n} rows of 1");
        assert_eq!(logp.len(), n, "logp must hold {n} values");
        let z = self.logits.forward_filled(n, false, |x| fill_inputs(inputs, x));
        let row = &mut self.scratch[..];
        for i in 0..n {
            for (j, l) in row.iter_mut().enumerate() {
                *l = z[(i, j)].to_f64();
            }
            log_softmax_in_place(row);
            let u: f64 = rng.random();
            let mut cum = 0.0;
            let pick = row
                .iter()
                .position(|l| {
                    cum += l.exp();
                    u < cum
                })
                // Rounding left the total below u: the last action with p > 0.
                .unwrap_or_else(|| row.iter().rposition(|l| l.exp() > 0.0).unwrap_or(k - 1));
            actions[i] = pick as f64;
            logp[i] = row[pick];
        }
        Ok(())
    }

    /// The most likely index (the first one on ties).
    fn mode(&mut self, inputs: Inputs<'_>, actions: &mut [f64]) -> Result<(), Infallible> {
        self.check(&inputs);
        let (n, k) = (inputs.len(), self.n_actions);
        assert_eq!(actions.len(), n, "actions must hold {n} rows of 1");
        let z = self.logits.forward_filled(n, false, |x| fill_inputs(inputs, x));
        for (i, a) in actions.iter_mut().enumerate() {
            let mut best = 0;
            for j in 1..k {
                if z[(i, j)] > z[(i, best)] {
                    best = j;
                }
            }
            *a = best as f64;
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
        let n =
            self.train_rows.expect("CategoricalPolicy::backward needs a forward_train since the last apply_gradients");
        let k = self.n_actions;
        assert_eq!(dlogp.len(), n, "dlogp must hold {n} values (the last forward_train)");
        assert_eq!(dentropy.len(), n, "dentropy must hold {n} values (the last forward_train)");
        // dL/dl_j = c ([j == a] - p_j) - e p_j (log p_j + H), with c = 0 for an invalid action.
        let (log_probs, entropy, actions) = (&self.log_probs, &self.entropy, &self.actions);
        self.logits.backward_filled_replacing(|mut dz| {
            for j in 0..k {
                for i in 0..n {
                    let lp = log_probs[i * k + j];
                    let p = lp.exp();
                    let c = if actions[i].is_some() { dlogp[i] } else { 0.0 };
                    let hit = if actions[i] == Some(j) { c } else { 0.0 };
                    dz[(i, j)] = T::from_f64(hit - c * p - dentropy[i] * p * (lp + entropy[i]));
                }
            }
        });
        self.has_grad = true;
        Ok(self.logits.grad_sq_norm())
    }

    fn apply_gradients(&mut self, scale: f64, lr: f64) -> Result<(), Infallible> {
        if !self.has_grad {
            return Ok(());
        }
        self.logits.scaled_adam_step(&mut self.adam, scale, lr);
        self.discard_gradients();
        self.train_rows = None;
        Ok(())
    }

    fn discard_gradients(&mut self) {
        self.logits.zero_grads();
        self.has_grad = false;
    }

    /// [`CategoricalPolicy::num_params`]: the layout of [`CategoricalPolicy::params`].
    fn gradient_len(&self) -> Option<usize> {
        Some(self.num_params())
    }

    fn read_gradient(&self, out: &mut [f64]) -> Result<(), Infallible> {
        super::read_flat(&[self.logits.grads()], out);
        Ok(())
    }

    fn write_gradient(&mut self, g: &[f64]) -> Result<(), Infallible> {
        super::write_flat(g, &mut [self.logits.grads_mut()]);
        self.has_grad = true;
        Ok(())
    }

    fn has_flat_params(&self) -> bool {
        true
    }

    fn read_params(&self, out: &mut [f64]) -> Result<(), Infallible> {
        super::read_flat(&[self.logits.params()], out);
        Ok(())
    }

    fn write_params(&mut self, p: &[f64]) -> Result<(), Infallible> {
        super::write_flat(p, &mut [self.logits.params_mut()]);
        Ok(())
    }
}

/// Tensors `{prefix}logits.layers.{l}.weight` / `.bias` (see [`Mlp`]) and `{prefix}adam.*`.
impl<T: Real> Persist for CategoricalPolicy<T> {
    fn save_state(&self, prefix: &str, out: &mut Tensors) -> Result<(), CheckpointError> {
        self.logits.save_state(&format!("{prefix}logits."), out)?;
        self.adam.save_state(&format!("{prefix}adam."), out)?;
        Ok(())
    }

    fn load_state(&mut self, prefix: &str, from: &Tensors) -> Result<(), CheckpointError> {
        let mut next = self.clone();
        next.logits.load_state(&format!("{prefix}logits."), from)?;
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

    /// A policy moved away from its near-uniform init so the probabilities differ clearly.
    fn policy() -> CategoricalPolicy {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let mut pi = CategoricalPolicy::new(3, 2, 4, &[8], &mut rng);
        let p: Vec<f64> = pi.params().iter().map(|_| 2.0 * rng.random::<f64>() - 1.0).collect();
        pi.set_params(&p);
        pi
    }

    const OBS: [f64; 6] = [0.5, -1.0, 2.0, -0.3, 0.8, 0.1];
    const GOALS: [f64; 4] = [0.1, 0.2, -0.7, 0.4];

    #[test]
    fn probabilities_sum_to_one_and_match_log_prob_and_entropy() {
        let mut pi = policy();
        let inputs = Inputs::new(&OBS, &GOALS, 3, 2);
        let mut p = [0.0; 8];
        pi.probs(inputs, &mut p);
        for row in p.chunks_exact(4) {
            assert!((row.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            assert!(row.iter().all(|&q| q > 0.0));
        }
        // Rows are far from uniform.
        assert!(p.iter().any(|&q| (q - 0.25).abs() > 0.05), "{p:?}");
        for a in 0..4 {
            let (mut lp, mut h) = ([0.0; 2], [0.0; 2]);
            pi.log_prob(inputs, &[a as f64; 2], &mut lp, &mut h);
            for i in 0..2 {
                let row = &p[i * 4..(i + 1) * 4];
                assert!((lp[i] - row[a].ln()).abs() < 1e-12);
                let h_expect = -row.iter().map(|q| q * q.ln()).sum::<f64>();
                assert!((h[i] - h_expect).abs() < 1e-12);
            }
            let (mut lp2, mut h2) = ([0.0; 2], [0.0; 2]);
            pi.forward_train(inputs, &[a as f64; 2], &mut lp2, &mut h2);
            assert_eq!((lp, h), (lp2, h2));
        }
    }

    #[test]
    fn softmax_is_stable_for_huge_logits() {
        let mut z = [1000.0, 999.0, -1000.0];
        let h = log_softmax_in_place(&mut z);
        let e = (1.0f64 + (-1.0f64).exp()).ln();
        assert!((z[0] + e).abs() < 1e-12 && (z[1] + 1.0 + e).abs() < 1e-12);
        assert!(z[2].is_finite() && h.is_finite() && h > 0.0);
    }

    #[test]
    fn sampling_frequencies_match_the_softmax() {
        let mut pi = policy();
        let n = 20_000;
        let obs: Vec<f64> = OBS[..3].repeat(n);
        let goals: Vec<f64> = GOALS[..2].repeat(n);
        let inputs = Inputs::new(&obs, &goals, 3, 2);
        let mut p = [0.0; 4];
        pi.probs(Inputs::new(&OBS[..3], &GOALS[..2], 3, 2), &mut p);
        let mut rng = ChaCha8Rng::seed_from_u64(32);
        let (mut a, mut lp) = (vec![0.0; n], vec![0.0; n]);
        pi.sample(inputs, &mut rng, &mut a, &mut lp);
        let mut counts = [0usize; 4];
        for (&x, &l) in a.iter().zip(&lp) {
            let j = x as usize;
            assert_eq!(j as f64, x);
            counts[j] += 1;
            assert!((l - p[j].ln()).abs() < 1e-12);
        }
        for j in 0..4 {
            let f = counts[j] as f64 / n as f64;
            let sd = (p[j] * (1.0 - p[j]) / n as f64).sqrt();
            assert!((f - p[j]).abs() < 4.0 * sd, "action {j}: frequency {f}, probability {}", p[j]);
        }
    }

    #[test]
    fn invalid_indices_have_log_prob_minus_infinity() {
        let mut pi = policy();
        let inputs = Inputs::new(&OBS[..3], &GOALS[..2], 3, 2);
        for a in [-1.0, 4.0, 1.5, -0.5, f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e300] {
            let (mut lp, mut h) = ([0.0], [0.0]);
            pi.log_prob(inputs, &[a], &mut lp, &mut h);
            assert_eq!(lp[0], f64::NEG_INFINITY, "action {a}");
            assert!(h[0].is_finite());
            pi.forward_train(inputs, &[a], &mut lp, &mut h);
            assert_eq!(lp[0], f64::NEG_INFINITY, "action {a}");
            // Only the entropy term reaches the gradient, and it stays finite.
            assert!(pi.backward(&[1.0], &[0.0]).unwrap() == 0.0);
            assert!(pi.backward(&[1.0], &[1.0]).unwrap().is_finite());
        }
        for a in [0.0, -0.0, 1.0, 2.0, 3.0] {
            let (mut lp, mut h) = ([0.0], [0.0]);
            pi.log_prob(inputs, &[a], &mut lp, &mut h);
            assert!(lp[0].is_finite() && lp[0] < 0.0, "action {a}");
        }
    }

    #[test]
    fn mode_is_the_argmax() {
        let mut pi = policy();
        let inputs = Inputs::new(&OBS, &GOALS, 3, 2);
        let mut p = [0.0; 8];
        pi.probs(inputs, &mut p);
        let mut a = [0.0; 2];
        pi.mode(inputs, &mut a);
        for i in 0..2 {
            let row = &p[i * 4..(i + 1) * 4];
            let best = (0..4).fold(0, |b, j| if row[j] > row[b] { j } else { b });
            assert_eq!(a[i], best as f64);
        }
    }

    #[test]
    fn builders_and_layout() {
        let mut rng = ChaCha8Rng::seed_from_u64(33);
        let pi = CategoricalPolicy::new(2, 1, 5, &[4], &mut rng).with_adam_eps(1e-8);
        assert_eq!(pi.adam().eps, 1e-8);
        assert_eq!(pi.adam().len(), pi.num_params());
        assert_eq!(pi.num_params(), 3 * 4 + 4 + 4 * 5 + 5);
        assert_eq!((pi.action_dim(), pi.n_actions(), pi.obs_dim(), pi.goal_dim()), (1, 5, 2, 1));
    }

    #[test]
    fn a_step_raises_the_log_prob_of_the_action() {
        let mut pi = policy();
        let inputs = Inputs::new(&OBS, &GOALS, 3, 2);
        let a = [2.0, 0.0];
        let (mut lp, mut h) = ([0.0; 2], [0.0; 2]);
        pi.forward_train(inputs, &a, &mut lp, &mut h);
        let before: f64 = lp.iter().sum();
        pi.backward(&[-0.5, -0.5], &[0.0, 0.0]).unwrap();
        pi.apply_gradients(1.0, 1e-2);
        pi.log_prob(inputs, &a, &mut lp, &mut h);
        assert!(lp.iter().sum::<f64>() > before);
    }

    #[test]
    fn empty_batches_are_fine() {
        let mut pi = policy();
        let inputs = Inputs::new(&[], &[], 3, 2);
        let mut rng = ChaCha8Rng::seed_from_u64(34);
        pi.sample(inputs, &mut rng, &mut [], &mut []);
        pi.mode(inputs, &mut []);
        pi.forward_train(inputs, &[], &mut [], &mut []);
        assert_eq!(pi.backward(&[], &[]).unwrap(), 0.0);
    }

    #[test]
    #[should_panic(expected = "needs a forward_train")]
    fn backward_after_apply_needs_a_new_forward() {
        let mut pi = policy();
        let inputs = Inputs::new(&OBS[..3], &GOALS[..2], 3, 2);
        let (mut lp, mut h) = ([0.0], [0.0]);
        pi.forward_train(inputs, &[1.0], &mut lp, &mut h);
        pi.backward(&[1.0], &[0.0]).unwrap();
        pi.apply_gradients(1.0, 1e-3);
        pi.backward(&[1.0], &[0.0]).unwrap();
    }
}
