//! Hindsight goals and reward relabelling ("hindsight experience justification").
//!
//! All functions work on one *episode piece*: the consecutive steps of one episode that lie inside
//! one rollout. `next_achieved` holds `ag_{t+1}` for each step `t` of the piece, row-major with
//! `goal_dim` columns. The output is, per step, a hindsight goal `g'_t` and whether step `t` closes
//! a segment (the goal changes after it, or the episode ends).

use crate::env::EpisodeStatus;
use rand::{Rng, RngExt};

/// How hindsight goals are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
#[non_exhaustive]
pub enum GoalStrategy {
    /// The paper's: consecutive `horizon`-step segments, aligned to the episode's start; every
    /// step of a segment gets the achieved goal at the segment's end.
    Segment {
        /// The paper's `h`.
        horizon: usize,
    },
    /// The achieved goal at the end of the episode piece (the paper's naive strategy).
    Final,
    /// HER's `future`: `k` relabelled copies; in each, step `t` gets the achieved goal of a
    /// uniformly drawn step in `t..` of the same piece. Every step is its own segment.
    Future {
        /// Number of relabelled copies.
        k: usize,
    },
    /// A control, not hindsight: the "relabelled" copy keeps the original goal `g' = g`, so the
    /// batch is doubled with copies of the original samples. Shows what the doubling alone does.
    Original,
    /// Goals from other episodes, spread out (after HTRPO's goal selection): `k` relabelled copies;
    /// in each, every piece gets one goal for all its steps, drawn uniformly from a pool of up to
    /// `pool` achieved goals of the whole rollout (see [`spread_goals`]). A piece's last step
    /// closes its segment if it ends its episode.
    Spread {
        /// Number of relabelled copies.
        k: usize,
        /// Most goals in the pool.
        pool: usize,
    },
    /// The achieved goal, among those of step `t` and the later steps of its piece, that came
    /// closest to the step's own desired goal (see [`closest_goals`]): the goal is "as near the
    /// target as this episode got from here". Steps share a goal up to the step that achieved it,
    /// which closes their segment, so a relabelled trajectory runs to its goal. One copy.
    Closest,
    /// Goals from other episodes, paired with every episode (HTRPO's hindsight): up to `goals`
    /// achieved goals of the whole rollout, spread out as for [`GoalStrategy::Spread`] (see
    /// [`spread_goals`]), chosen once per rollout; every piece is relabelled with each of them, one
    /// copy per goal, so a copy holds one goal for all its pieces. With
    /// `ImportanceCorrection::PerDecisionWeighted` each goal's weights are then normalised over
    /// the episodes, as in HTRPO's weighted importance sampling. A piece's last step closes its
    /// segment if it ends its episode. A rollout without achieved goals falls back to `Final`.
    Shared {
        /// Most goals (and so copies) per rollout.
        goals: usize,
    },
}

impl GoalStrategy {
    /// How many relabelled copies of each step this strategy makes (for `Shared`, at most this
    /// many: a rollout with fewer distinct achieved goals makes fewer).
    pub fn copies(&self) -> usize {
        match self {
            GoalStrategy::Future { k } | GoalStrategy::Spread { k, .. } => *k,
            GoalStrategy::Shared { goals } => *goals,
            _ => 1,
        }
    }
}

/// How a hindsight segment's end is treated by the GAE of the relabelled samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[non_exhaustive]
pub enum SegmentEnd {
    /// As a truncation: bootstrap with `V(s_end, g')`.
    Bootstrap,
    /// As a termination (what the paper's authors' code did): no future after the segment.
    Terminal,
}

impl SegmentEnd {
    /// The status a step that closes a segment gets in the relabelled trajectory.
    pub fn status(self) -> EpisodeStatus {
        match self {
            SegmentEnd::Bootstrap => EpisodeStatus::Truncated,
            SegmentEnd::Terminal => EpisodeStatus::Terminated,
        }
    }
}

/// Segment goals for one piece. `first_step` is the episode step index of the piece's first step,
/// so that segments are `[0, h), [h, 2h), ...` of the episode whatever the rollout cut.
/// `episode_ends` says whether the piece's last step ends its episode (then it closes a segment;
/// a piece cut by the rollout's end does not).
#[track_caller]
pub fn segment_goals(
    next_achieved: &[f64],
    goal_dim: usize,
    horizon: usize,
    first_step: usize,
    episode_ends: bool,
    goals: &mut [f64],
    closes: &mut [bool],
) {
    assert!(horizon > 0, "segment horizon must be at least 1");
    let len = next_achieved.len() / goal_dim;
    assert!(goals.len() == next_achieved.len() && closes.len() == len, "segment_goals: output lengths");
    let mut start = 0;
    while start < len {
        let ep_t = first_step + start;
        let seg_end_ep = (ep_t / horizon + 1).saturating_mul(horizon); // exclusive, episode index
        let end = (seg_end_ep - first_step).min(len); // exclusive, piece index
        let last = end - 1;
        let src = &next_achieved[last * goal_dim..end * goal_dim];
        for t in start..end {
            goals[t * goal_dim..(t + 1) * goal_dim].copy_from_slice(src);
            closes[t] = false;
        }
        // A segment closes at its natural boundary, or where the episode ends; a piece cut by
        // the rollout's end leaves its last segment open (the next rollout does not continue it).
        closes[last] = first_step + end == seg_end_ep || (end == len && episode_ends);
        start = end;
    }
}

/// The final goal of the piece for every step (the paper's naive strategy).
pub fn final_goals(next_achieved: &[f64], goal_dim: usize, episode_ends: bool, goals: &mut [f64], closes: &mut [bool]) {
    segment_goals(next_achieved, goal_dim, usize::MAX / 2, 0, episode_ends, goals, closes);
}

/// One `future` copy: step `t` gets `ag_{u+1}` with `u` uniform in `t..len`; every step closes
/// its own one-step segment.
pub fn future_goals(next_achieved: &[f64], goal_dim: usize, rng: &mut dyn Rng, goals: &mut [f64], closes: &mut [bool]) {
    let len = next_achieved.len() / goal_dim;
    for t in 0..len {
        let u = rng.random_range(t..len);
        goals[t * goal_dim..(t + 1) * goal_dim].copy_from_slice(&next_achieved[u * goal_dim..(u + 1) * goal_dim]);
        closes[t] = true;
    }
}

/// [`GoalStrategy::Closest`] for one piece: step `t` gets `ag_{u+1}` for the `u` in `t..len` whose
/// `ag_{u+1}` is nearest (Euclidean) to the desired goal `g_u` of its step, the earliest such `u` on a
/// tie. That `u` is the same for every step up to it, so the goals form segments that end where
/// their goal is achieved: step `t` closes its segment when its own `u` is `t`, except the piece's
/// last step, which closes only if `episode_ends` (a piece cut by the rollout leaves its last segment
/// open, as in [`segment_goals`]).
#[track_caller]
pub fn closest_goals(
    next_achieved: &[f64],
    desired: &[f64],
    goal_dim: usize,
    episode_ends: bool,
    goals: &mut [f64],
    closes: &mut [bool],
) {
    let len = next_achieved.len() / goal_dim;
    assert!(
        desired.len() == next_achieved.len() && goals.len() == next_achieved.len() && closes.len() == len,
        "closest_goals: lengths"
    );
    let row = |u: usize| u * goal_dim..(u + 1) * goal_dim;
    let dist2 =
        |u: usize| -> f64 { next_achieved[row(u)].iter().zip(&desired[row(u)]).map(|(a, d)| (a - d) * (a - d)).sum() };
    let mut best = len.wrapping_sub(1);
    let mut best_d = f64::INFINITY;
    for t in (0..len).rev() {
        let d = dist2(t);
        if d <= best_d {
            (best, best_d) = (t, d);
        }
        goals[row(t)].copy_from_slice(&next_achieved[row(best)]);
        closes[t] = best == t && (t + 1 < len || episode_ends);
    }
}

/// Up to `n` achieved goals, spread out, for [`GoalStrategy::Spread`] (row-major, `goal_dim`
/// columns), from `achieved` (every step's achieved goal) and `desired` (every step's goal):
///
/// 1. the distinct achieved goals, two goals being the same when they round to the same multiple
///    of 0.01 in every coordinate (the first of them is kept);
/// 2. those inside the box of the desired goals, in the coordinates where the desired goals vary;
///    if fewer than `n` are inside, the others nearest to the desired goals' mean are added;
/// 3. farthest-point selection: a uniformly drawn first goal, then repeatedly the goal whose
///    distance to the nearest one already chosen is largest (the first such in order).
///
/// Empty when `achieved` is.
pub fn spread_goals(achieved: &[f64], desired: &[f64], goal_dim: usize, n: usize, rng: &mut dyn Rng) -> Vec<f64> {
    let row = |x: &[f64], i: usize| -> Vec<f64> { x[i * goal_dim..(i + 1) * goal_dim].to_vec() };
    let key = |g: &[f64]| -> Vec<i64> { g.iter().map(|v| (v * 100.0).round() as i64).collect() };
    let mut seen = std::collections::HashSet::new();
    let distinct: Vec<Vec<f64>> =
        (0..achieved.len() / goal_dim).map(|i| row(achieved, i)).filter(|g| seen.insert(key(g))).collect();
    let nd = desired.len() / goal_dim;
    let (mut lo, mut hi, mut mean) =
        (vec![f64::INFINITY; goal_dim], vec![f64::NEG_INFINITY; goal_dim], vec![0.0; goal_dim]);
    for i in 0..nd {
        for (j, &v) in desired[i * goal_dim..(i + 1) * goal_dim].iter().enumerate() {
            lo[j] = lo[j].min(v);
            hi[j] = hi[j].max(v);
            mean[j] += v / nd as f64;
        }
    }
    let inside = |g: &[f64]| (0..goal_dim).all(|j| lo[j] == hi[j] || (lo[j] <= g[j] && g[j] <= hi[j]));
    let (mut pool, mut rest): (Vec<Vec<f64>>, Vec<Vec<f64>>) = distinct.into_iter().partition(|g| inside(g));
    if pool.len() < n && nd > 0 {
        let dist = |g: &[f64]| g.iter().zip(&mean).map(|(a, b)| (a - b) * (a - b)).sum::<f64>();
        rest.sort_by(|a, b| dist(a).total_cmp(&dist(b)));
        pool.extend(rest.into_iter().take(n - pool.len()));
    }
    if pool.is_empty() || n == 0 {
        return Vec::new();
    }
    let d2 = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>();
    let first = pool.swap_remove(rng.random_range(0..pool.len()));
    let mut nearest: Vec<f64> = pool.iter().map(|g| d2(g, &first)).collect();
    let mut chosen = first;
    let mut count = 1;
    while count < n && !pool.is_empty() {
        let (best, _) = nearest
            .iter()
            .enumerate()
            .fold((0, f64::NEG_INFINITY), |acc, (i, &d)| if d > acc.1 { (i, d) } else { acc });
        let g = pool.remove(best);
        nearest.remove(best);
        for (d, p) in nearest.iter_mut().zip(&pool) {
            *d = d.min(d2(p, &g));
        }
        chosen.extend(g);
        count += 1;
    }
    chosen
}

/// One goal for every step of a piece ([`GoalStrategy::Spread`]); the last step closes its
/// segment if the piece ends its episode.
pub fn constant_goals(goal: &[f64], episode_ends: bool, goals: &mut [f64], closes: &mut [bool]) {
    for g in goals.chunks_exact_mut(goal.len()) {
        g.copy_from_slice(goal);
    }
    closes.fill(false);
    if let Some(last) = closes.last_mut() {
        *last = episode_ends;
    }
}

/// HTRPO's sparse reward ([`RewardForm::StepsLeft`](crate::config::RewardForm::StepsLeft)): for
/// each step, `horizon - episode_step[t]` where `reached[t]` (the step's next achieved goal reaches
/// its goal), 0 elsewhere. `episode_step[t]` counts from 0, so a goal reached on the first step
/// earns `horizon`, and one reached on the last step of a full episode earns 1.
#[track_caller]
pub fn steps_left_rewards(reached: &[bool], episode_step: &[usize], horizon: usize, rewards: &mut [f64]) {
    assert!(reached.len() == rewards.len() && episode_step.len() == rewards.len(), "steps_left_rewards: lengths");
    for ((r, &hit), &s) in rewards.iter_mut().zip(reached).zip(episode_step) {
        *r = if hit { horizon.saturating_sub(s) as f64 } else { 0.0 };
    }
}

/// The return of one relabelled step under
/// [`FutureReturn::ToArrival`](crate::config::FutureReturn::ToArrival). `rewards[i]` and
/// `reached[i]` are the reward and the arrival of step `t + i` of the episode under step `t`'s
/// hindsight goal (`reached[i]`: `ag_{t+i+1}` reaches it). The result is
/// `sum_{i <= a} gamma^i rewards[i]` for the first `a` with `reached[a]`, the return of the way the
/// episode took to that goal, ended at its first arrival; `None` where no step reaches it.
///
/// ```
/// use hippo_rl::relabel::return_to_arrival;
/// // a -1/0 reward: two steps short of the goal, then there
/// assert_eq!(return_to_arrival(&[-1.0, -1.0, 0.0, -1.0], &[false, false, true, false], 0.5), Some(-1.5));
/// assert_eq!(return_to_arrival(&[-1.0], &[false], 0.5), None);
/// ```
#[track_caller]
pub fn return_to_arrival(rewards: &[f64], reached: &[bool], gamma: f64) -> Option<f64> {
    assert_eq!(rewards.len(), reached.len(), "return_to_arrival: one reward per step");
    let arrival = reached.iter().position(|&hit| hit)?;
    Some(rewards[..=arrival].iter().rev().fold(0.0, |later, &r| r + gamma * later))
}

/// The return of one relabelled step under
/// [`FutureReturn::ToEnd`](crate::config::FutureReturn::ToEnd): `rewards[i]` is the reward of step
/// `t + i` of the episode under step `t`'s hindsight goal, up to the end of the way, and
/// `bootstrap` the critic's value after its last step (0 where the way ends in a termination). The
/// result is `sum_i gamma^i rewards[i] + gamma^n bootstrap`, `n = rewards.len()`.
///
/// ```
/// use hippo_rl::relabel::return_to_end;
/// // a -1/0 reward: one step short of the goal, two steps on it, then the critic's -4
/// assert_eq!(return_to_end(&[-1.0, 0.0, 0.0], -4.0, 0.5), -1.5);
/// assert_eq!(return_to_end(&[], 3.0, 0.5), 3.0);
/// ```
pub fn return_to_end(rewards: &[f64], bootstrap: f64, gamma: f64) -> f64 {
    rewards.iter().rev().fold(bootstrap, |later, &r| r + gamma * later)
}

/// `r'_t = reward(ag_{t+1}, g'_t)` for each step of a piece.
pub fn relabel_rewards(
    next_achieved: &[f64],
    goals: &[f64],
    goal_dim: usize,
    reward: impl Fn(&[f64], &[f64]) -> f64,
    rewards: &mut [f64],
) {
    for (t, r) in rewards.iter_mut().enumerate() {
        let span = t * goal_dim..(t + 1) * goal_dim;
        *r = reward(&next_achieved[span.clone()], &goals[span]);
    }
}

/// Statuses of the relabelled trajectory: a step that ends its episode keeps its status, except
/// that a truncation which also closes a segment follows `segment_end`; any other segment end
/// gets `segment_end.status()`; the rest run on.
pub fn relabelled_status(
    original: &[EpisodeStatus],
    closes: &[bool],
    segment_end: SegmentEnd,
    out: &mut [EpisodeStatus],
) {
    for ((o, &s), &c) in out.iter_mut().zip(original).zip(closes) {
        *o = match s {
            EpisodeStatus::Terminated => EpisodeStatus::Terminated,
            _ if c => segment_end.status(),
            s => s,
        };
    }
}

/// Corrects relabelled statuses (from [`relabelled_status`]) for an env whose goal ends its
/// episodes ([`GoalEnv::terminated`](crate::env::GoalEnv::terminated)): with `ends_original[t]` =
/// `terminated(ag_{t+1}, g_t)` and `ends_hindsight[t]` = `terminated(ag_{t+1}, g'_t)`,
///
/// - a step that reaches its hindsight goal terminates the relabelled episode;
/// - a step that terminated only because it reached the original goal, and does not reach `g'`, is
///   a truncation under `g'` (the episode would have gone on: bootstrap `V(s_{t+1}, g')`);
/// - every other status is kept, terminations for other reasons included.
///
/// With an env whose goal never ends an episode (both slices all `false`) nothing changes.
pub fn goal_termination(
    original: &[EpisodeStatus],
    ends_original: &[bool],
    ends_hindsight: &[bool],
    status: &mut [EpisodeStatus],
) {
    for (t, s) in status.iter_mut().enumerate() {
        if ends_hindsight[t] {
            *s = EpisodeStatus::Terminated;
        } else if original[t] == EpisodeStatus::Terminated && ends_original[t] {
            *s = EpisodeStatus::Truncated;
        }
    }
}

/// `hindsight.end_at_rest`: whether each step's achieved goal has come to rest, i.e. moved by at
/// most `tol` (Euclidean) from `achieved` (`ag_t`) to `next_achieved` (`ag_{t+1}`), rows of
/// `goal_dim`. A `tol` of infinity calls every step at rest.
#[track_caller]
pub fn at_rest(achieved: &[f64], next_achieved: &[f64], goal_dim: usize, tol: f64, out: &mut [bool]) {
    assert!(
        goal_dim > 0 && achieved.len() == next_achieved.len() && achieved.len() == out.len() * goal_dim,
        "at_rest: lengths"
    );
    let rows = achieved.chunks_exact(goal_dim).zip(next_achieved.chunks_exact(goal_dim));
    for (o, (a, b)) in out.iter_mut().zip(rows) {
        let moved2: f64 = a.iter().zip(b).map(|(x, y)| (y - x) * (y - x)).sum();
        *o = moved2.sqrt() <= tol;
    }
}

/// `hindsight.end_at_goal` for one piece: with `reached[t]` = the step's next achieved goal
/// reaches its hindsight goal, the first step of each segment that reaches it terminates (its
/// `status` becomes `Terminated`) and every later step of that segment is marked in `after`
/// (the relabelled trajectory has ended: those samples are left out). A segment ends at a step
/// with `closes[t]`, or at the piece's end. The other statuses are untouched.
#[track_caller]
pub fn end_at_goal(reached: &[bool], closes: &[bool], status: &mut [EpisodeStatus], after: &mut [bool]) {
    let n = reached.len();
    assert!(closes.len() == n && status.len() == n && after.len() == n, "end_at_goal: lengths");
    let mut ended = false;
    for t in 0..n {
        after[t] = ended;
        if !ended && reached[t] {
            status[t] = EpisodeStatus::Terminated;
            ended = true;
        }
        if closes[t] {
            ended = false; // the next step starts a segment with a goal of its own
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ag(len: usize) -> Vec<f64> {
        (0..len).map(|i| i as f64 + 1.0).collect()
    }

    #[test]
    fn segments_align_to_episode_start() {
        // goal_dim 1; piece starts at episode step 3, horizon 4: segments [3], [4..8), [8..10)
        let next = ag(7); // steps 3..10
        let mut g = vec![0.0; 7];
        let mut c = vec![false; 7];
        segment_goals(&next, 1, 4, 3, true, &mut g, &mut c);
        assert_eq!(g, vec![1.0, 5.0, 5.0, 5.0, 5.0, 7.0, 7.0]);
        assert_eq!(c, vec![true, false, false, false, true, false, true]);
    }

    #[test]
    fn piece_cut_by_rollout_does_not_close_its_last_segment() {
        let next = ag(6);
        let mut g = vec![0.0; 6];
        let mut c = vec![false; 6];
        segment_goals(&next, 1, 4, 0, false, &mut g, &mut c);
        assert_eq!(g, vec![4.0, 4.0, 4.0, 4.0, 6.0, 6.0]);
        assert_eq!(c, vec![false, false, false, true, false, false]);
        // ... unless the cut falls exactly on a segment boundary
        segment_goals(&next[..4], 1, 4, 0, false, &mut g[..4], &mut c[..4]);
        assert_eq!(&c[..4], &[false, false, false, true]);
    }
}
