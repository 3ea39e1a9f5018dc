//! Schedules: the linear anneal over the run (of the learning rate, and of the entropy bonus, which
//! may wait before it falls), and the adaptation of the learning rate to a target KL divergence
//! ([`crate::config::AdaptiveLr`]). Pure functions; the trainer holds the state they update.

use crate::config::AdaptiveLr;

/// The linear anneal: `lr` at iteration 1, falling by `lr / planned` each iteration after, and
/// never below 0. `planned` of 0 is read as 1.
pub fn linear_anneal(lr: f64, iteration: usize, planned: usize) -> f64 {
    let total = planned.max(1) as f64;
    let frac = (1.0 - (iteration as f64 - 1.0) / total).max(0.0);
    lr * frac
}

/// The linear anneal that waits: `v` for the first `from` of the run (a fraction of `planned`
/// iterations), then falling linearly to 0 at the end of the run, and never below 0. With `from`
/// of 0 it is [`linear_anneal`]. `planned` of 0 is read as 1.
///
/// ```
/// use hippo_rl::schedule::{delayed_anneal, linear_anneal};
/// assert_eq!(delayed_anneal(0.05, 3, 10, 0.5), 0.05); // 20 % of the run: still the full value
/// assert!((delayed_anneal(0.05, 9, 10, 0.5) - 0.05 * 0.4).abs() < 1e-15); // 80 %: 0.2 of the 0.5 left
/// assert_eq!(delayed_anneal(0.05, 7, 10, 0.0), linear_anneal(0.05, 7, 10));
/// ```
pub fn delayed_anneal(v: f64, iteration: usize, planned: usize, from: f64) -> f64 {
    let total = planned.max(1) as f64;
    let progress = (iteration as f64 - 1.0) / total;
    let left = 1.0 - progress;
    if progress <= from { v } else { v * (left / (1.0 - from)).max(0.0) }
}

/// The next base learning rate after an iteration whose update measured a mean approximate KL of
/// `kl`: divided by `a.factor` when `kl > 2 * a.target_kl`, multiplied by it when
/// `kl < a.target_kl / 2`, kept otherwise; always within `[a.min_lr, max_lr]`. A non-finite `kl`
/// (an iteration with nothing to learn from) keeps `lr`, clamped.
///
/// ```
/// use hippo_rl::config::AdaptiveLr;
/// use hippo_rl::schedule::adapt_to_kl;
/// let a = AdaptiveLr { target_kl: 0.02, ..AdaptiveLr::default() };
/// assert_eq!(adapt_to_kl(1e-3, 0.1, &a, 1e-3), 1e-3 / 1.5);
/// assert_eq!(adapt_to_kl(1e-3, 0.02, &a, 1e-3), 1e-3);
/// assert_eq!(adapt_to_kl(1e-3, 0.001, &a, 1e-3), 1e-3); // already at the top
/// ```
pub fn adapt_to_kl(lr: f64, kl: f64, a: &AdaptiveLr, max_lr: f64) -> f64 {
    let next = if !kl.is_finite() {
        lr
    } else if kl > 2.0 * a.target_kl {
        lr / a.factor
    } else if kl < 0.5 * a.target_kl {
        lr * a.factor
    } else {
        lr
    };
    next.clamp(a.min_lr, max_lr.max(a.min_lr))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn anneal_starts_at_lr_and_ends_near_zero() {
        assert_eq!(linear_anneal(1.0, 1, 4), 1.0);
        assert_eq!(linear_anneal(1.0, 4, 4), 0.25);
        assert_eq!(linear_anneal(1.0, 9, 4), 0.0);
        assert_eq!(linear_anneal(1.0, 1, 0), 1.0);
    }

    #[test]
    fn the_delayed_anneal_holds_then_falls_to_zero_at_the_end() {
        for it in 1..=12 {
            assert_eq!(delayed_anneal(2.0, it, 8, 0.0), linear_anneal(2.0, it, 8), "iteration {it}");
        }
        // 8 iterations, from 0.5: progress 0, 1/8, .., 4/8 keep the value, then 2 * (1 - p) / 0.5
        let v: Vec<f64> = (1..=9).map(|it| delayed_anneal(2.0, it, 8, 0.5)).collect();
        assert_eq!(&v[..5], &[2.0; 5]);
        for (i, x) in v.iter().enumerate().skip(5) {
            let p = i as f64 / 8.0;
            assert!((x - 2.0 * (1.0 - p) / 0.5).abs() < 1e-12, "iteration {}", i + 1);
        }
        assert_eq!(v[8], 0.0);
        assert_eq!(delayed_anneal(2.0, 20, 8, 0.5), 0.0);
        // it never rises: each iteration's value is at most the one before
        assert!(v.windows(2).all(|w| w[1] <= w[0]));
    }

    #[test]
    fn adapting_moves_by_the_factor_and_stays_in_bounds() {
        let a = AdaptiveLr { target_kl: 0.01, factor: 2.0, min_lr: 1e-4, max_lr: None };
        assert_eq!(adapt_to_kl(1e-3, 0.03, &a, 1e-2), 5e-4);
        assert_eq!(adapt_to_kl(1e-3, 0.004, &a, 1e-2), 2e-3);
        assert_eq!(adapt_to_kl(1e-3, 0.015, &a, 1e-2), 1e-3);
        assert_eq!(adapt_to_kl(1.5e-4, 1.0, &a, 1e-2), 1e-4);
        assert_eq!(adapt_to_kl(8e-3, 0.0, &a, 1e-2), 1e-2);
        assert_eq!(adapt_to_kl(1e-3, f64::NAN, &a, 1e-2), 1e-3);
    }
}
