//! Generalised advantage estimation (Schulman et al., 2015b) over a rollout with episode statuses.
//!
//! The rollout is one actor's steps in order. `status[t]` says how step `t` left its episode:
//! - `Running`: the trajectory goes on at `t + 1`; the recursion continues (unless `t` is the last
//!   step of the rollout, where it stops and `next_values[t]` bootstraps).
//! - `Truncated`: the episode (or a hindsight segment) was cut; `next_values[t] = V(s_{t+1})`
//!   bootstraps the future and the recursion stops.
//! - `Terminated`: no future; `next_values[t]` is ignored and the recursion stops.
//!
//! `delta_t = r_t + gamma * V(s_{t+1}) * [not terminated] - V(s_t)`,
//! `A_t = delta_t + gamma * lambda * [running and t+1 < T] * A_{t+1}`, returns `A_t + V(s_t)`.

use crate::env::EpisodeStatus;

/// Writes GAE advantages into `advantages`.
///
/// `next_values[t]` must hold `V(s_{t+1})` under the same goal as `values[t]` wherever the
/// recursion uses it: at `Truncated` steps and at the last step of the rollout. Inside an
/// episode it is ignored in favour of `values[t + 1]`, so callers may leave it 0 there.
///
/// ```
/// use hippo_rl::gae::gae;
/// use hippo_rl::env::EpisodeStatus::*;
/// let mut adv = [0.0; 2];
/// gae(&[1.0, 1.0], &[0.0, 0.0], &[0.0, 0.0], &[Running, Terminated], 0.5, 1.0, &mut adv);
/// assert_eq!(adv, [1.5, 1.0]);
/// ```
#[track_caller]
pub fn gae(
    rewards: &[f64],
    values: &[f64],
    next_values: &[f64],
    status: &[EpisodeStatus],
    gamma: f64,
    lambda: f64,
    advantages: &mut [f64],
) {
    let n = rewards.len();
    assert!(
        values.len() == n && next_values.len() == n && status.len() == n && advantages.len() == n,
        "gae: all slices must have the rollout's length {n}"
    );
    let mut next_adv = 0.0;
    for t in (0..n).rev() {
        let last = t + 1 == n;
        let (v_next, carry) = match status[t] {
            EpisodeStatus::Running if !last => (values[t + 1], true),
            EpisodeStatus::Running | EpisodeStatus::Truncated => (next_values[t], false),
            EpisodeStatus::Terminated => (0.0, false),
        };
        let delta = rewards[t] + gamma * v_next - values[t];
        let a = if carry { delta + gamma * lambda * next_adv } else { delta };
        advantages[t] = a;
        next_adv = a;
    }
}

/// `returns[t] = advantages[t] + values[t]`: the value-function targets.
pub fn returns_from(advantages: &[f64], values: &[f64], returns: &mut [f64]) {
    for ((r, a), v) in returns.iter_mut().zip(advantages).zip(values) {
        *r = a + v;
    }
}

/// Indices at which [`gae`] reads `next_values`: truncated steps and a running last step.
/// The pipeline evaluates `V(s_{t+1}, g)` only there.
pub fn bootstrap_points(status: &[EpisodeStatus]) -> Vec<usize> {
    let n = status.len();
    (0..n)
        .filter(|&t| match status[t] {
            EpisodeStatus::Truncated => true,
            EpisodeStatus::Running => t + 1 == n,
            EpisodeStatus::Terminated => false,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use EpisodeStatus::*;

    #[test]
    fn truncation_bootstraps_and_termination_does_not() {
        let mut a = [0.0];
        gae(&[0.0], &[0.0], &[10.0], &[Truncated], 0.9, 0.95, &mut a);
        assert!((a[0] - 9.0).abs() < 1e-12);
        gae(&[0.0], &[0.0], &[10.0], &[Terminated], 0.9, 0.95, &mut a);
        assert_eq!(a[0], 0.0);
    }

    #[test]
    fn bootstrap_points_are_truncations_and_open_end() {
        assert_eq!(bootstrap_points(&[Running, Truncated, Running, Terminated, Running]), vec![1, 4]);
        assert_eq!(bootstrap_points(&[Running, Terminated]), Vec::<usize>::new());
    }
}
