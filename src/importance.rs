//! Importance weights of relabelled samples and the log-ratio guard.
//!
//! `log_ratio_t = log pi_old(a_t | s_t, g'_t) - log pi_b(a_t | s_t, g_t)`: how much more (or less)
//! likely the behaviour's action is under the hindsight goal. The weights carry no gradient.

use crate::config::ImportanceCorrection;
use std::ops::Range;

/// Why a sample was left out of the batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Rejection {
    /// A log-probability or log-ratio was NaN or infinite.
    NonFinite,
    /// The action was far less likely under the hindsight goal than under the original one.
    LogRatio,
}

/// The guard: `None` keeps the sample. `goal_log_ratio = log pi_old(a|s,g') - log pi_old(a|s,g)`.
pub fn guard(logp_goal: f64, logp_orig: f64, max_goal_log_ratio: Option<f64>) -> Option<Rejection> {
    let lr = logp_goal - logp_orig;
    if !(logp_goal.is_finite() && logp_orig.is_finite() && lr.is_finite()) {
        return Some(Rejection::NonFinite);
    }
    match max_goal_log_ratio {
        Some(b) if lr < -b => Some(Rejection::LogRatio),
        _ => None,
    }
}

/// Writes the importance weight of each step of a relabelled trajectory into `weights`.
/// `pieces` are its episode pieces (for the per-decision product) and `episode_step` the index of
/// each step in its episode (the per-decision weights are normalised across pieces at each index).
/// Non-finite log-ratios give weight 0 (such samples are dropped by the guard anyway).
///
/// A piece that starts mid-episode (the first of a rollout, whose episode began in the previous
/// iteration) starts its per-decision product at its own first step: the earlier steps are not in
/// the rollout, and were drawn by an older policy. At each episode step its product is normalised
/// together with those of the pieces that started with their episode, which hold more factors.
pub fn importance_weights(
    correction: ImportanceCorrection,
    log_ratio: &[f64],
    pieces: &[Range<usize>],
    episode_step: &[usize],
    weights: &mut [f64],
) {
    let kept = vec![true; log_ratio.len()];
    importance_weights_of_kept(correction, log_ratio, pieces, episode_step, &kept, weights)
}

/// [`importance_weights`] for a trajectory of which only the steps marked in `kept` enter the
/// batch (the others left out by the hindsight filters: `end_at_goal`, `drop_achieved_goals`,
/// `relabel_failed_only`). The per-decision products still run over every step, since every
/// action was taken, but each episode step's normaliser is the mean over the kept steps only,
/// as HTRPO masks its weights before it normalises them; a step not kept gets weight 0. The other
/// corrections do not depend on `kept`. With every step kept this is [`importance_weights`].
pub fn importance_weights_of_kept(
    correction: ImportanceCorrection,
    log_ratio: &[f64],
    pieces: &[Range<usize>],
    episode_step: &[usize],
    kept: &[bool],
    weights: &mut [f64],
) {
    match correction {
        ImportanceCorrection::None => weights.fill(1.0),
        ImportanceCorrection::Truncated { max } => {
            let log_max = max.ln();
            for (w, &lr) in weights.iter_mut().zip(log_ratio) {
                *w = if lr.is_finite() { lr.min(log_max).exp() } else { 0.0 };
            }
        }
        ImportanceCorrection::PerDecisionWeighted => {
            per_decision_weighted(log_ratio, pieces, episode_step, kept, weights)
        }
    }
}

fn per_decision_weighted(
    log_ratio: &[f64],
    pieces: &[Range<usize>],
    episode_step: &[usize],
    kept: &[bool],
    weights: &mut [f64],
) {
    // cumulative log-products along each piece
    let mut cum = vec![0.0; log_ratio.len()];
    for p in pieces {
        let mut acc = 0.0;
        for t in p.clone() {
            acc += log_ratio[t];
            cum[t] = acc;
        }
    }
    // log-mean-exp across pieces at each episode step
    let max_step = episode_step.iter().copied().max().unwrap_or(0);
    let mut peak = vec![f64::NEG_INFINITY; max_step + 1];
    for (t, &c) in cum.iter().enumerate() {
        if c.is_finite() && kept[t] {
            peak[episode_step[t]] = peak[episode_step[t]].max(c);
        }
    }
    let mut sum = vec![0.0; max_step + 1];
    let mut count = vec![0usize; max_step + 1];
    for (t, &c) in cum.iter().enumerate() {
        if !kept[t] {
            continue;
        }
        let k = episode_step[t];
        if c.is_finite() {
            sum[k] += (c - peak[k]).exp();
        }
        count[k] += 1;
    }
    for (t, w) in weights.iter_mut().enumerate() {
        let k = episode_step[t];
        let c = cum[t];
        *w = if kept[t] && c.is_finite() && sum[k] > 0.0 {
            let log_mean = peak[k] + (sum[k] / count[k] as f64).ln();
            (c - log_mean).exp()
        } else {
            0.0
        };
    }
}

/// `hindsight.rare_goals` ([`crate::config::RareGoals`]): raises the weights of the kept relabelled
/// samples whose hindsight goal lies where few of the kept goals do. The goal space is cut into
/// cubes of side `cell` (coordinate `j` of goal `g` falls in cube `floor(g_j / cell)`); a sample
/// whose cube holds `n` of the kept goals, where the occupied cubes hold `m` on average, has its
/// weight multiplied by `m / n`, held to `[1, max_weight]`. A goal in a crowded cube keeps its
/// weight; a goal that few samples share (a block lifted once in a rollout, say) counts as if its
/// cube were as full as the average one, up to `max_weight` times. Samples not kept, and
/// non-finite goals, are left as they are. `goals` is row-major with `goal_dim` columns.
#[track_caller]
pub fn rare_goal_weights(
    goals: &[f64],
    goal_dim: usize,
    kept: &[bool],
    cell: f64,
    max_weight: f64,
    weights: &mut [f64],
) {
    let n = kept.len();
    assert!(goal_dim > 0 && goals.len() == n * goal_dim && weights.len() == n, "rare_goal_weights: lengths");
    let key = |t: usize| -> Option<Vec<i64>> {
        let g = &goals[t * goal_dim..(t + 1) * goal_dim];
        g.iter().all(|v| v.is_finite()).then(|| g.iter().map(|v| (v / cell).floor() as i64).collect())
    };
    let keys: Vec<Option<Vec<i64>>> = (0..n).map(|t| if kept[t] { key(t) } else { None }).collect();
    let mut counts: std::collections::HashMap<&[i64], usize> = std::collections::HashMap::new();
    for k in keys.iter().flatten() {
        *counts.entry(k.as_slice()).or_default() += 1;
    }
    if counts.is_empty() {
        return;
    }
    let mean = counts.values().sum::<usize>() as f64 / counts.len() as f64;
    for (w, k) in weights.iter_mut().zip(&keys) {
        if let Some(k) = k {
            *w *= (mean / counts[k.as_slice()] as f64).clamp(1.0, max_weight);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::ops::Range;

    #[test]
    fn truncated_weights_are_capped() {
        let mut w = [0.0; 3];
        importance_weights(
            ImportanceCorrection::Truncated { max: 2.0 },
            &[0.0, 5.0, f64::NAN],
            &[Range { start: 0, end: 3 }],
            &[0, 1, 2],
            &mut w,
        );
        assert_eq!(w[0], 1.0);
        assert!((w[1] - 2.0).abs() < 1e-12);
        assert_eq!(w[2], 0.0);
    }

    #[test]
    fn a_piece_cut_mid_episode_restarts_its_product_and_is_normalised_with_whole_ones() {
        // piece 0..2 is the tail of an episode (episode steps 3 and 4); piece 2..7 a whole episode
        let lr = [0.4, -0.1, 0.2, -0.3, 0.1, 0.5, -0.2];
        let steps = [3, 4, 0, 1, 2, 3, 4];
        let mut w = [0.0; 7];
        importance_weights(ImportanceCorrection::PerDecisionWeighted, &lr, &[0..2, 2..7], &steps, &mut w);
        // the products, written out: the cut piece's from its own first step
        let cut = [lr[0], lr[0] + lr[1]];
        let whole: Vec<f64> = (0..5).map(|k| lr[2..=2 + k].iter().sum()).collect();
        for (j, k) in [(0usize, 3usize), (1, 4)] {
            let mean = (cut[j].exp() + whole[k].exp()) / 2.0;
            assert!((w[j] - cut[j].exp() / mean).abs() < 1e-12, "cut piece at episode step {k}");
            assert!((w[2 + k] - whole[k].exp() / mean).abs() < 1e-12, "whole piece at episode step {k}");
        }
        // steps only the whole piece reaches are its own mean: weight 1
        for k in 0..3 {
            assert!((w[2 + k] - 1.0).abs() < 1e-12, "episode step {k}");
        }
    }

    #[test]
    fn per_decision_weights_average_one_at_each_step() {
        // two pieces of two steps, at episode steps 0 and 1
        let lr = [0.5, -0.2, -1.0, 0.3];
        let mut w = [0.0; 4];
        importance_weights(ImportanceCorrection::PerDecisionWeighted, &lr, &[0..2, 2..4], &[0, 1, 0, 1], &mut w);
        assert!(((w[0] + w[2]) / 2.0 - 1.0).abs() < 1e-12);
        assert!(((w[1] + w[3]) / 2.0 - 1.0).abs() < 1e-12);
        // ratio of products is preserved within a time step
        assert!((w[1] / w[3] - ((0.5f64 - 0.2) - (-1.0 + 0.3)).exp()).abs() < 1e-9);
    }

    proptest::proptest! {
        #[test]
        fn kept_weights_average_one_over_the_kept_steps(
            lr in proptest::collection::vec(-3.0f64..3.0, 12),
            kept in proptest::collection::vec(proptest::bool::ANY, 12),
        ) {
            // three whole episodes of four steps
            let pieces = [0..4, 4..8, 8..12];
            let steps: Vec<usize> = (0..12).map(|t| t % 4).collect();
            let mut w = [0.0; 12];
            importance_weights_of_kept(ImportanceCorrection::PerDecisionWeighted, &lr, &pieces, &steps, &kept, &mut w);
            for k in 0..4 {
                let at: Vec<usize> = (0..12).filter(|&t| steps[t] == k && kept[t]).collect();
                if !at.is_empty() {
                    let mean = at.iter().map(|&t| w[t]).sum::<f64>() / at.len() as f64;
                    proptest::prop_assert!((mean - 1.0).abs() < 1e-9, "episode step {}: mean {}", k, mean);
                }
            }
            for t in 0..12 {
                if !kept[t] {
                    proptest::prop_assert_eq!(w[t], 0.0);
                }
            }
            // a left-out step still counts in its piece's product: the ratio of two kept weights
            // at one episode step is that of their whole products
            for k in 0..4 {
                let (a, b) = (k, 4 + k);
                if kept[a] && kept[b] {
                    let prod = |p: usize| lr[4 * p..=4 * p + k].iter().sum::<f64>();
                    proptest::prop_assert!(((w[a] / w[b]).ln() - (prod(0) - prod(1))).abs() < 1e-9);
                }
            }
            // every step kept: the plain weights
            let mut all = [0.0; 12];
            let mut plain = [0.0; 12];
            importance_weights_of_kept(ImportanceCorrection::PerDecisionWeighted, &lr, &pieces, &steps, &[true; 12], &mut all);
            importance_weights(ImportanceCorrection::PerDecisionWeighted, &lr, &pieces, &steps, &mut plain);
            proptest::prop_assert_eq!(all, plain);
        }
    }

    #[test]
    fn guard_drops_non_finite_and_unlikely() {
        assert_eq!(guard(f64::NEG_INFINITY, 0.0, None), Some(Rejection::NonFinite));
        assert_eq!(guard(-10.0, 0.0, Some(5.0)), Some(Rejection::LogRatio));
        assert_eq!(guard(-4.0, 0.0, Some(5.0)), None);
        assert_eq!(guard(10.0, 0.0, Some(5.0)), None);
    }

    #[test]
    fn a_goal_alone_in_its_cube_is_raised_to_the_average_cube_and_crowded_ones_keep_their_weight() {
        // cube side 0.05: five goals in one cube, one in another, one left out, one non-finite
        #[rustfmt::skip]
        let rows: [[f64; 2]; 8] = [
            [0.01, 0.01], [0.02, 0.02], [0.03, 0.03], [0.04, 0.04], [0.045, 0.01], // cube (0, 0)
            [0.21, 0.01], // cube (4, 0)
            [0.21, 0.01], // the same cube, not kept
            [f64::NAN, 0.0],
        ];
        let goals = rows.concat();
        let kept = [true, true, true, true, true, true, false, true];
        let mut w = [0.5, 1.0, 1.0, 1.0, 1.0, 2.0, 1.0, 1.0];
        rare_goal_weights(&goals, 2, &kept, 0.05, 10.0, &mut w);
        // occupied cubes hold 5 and 1: mean 3; the crowded cube's factor 3/5 is held up to 1
        assert_eq!(&w[..5], &[0.5, 1.0, 1.0, 1.0, 1.0]);
        assert!((w[5] - 2.0 * 3.0).abs() < 1e-12);
        assert_eq!(w[6], 1.0, "a sample not kept is left alone");
        assert_eq!(w[7], 1.0, "a non-finite goal is left alone");
        // and the cap
        let mut w = [1.0; 8];
        rare_goal_weights(&goals, 2, &kept, 0.05, 2.0, &mut w);
        assert_eq!(w[5], 2.0);
    }

    proptest::proptest! {
        #[test]
        fn rare_goal_factors_lie_in_their_bounds_and_depend_only_on_the_cube(
            coords in proptest::collection::vec(-3i32..3, 2..80),
            max_weight in 1.0f64..20.0,
        ) {
            let goals: Vec<f64> = coords.iter().map(|&c| c as f64 * 0.1 + 0.03).collect();
            let n = goals.len();
            let kept = vec![true; n];
            let mut w = vec![1.0; n];
            rare_goal_weights(&goals, 1, &kept, 0.1, max_weight, &mut w);
            let count = |c: i32| coords.iter().filter(|&&d| d == c).count() as f64;
            let cubes: std::collections::BTreeSet<i32> = coords.iter().copied().collect();
            let mean = n as f64 / cubes.len() as f64;
            for (i, &c) in coords.iter().enumerate() {
                proptest::prop_assert!(w[i] >= 1.0 && w[i] <= max_weight);
                let expected = (mean / count(c)).clamp(1.0, max_weight);
                proptest::prop_assert!((w[i] - expected).abs() < 1e-12);
            }
        }

        #[test]
        fn cubes_equally_full_keep_every_weight(cubes in 1usize..8, per in 1usize..6) {
            let goals: Vec<f64> = (0..cubes * per).map(|i| (i / per) as f64 + 0.5).collect();
            let kept = vec![true; goals.len()];
            let mut w = vec![0.7; goals.len()];
            rare_goal_weights(&goals, 1, &kept, 1.0, 10.0, &mut w);
            proptest::prop_assert!(w.iter().all(|&x| x == 0.7));
        }
    }
}
