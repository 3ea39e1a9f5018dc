//! The stages that turn one rollout into relabelled samples, in the order the trainer runs them:
//! hindsight goals, the rewards and statuses under them, then (after the recomputation under `g'`)
//! the filters that leave a sample out, each with its own counter.

use crate::config::{HindsightConfig, RewardForm};
use crate::env::{EpisodeStatus, GoalEnv};
use crate::importance::{Rejection, guard};
use crate::relabel::{
    GoalStrategy, at_rest, closest_goals, constant_goals, end_at_goal, final_goals, future_goals, goal_termination,
    relabel_rewards, relabelled_status, return_to_arrival, return_to_end, segment_goals, spread_goals,
    steps_left_rewards,
};
use crate::rollout::Rollout;
use crate::stats::GuardCounts;
use rand::{Rng, RngExt};
use std::ops::Range;

/// The hindsight goal `g'_t` of every step (row-major) and whether step `t` closes its segment,
/// piece by piece with `strategy`. `shared` is this copy's goal for [`GoalStrategy::Shared`]
/// (see [`shared_goals`]; `None` when the rollout gave none: then `Final`); other strategies
/// ignore it.
pub(super) fn hindsight_goals(
    r: &Rollout,
    pieces: &[Range<usize>],
    strategy: GoalStrategy,
    shared: Option<&[f64]>,
    rng: &mut dyn Rng,
) -> (Vec<f64>, Vec<bool>) {
    let gd = r.goal_dim;
    let mut goals = vec![0.0; r.len() * gd];
    let mut closes = vec![false; r.len()];
    let pool = match strategy {
        GoalStrategy::Spread { pool, .. } => spread_goals(&r.next_achieved, &r.desired, gd, pool, rng),
        _ => Vec::new(),
    };
    for p in pieces {
        let next = Rollout::rows(&r.next_achieved, gd, p);
        let ends = r.status[p.end - 1].is_done();
        let g = &mut goals[p.start * gd..p.end * gd];
        let c = &mut closes[p.clone()];
        match strategy {
            GoalStrategy::Segment { horizon } => segment_goals(next, gd, horizon, r.episode_step[p.start], ends, g, c),
            GoalStrategy::Final => final_goals(next, gd, ends, g, c),
            GoalStrategy::Future { .. } => future_goals(next, gd, rng, g, c),
            GoalStrategy::Original => g.copy_from_slice(Rollout::rows(&r.desired, gd, p)),
            GoalStrategy::Closest => closest_goals(next, Rollout::rows(&r.desired, gd, p), gd, ends, g, c),
            GoalStrategy::Spread { .. } if pool.is_empty() => final_goals(next, gd, ends, g, c),
            GoalStrategy::Spread { .. } => {
                let i = rng.random_range(0..pool.len() / gd);
                constant_goals(&pool[i * gd..(i + 1) * gd], ends, g, c)
            }
            GoalStrategy::Shared { .. } => match shared {
                Some(goal) => constant_goals(goal, ends, g, c),
                None => final_goals(next, gd, ends, g, c),
            },
        }
    }
    (goals, closes)
}

/// The goals of a rollout's copies for [`GoalStrategy::Shared`] (row-major, one per copy): up to
/// `goals` of its achieved goals, spread out; empty for any other strategy, where each copy draws
/// its own goals.
pub(super) fn shared_goals(r: &Rollout, strategy: GoalStrategy, rng: &mut dyn Rng) -> Vec<f64> {
    match strategy {
        GoalStrategy::Shared { goals } => spread_goals(&r.next_achieved, &r.desired, r.goal_dim, goals, rng),
        _ => Vec::new(),
    }
}

/// The rewards `r(ag_{t+1}, g'_t)` and the statuses of the relabelled trajectory: segment ends as
/// `h.segment_end` says, and goal terminations moved to where `g'` is reached.
pub(super) fn relabelled_outcome<E: GoalEnv>(
    r: &Rollout,
    goals: &[f64],
    closes: &[bool],
    h: &HindsightConfig,
    env: &E,
) -> (Vec<f64>, Vec<EpisodeStatus>) {
    let (gd, n) = (r.goal_dim, r.len());
    let mut rewards = vec![0.0; n];
    relabel_rewards(&r.next_achieved, goals, gd, |a, d| env.reward(a, d), &mut rewards);
    let mut status = vec![EpisodeStatus::Running; n];
    relabelled_status(&r.status, closes, h.segment_end, &mut status);
    let ends = |goals: &[f64]| -> Vec<bool> {
        (0..n).map(|t| env.terminated(&r.next_achieved[t * gd..(t + 1) * gd], &goals[t * gd..(t + 1) * gd])).collect()
    };
    goal_termination(&r.status, &ends(&r.desired), &ends(goals), &mut status);
    (rewards, status)
}

/// `hindsight.reward_form`: the rewards of `r` under `goals` (its own goals or hindsight ones) in
/// that form, or `None` for the env's own (`env.reward(ag_{t+1}, g_t)`, which the caller has).
pub(super) fn formed_rewards<E: GoalEnv>(r: &Rollout, goals: &[f64], form: RewardForm, env: &E) -> Option<Vec<f64>> {
    match form {
        RewardForm::StepsLeft => {
            let gd = r.goal_dim;
            let reached: Vec<bool> = (0..r.len())
                .map(|t| env.is_success(&r.next_achieved[t * gd..(t + 1) * gd], &goals[t * gd..(t + 1) * gd]))
                .collect();
            let mut out = vec![0.0; r.len()];
            steps_left_rewards(&reached, &r.episode_step, env.spec().max_episode_steps, &mut out);
            Some(out)
        }
        RewardForm::Env => None,
    }
}

/// `hindsight.future_return: ToArrival`: each relabelled step's reward becomes the discounted
/// return of the way its episode took from the step to the first step of its piece that reaches
/// the step's goal, under that goal (the env's rewards, or `form`'s), and the step terminates
/// there. A step whose goal no later step of its piece reaches keeps its one-step reward and status.
#[allow(clippy::too_many_arguments)]
pub(super) fn returns_to_arrival<E: GoalEnv>(
    r: &Rollout,
    pieces: &[Range<usize>],
    goals: &[f64],
    form: RewardForm,
    gamma: f64,
    env: &E,
    rewards: &mut [f64],
    status: &mut [EpisodeStatus],
) {
    let gd = r.goal_dim;
    let horizon = env.spec().max_episode_steps;
    let (mut way, mut hit) = (Vec::new(), Vec::new());
    for p in pieces {
        for t in p.clone() {
            let goal = &goals[t * gd..(t + 1) * gd];
            way.clear();
            hit.clear();
            for j in t..p.end {
                let ag = &r.next_achieved[j * gd..(j + 1) * gd];
                let reached = env.is_success(ag, goal);
                way.push(env.reward(ag, goal));
                hit.push(reached);
                if reached {
                    break;
                }
            }
            if form == RewardForm::StepsLeft {
                steps_left_rewards(&hit, &r.episode_step[t..t + hit.len()], horizon, &mut way);
            }
            if let Some(ret) = return_to_arrival(&way, &hit, gamma) {
                rewards[t] = ret;
                status[t] = EpisodeStatus::Terminated;
            }
        }
    }
}

/// `hindsight.future_return: ToEnd`, the env's half: for each step `t` of `r`, the discounted
/// return of the way its episode took from `t` to the end of its piece under the step's goal
/// ([`return_to_end`] with the critic's value still out), and where that value comes in: the row
/// of `r.next_obs` after the way's last step and its discount `gamma^n`. `None` where the way ends
/// in a termination: a step after which the env would end the episode under the step's goal (the
/// way stops there), or a piece that the env ended for a reason other than the original goal.
pub(super) fn ways_to_end<E: GoalEnv>(
    r: &Rollout,
    pieces: &[Range<usize>],
    goals: &[f64],
    gamma: f64,
    env: &E,
) -> Vec<(f64, Option<(usize, f64)>)> {
    let gd = r.goal_dim;
    let row = |v: &[f64], j: usize| -> Vec<f64> { v[j * gd..(j + 1) * gd].to_vec() };
    let mut out = vec![(0.0, None); r.len()];
    let mut way = Vec::new();
    for p in pieces {
        let last = p.end - 1;
        let ended_otherwise = r.status[last] == EpisodeStatus::Terminated
            && !env.terminated(&row(&r.next_achieved, last), &row(&r.desired, last));
        for t in p.clone() {
            let goal = &goals[t * gd..(t + 1) * gd];
            way.clear();
            let mut terminal = ended_otherwise;
            for j in t..p.end {
                let ag = &r.next_achieved[j * gd..(j + 1) * gd];
                way.push(env.reward(ag, goal));
                if env.terminated(ag, goal) {
                    terminal = true;
                    break;
                }
            }
            let bootstrap = (!terminal).then(|| (t + way.len() - 1, gamma.powi(way.len() as i32)));
            out[t] = (return_to_end(&way, 0.0, gamma), bootstrap);
        }
    }
    out
}

/// `hindsight.end_at_goal`: ends each relabelled trajectory at the first step that reaches its
/// goal (in `status`, piece by piece) and returns the steps after it, which are left out. With
/// `rest_tol` (`hindsight.end_at_rest`) only a step whose achieved goal came to rest reaches it.
pub(super) fn ended_at_goal<E: GoalEnv>(
    r: &Rollout,
    pieces: &[Range<usize>],
    goals: &[f64],
    closes: &[bool],
    rest_tol: Option<f64>,
    env: &E,
    status: &mut [EpisodeStatus],
) -> Vec<bool> {
    let gd = r.goal_dim;
    let mut reached: Vec<bool> = (0..r.len())
        .map(|t| env.is_success(&r.next_achieved[t * gd..(t + 1) * gd], &goals[t * gd..(t + 1) * gd]))
        .collect();
    if let Some(tol) = rest_tol {
        let mut rest = vec![false; r.len()];
        at_rest(&r.achieved, &r.next_achieved, gd, tol, &mut rest);
        reached.iter_mut().zip(&rest).for_each(|(reach, &still)| *reach &= still);
    }
    let mut after = vec![false; r.len()];
    for p in pieces {
        end_at_goal(&reached[p.clone()], &closes[p.clone()], &mut status[p.clone()], &mut after[p.clone()]);
    }
    after
}

/// `hindsight.relabel_failed_only`: the steps of every piece that reached its own goal (they give no
/// relabelled samples).
pub(super) fn of_succeeded_pieces<E: GoalEnv>(r: &Rollout, pieces: &[Range<usize>], env: &E) -> Vec<bool> {
    let gd = r.goal_dim;
    let mut out = vec![false; r.len()];
    for p in pieces {
        let last = (p.end - 1) * gd..p.end * gd;
        if env.is_success(&r.next_achieved[last.clone()], &r.desired[last]) {
            out[p.clone()].fill(true);
        }
    }
    out
}

/// `hindsight.drop_unseen_goals`: whether each step's own goal `g_t` was achieved by some step of
/// the rollout (`is_success(ag_{u+1}, g_t)` for some `u`). Steps that share the previous step's
/// goal share its verdict.
pub(super) fn seen_goals<E: GoalEnv>(r: &Rollout, env: &E) -> Vec<bool> {
    let gd = r.goal_dim;
    let mut out = vec![false; r.len()];
    for t in 0..r.len() {
        let g = &r.desired[t * gd..(t + 1) * gd];
        out[t] = if t > 0 && g == &r.desired[(t - 1) * gd..t * gd] {
            out[t - 1]
        } else {
            r.next_achieved.chunks_exact(gd).any(|a| env.is_success(a, g))
        };
    }
    out
}

/// `hindsight.drop_solved_starts`: whether each step's episode began with its goal already
/// achieved (`is_success(ag, g_t)` at the first step of the step's piece: the episode's first step,
/// or the rollout's first for an episode that began in the rollout before). A piece is judged
/// again where its goal changes.
pub(super) fn solved_starts<E: GoalEnv>(r: &Rollout, env: &E) -> Vec<bool> {
    let gd = r.goal_dim;
    let mut out = vec![false; r.len()];
    for t in 0..r.len() {
        let g = &r.desired[t * gd..(t + 1) * gd];
        let continues = t > 0
            && r.episode_step[t] != 0
            && r.status[t - 1] == EpisodeStatus::Running
            && g == &r.desired[(t - 1) * gd..t * gd];
        out[t] = if continues { out[t - 1] } else { env.is_success(&r.achieved[t * gd..(t + 1) * gd], g) };
    }
    out
}

/// `hindsight.drop_achieved_goals`: the steps whose hindsight goal was already achieved when the
/// step began.
pub(super) fn achieved_at_start<E: GoalEnv>(r: &Rollout, goals: &[f64], env: &E) -> Vec<bool> {
    let gd = r.goal_dim;
    (0..r.len()).map(|t| env.is_success(&r.achieved[t * gd..(t + 1) * gd], &goals[t * gd..(t + 1) * gd])).collect()
}

/// Why a relabelled sample is left out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum LeftOut {
    /// Its piece reached its own goal (`relabel_failed_only`).
    Succeeded,
    /// Its goal was achieved when the step began (`drop_achieved_goals`).
    Achieved,
    /// Its relabelled trajectory had already reached its goal (`end_at_goal`).
    AfterGoal,
    /// A log-probability, log-ratio or weight was not finite.
    NonFinite,
    /// The action was far less likely under `g'` than under `g` (`max_goal_log_ratio`).
    LogRatio,
}

impl LeftOut {
    /// Counts one sample left out for this reason.
    pub(super) fn count(self, c: &mut GuardCounts) {
        match self {
            LeftOut::Succeeded => c.skipped_succeeded += 1,
            LeftOut::Achieved => c.dropped_achieved += 1,
            LeftOut::AfterGoal => c.dropped_after_goal += 1,
            LeftOut::NonFinite => c.dropped_non_finite += 1,
            LeftOut::LogRatio => c.dropped_log_ratio += 1,
        }
    }
}

/// What happens to one relabelled sample: the filters in order (its piece succeeded, its goal
/// already achieved, its trajectory already at its goal, the log-ratio guard, whose drop
/// `h.guard_spares_positive` lifts for a positive advantage, then a non-finite weight). `Ok(spared)` keeps it, `spared` saying whether
/// the guard was lifted for it.
#[allow(clippy::too_many_arguments)]
pub(super) fn verdict(
    succeeded: bool,
    achieved: bool,
    after_goal: bool,
    logp_goal: f64,
    logp_orig: f64,
    adv: f64,
    weight: f64,
    h: &HindsightConfig,
) -> Result<bool, (LeftOut, bool)> {
    if succeeded {
        return Err((LeftOut::Succeeded, false));
    }
    if achieved {
        return Err((LeftOut::Achieved, false));
    }
    if after_goal {
        return Err((LeftOut::AfterGoal, false));
    }
    let mut spared = false;
    let mut g = guard(logp_goal, logp_orig, h.max_goal_log_ratio);
    if g == Some(Rejection::LogRatio) && h.guard_spares_positive && adv > 0.0 {
        // an action the policy should take under g' but does not yet: kept
        spared = true;
        g = None;
    }
    match g {
        Some(Rejection::NonFinite) => Err((LeftOut::NonFinite, spared)),
        Some(Rejection::LogRatio) => Err((LeftOut::LogRatio, spared)),
        None if !weight.is_finite() => Err((LeftOut::NonFinite, spared)),
        None => Ok(spared),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// Two pieces (the tail of an episode, then one whole episode cut by the rollout), goals 1-d
    /// and distinct at every step.
    fn rollout() -> Rollout {
        let (od, gd, ad, n) = (1, 1, 1, 6);
        let mut r = Rollout::new(od, gd, ad);
        (r.obs, r.next_obs, r.actions, r.logp_behaviour, r.rewards) =
            (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![-1.0; n]);
        r.desired = vec![0.5; n];
        r.achieved = (0..n).map(|t| t as f64 * 0.1).collect();
        r.next_achieved = (0..n).map(|t| (t + 1) as f64 * 0.1).collect();
        use EpisodeStatus::{Running, Terminated};
        r.status = vec![Running, Terminated, Running, Running, Running, Running];
        r.episode_step = vec![8, 9, 0, 1, 2, 3];
        r
    }

    #[test]
    fn the_reward_form_takes_success_and_the_episode_length_from_the_env() {
        // one bit: the episode lasts T = 1 step, and a step succeeds where its next bit is the goal's
        let env = crate::envs::BitFlip::new(1).unwrap();
        let mut r = rollout();
        r.next_achieved = vec![1.0, 0.0, 1.0, 1.0, 0.0, 1.0];
        let goals = vec![1.0; 6];
        assert_eq!(formed_rewards(&r, &goals, RewardForm::Env, &env), None, "the env's rewards stand");
        // episode steps 8, 9, 0, 1, 2, 3: only the reached step at index 0 of its episode has a step left
        assert_eq!(formed_rewards(&r, &goals, RewardForm::StepsLeft, &env).unwrap(), [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]);
    }

    /// A goal env of one coordinate whose goal never ends an episode (as in `Fetch*-v4`): reward 0
    /// within 0.05 of the goal, -1 otherwise. Only its rewards are read.
    struct Line(crate::env::EnvSpec);

    impl GoalEnv for Line {
        type Error = std::convert::Infallible;
        fn spec(&self) -> &crate::env::EnvSpec {
            &self.0
        }
        fn reset(&mut self, _: &mut dyn Rng) -> Result<crate::env::GoalObs, Self::Error> {
            unreachable!("the stages only read rewards")
        }
        fn step(&mut self, _: &[f64]) -> Result<crate::env::Step, Self::Error> {
            unreachable!("the stages only read rewards")
        }
        fn reward(&self, a: &[f64], d: &[f64]) -> f64 {
            if (a[0] - d[0]).abs() <= 0.05 { 0.0 } else { -1.0 }
        }
        fn is_success(&self, a: &[f64], d: &[f64]) -> bool {
            self.reward(a, d) == 0.0
        }
    }

    #[test]
    fn a_solved_start_marks_every_step_of_its_piece_and_no_other() {
        let line = Line(crate::env::EnvSpec::new(1, 1, crate::env::ActionSpace::uniform_box(1, -1.0, 1.0), 10));
        // pieces [0, 2) (an episode begun before the rollout, ended at index 1) and [2, 6); ag_t
        // is 0.1 t, the goal 0.5: neither piece starts within 0.05 of it
        let mut r = rollout();
        assert_eq!(solved_starts(&r, &line), [false; 6]);
        // the second piece starts at its goal: all its steps, whatever the object does after
        r.desired[2..].fill(0.2);
        assert_eq!(solved_starts(&r, &line), [false, false, true, true, true, true]);
        // the first piece's first step stands in for its episode's start
        r.desired[..2].fill(0.0);
        assert_eq!(solved_starts(&r, &line), [true; 6]);
        // a new episode at index 4 without a terminal step before it (an actor's reset) is judged
        // afresh, and so is a goal changed within an episode
        r.episode_step[4] = 0;
        assert_eq!(solved_starts(&r, &line)[4..], [false, false]);
        r.episode_step[4] = 2;
        r.desired[3..].fill(0.5);
        // the new goal is not achieved where it is set (ag 0.3); that index 5 reaches it later does
        // not make a solved start
        assert_eq!(solved_starts(&r, &line), [true, true, true, false, false, false]);
    }

    #[test]
    fn the_way_to_the_end_runs_past_the_goal_to_the_pieces_end_and_bootstraps_there() {
        let line = Line(crate::env::EnvSpec::new(1, 1, crate::env::ActionSpace::uniform_box(1, -1.0, 1.0), 10));
        let mut r = rollout();
        // pieces [0, 2) (ended by the env at index 1) and [2, 6) (cut by the rollout's end)
        r.next_achieved = vec![0.0, 1.0, 0.0, 1.0, 1.0, 0.0];
        let goals = vec![1.0; 6];
        let ways = ways_to_end(&r, &r.pieces(), &goals, 0.5, &line);
        // the env ended the first piece, and not for its goal: no value after it
        assert_eq!(ways[..2], [(-1.0, None), (0.0, None)]);
        // the second: -1, 0, 0, -1 from index 2 (the goal held for two steps, then left), and V
        // after index 5 at gamma^4; each later step a shorter way to the same end
        assert_eq!(
            ways[2..],
            [(-1.125, Some((5, 0.0625))), (-0.25, Some((5, 0.125))), (-0.5, Some((5, 0.25))), (-1.0, Some((5, 0.5)))]
        );
        // where the goal ends the episode (one bit: the episode ends where the bit is the goal's),
        // the way stops at the first arrival, with no value after it
        let bit = crate::envs::BitFlip::new(1).unwrap();
        let ways = ways_to_end(&r, &r.pieces(), &goals, 0.5, &bit);
        assert_eq!(ways[2..4], [(-1.0, None), (0.0, None)]);
        assert_eq!(ways[5], (-1.0, Some((5, 0.5))));
        // a piece that the env ended for reaching its own goal goes on under another goal: the
        // critic's value after it counts
        r.desired[1] = 1.0;
        let mut other = goals.clone();
        other[1] = 0.0;
        assert_eq!(ways_to_end(&r, &r.pieces(), &other, 0.5, &bit)[1], (-1.0, Some((1, 0.5))));
    }

    #[test]
    fn the_return_to_arrival_runs_each_step_to_its_goal_within_its_piece() {
        // one bit (-1/0 reward, success where the bit is the goal's); pieces [0, 2) and [2, 6)
        let env = crate::envs::BitFlip::new(1).unwrap();
        let mut r = rollout();
        r.next_achieved = vec![0.0, 1.0, 0.0, 0.0, 1.0, 0.0];
        let goals = vec![1.0; 6];
        let mut rewards = vec![7.0; 6];
        let mut status = vec![EpisodeStatus::Truncated; 6];
        returns_to_arrival(&r, &r.pieces(), &goals, RewardForm::Env, 0.5, &env, &mut rewards, &mut status);
        // step 0 arrives a step later, step 1 at once; the second piece arrives at its step 4 (index
        // 4), and not again: step 5 keeps its one-step reward and status (the piece ends first)
        assert_eq!(rewards, [-1.0, 0.0, -1.5, -1.0, 0.0, 7.0]);
        use EpisodeStatus::{Terminated, Truncated};
        assert_eq!(status, [Terminated, Terminated, Terminated, Terminated, Terminated, Truncated]);
        // the first piece does not look into the second (where goal 0 is reached at index 2)
        let mut goals = goals;
        goals[0] = 0.0; // reached at once (index 0)
        goals[1] = 0.0; // its bit is 1, and its piece ends there: no arrival
        let (mut rewards, mut status) = (vec![7.0; 6], vec![Truncated; 6]);
        returns_to_arrival(&r, &r.pieces(), &goals, RewardForm::Env, 0.5, &env, &mut rewards, &mut status);
        assert_eq!((rewards[0], status[0]), (0.0, Terminated));
        assert_eq!((rewards[1], status[1]), (7.0, Truncated));
    }

    #[test]
    fn shared_goals_give_every_piece_of_a_copy_one_goal_of_the_rollout() {
        let r = rollout();
        let pieces = r.pieces();
        assert_eq!(pieces.len(), 2);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let strategy = GoalStrategy::Shared { goals: 4 };
        let pool = shared_goals(&r, strategy, &mut rng);
        assert_eq!(pool.len(), 4, "four of the six distinct achieved goals");
        for g in &pool {
            assert!(r.next_achieved.contains(g), "{g} is an achieved goal of the rollout");
        }
        for g in pool.chunks_exact(1) {
            let (goals, closes) = hindsight_goals(&r, &pieces, strategy, Some(g), &mut rng);
            assert!(goals.iter().all(|x| x == &g[0]), "one goal for every step of the copy");
            // a piece that ends its episode closes its segment at its last step; the open one does not
            assert_eq!(closes, [false, true, false, false, false, false]);
        }
        // no goal for the copy: each piece's final achieved goal
        let (goals, _) = hindsight_goals(&r, &pieces, strategy, None, &mut rng);
        assert_eq!(
            goals,
            [
                r.next_achieved[1],
                r.next_achieved[1],
                r.next_achieved[5],
                r.next_achieved[5],
                r.next_achieved[5],
                r.next_achieved[5]
            ]
        );
        // the other strategies draw their own goals per copy
        assert!(shared_goals(&r, GoalStrategy::Spread { k: 2, pool: 4 }, &mut rng).is_empty());
    }

    fn h(bound: Option<f64>, spares: bool) -> HindsightConfig {
        HindsightConfig { max_goal_log_ratio: bound, guard_spares_positive: spares, ..HindsightConfig::default() }
    }

    #[test]
    fn the_filters_apply_in_order_and_name_their_reason() {
        let plain = h(Some(1.0), false);
        assert_eq!(verdict(false, false, false, -1.0, -1.5, 0.3, 1.0, &plain), Ok(false));
        // the first filter that applies gives the reason
        assert_eq!(verdict(true, true, false, f64::NAN, 0.0, 1.0, f64::NAN, &plain), Err((LeftOut::Succeeded, false)));
        assert_eq!(verdict(false, true, false, f64::NAN, 0.0, 1.0, f64::NAN, &plain), Err((LeftOut::Achieved, false)));
        assert_eq!(verdict(false, false, false, f64::NAN, 0.0, 1.0, 1.0, &plain), Err((LeftOut::NonFinite, false)));
        assert_eq!(verdict(false, false, false, -3.0, 0.0, 1.0, 1.0, &plain), Err((LeftOut::LogRatio, false)));
        assert_eq!(
            verdict(false, false, false, -0.5, 0.0, 1.0, f64::INFINITY, &plain),
            Err((LeftOut::NonFinite, false))
        );
        assert_eq!(verdict(false, false, true, f64::NAN, 0.0, 1.0, f64::NAN, &plain), Err((LeftOut::AfterGoal, false)));
        assert_eq!(verdict(false, true, true, -1.0, -1.5, 0.3, 1.0, &plain), Err((LeftOut::Achieved, false)));
        // no bound: a very unlikely action stays
        assert_eq!(verdict(false, false, false, -300.0, 0.0, -1.0, 1.0, &h(None, false)), Ok(false));
        // sparing lifts only the log-ratio drop, only for a positive advantage
        let spares = h(Some(1.0), true);
        assert_eq!(verdict(false, false, false, -3.0, 0.0, 0.5, 1.0, &spares), Ok(true));
        assert_eq!(verdict(false, false, false, -3.0, 0.0, -0.5, 1.0, &spares), Err((LeftOut::LogRatio, false)));
        assert_eq!(verdict(false, false, false, -3.0, 0.0, 0.0, 1.0, &spares), Err((LeftOut::LogRatio, false)));
        assert_eq!(verdict(false, false, false, f64::NAN, 0.0, 0.5, 1.0, &spares), Err((LeftOut::NonFinite, false)));
        assert_eq!(verdict(false, false, false, -3.0, 0.0, 0.5, f64::NAN, &spares), Err((LeftOut::NonFinite, true)));
        // each reason has its own counter
        let mut c = GuardCounts::default();
        for (i, r) in [LeftOut::Succeeded, LeftOut::Achieved, LeftOut::NonFinite, LeftOut::LogRatio, LeftOut::AfterGoal]
            .into_iter()
            .enumerate()
        {
            for _ in 0..=i {
                r.count(&mut c);
            }
        }
        let got =
            (c.skipped_succeeded, c.dropped_achieved, c.dropped_non_finite, c.dropped_log_ratio, c.dropped_after_goal);
        assert_eq!(got, (1, 2, 3, 4, 5));
    }
}
