//! Exploration bonuses added to the rewards the trainer learns from (never to what it reports):
//! [`travel_bonus`], a reward for moving the achieved goal, for tasks whose object rarely moves
//! under exploration ([`crate::config::TravelBonus`]). Pure functions; the trainer applies them to
//! the original samples and to every relabelled copy alike.

use crate::config::TravelBonus;

/// Adds `scale * min(|ag_{t+1} - ag_t|, max_step)` (the Euclidean distance the achieved goal moved
/// on step `t`, counted up to `max_step`) to `rewards[t]`, for each step of the row-major `achieved`
/// and `next_achieved` (`goal_dim` wide). The cap makes the bonus say *that* the object moves more
/// than how fast: without it an object knocked off the table earns most (its fall is the longest
/// move). The bonus does not look at any goal, so every copy of a step gets the same one; a `scale`
/// of 0 leaves `rewards` as they are.
///
/// ```
/// use hippo_rl::bonus::travel_bonus;
/// let mut r = vec![-1.0, -1.0, -1.0];
/// // the object moves 0.005 along x, then 0.05 (counted as 0.01), then stays
/// let (a, b) = ([0.0, 0.0, 0.005, 0.0, 0.055, 0.0], [0.005, 0.0, 0.055, 0.0, 0.055, 0.0]);
/// travel_bonus(&a, &b, 2, 10.0, 0.01, &mut r);
/// assert!((r[0] - (-1.0 + 0.05)).abs() < 1e-12);
/// assert!((r[1] - (-1.0 + 0.1)).abs() < 1e-12);
/// assert_eq!(r[2], -1.0);
/// ```
pub fn travel_bonus(
    achieved: &[f64],
    next_achieved: &[f64],
    goal_dim: usize,
    scale: f64,
    max_step: f64,
    rewards: &mut [f64],
) {
    debug_assert_eq!(achieved.len(), next_achieved.len());
    debug_assert_eq!(achieved.len(), rewards.len() * goal_dim);
    if scale == 0.0 {
        return;
    }
    for (t, r) in rewards.iter_mut().enumerate() {
        let (a, b) = (&achieved[t * goal_dim..(t + 1) * goal_dim], &next_achieved[t * goal_dim..(t + 1) * goal_dim]);
        let d2: f64 = a.iter().zip(b).map(|(x, y)| (y - x) * (y - x)).sum();
        *r += scale * d2.sqrt().min(max_step);
    }
}

/// The travel bonus's scale at `iteration` of `planned`: `b.scale`, held for the first
/// `b.anneal_from` of the run and then falling linearly to 0 at its end
/// ([`crate::schedule::delayed_anneal`]), or constant where `anneal_from` is `None`.
///
/// ```
/// use hippo_rl::bonus::travel_scale;
/// use hippo_rl::config::TravelBonus;
/// let b = TravelBonus { scale: 2.0, max_step: 0.01, anneal_from: Some(0.5) };
/// assert_eq!(travel_scale(&b, 3, 10), 2.0);
/// assert!((travel_scale(&b, 9, 10) - 2.0 * 0.4).abs() < 1e-12);
/// assert_eq!(travel_scale(&TravelBonus { anneal_from: None, ..b }, 9, 10), 2.0);
/// ```
pub fn travel_scale(b: &TravelBonus, iteration: usize, planned: usize) -> f64 {
    match b.anneal_from {
        Some(from) => crate::schedule::delayed_anneal(b.scale, iteration, planned, from),
        None => b.scale,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// The bonus is the scale times the distance moved up to the cap, whatever the rewards
        /// before, never above `scale * max_step`, and the same for a step and its reverse.
        #[test]
        fn bonus_is_scaled_capped_distance(
            a in proptest::collection::vec(-1.0f64..1.0, 6),
            b in proptest::collection::vec(-1.0f64..1.0, 6),
            r0 in proptest::collection::vec(-1.0f64..0.0, 2),
            scale in 0.0f64..20.0,
            max_step in 0.001f64..3.0,
        ) {
            let mut fwd = r0.clone();
            travel_bonus(&a, &b, 3, scale, max_step, &mut fwd);
            let mut back = r0.clone();
            travel_bonus(&b, &a, 3, scale, max_step, &mut back);
            for t in 0..2 {
                let d = ((0..3).map(|i| (b[t * 3 + i] - a[t * 3 + i]).powi(2)).sum::<f64>()).sqrt();
                prop_assert!((fwd[t] - r0[t] - scale * d.min(max_step)).abs() < 1e-12);
                prop_assert!(fwd[t] >= r0[t] && fwd[t] - r0[t] <= scale * max_step + 1e-12);
                prop_assert!((fwd[t] - back[t]).abs() < 1e-12);
            }
        }

        /// The scale never rises over the run, stays within [0, scale], and ends near 0 when annealed.
        #[test]
        fn scale_falls_to_zero(scale in 0.0f64..20.0, from in 0.0f64..0.99, planned in 1usize..500) {
            let b = TravelBonus { scale, max_step: 0.01, anneal_from: Some(from) };
            let mut last = f64::INFINITY;
            for it in 1..=planned {
                let s = travel_scale(&b, it, planned);
                prop_assert!(s <= last + 1e-12 && s >= 0.0 && s <= scale);
                last = s;
            }
            prop_assert!(travel_scale(&b, planned + 1, planned) == 0.0);
        }
    }

    #[test]
    fn a_still_object_earns_nothing() {
        let g = [0.3, -0.2, 0.42, 0.3, -0.2, 0.42];
        let mut r = vec![-1.0, 0.0];
        travel_bonus(&g, &g, 3, 5.0, 0.01, &mut r);
        assert_eq!(r, vec![-1.0, 0.0]);
    }
}
