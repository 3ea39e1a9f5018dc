//! The Gaussian policy on candle.

use crate::adam::CandleAdam;
use crate::{CandleMlp, grad_sq_norm, input_tensor, no_forward, read_flat_gradient, scale_grads, write_flat_gradient};
use candle_core::backprop::GradStore;
use candle_core::{D, Device, Error, Result, Tensor, Var};
use hippo_rl::checkpoint::{CheckpointError, Persist, Tensors};
use hippo_rl::policy::{Inputs, Policy};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use std::f64::consts::PI;

/// `pi(a | s, g) = N(mu(s, g), diag(exp(log_std))^2)` with the mean a [`CandleMlp`] of
/// `[obs | goal]` and a state-independent `log_std` (initially 0), as
/// [`hippo_rl::nn::GaussianPolicy`]:
///
/// - `log pi(a) = -0.5 * sum(((a - mu) / sigma)^2) - sum(log_std) - 0.5 * d * ln(2 pi)`
/// - `H = sum(log_std) + 0.5 * d * (1 + ln(2 pi))`
///
/// Both are candle graphs in [`Policy::forward_train`], so [`Policy::backward`] is candle's
/// autodiff of the surrogate, not a hand-written gradient.
pub struct CandleGaussianPolicy {
    obs_dim: usize,
    goal_dim: usize,
    action_dim: usize,
    mean: CandleMlp,
    log_std: Var,
    opt: CandleAdam,
    device: Device,
    /// `(log pi, H)` of the last `forward_train`, as graphs.
    kept: Option<(Tensor, Tensor)>,
    grads: Option<GradStore>,
}

impl std::fmt::Debug for CandleGaussianPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CandleGaussianPolicy")
            .field("obs_dim", &self.obs_dim)
            .field("goal_dim", &self.goal_dim)
            .field("action_dim", &self.action_dim)
            .field("sizes", &self.mean.sizes())
            .field("log_std", &self.log_std().ok())
            .finish_non_exhaustive()
    }
}

impl CandleGaussianPolicy {
    /// A policy for `obs_dim + goal_dim` inputs and `action_dim` actions with the given hidden
    /// widths (the output layer's initial weights scaled by 0.01, so the first actions are near 0),
    /// on the CPU, with Adam's `eps` 1e-5 (the reference's).
    pub fn new(
        obs_dim: usize,
        goal_dim: usize,
        action_dim: usize,
        hidden: &[usize],
        rng: &mut dyn Rng,
    ) -> Result<Self> {
        let device = Device::Cpu;
        let sizes: Vec<usize> =
            std::iter::once(obs_dim + goal_dim).chain(hidden.iter().copied()).chain([action_dim]).collect();
        let mean = CandleMlp::new(&sizes, 0.01, rng, &device)?;
        let log_std = Var::from_vec(vec![0.0; action_dim], action_dim, &device)?;
        Self::assemble(obs_dim, goal_dim, mean, log_std, 1e-5, device)
    }

    /// A copy of a reference policy: its mean network's weights, its log-std and its Adam `eps`
    /// (not its Adam moments).
    ///
    /// Panics if the reference has a state-dependent log-std, which this policy does not model.
    #[track_caller]
    pub fn from_reference(reference: &hippo_rl::nn::GaussianPolicy) -> Result<Self> {
        assert!(
            !reference.state_dependent_std(),
            "CandleGaussianPolicy has a state-independent log-std; the reference policy's depends on the state"
        );
        let device = Device::Cpu;
        let mean = CandleMlp::from_reference(reference.mean_net(), &device)?;
        let log_std = Var::from_vec(reference.log_std().to_vec(), reference.log_std().len(), &device)?;
        Self::assemble(reference.obs_dim(), reference.goal_dim(), mean, log_std, reference.adam().eps, device)
    }

    fn assemble(
        obs_dim: usize,
        goal_dim: usize,
        mean: CandleMlp,
        log_std: Var,
        eps: f64,
        device: Device,
    ) -> Result<Self> {
        let action_dim = log_std.as_tensor().dims1()?;
        let opt = CandleAdam::new(mean.vars().into_iter().chain([log_std.clone()]).collect(), eps)?;
        Ok(CandleGaussianPolicy { obs_dim, goal_dim, action_dim, mean, log_std, opt, device, kept: None, grads: None })
    }

    /// Sets every log-std to `value` (builder style).
    pub fn with_log_std_init(self, value: f64) -> Result<Self> {
        self.log_std.set(&Tensor::full(value, self.action_dim, &self.device)?)?;
        Ok(self)
    }

    /// The current log-std values.
    pub fn log_std(&self) -> Result<Vec<f64>> {
        self.log_std.as_tensor().to_vec1::<f64>()
    }

    /// Every parameter, flat, in the layout of [`hippo_rl::nn::GaussianPolicy::params`].
    pub fn params(&self) -> Result<Vec<f64>> {
        let mut p = self.mean.flat(|v| Some(v.as_tensor().clone()))?;
        p.extend(self.log_std()?);
        Ok(p)
    }

    /// The kept gradient (after [`Policy::backward`]), flat, in the same layout; `None` when no
    /// gradient is kept.
    pub fn gradient(&self) -> Result<Option<Vec<f64>>> {
        let Some(g) = self.grads.as_ref() else { return Ok(None) };
        let mut out = self.mean.flat(|v| g.get(v.as_tensor()).cloned())?;
        match g.get(self.log_std.as_tensor()) {
            Some(t) => out.extend(t.to_vec1::<f64>()?),
            None => out.extend(std::iter::repeat_n(0.0, self.action_dim)),
        }
        Ok(Some(out))
    }

    fn vars(&self) -> Vec<Var> {
        self.mean.vars().into_iter().chain([self.log_std.clone()]).collect()
    }

    #[track_caller]
    fn check(&self, inputs: &Inputs<'_>) {
        inputs.assert_widths(self.obs_dim, self.goal_dim, "policy");
    }

    /// The mean action for every row, as plain numbers.
    fn mean_rows(&self, inputs: Inputs<'_>) -> Result<Vec<f64>> {
        self.check(&inputs);
        let mu = self.mean.forward(&input_tensor(inputs, &self.device)?)?;
        mu.detach().flatten_all()?.to_vec1::<f64>()
    }

    /// `(log pi, H)` per row, as graphs.
    fn log_prob_graph(&self, inputs: Inputs<'_>, actions: &[f64]) -> Result<(Tensor, Tensor)> {
        self.check(&inputs);
        let (n, d) = (inputs.len(), self.action_dim);
        assert_eq!(actions.len(), n * d, "actions must hold {n} rows of {d}");
        let mu = self.mean.forward(&input_tensor(inputs, &self.device)?)?;
        let a = Tensor::from_slice(actions, (n, d), &self.device)?;
        let ls = self.log_std.as_tensor();
        let z = (a - mu)?.broadcast_mul(&ls.neg()?.exp()?)?;
        let sum_ls = ls.sum_all()?;
        let half_d = 0.5 * d as f64;
        let logp = z.sqr()?.sum(D::Minus1)?.affine(-0.5, -half_d * (2.0 * PI).ln())?;
        let logp = logp.broadcast_sub(&sum_ls)?;
        let h = sum_ls.affine(1.0, half_d * (1.0 + (2.0 * PI).ln()))?.broadcast_as(n)?;
        Ok((logp, h))
    }
}

impl CandleGaussianPolicy {
    /// `mu + sigma * eps` for every row, with `eps(k)` the standard-normal draw of action value `k`
    /// (row-major, asked for in that order), and each row's log-probability.
    fn sample_rows(
        &mut self,
        inputs: Inputs<'_>,
        mut eps: impl FnMut(usize) -> f64,
        actions: &mut [f64],
        logp: &mut [f64],
    ) -> Result<()> {
        let mu = self.mean_rows(inputs)?;
        let d = self.action_dim;
        let ls = self.log_std()?;
        let sum_ls: f64 = ls.iter().sum();
        let log_norm = 0.5 * d as f64 * (2.0 * PI).ln();
        for i in 0..inputs.len() {
            let mut sq = 0.0;
            for j in 0..d {
                let e = eps(i * d + j);
                actions[i * d + j] = mu[i * d + j] + ls[j].exp() * e;
                sq += e * e;
            }
            logp[i] = -0.5 * sq - sum_ls - log_norm;
        }
        Ok(())
    }
}

impl Policy for CandleGaussianPolicy {
    type Error = Error;

    fn action_dim(&self) -> usize {
        self.action_dim
    }

    fn sample(&mut self, inputs: Inputs<'_>, rng: &mut dyn Rng, actions: &mut [f64], logp: &mut [f64]) -> Result<()> {
        self.sample_rows(inputs, |_| StandardNormal.sample(&mut *rng), actions, logp)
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
    ) -> Result<()> {
        let m = inputs.len() * self.action_dim;
        assert_eq!(noise.len(), m, "noise must hold {m} values, one per action value");
        self.sample_rows(inputs, |k| noise[k], actions, logp)
    }

    fn mode(&mut self, inputs: Inputs<'_>, actions: &mut [f64]) -> Result<()> {
        actions.copy_from_slice(&self.mean_rows(inputs)?);
        Ok(())
    }

    fn log_prob(&mut self, inputs: Inputs<'_>, actions: &[f64], logp: &mut [f64], entropy: &mut [f64]) -> Result<()> {
        let (l, h) = self.log_prob_graph(inputs, actions)?;
        logp.copy_from_slice(&l.detach().to_vec1::<f64>()?);
        entropy.copy_from_slice(&h.detach().to_vec1::<f64>()?);
        Ok(())
    }

    fn forward_train(
        &mut self,
        inputs: Inputs<'_>,
        actions: &[f64],
        logp: &mut [f64],
        entropy: &mut [f64],
    ) -> Result<()> {
        self.kept = None;
        self.grads = None;
        let (l, h) = self.log_prob_graph(inputs, actions)?;
        logp.copy_from_slice(&l.to_vec1::<f64>()?);
        entropy.copy_from_slice(&h.to_vec1::<f64>()?);
        self.kept = Some((l, h));
        Ok(())
    }

    fn backward(&mut self, dlogp: &[f64], dentropy: &[f64]) -> Result<f64> {
        let (l, h) = self.kept.as_ref().ok_or_else(|| no_forward("CandleGaussianPolicy"))?;
        let n = l.dims1()?;
        assert!(
            dlogp.len() == n && dentropy.len() == n,
            "dlogp and dentropy must hold {n} values (the last forward_train)"
        );
        let cl = Tensor::from_slice(dlogp, n, &self.device)?;
        let ch = Tensor::from_slice(dentropy, n, &self.device)?;
        // the surrogate whose gradient is the pipeline's: sum_i(dlogp_i * logp_i + dentropy_i * H_i)
        let surrogate = ((l * cl)?.sum_all()? + (h * ch)?.sum_all()?)?;
        let grads = surrogate.backward()?;
        let norm = grad_sq_norm(&grads, &self.vars())?;
        self.grads = Some(grads);
        Ok(norm)
    }

    fn apply_gradients(&mut self, scale: f64, lr: f64) -> Result<()> {
        let Some(mut grads) = self.grads.take() else { return Ok(()) };
        self.kept = None;
        scale_grads(&mut grads, &self.vars(), scale)?;
        self.opt.step(&grads, lr)
    }

    fn discard_gradients(&mut self) {
        self.grads = None;
        self.kept = None;
    }

    fn bound_log_std(&mut self, min: f64, max: f64) -> Result<usize> {
        let ls = self.log_std()?;
        let clamped: Vec<f64> = ls.iter().map(|v| v.clamp(min, max)).collect();
        let n = ls.iter().zip(&clamped).filter(|(a, b)| a != b).count();
        if n > 0 {
            self.log_std.set(&Tensor::from_vec(clamped, self.action_dim, &self.device)?)?;
        }
        Ok(n)
    }

    /// The parameter count, in the layout of [`CandleGaussianPolicy::params`].
    fn gradient_len(&self) -> Option<usize> {
        Some(self.vars().iter().map(|v| v.as_tensor().elem_count()).sum())
    }

    fn read_gradient(&self, out: &mut [f64]) -> Result<()> {
        read_flat_gradient(self.gradient()?, out)
    }

    fn write_gradient(&mut self, g: &[f64]) -> Result<()> {
        let vars = self.vars();
        write_flat_gradient(&mut self.grads, &vars, g)
    }

    /// The natural-gradient step's parameter access, in the flat gradient's layout.
    fn has_flat_params(&self) -> bool {
        true
    }

    fn read_params(&self, out: &mut [f64]) -> Result<()> {
        let ts: Vec<Tensor> = self.vars().iter().map(|v| v.as_tensor().clone()).collect();
        let flat = crate::flat::to_flat(&ts)?;
        if flat.len() != out.len() {
            return Err(Error::msg(format!("{} parameters read into {}", flat.len(), out.len())));
        }
        out.copy_from_slice(&flat);
        Ok(())
    }

    /// Sets the `Var`s in place, so the graph kept by `forward_train` backpropagates with them.
    fn write_params(&mut self, p: &[f64]) -> Result<()> {
        let vars = self.vars();
        let ts: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
        for (v, t) in vars.iter().zip(crate::flat::from_flat(p, &ts)?) {
            v.set(&t)?;
        }
        Ok(())
    }
}

/// The tensors of [`hippo_rl::nn::GaussianPolicy`] (state-independent log-std): `{prefix}mean.*`,
/// `{prefix}log_std` and `{prefix}adam.*`, so a checkpoint of either loads into the other.
impl Persist for CandleGaussianPolicy {
    fn save_state(&self, prefix: &str, out: &mut Tensors) -> std::result::Result<(), CheckpointError> {
        let save = |out: &mut Tensors| -> Result<()> {
            self.mean.save(&format!("{prefix}mean."), out)?;
            out.insert_f64(format!("{prefix}log_std"), &[self.action_dim], &self.log_std()?);
            self.opt.save(&format!("{prefix}adam."), out)
        };
        save(out).map_err(|e| CheckpointError::model_state(true, prefix, e))
    }

    fn load_state(&mut self, prefix: &str, from: &Tensors) -> std::result::Result<(), CheckpointError> {
        let layers = self.mean.read(&format!("{prefix}mean."), from)?;
        let log_std = from.f64(&format!("{prefix}log_std"), &[self.action_dim])?;
        let adam = self.opt.read(&format!("{prefix}adam."), from)?;
        let apply = |this: &mut Self| -> Result<()> {
            let moments = this.opt.tensors_of(&adam)?;
            let ls = Tensor::from_slice(log_std, this.action_dim, &this.device)?;
            this.mean.set_layers(&layers)?;
            this.log_std.set(&ls)?;
            this.opt.set(&adam, moments);
            Ok(())
        };
        apply(self).map_err(|e| CheckpointError::model_state(false, prefix, e))?;
        self.kept = None;
        self.grads = None;
        Ok(())
    }
}
