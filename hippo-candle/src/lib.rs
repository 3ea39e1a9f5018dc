//! [`hippo_rl`]'s model traits implemented with [candle](https://github.com/huggingface/candle):
//! a Gaussian policy ([`CandleGaussianPolicy`]) and a value network ([`CandleValueNet`]) whose
//! gradients come from candle's own autodiff and whose updates are candle-nn's `AdamW`.
//!
//! This crate is the worked example of `docs/guide.md` ("Your own network"): it shows how a
//! framework with a graph keeps it between the three calls of the surrogate-gradient protocol
//! (see [`hippo_rl::policy`]):
//!
//! 1. `forward_train` builds the graph and keeps the per-row outputs as tensors,
//! 2. `backward(dlogp, dentropy)` forms the surrogate `sum_i(dlogp_i * logp_i + dentropy_i * H_i)`,
//!    calls candle's `backward` on it, keeps the `GradStore` and returns its squared norm,
//! 3. `apply_gradients(scale, lr)` scales the kept gradients and takes one `AdamW` step
//!    (weight decay 0, which is Adam).
//!
//! Both nets run in `f64` on the CPU and have the architecture of the reference nets
//! ([`hippo_rl::nn::GaussianPolicy`], [`hippo_rl::nn::ValueNet`]): `tanh` hidden layers, a linear
//! output, a state-independent log-std. [`CandleGaussianPolicy::from_reference`] and
//! [`CandleValueNet::from_reference`] copy a reference net's weights, which is how the tests show
//! that log-probabilities, entropies, values and gradients agree to 1e-9.
//!
//! Errors: the traits return no `Result`, and the trainer validates every shape before it calls
//! a model, so a candle error here is a bug; it panics with candle's message.
//!
//! ```
//! use hippo_candle::{CandleGaussianPolicy, CandleValueNet};
//! use hippo_rl::config::HippoConfig;
//! use hippo_rl::envs::{PointReach, RewardType};
//! use hippo_rl::trainer::Trainer;
//! use rand::SeedableRng;
//!
//! let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
//! let policy = CandleGaussianPolicy::new(6, 3, 3, &[16], &mut rng);
//! let value = CandleValueNet::new(6, 3, &[16], &mut rng);
//! let cfg = HippoConfig { n_steps: 64, total_timesteps: 128, eval_episodes: 0, ..HippoConfig::default() };
//! let env = PointReach::new(RewardType::Sparse);
//! let mut trainer = Trainer::new(cfg.check().unwrap(), vec![env], None, policy, value).unwrap();
//! let stats = trainer.train_iteration().unwrap();
//! assert!(stats.policy_loss.is_finite());
//! ```

#![warn(missing_docs)]

mod mlp;
mod policy;
mod value;

pub use mlp::CandleMlp;
pub use policy::CandleGaussianPolicy;
pub use value::CandleValueNet;

/// Unwraps a candle result: the trainer checks shapes before calling a model, so an error here is
/// a bug in this crate, reported with candle's message.
#[track_caller]
pub(crate) fn ok<T>(r: candle_core::Result<T>) -> T {
    match r {
        Ok(v) => v,
        Err(e) => panic!("hippo-candle: candle failed: {e}"),
    }
}

/// The squared L2 norm of every gradient that `grads` holds for `vars`.
pub(crate) fn grad_sq_norm(grads: &candle_core::backprop::GradStore, vars: &[candle_core::Var]) -> f64 {
    vars.iter()
        .filter_map(|v| grads.get(v.as_tensor()))
        .map(|g| ok(ok(g.sqr()).sum_all().and_then(|s| s.to_scalar::<f64>())))
        .sum()
}

/// Multiplies every gradient of `vars` in `grads` by `scale`, in place.
pub(crate) fn scale_grads(grads: &mut candle_core::backprop::GradStore, vars: &[candle_core::Var], scale: f64) {
    if scale == 1.0 {
        return;
    }
    for v in vars {
        if let Some(g) = grads.remove(v.as_tensor()) {
            grads.insert(v.as_tensor(), ok(g.affine(scale, 0.0)));
        }
    }
}

/// candle-nn's `AdamW` with weight decay 0 (so Adam) and the reference nets' betas; `eps` as given.
pub(crate) fn adam(vars: Vec<candle_core::Var>, eps: f64) -> candle_nn::AdamW {
    use candle_nn::Optimizer;
    let params = candle_nn::ParamsAdamW { lr: 3e-4, beta1: 0.9, beta2: 0.999, eps, weight_decay: 0.0 };
    ok(candle_nn::AdamW::new(vars, params))
}

/// Row-major `[obs | goal]` rows of a batch, as one `n x (obs_dim + goal_dim)` tensor.
pub(crate) fn input_tensor(inputs: hippo_rl::policy::Inputs<'_>, device: &candle_core::Device) -> candle_core::Tensor {
    let (n, od, gd) = (inputs.len(), inputs.obs_dim, inputs.goal_dim);
    let mut x = Vec::with_capacity(n * (od + gd));
    for i in 0..n {
        x.extend_from_slice(inputs.obs_row(i));
        x.extend_from_slice(inputs.goal_row(i));
    }
    ok(candle_core::Tensor::from_vec(x, (n, od + gd), device))
}
