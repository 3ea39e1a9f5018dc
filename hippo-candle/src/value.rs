//! The value network on candle.

use crate::adam::CandleAdam;
use crate::{CandleMlp, grad_sq_norm, input_tensor, no_forward, read_flat_gradient, scale_grads, write_flat_gradient};
use candle_core::backprop::GradStore;
use candle_core::{Device, Error, Result, Tensor};
use hippo_rl::checkpoint::{CheckpointError, Persist, Tensors};
use hippo_rl::policy::{Inputs, ValueFn};
use rand::Rng;

/// `V(s, g)`: a [`CandleMlp`] of `[obs | goal]` with one linear output, as
/// [`hippo_rl::nn::ValueNet`].
pub struct CandleValueNet {
    obs_dim: usize,
    goal_dim: usize,
    net: CandleMlp,
    opt: CandleAdam,
    device: Device,
    kept: Option<Tensor>,
    grads: Option<GradStore>,
}

impl std::fmt::Debug for CandleValueNet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CandleValueNet")
            .field("obs_dim", &self.obs_dim)
            .field("goal_dim", &self.goal_dim)
            .field("sizes", &self.net.sizes())
            .finish_non_exhaustive()
    }
}

impl CandleValueNet {
    /// A critic for `obs_dim + goal_dim` inputs with the given hidden widths, on the CPU, with
    /// Adam's `eps` 1e-5.
    pub fn new(obs_dim: usize, goal_dim: usize, hidden: &[usize], rng: &mut dyn Rng) -> Result<Self> {
        let device = Device::Cpu;
        let sizes: Vec<usize> = std::iter::once(obs_dim + goal_dim).chain(hidden.iter().copied()).chain([1]).collect();
        let net = CandleMlp::new(&sizes, 1.0, rng, &device)?;
        Self::assemble(obs_dim, goal_dim, net, 1e-5, device)
    }

    /// A copy of a reference critic's weights and Adam `eps` (not its Adam moments).
    pub fn from_reference(reference: &hippo_rl::nn::ValueNet) -> Result<Self> {
        let device = Device::Cpu;
        let net = CandleMlp::from_reference(reference.net(), &device)?;
        Self::assemble(reference.obs_dim(), reference.goal_dim(), net, reference.adam().eps, device)
    }

    fn assemble(obs_dim: usize, goal_dim: usize, net: CandleMlp, eps: f64, device: Device) -> Result<Self> {
        let opt = CandleAdam::new(net.vars(), eps)?;
        Ok(CandleValueNet { obs_dim, goal_dim, net, opt, device, kept: None, grads: None })
    }

    /// Every parameter, flat, in the layout of [`hippo_rl::nn::ValueNet`]'s network.
    pub fn params(&self) -> Result<Vec<f64>> {
        self.net.flat(|v| Some(v.as_tensor().clone()))
    }

    /// The kept gradient (after [`ValueFn::backward`]), flat, in the same layout.
    pub fn gradient(&self) -> Result<Option<Vec<f64>>> {
        let Some(g) = self.grads.as_ref() else { return Ok(None) };
        Ok(Some(self.net.flat(|v| g.get(v.as_tensor()).cloned())?))
    }

    fn values(&self, inputs: Inputs<'_>) -> Result<Tensor> {
        inputs.assert_widths(self.obs_dim, self.goal_dim, "critic");
        self.net.forward(&input_tensor(inputs, &self.device)?)?.flatten_all()
    }
}

impl ValueFn for CandleValueNet {
    type Error = Error;

    fn value(&mut self, inputs: Inputs<'_>, out: &mut [f64]) -> Result<()> {
        out.copy_from_slice(&self.values(inputs)?.detach().to_vec1::<f64>()?);
        Ok(())
    }

    fn forward_train(&mut self, inputs: Inputs<'_>, out: &mut [f64]) -> Result<()> {
        self.kept = None;
        self.grads = None;
        let v = self.values(inputs)?;
        out.copy_from_slice(&v.to_vec1::<f64>()?);
        self.kept = Some(v);
        Ok(())
    }

    fn backward(&mut self, dvalue: &[f64]) -> Result<f64> {
        let v = self.kept.as_ref().ok_or_else(|| no_forward("CandleValueNet"))?;
        let n = v.dims1()?;
        assert_eq!(dvalue.len(), n, "dvalue must hold {n} values (the last forward_train)");
        let c = Tensor::from_slice(dvalue, n, &self.device)?;
        let grads = (v * c)?.sum_all()?.backward()?;
        let norm = grad_sq_norm(&grads, &self.net.vars())?;
        self.grads = Some(grads);
        Ok(norm)
    }

    fn apply_gradients(&mut self, scale: f64, lr: f64) -> Result<()> {
        let Some(mut grads) = self.grads.take() else { return Ok(()) };
        self.kept = None;
        scale_grads(&mut grads, &self.net.vars(), scale)?;
        self.opt.step(&grads, lr)
    }

    fn discard_gradients(&mut self) {
        self.grads = None;
        self.kept = None;
    }

    /// The parameter count, in the layout of [`CandleValueNet::params`].
    fn gradient_len(&self) -> Option<usize> {
        Some(self.net.vars().iter().map(|v| v.as_tensor().elem_count()).sum())
    }

    fn read_gradient(&self, out: &mut [f64]) -> Result<()> {
        read_flat_gradient(self.gradient()?, out)
    }

    fn write_gradient(&mut self, g: &[f64]) -> Result<()> {
        let vars = self.net.vars();
        write_flat_gradient(&mut self.grads, &vars, g)
    }
}

/// The tensors of [`hippo_rl::nn::ValueNet`]: `{prefix}net.*` and `{prefix}adam.*`, so a
/// checkpoint of either loads into the other.
impl Persist for CandleValueNet {
    fn save_state(&self, prefix: &str, out: &mut Tensors) -> std::result::Result<(), CheckpointError> {
        let save = |out: &mut Tensors| -> Result<()> {
            self.net.save(&format!("{prefix}net."), out)?;
            self.opt.save(&format!("{prefix}adam."), out)
        };
        save(out).map_err(|e| CheckpointError::model_state(true, prefix, e))
    }

    fn load_state(&mut self, prefix: &str, from: &Tensors) -> std::result::Result<(), CheckpointError> {
        let layers = self.net.read(&format!("{prefix}net."), from)?;
        let adam = self.opt.read(&format!("{prefix}adam."), from)?;
        let apply = |this: &mut Self| -> Result<()> {
            let moments = this.opt.tensors_of(&adam)?;
            this.net.set_layers(&layers)?;
            this.opt.set(&adam, moments);
            Ok(())
        };
        apply(self).map_err(|e| CheckpointError::model_state(false, prefix, e))?;
        self.kept = None;
        self.grads = None;
        Ok(())
    }
}
