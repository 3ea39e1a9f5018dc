//! The maths of the natural-gradient policy step ([`PolicyStep::NaturalGradient`]), as pure
//! functions: the surrogate gain and the KL estimate of a step, conjugate gradients for the step's
//! direction, its length under the KL bound, and the line search's acceptance test.
//!
//! With normalised weights `w_i` (summing to 1), log-probabilities `l_i` under the new policy and
//! `l_i^old` under the policy that the batch's advantages `A_i` were computed for:
//!
//! - gain `L = sum_i w_i exp(l_i - l_i^old) A_i`, whose gradient at the old policy is
//!   `g = sum_i w_i A_i grad l_i`;
//! - KL estimate `K = sum_i w_i (l_i - l_i^old)^2 / 2` (HTRPO's), whose Hessian at the old policy is
//!   the weighted Fisher matrix `F = sum_i w_i grad l_i grad l_i^T`;
//! - direction `x` solving `(F + damping I) x = g` by conjugate gradients, and the step
//!   `beta x` with `beta = sqrt(2 max_kl / x^T F x)`, so that the quadratic model of `K` at the
//!   step is `max_kl`;
//! - a backtracking line search over `beta x / 2^k` that takes the first step whose gain is
//!   positive, at least `accept_ratio` of the gain `g . step` that the gradient predicts, and whose
//!   KL is within `1.5 max_kl`; none found, the policy stays as it was.
//!
//! [`PolicyStep::NaturalGradient`]: crate::config::PolicyStep::NaturalGradient

use crate::policy::{Inputs, Policy};

/// `w` scaled to sum to 1 (all zeros when they sum to 0 or to something non-finite).
pub fn normalized_weights(w: &[f64]) -> Vec<f64> {
    let sum: f64 = w.iter().sum();
    if sum > 0.0 && sum.is_finite() { w.iter().map(|x| x / sum).collect() } else { vec![0.0; w.len()] }
}

/// The surrogate gain `sum_i w_i exp(clamp(l_i - l_i^old)) A_i`, the log-ratio clamped to
/// `[-max_log_ratio, max_log_ratio]` before `exp` (as the clipped surrogate's guard).
pub fn surrogate_gain(logp: &[f64], logp_old: &[f64], adv: &[f64], w: &[f64], max_log_ratio: f64) -> f64 {
    gain_terms(logp, logp_old, adv, w, max_log_ratio).sum()
}

/// The terms `w_i exp(clamp(l_i - l_i^old)) A_i` of [`surrogate_gain`]; each is also the gain's
/// derivative with respect to `l_i` (inside the clamp), what the step backpropagates.
pub fn gain_terms<'a>(
    logp: &'a [f64],
    logp_old: &'a [f64],
    adv: &'a [f64],
    w: &'a [f64],
    max_log_ratio: f64,
) -> impl Iterator<Item = f64> + 'a {
    assert!(logp.len() == logp_old.len() && logp.len() == adv.len() && logp.len() == w.len(), "one value per sample");
    (0..logp.len()).map(move |i| w[i] * (logp[i] - logp_old[i]).clamp(-max_log_ratio, max_log_ratio).exp() * adv[i])
}

/// HTRPO's KL estimate `sum_i w_i (l_i - l_i^old)^2 / 2`.
pub fn kl_estimate(logp: &[f64], logp_old: &[f64], w: &[f64]) -> f64 {
    assert!(logp.len() == logp_old.len() && logp.len() == w.len(), "one value per sample");
    logp.iter().zip(logp_old).zip(w).map(|((l, o), w)| 0.5 * w * (l - o) * (l - o)).sum()
}

/// The dot product of two vectors.
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "vectors of one length");
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Solves `A x = b` for a symmetric positive-definite `A` given only as its product `avp(v, out)`
/// (`out = A v`), by at most `iters` conjugate-gradient iterations from `x = 0`, stopping once the
/// squared residual falls below `residual_tol`. Errors of `avp` stop it.
pub fn conjugate_gradient<E>(
    b: &[f64],
    iters: usize,
    residual_tol: f64,
    mut avp: impl FnMut(&[f64], &mut [f64]) -> Result<(), E>,
) -> Result<Vec<f64>, E> {
    let n = b.len();
    let (mut x, mut r, mut p, mut ap) = (vec![0.0; n], b.to_vec(), b.to_vec(), vec![0.0; n]);
    let mut rr = dot(&r, &r);
    for _ in 0..iters {
        if rr < residual_tol {
            break;
        }
        avp(&p, &mut ap)?;
        let pap = dot(&p, &ap);
        if !(pap > 0.0 && pap.is_finite()) {
            break; // not positive along p (or not finite): keep what was found
        }
        let alpha = rr / pap;
        for i in 0..n {
            x[i] += alpha * p[i];
            r[i] -= alpha * ap[i];
        }
        let rr_new = dot(&r, &r);
        let mu = rr_new / rr;
        for i in 0..n {
            p[i] = r[i] + mu * p[i];
        }
        rr = rr_new;
    }
    Ok(x)
}

/// The factor `beta = sqrt(2 max_kl / xFx)` that takes direction `x` (with `xFx = x^T F x`) to a
/// step whose quadratic KL model is `max_kl`; `None` when `xFx` is not positive and finite.
pub fn step_scale(max_kl: f64, xfx: f64) -> Option<f64> {
    (xfx > 0.0 && xfx.is_finite()).then(|| (2.0 * max_kl / xfx).sqrt())
}

/// Whether the line search takes a step: its gain `actual` is positive and at least
/// `accept_ratio * expected` (the gain predicted by the gradient), and its KL estimate `kl` is
/// finite and within `1.5 * max_kl`.
pub fn accept_step(actual: f64, expected: f64, kl: f64, max_kl: f64, accept_ratio: f64) -> bool {
    actual.is_finite() && actual > 0.0 && actual >= accept_ratio * expected && kl.is_finite() && kl <= 1.5 * max_kl
}

/// The central finite-difference directional derivative `(f(+eps) - f(-eps)) / (2 eps)` of each
/// value, from the values at `theta + eps v` and `theta - eps v`, into `out`.
pub fn central_difference(plus: &[f64], minus: &[f64], eps: f64, out: &mut [f64]) {
    assert!(plus.len() == minus.len() && plus.len() == out.len(), "one value per sample");
    for ((o, p), m) in out.iter_mut().zip(plus).zip(minus) {
        *o = (p - m) / (2.0 * eps);
    }
}

/// The finite-difference step for direction `v` at parameters `theta`: `1e-5 * max(1, |theta|_inf)
/// / |v|_inf`, so that no parameter moves by more than `1e-5` of the parameters' scale. `None`
/// for a zero or non-finite `v`.
pub fn difference_step(theta: &[f64], v: &[f64]) -> Option<f64> {
    let vmax = v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let tmax = theta.iter().fold(1.0f64, |m, x| m.max(x.abs()));
    (vmax > 0.0 && vmax.is_finite()).then(|| 1e-5 * tmax / vmax)
}

/// Buffers of [`fisher_vector_product`], kept between calls.
#[derive(Debug, Default)]
pub struct FisherScratch {
    plus: Vec<f64>,
    minus: Vec<f64>,
    jv: Vec<f64>,
    moved: Vec<f64>,
    entropy: Vec<f64>,
}

/// `out = (F + damping I) v` with `F = sum_i w_i grad l_i grad l_i^T` the weighted Fisher matrix
/// of the log-probabilities `l_i = log pi(a_i | s_i, g_i)` at the parameters `theta` (the policy's
/// own, [`Policy::read_params`]), through the policy's protocol alone: the directional
/// derivatives `grad l_i . v` by central differences of [`Policy::log_prob`] at `theta +- eps v`
/// ([`difference_step`]), then backpropagated as `dL/dl_i = w_i (grad l_i . v)`.
///
/// The policy must hold a [`Policy::forward_train`] of these inputs and actions at `theta`; it is
/// left with its parameters at `theta` and the product as its kept gradient. `v` of zeros (or
/// non-finite) gives `damping v`. Differences in `f64` are accurate to about `1e-9` of the
/// product; a policy computing in `f32` gives a noisier product.
#[allow(clippy::too_many_arguments)]
pub fn fisher_vector_product<P: Policy + ?Sized>(
    policy: &mut P,
    inputs: Inputs<'_>,
    actions: &[f64],
    w: &[f64],
    theta: &[f64],
    v: &[f64],
    damping: f64,
    scratch: &mut FisherScratch,
    out: &mut [f64],
) -> Result<(), P::Error> {
    let n = inputs.len();
    let FisherScratch { plus, minus, jv, moved, entropy } = scratch;
    for b in [&mut *plus, &mut *minus, &mut *jv, &mut *entropy] {
        b.resize(n, 0.0);
    }
    moved.resize(theta.len(), 0.0);
    if let Some(eps) = difference_step(theta, v) {
        for (sign, dst) in [(1.0, &mut *plus), (-1.0, &mut *minus)] {
            for ((m, t), x) in moved.iter_mut().zip(theta).zip(v) {
                *m = t + sign * eps * x;
            }
            policy.write_params(moved)?;
            policy.log_prob(inputs, actions, dst, entropy)?;
        }
        policy.write_params(theta)?;
        central_difference(plus, minus, eps, jv);
        for (j, wi) in jv.iter_mut().zip(w) {
            *j *= wi;
        }
        entropy.fill(0.0);
        policy.backward(jv, entropy)?;
        policy.read_gradient(out)?;
    } else {
        out.fill(0.0);
    }
    for (o, x) in out.iter_mut().zip(v) {
        *o += damping * x;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn matvec(a: &[Vec<f64>], v: &[f64], out: &mut [f64]) {
        for (o, row) in out.iter_mut().zip(a) {
            *o = dot(row, v);
        }
    }

    #[test]
    fn the_gain_at_the_old_policy_is_the_weighted_advantage_and_the_kl_is_zero() {
        let (l, a, w) = ([-1.0, -2.0, 0.5], [1.0, -3.0, 2.0], normalized_weights(&[1.0, 2.0, 1.0]));
        assert!((surrogate_gain(&l, &l, &a, &w, 20.0) - (0.25 - 1.5 + 0.5)).abs() < 1e-15);
        assert_eq!(kl_estimate(&l, &l, &w), 0.0);
        let moved = [-0.5, -2.0, 0.5];
        assert!((kl_estimate(&moved, &l, &w) - 0.25 * 0.5 * 0.25).abs() < 1e-15);
        // the clamp bounds the ratio
        let far = [100.0, -2.0, 0.5];
        assert!((surrogate_gain(&far, &l, &a, &w, 2.0) - (0.25 * 2f64.exp() - 1.5 + 0.5)).abs() < 1e-12);
    }

    #[test]
    fn weights_that_sum_to_nothing_normalise_to_zeros() {
        assert_eq!(normalized_weights(&[0.0, 0.0]), vec![0.0, 0.0]);
        assert_eq!(normalized_weights(&[1.0, f64::INFINITY]), vec![0.0, 0.0]);
        assert_eq!(normalized_weights(&[1.0, 3.0]), vec![0.25, 0.75]);
    }

    proptest! {
        /// On an SPD matrix of size n, n iterations of CG solve the system.
        #[test]
        fn conjugate_gradient_solves_spd_systems(
            seed in proptest::collection::vec(-1.0f64..1.0, 16),
            b in proptest::collection::vec(-1.0f64..1.0, 4),
            damping in 0.01f64..1.0,
        ) {
            // A = M^T M + damping I
            let m: Vec<Vec<f64>> = seed.chunks(4).map(|c| c.to_vec()).collect();
            let a: Vec<Vec<f64>> = (0..4).map(|i| (0..4).map(|j| {
                (0..4).map(|k| m[k][i] * m[k][j]).sum::<f64>() + if i == j { damping } else { 0.0 }
            }).collect()).collect();
            let x = conjugate_gradient(&b, 8, 1e-30, |v, out| { matvec(&a, v, out); Ok::<_, ()>(()) }).unwrap();
            let mut ax = vec![0.0; 4];
            matvec(&a, &x, &mut ax);
            for (p, q) in ax.iter().zip(&b) {
                prop_assert!((p - q).abs() < 1e-7, "{ax:?} against {b:?}");
            }
        }

        /// The step scale puts the quadratic model of the KL at the bound.
        #[test]
        fn the_scaled_step_meets_the_kl_bound(
            x in proptest::collection::vec(-1.0f64..1.0, 3),
            d in proptest::collection::vec(0.1f64..2.0, 3),
            max_kl in 1e-6f64..0.1,
        ) {
            let xfx: f64 = x.iter().zip(&d).map(|(x, d)| x * d * x).sum();
            prop_assume!(xfx > 1e-9);
            let beta = step_scale(max_kl, xfx).unwrap();
            prop_assert!((0.5 * beta * beta * xfx - max_kl).abs() <= 1e-12 * max_kl.max(1.0));
        }
    }

    #[test]
    fn a_step_is_taken_only_when_it_gains_enough_within_the_bound() {
        assert!(accept_step(0.5, 1.0, 0.01, 0.01, 0.1));
        assert!(!accept_step(0.05, 1.0, 0.01, 0.01, 0.1), "too little of the predicted gain");
        assert!(!accept_step(-0.1, -1.0, 0.01, 0.01, 0.1), "a loss is never a step");
        assert!(!accept_step(0.5, 1.0, 0.016, 0.01, 0.1), "beyond 1.5 max_kl");
        assert!(!accept_step(0.5, 1.0, f64::NAN, 0.01, 0.1));
        assert_eq!(step_scale(0.01, 0.0), None);
        assert_eq!(step_scale(0.01, f64::NAN), None);
    }

    #[test]
    fn central_differences_are_exact_on_quadratics() {
        // f(t) = 3 t^2 + 2 t at t = 1 +- eps: derivative 8
        let eps = 1e-3;
        let f = |t: f64| 3.0 * t * t + 2.0 * t;
        let mut out = [0.0];
        central_difference(&[f(1.0 + eps)], &[f(1.0 - eps)], eps, &mut out);
        assert!((out[0] - 8.0).abs() < 1e-9);
        assert_eq!(difference_step(&[0.5, -4.0], &[0.0, 2.0]), Some(1e-5 * 4.0 / 2.0));
        assert_eq!(difference_step(&[0.5], &[0.0]), None);
    }
}
