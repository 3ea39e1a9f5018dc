//! Reference networks on faer: the [`Policy`](crate::policy::Policy) and
//! [`ValueFn`](crate::policy::ValueFn) implementations the trainer uses by default.
//!
//! - [`Mlp`]: tanh MLP with orthogonal init, batch-major (one sample per row), hand-written
//!   backward pass.
//! - [`Adam`]: the optimiser, over flat parameter storage.
//! - [`GaussianPolicy`]: diagonal Gaussian with an MLP mean and a state-independent log-std.
//! - [`CategoricalPolicy`]: softmax over `n` discrete actions with MLP logits.
//! - [`ValueNet`]: an MLP critic `V(s, g)`.
//! - [`RunningNorm`]: running mean / variance normalisation of observations and goals.
//!
//! Every network computes in `f64` unless cast: `GaussianPolicy::new(..).cast::<f32>()` (and the
//! same on [`ValueNet`], [`CategoricalPolicy`], [`Mlp`], [`Adam`]) gives the same model with `f32`
//! weights, activations, gradients and Adam moments, about twice as fast for wide networks. The
//! traits still speak `f64` ([`Real`] says where the precision applies).
//!
//! All products use `Par::Seq` (parallelise across environments instead) and every buffer is
//! kept between calls, so a training step allocates nothing once the largest batch has been seen.
//!
//! # Gradients do not accumulate across minibatches
//!
//! [`GaussianPolicy`] and [`ValueNet`] *overwrite* their kept gradient in each `backward`; it is
//! cleared again by `apply_gradients` and `discard_gradients`. (The lower-level [`Mlp::backward`]
//! adds to its gradient buffer; the wrappers zero it first.)

mod adam;
mod categorical;
mod gaussian;
mod mlp;
mod normalize;
mod real;
mod value;

pub use adam::Adam;
pub use categorical::CategoricalPolicy;
pub use gaussian::GaussianPolicy;
pub use mlp::{Mlp, orthogonal};
pub use normalize::RunningNorm;
pub use real::{Precision, Real};
pub use value::ValueNet;

use crate::policy::Inputs;
use faer::{MatMut, MatRef};

/// Writes the rows `[obs_i, goal_i]` of `inputs` into `x` (`n x (obs_dim + goal_dim)`), rounded to
/// the network's precision.
fn fill_inputs<T: Real>(inputs: Inputs<'_>, mut x: MatMut<'_, T>) {
    let n = inputs.len();
    let (od, gd) = (inputs.obs_dim, inputs.goal_dim);
    let mut fill = |src: &[f64], width: usize, first_col: usize| {
        let src = MatRef::from_row_major_slice(src, n, width);
        for j in 0..width {
            for i in 0..n {
                x[(i, first_col + j)] = T::from_f64(src[(i, j)]);
            }
        }
    };
    fill(inputs.obs, od, 0);
    if gd > 0 {
        fill(inputs.goals, gd, od);
    }
}

/// Writes `parts`, one after another, into `out` as `f64` (the flat gradient of
/// [`crate::policy::Policy::read_gradient`]); panics unless the lengths add up.
#[track_caller]
fn read_flat<T: Real>(parts: &[&[T]], out: &mut [f64]) {
    let n: usize = parts.iter().map(|p| p.len()).sum();
    assert_eq!(out.len(), n, "the flat gradient holds {n} values");
    for (o, &x) in out.iter_mut().zip(parts.iter().flat_map(|p| p.iter())) {
        *o = x.to_f64();
    }
}

/// Overwrites `parts`, one after another, from `g`, rounded to the network's precision (the
/// inverse of [`read_flat`]); panics unless the lengths add up.
#[track_caller]
fn write_flat<T: Real>(g: &[f64], parts: &mut [&mut [T]]) {
    let n: usize = parts.iter().map(|p| p.len()).sum();
    assert_eq!(g.len(), n, "the flat gradient holds {n} values");
    for (p, &x) in parts.iter_mut().flat_map(|p| p.iter_mut()).zip(g) {
        *p = T::from_f64(x);
    }
}
