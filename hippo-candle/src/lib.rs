//! [`hippo_rl`]'s model traits implemented with [candle](https://github.com/huggingface/candle):
//! a Gaussian policy ([`CandleGaussianPolicy`]) and a value network ([`CandleValueNet`]) whose
//! gradients come from candle's own autodiff and whose updates are an Adam on candle tensors whose
//! moments a checkpoint saves, so a run resumes exactly.
//!
//! This crate is the worked example of `docs/guide.md` ("Your own network"): it shows how a
//! framework with a graph keeps it between the three calls of the surrogate-gradient protocol
//! (see [`hippo_rl::policy`]):
//!
//! 1. `forward_train` builds the graph and keeps the per-row outputs as tensors,
//! 2. `backward(dlogp, dentropy)` forms the surrogate `sum_i(dlogp_i * logp_i + dentropy_i * H_i)`,
//!    calls candle's `backward` on it, keeps the `GradStore` and returns its squared norm,
//! 3. `apply_gradients(scale, lr)` scales the kept gradients and takes one Adam step.
//!
//! Both nets run in `f64` on the CPU and have the architecture of the reference nets
//! ([`hippo_rl::nn::GaussianPolicy`], [`hippo_rl::nn::ValueNet`]): `tanh` hidden layers, a linear
//! output, a state-independent log-std. [`CandleGaussianPolicy::from_reference`] and
//! [`CandleValueNet::from_reference`] copy a reference net's weights, which is how the tests show
//! that log-probabilities, entropies, values and gradients agree to 1e-9.
//!
//! Errors: every call that runs candle returns `candle_core::Result`. The two nets'
//! [`hippo_rl::policy::Policy::Error`] and [`hippo_rl::policy::ValueFn::Error`] are
//! `candle_core::Error`, so a candle failure inside training (a device out of memory, a kernel
//! error) reaches the caller as [`hippo_rl::TrainError::Model`], naming the model, the call and
//! the iteration, instead of a panic. Wrong input widths remain panics, as in the reference nets:
//! the trainer checks them before it calls a model, so they are programming errors.
//!
//! ```
//! use hippo_candle::{CandleGaussianPolicy, CandleValueNet};
//! use hippo_rl::config::HippoConfig;
//! use hippo_rl::envs::{PointReach, RewardType};
//! use hippo_rl::trainer::Trainer;
//! use rand::SeedableRng;
//!
//! let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
//! let policy = CandleGaussianPolicy::new(6, 3, 3, &[16], &mut rng)?;
//! let value = CandleValueNet::new(6, 3, &[16], &mut rng)?;
//! let cfg = HippoConfig { n_steps: 64, total_timesteps: 128, eval_episodes: 0, ..HippoConfig::default() };
//! let env = PointReach::new(RewardType::Sparse);
//! let mut trainer = Trainer::new(cfg.check()?, vec![env], None, policy, value)?;
//! let stats = trainer.train_iteration()?;
//! assert!(stats.policy_loss.is_finite());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![warn(missing_docs)]

mod adam;
mod flat;
mod mlp;
mod policy;
mod value;

pub use mlp::CandleMlp;
pub use policy::CandleGaussianPolicy;
pub use value::CandleValueNet;

/// The squared L2 norm of every gradient that `grads` holds for `vars`.
pub(crate) fn grad_sq_norm(
    grads: &candle_core::backprop::GradStore,
    vars: &[candle_core::Var],
) -> candle_core::Result<f64> {
    let mut total = 0.0;
    for g in vars.iter().filter_map(|v| grads.get(v.as_tensor())) {
        total += g.sqr()?.sum_all()?.to_scalar::<f64>()?;
    }
    Ok(total)
}

/// Multiplies every gradient of `vars` in `grads` by `scale`, in place.
pub(crate) fn scale_grads(
    grads: &mut candle_core::backprop::GradStore,
    vars: &[candle_core::Var],
    scale: f64,
) -> candle_core::Result<()> {
    if scale == 1.0 {
        return Ok(());
    }
    for v in vars {
        if let Some(g) = grads.remove(v.as_tensor()) {
            grads.insert(v.as_tensor(), g.affine(scale, 0.0)?);
        }
    }
    Ok(())
}

/// Copies a kept gradient (flat, `None` for none kept) into `out`, zeros for none; errors unless
/// the lengths agree.
pub(crate) fn read_flat_gradient(kept: Option<Vec<f64>>, out: &mut [f64]) -> candle_core::Result<()> {
    match kept {
        Some(g) if g.len() == out.len() => out.copy_from_slice(&g),
        Some(g) => {
            return Err(candle_core::Error::msg(format!("a gradient of {} values read into {}", g.len(), out.len())));
        }
        None => out.fill(0.0),
    }
    Ok(())
}

/// Makes the gradients of `vars` in `grads` those of `flat` (the layout of the reference nets,
/// `vars` one after another), starting a store when none is kept; errors unless the lengths agree.
pub(crate) fn write_flat_gradient(
    grads: &mut Option<candle_core::backprop::GradStore>,
    vars: &[candle_core::Var],
    flat: &[f64],
) -> candle_core::Result<()> {
    let like: Vec<candle_core::Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
    let values = flat::from_flat(flat, &like)?;
    let mut store = match grads.take() {
        Some(s) => s,
        // candle makes a store only by a backward pass: that of a zero that depends on a variable
        None => match vars.first() {
            Some(v) => v.as_tensor().affine(0.0, 0.0)?.sum_all()?.backward()?,
            None => return Ok(()),
        },
    };
    for (v, g) in vars.iter().zip(values) {
        store.insert(v.as_tensor(), g);
    }
    *grads = Some(store);
    Ok(())
}

/// Row-major `[obs | goal]` rows of a batch, as one `n x (obs_dim + goal_dim)` tensor.
pub(crate) fn input_tensor(
    inputs: hippo_rl::policy::Inputs<'_>,
    device: &candle_core::Device,
) -> candle_core::Result<candle_core::Tensor> {
    let (n, od, gd) = (inputs.len(), inputs.obs_dim, inputs.goal_dim);
    let mut x = Vec::with_capacity(n * (od + gd));
    for i in 0..n {
        x.extend_from_slice(inputs.obs_row(i));
        x.extend_from_slice(inputs.goal_row(i));
    }
    candle_core::Tensor::from_vec(x, (n, od + gd), device)
}

/// The error of a `backward` called with no `forward_train` kept (a caller out of protocol).
pub(crate) fn no_forward(model: &str) -> candle_core::Error {
    candle_core::Error::msg(format!("{model}::backward needs a forward_train first"))
}
