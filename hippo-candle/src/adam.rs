//! Adam on candle `Var`s, with moments that can be saved and restored (candle-nn's `AdamW` keeps
//! its moments private, so a checkpoint could not resume it exactly).

use crate::flat::{from_flat, to_flat};
use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};
use hippo_rl::checkpoint::{CheckpointError, Tensors};

/// Adam (no weight decay) over a fixed list of variables: the update of
/// [`hippo_rl::nn::Adam`], `m = b1 m + (1 - b1) g`, `v = b2 v + (1 - b2) g^2`,
/// `p -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)`.
#[derive(Debug)]
pub(crate) struct CandleAdam {
    vars: Vec<Var>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    t: u64,
    beta1: f64,
    beta2: f64,
    eps: f64,
}

impl CandleAdam {
    /// Moments at 0 for `vars`; betas 0.9 and 0.999 (the reference nets').
    pub(crate) fn new(vars: Vec<Var>, eps: f64) -> Result<Self> {
        let m = vars.iter().map(|v| v.as_tensor().zeros_like()).collect::<Result<Vec<_>>>()?;
        let v = m.clone();
        Ok(CandleAdam { vars, m, v, t: 0, beta1: 0.9, beta2: 0.999, eps })
    }

    /// One step with the gradients in `grads` (a variable without one counts as a zero gradient).
    pub(crate) fn step(&mut self, grads: &GradStore, lr: f64) -> Result<()> {
        let t = self.t + 1;
        let (b1, b2) = (self.beta1, self.beta2);
        let step_size = lr / (1.0 - b1.powf(t as f64));
        let bc2_sqrt = (1.0 - b2.powf(t as f64)).sqrt();
        // compute every new value before changing anything, so that an error leaves the state as it was
        let mut next = Vec::with_capacity(self.vars.len());
        for ((var, m), v) in self.vars.iter().zip(&self.m).zip(&self.v) {
            let p = var.as_tensor();
            let g = match grads.get(p) {
                Some(g) => g.clone(),
                None => p.zeros_like()?,
            };
            let m = (m.affine(b1, 0.0)? + g.affine(1.0 - b1, 0.0)?)?;
            let v = (v.affine(b2, 0.0)? + (g.affine(1.0 - b2, 0.0)? * &g)?)?;
            let denom = (v.sqrt()? / bc2_sqrt)?.affine(1.0, self.eps)?;
            let p = (p - (m.affine(step_size, 0.0)? / denom)?)?;
            next.push((p, m, v));
        }
        for (i, (p, m, v)) in next.into_iter().enumerate() {
            self.vars[i].set(&p)?;
            self.m[i] = m;
            self.v[i] = v;
        }
        self.t = t;
        Ok(())
    }

    /// Tensors `{prefix}m`, `{prefix}v` (flat, in the reference nets' parameter layout),
    /// `{prefix}step` and `{prefix}hyper`, as [`hippo_rl::nn::Adam`] writes them.
    pub(crate) fn save(&self, prefix: &str, out: &mut Tensors) -> Result<()> {
        let (m, v) = (to_flat(&self.m)?, to_flat(&self.v)?);
        out.insert_f64(format!("{prefix}m"), &[m.len()], &m);
        out.insert_f64(format!("{prefix}v"), &[v.len()], &v);
        out.insert_u64(format!("{prefix}step"), &[1], &[self.t]);
        out.insert_f64(format!("{prefix}hyper"), &[3], &[self.beta1, self.beta2, self.eps]);
        Ok(())
    }

    /// What [`CandleAdam::save`] wrote, read and checked; [`CandleAdam::set`] applies it.
    pub(crate) fn read(&self, prefix: &str, from: &Tensors) -> std::result::Result<AdamState, CheckpointError> {
        let n: usize = self.m.iter().map(Tensor::elem_count).sum();
        Ok(AdamState {
            m: from.f64(&format!("{prefix}m"), &[n])?.to_vec(),
            v: from.f64(&format!("{prefix}v"), &[n])?.to_vec(),
            t: from.scalar_u64(&format!("{prefix}step"))?,
            hyper: from.f64(&format!("{prefix}hyper"), &[3])?.to_vec(),
        })
    }

    /// The moments of `s` as tensors shaped like this optimiser's (nothing changes yet).
    pub(crate) fn tensors_of(&self, s: &AdamState) -> Result<(Vec<Tensor>, Vec<Tensor>)> {
        Ok((from_flat(&s.m, &self.m)?, from_flat(&s.v, &self.v)?))
    }

    /// Takes the state read by [`CandleAdam::read`], with its moments from [`CandleAdam::tensors_of`].
    pub(crate) fn set(&mut self, s: &AdamState, moments: (Vec<Tensor>, Vec<Tensor>)) {
        (self.m, self.v) = moments;
        self.t = s.t;
        (self.beta1, self.beta2, self.eps) = (s.hyper[0], s.hyper[1], s.hyper[2]);
    }
}

/// An optimiser state read from a checkpoint, not yet applied.
pub(crate) struct AdamState {
    m: Vec<f64>,
    v: Vec<f64>,
    t: u64,
    hyper: Vec<f64>,
}
