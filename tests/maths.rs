//! Properties of the pure maths: GAE, hindsight goals, reward relabelling, the clipped surrogate
//! and the guard.
#![allow(clippy::needless_range_loop)] // index loops mirror the formulas they check

use hippo_rl::config::AdaptiveLr;
use hippo_rl::env::EpisodeStatus::{self, *};
use hippo_rl::env::periodic_offset;
use hippo_rl::gae::gae;
use hippo_rl::importance::guard;
use hippo_rl::ppo::{
    SurrogateParams, clipped_surrogate, normalize_advantages, normalize_advantages_by_group, value_loss,
};
use hippo_rl::relabel::{
    SegmentEnd, at_rest, closest_goals, constant_goals, end_at_goal, final_goals, future_goals, goal_termination,
    relabel_rewards, relabelled_status, return_to_arrival, return_to_end, segment_goals, spread_goals,
    steps_left_rewards,
};
use hippo_rl::schedule::adapt_to_kl;
use proptest::prelude::*;
use rand::SeedableRng;

fn status() -> impl Strategy<Value = EpisodeStatus> {
    prop_oneof![6 => Just(Running), 1 => Just(Truncated), 1 => Just(Terminated)]
}

/// O(T^2) GAE straight from the definition: sum_k (gamma lambda)^k delta_{t+k} until the trajectory stops.
fn naive_gae(r: &[f64], v: &[f64], nv: &[f64], s: &[EpisodeStatus], gamma: f64, lambda: f64) -> Vec<f64> {
    let n = r.len();
    let delta = |k: usize| {
        let next = match s[k] {
            Terminated => 0.0,
            Truncated => nv[k],
            Running if k + 1 == n => nv[k],
            Running => v[k + 1],
        };
        r[k] + gamma * next - v[k]
    };
    (0..n)
        .map(|t| {
            let mut a = 0.0;
            let mut coef = 1.0;
            for k in t..n {
                a += coef * delta(k);
                if s[k] != Running {
                    break;
                }
                coef *= gamma * lambda;
            }
            a
        })
        .collect()
}

fn rollout_data() -> impl Strategy<Value = (Vec<f64>, Vec<f64>, Vec<f64>, Vec<EpisodeStatus>)> {
    (1usize..60).prop_flat_map(|n| {
        (
            prop::collection::vec(-2.0..2.0f64, n),
            prop::collection::vec(-5.0..5.0f64, n),
            prop::collection::vec(-5.0..5.0f64, n),
            prop::collection::vec(status(), n),
        )
    })
}

/// Distance-based sparse reward on `dim`-d goals, as FetchReach's.
fn sparse(a: &[f64], d: &[f64]) -> f64 {
    let dist = a.iter().zip(d).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt();
    -((dist > 0.05) as u8 as f64)
}

proptest! {
    #[test]
    fn a_periodic_offset_is_the_short_way_round(d in -1e3..1e3f64, period in 1e-2..1e2f64) {
        let w = periodic_offset(d, period);
        prop_assert!(-0.5 * period < w && w <= 0.5 * period, "{w} outside (-{period}/2, {period}/2]");
        // it differs from d by a whole number of periods
        let turns = (d - w) / period;
        prop_assert!((turns - turns.round()).abs() < 1e-6, "{d} - {w} is {turns} periods");
        // and no other value with that property is shorter
        prop_assert!(w.abs() <= (w - period).abs() && w.abs() <= (w + period).abs());
    }

    #[test]
    fn the_offset_of_two_bits_with_period_two_is_their_xor(g in 0u8..2, s in 0u8..2) {
        prop_assert_eq!(periodic_offset(f64::from(g) - f64::from(s), 2.0), f64::from(g ^ s));
    }

    #[test]
    fn gae_equals_naive_reference((r, v, nv, s) in rollout_data(), gamma in 0.0..1.0f64, lambda in 0.0..1.0f64) {
        let mut a = vec![0.0; r.len()];
        gae(&r, &v, &nv, &s, gamma, lambda, &mut a);
        let reference = naive_gae(&r, &v, &nv, &s, gamma, lambda);
        for (x, y) in a.iter().zip(&reference) {
            prop_assert!((x - y).abs() < 1e-9, "{x} vs {y}");
        }
    }

    #[test]
    fn gae_with_lambda_one_is_discounted_return_minus_value((r, v, nv, s) in rollout_data(), gamma in 0.0..1.0f64) {
        let n = r.len();
        let mut a = vec![0.0; n];
        gae(&r, &v, &nv, &s, gamma, 1.0, &mut a);
        for t in 0..n {
            // Monte-Carlo return with the bootstrap at the trajectory's end
            let mut g = 0.0;
            let mut disc = 1.0;
            for k in t..n {
                g += disc * r[k];
                disc *= gamma;
                match s[k] {
                    Terminated => break,
                    Truncated => { g += disc * nv[k]; break; }
                    Running if k + 1 == n => { g += disc * nv[k]; }
                    Running => {}
                }
            }
            prop_assert!((a[t] - (g - v[t])).abs() < 1e-9);
        }
    }

    #[test]
    fn truncation_bootstraps_termination_does_not((r, v, nv, s) in rollout_data(), bump in 0.1..3.0f64, gamma in 0.1..1.0f64) {
        let n = r.len();
        let mut base = vec![0.0; n];
        gae(&r, &v, &nv, &s, gamma, 0.9, &mut base);
        for t in 0..n {
            let mut nv2 = nv.clone();
            nv2[t] += bump;
            let mut a = vec![0.0; n];
            gae(&r, &v, &nv2, &s, gamma, 0.9, &mut a);
            let reads = s[t] == Truncated || (s[t] == Running && t + 1 == n);
            let expected = if reads { gamma * bump } else { 0.0 };
            prop_assert!((a[t] - base[t] - expected).abs() < 1e-9, "step {t} {:?}", s[t]);
        }
    }

    #[test]
    fn segment_goal_is_constant_and_is_the_achieved_goal_at_the_segment_end(
        len in 1usize..60, horizon in 1usize..20, first in 0usize..30, ends: bool, seed: u64,
    ) {
        let gd = 3;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let next: Vec<f64> = (0..len * gd).map(|_| rand::RngExt::random::<f64>(&mut rng)).collect();
        let mut g = vec![0.0; len * gd];
        let mut c = vec![false; len];
        segment_goals(&next, gd, horizon, first, ends, &mut g, &mut c);
        for t in 0..len {
            let ep_t = first + t;
            let seg_end = ((ep_t / horizon + 1) * horizon - first).min(len); // exclusive piece index
            prop_assert_eq!(&g[t * gd..(t + 1) * gd], &next[(seg_end - 1) * gd..seg_end * gd]);
            let natural = (first + seg_end) % horizon == 0;
            let closes = t + 1 == seg_end && (natural || (seg_end == len && ends));
            prop_assert_eq!(c[t], closes, "step {}", t);
        }
    }

    #[test]
    fn long_segments_equal_final(len in 1usize..60, extra in 0usize..10, ends: bool, seed: u64) {
        let gd = 2;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let next: Vec<f64> = (0..len * gd).map(|_| rand::RngExt::random::<f64>(&mut rng)).collect();
        let (mut g1, mut g2) = (vec![0.0; len * gd], vec![0.0; len * gd]);
        let (mut c1, mut c2) = (vec![false; len], vec![false; len]);
        segment_goals(&next, gd, len + extra, 0, ends, &mut g1, &mut c1);
        final_goals(&next, gd, ends, &mut g2, &mut c2);
        prop_assert_eq!(g1, g2);
        if ends { prop_assert_eq!(c1, c2); }
    }

    #[test]
    fn relabelled_rewards_are_zero_exactly_where_the_step_achieved_its_new_goal(len in 1usize..60, horizon in 1usize..15, seed: u64, future: bool) {
        let gd = 3;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        // step t's next achieved goal sits near (0.1 t, 0, 0), within 0.02: two steps' goals are
        // more than 0.05 (the reward's threshold) apart, and a goal names the step it came from
        let mut jitter = || 0.02 / 3f64.sqrt() * (2.0 * rand::RngExt::random::<f64>(&mut rng) - 1.0);
        let next: Vec<f64> = (0..len).flat_map(|t| [0.1 * t as f64 + jitter(), jitter(), jitter()]).collect();
        let mut g = vec![0.0; len * gd];
        let mut c = vec![false; len];
        if future {
            future_goals(&next, gd, &mut rng, &mut g, &mut c);
        } else {
            segment_goals(&next, gd, horizon, 0, true, &mut g, &mut c);
        }
        let mut r = vec![0.0; len];
        relabel_rewards(&next, &g, gd, sparse, &mut r);
        for t in 0..len {
            let source = (g[t * gd] / 0.1).round() as usize;
            prop_assert_eq!(r[t], if source == t { 0.0 } else { -1.0 }, "step {} with the goal of step {}", t, source);
            // a segment's last step achieves its goal by construction
            if !future && c[t] { prop_assert_eq!(r[t], 0.0); }
        }
    }

    #[test]
    fn future_goals_come_from_the_same_step_or_later_and_reach_every_later_one(len in 1usize..40, seed: u64) {
        let gd = 2;
        // every step's achieved goal is its own index, so a goal names the step it came from
        let next: Vec<f64> = (0..len).flat_map(|t| [t as f64, -(t as f64)]).collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut seen = vec![vec![false; len]; len];
        for _ in 0..200 {
            let (mut g, mut c) = (vec![f64::NAN; len * gd], vec![false; len]);
            future_goals(&next, gd, &mut rng, &mut g, &mut c);
            prop_assert!(c.iter().all(|&x| x), "every step closes its one-step segment");
            for t in 0..len {
                let u = g[t * gd];
                prop_assert!(u.fract() == 0.0 && g[t * gd + 1] == -u, "step {t} got {:?}, not an achieved goal", &g[t * gd..(t + 1) * gd]);
                let u = u as usize;
                prop_assert!(u >= t && u < len, "step {t} got the goal of step {u}");
                seen[t][u] = true;
            }
        }
        // with 200 draws from at most 8 choices, each later step turns up (a miss has odds below 1e-8 over all cases)
        for t in 0..len {
            let missing: Vec<usize> = (t..len).filter(|&u| !seen[t][u]).collect();
            prop_assert!(len - t > 8 || missing.is_empty(), "step {t} never drew {missing:?}");
        }
    }

    #[test]
    fn relabelling_with_the_original_goal_is_the_identity(len in 1usize..60, seed: u64) {
        let gd = 3;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let next: Vec<f64> = (0..len * gd).map(|_| 0.2 * rand::RngExt::random::<f64>(&mut rng)).collect();
        let desired: Vec<f64> = (0..len * gd).map(|_| 0.2 * rand::RngExt::random::<f64>(&mut rng)).collect();
        let original: Vec<f64> = (0..len).map(|t| sparse(&next[t * gd..(t + 1) * gd], &desired[t * gd..(t + 1) * gd])).collect();
        let mut r = vec![0.0; len];
        relabel_rewards(&next, &desired, gd, sparse, &mut r);
        prop_assert_eq!(r, original);
    }

    #[test]
    fn relabelled_status_keeps_terminations_and_marks_segment_ends(s in prop::collection::vec(status(), 1..40), seed: u64, terminal: bool) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let closes: Vec<bool> = s.iter().map(|_| rand::RngExt::random::<bool>(&mut rng)).collect();
        let end = if terminal { SegmentEnd::Terminal } else { SegmentEnd::Bootstrap };
        let mut out = vec![Running; s.len()];
        relabelled_status(&s, &closes, end, &mut out);
        for t in 0..s.len() {
            let expected = if s[t] == Terminated { Terminated } else if closes[t] { end.status() } else { s[t] };
            prop_assert_eq!(out[t], expected);
        }
    }

    #[test]
    fn closest_goals_are_the_nearest_later_achieved_goal_and_close_where_it_is_achieved(
        len in 1usize..40, gd in 1usize..4, ends: bool, seed: u64,
    ) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        // coarse values, so that ties happen
        let mut draw = |n: usize| -> Vec<f64> { (0..n).map(|_| rand::RngExt::random_range(&mut rng, 0..4) as f64).collect() };
        let (next, desired) = (draw(len * gd), draw(len * gd));
        let (mut g, mut c) = (vec![f64::NAN; len * gd], vec![false; len]);
        closest_goals(&next, &desired, gd, ends, &mut g, &mut c);
        let row = |x: &[f64], u: usize| x[u * gd..(u + 1) * gd].to_vec();
        let dist = |u: usize| -> f64 { row(&next, u).iter().zip(row(&desired, u)).map(|(a, d)| (a - d).powi(2)).sum() };
        for t in 0..len {
            // the first u >= t at the smallest distance, found by a plain scan
            let mut u_best = t;
            for u in t..len {
                if dist(u) < dist(u_best) {
                    u_best = u;
                }
            }
            prop_assert_eq!(row(&g, t), row(&next, u_best), "step {}", t);
            let closes = u_best == t && (t + 1 < len || ends);
            prop_assert_eq!(c[t], closes, "step {}", t);
        }
    }

    #[test]
    fn end_at_goal_terminates_each_segment_at_its_first_success_and_leaves_out_the_rest(
        s in prop::collection::vec(status(), 1..40), seed: u64,
    ) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut bools = |p: f64| -> Vec<bool> { s.iter().map(|_| rand::RngExt::random_bool(&mut rng, p)).collect() };
        let (reached, closes) = (bools(0.3), bools(0.25));
        let mut out = s.clone();
        let mut after = vec![true; s.len()];
        end_at_goal(&reached, &closes, &mut out, &mut after);
        for t in 0..s.len() {
            // the segment of t starts after the last closing step before t
            let start = (0..t).rev().find(|&u| closes[u]).map_or(0, |u| u + 1);
            let earlier = (start..t).any(|u| reached[u]);
            prop_assert_eq!(after[t], earlier, "step {}", t);
            let expected = if reached[t] && !earlier { Terminated } else { s[t] };
            prop_assert_eq!(out[t], expected, "step {}", t);
        }
    }

    #[test]
    fn at_rest_says_which_steps_moved_the_achieved_goal_by_at_most_the_tolerance(
        rows in prop::collection::vec(
            (
                prop::collection::vec(-2.0..2.0f64, 3),
                prop::collection::vec((0.2..1.0f64, any::<bool>()), 3),
                0usize..3,
            ),
            1..30,
        ),
        tol in 1e-4..0.1f64,
    ) {
        // each step moves by a length well inside the tolerance (half of it), well outside it
        // (twice), or not at all, along a direction of its own
        let gd = 3;
        let lengths = [0.0, 0.5 * tol, 2.0 * tol];
        let (mut achieved, mut next, mut expected) = (Vec::new(), Vec::new(), Vec::new());
        for (a, dir, which) in &rows {
            let dir: Vec<f64> = dir.iter().map(|&(d, neg)| if neg { -d } else { d }).collect();
            let norm = dir.iter().map(|d| d * d).sum::<f64>().sqrt();
            achieved.extend_from_slice(a);
            next.extend(a.iter().zip(&dir).map(|(x, d)| x + lengths[*which] * d / norm));
            expected.push(*which < 2);
        }
        let mut out = vec![false; rows.len()];
        at_rest(&achieved, &next, gd, tol, &mut out);
        prop_assert_eq!(&out, &expected);
        // an infinite tolerance calls every step at rest
        at_rest(&achieved, &next, gd, f64::INFINITY, &mut out);
        prop_assert!(out.iter().all(|&r| r));
    }

    #[test]
    fn steps_left_rewards_pay_the_steps_left_at_a_success_and_nothing_elsewhere(
        reached in prop::collection::vec(any::<bool>(), 1..60), horizon in 1usize..60, start in 0usize..60,
    ) {
        // one episode from step `start`, cut (as `end_at_goal` cuts it) at its first success
        let steps: Vec<usize> = (start..start + reached.len()).collect();
        let mut r = vec![f64::NAN; reached.len()];
        steps_left_rewards(&reached, &steps, horizon, &mut r);
        for t in 0..r.len() {
            let expected = if reached[t] { horizon.saturating_sub(steps[t]) as f64 } else { 0.0 };
            prop_assert_eq!(r[t], expected, "step {}", t);
        }
        // the undiscounted return of the cut trajectory is the steps left at its first success, 0
        // without one; reaching one step later never pays more
        let first = reached.iter().position(|&h| h);
        let ret: f64 = r[..first.map_or(r.len(), |f| f + 1)].iter().sum();
        prop_assert_eq!(ret, first.map_or(0.0, |f| horizon.saturating_sub(start + f) as f64));
        if let Some(f) = first {
            let mut later = vec![false; reached.len() + 1];
            later[f + 1] = true;
            let mut r2 = vec![0.0; later.len()];
            steps_left_rewards(&later, &(start..start + later.len()).collect::<Vec<_>>(), horizon, &mut r2);
            prop_assert!(r2[f + 1] <= r[f]);
        }
    }

    #[test]
    fn the_return_to_the_end_is_the_gae_return_of_the_way_bootstrapped_after_it(
        rewards in prop::collection::vec(-2.0..1.0f64, 1..60), bootstrap in -50.0..10.0f64, gamma in 0.0..1.0f64,
    ) {
        let n = rewards.len();
        let got = return_to_end(&rewards, bootstrap, gamma);
        // the way under one goal, truncated after its last step with the critic's value there: with
        // values 0 elsewhere and lambda 1, its GAE advantage at the first step is the return
        let mut status = vec![Running; n];
        status[n - 1] = Truncated;
        let mut next_values = vec![0.0; n];
        next_values[n - 1] = bootstrap;
        let mut adv = vec![0.0; n];
        gae(&rewards, &vec![0.0; n], &next_values, &status, gamma, 1.0, &mut adv);
        prop_assert!((got - adv[0]).abs() <= 1e-9 * (1.0 + adv[0].abs()), "{} against {}", got, adv[0]);
        // one step, then the return of the rest of the way
        let rest = return_to_end(&rewards[1..], bootstrap, gamma);
        prop_assert!((got - (rewards[0] + gamma * rest)).abs() <= 1e-9 * (1.0 + got.abs()));
        // a -1/0 reward held from step a on, with a value of 0 after it (the goal kept): the steps
        // short of it, -(1 - gamma^a) / (1 - gamma), as the return to the first arrival
        let a = n / 2;
        let held: Vec<f64> = (0..n).map(|i| if i < a { -1.0 } else { 0.0 }).collect();
        let reached: Vec<bool> = (0..n).map(|i| i >= a).collect();
        let to_end = return_to_end(&held, 0.0, gamma);
        let to_arrival = return_to_arrival(&held, &reached, gamma).unwrap();
        prop_assert!((to_end - to_arrival).abs() <= 1e-9 * (1.0 + to_end.abs()));
    }

    #[test]
    fn the_return_to_arrival_is_the_gae_return_of_the_way_cut_at_its_first_arrival(
        rewards in prop::collection::vec(-2.0..1.0f64, 1..60), reached in prop::collection::vec(any::<bool>(), 60),
        gamma in 0.0..1.0f64,
    ) {
        let reached = &reached[..rewards.len()];
        let got = return_to_arrival(&rewards, reached, gamma);
        match reached.iter().position(|&h| h) {
            None => prop_assert_eq!(got, None),
            Some(a) => {
                // the relabelled trajectory up to its arrival, terminated there: with values 0 and
                // lambda 1 its GAE advantage at the first step is its discounted return
                let n = a + 1;
                let mut status = vec![Running; n];
                status[a] = Terminated;
                let mut adv = vec![0.0; n];
                gae(&rewards[..n], &vec![0.0; n], &vec![0.0; n], &status, gamma, 1.0, &mut adv);
                let got = got.unwrap();
                prop_assert!((got - adv[0]).abs() <= 1e-9 * (1.0 + adv[0].abs()), "{} against {}", got, adv[0]);
                // what comes after the arrival does not count
                let mut longer = rewards.clone();
                longer.push(-5.0);
                let mut reached_longer = reached.to_vec();
                reached_longer.push(true);
                prop_assert_eq!(return_to_arrival(&longer, &reached_longer, gamma), Some(got));
                // with a -1/0 reward (-1 until the arrival, 0 at it) the return counts the steps
                // short of it: -(1 - gamma^a) / (1 - gamma)
                let sparse: Vec<f64> = (0..n).map(|i| if i == a { 0.0 } else { -1.0 }).collect();
                let expected: f64 = -(0..a).map(|i| gamma.powi(i as i32)).sum::<f64>();
                let sparse_ret = return_to_arrival(&sparse, &reached[..n], gamma).unwrap();
                prop_assert!((sparse_ret - expected).abs() <= 1e-9 * (1.0 + expected.abs()));
            }
        }
    }

    #[test]
    fn goal_termination_ends_at_the_hindsight_goal_and_lifts_only_goal_terminations(
        s in prop::collection::vec(status(), 1..40), seed: u64,
    ) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut bools = || -> Vec<bool> { s.iter().map(|_| rand::RngExt::random::<bool>(&mut rng)).collect() };
        let (ends_original, ends_hindsight) = (bools(), bools());
        let mut before = vec![Running; s.len()];
        relabelled_status(&s, &vec![false; s.len()], SegmentEnd::Bootstrap, &mut before);
        let mut out = before.clone();
        goal_termination(&s, &ends_original, &ends_hindsight, &mut out);
        for t in 0..s.len() {
            let expected = if ends_hindsight[t] {
                Terminated
            } else if s[t] == Terminated && ends_original[t] {
                Truncated
            } else {
                before[t]
            };
            prop_assert_eq!(out[t], expected);
        }
        // An env whose goal never ends an episode changes nothing.
        let mut same = before.clone();
        goal_termination(&s, &vec![false; s.len()], &vec![false; s.len()], &mut same);
        prop_assert_eq!(same, before);
    }

    #[test]
    fn at_theta_old_ratio_is_one_and_gradient_is_minus_advantage_over_batch(
        adv in prop::collection::vec(-5.0..5.0f64, 1..100), logp in -20.0..5.0f64,
    ) {
        let b = adv.len();
        let lp = vec![logp; b];
        let p = SurrogateParams { clip_range: 0.2, dual_clip: Some(3.0), max_log_ratio: 20.0 };
        let mut d = vec![0.0; b];
        let st = clipped_surrogate(&lp, &lp, &adv, &vec![1.0; b], &p, &mut d);
        prop_assert_eq!(st.clipped, 0);
        prop_assert!(st.approx_kl.abs() < 1e-15);
        for i in 0..b {
            prop_assert!((d[i] + adv[i] / b as f64).abs() < 1e-12);
        }
        let mean: f64 = adv.iter().sum::<f64>() / b as f64;
        prop_assert!((st.loss + mean).abs() < 1e-9);
    }

    #[test]
    fn importance_weights_scale_each_samples_term_and_gradient(
        rows in prop::collection::vec((-1.0..1.0f64, -1.0..1.0f64, -5.0..5.0f64, 0.0..3.0f64), 1..40),
        eps in 0.05..0.4f64, dual in prop::option::of(1.5..4.0f64),
    ) {
        let b = rows.len();
        let logp: Vec<f64> = rows.iter().map(|r| r.0).collect();
        let logp_old: Vec<f64> = rows.iter().map(|r| r.1).collect();
        let adv: Vec<f64> = rows.iter().map(|r| r.2).collect();
        let w: Vec<f64> = rows.iter().map(|r| r.3).collect();
        let p = SurrogateParams { clip_range: eps, dual_clip: dual, max_log_ratio: 20.0 };
        // the objective of one sample, written out from the spec's formula
        let obj = |lp: f64, lo: f64, a: f64| {
            let rho = (lp - lo).exp();
            let o = (rho * a).min(rho.clamp(1.0 - eps, 1.0 + eps) * a);
            match dual { Some(c) if a < 0.0 => o.max(c * a), _ => o }
        };
        let mut d = vec![0.0; b];
        let st = clipped_surrogate(&logp, &logp_old, &adv, &w, &p, &mut d);
        let reference: f64 = -(0..b).map(|i| w[i] * obj(logp[i], logp_old[i], adv[i])).sum::<f64>() / b as f64;
        prop_assert!((st.loss - reference).abs() <= 1e-12 * (1.0 + reference.abs()), "{} vs {reference}", st.loss);
        // each gradient is its weight times the unweighted one, and matches finite differences
        let mut d1 = vec![0.0; b];
        clipped_surrogate(&logp, &logp_old, &adv, &vec![1.0; b], &p, &mut d1);
        let h = 1e-6;
        for i in 0..b {
            prop_assert!((d[i] - w[i] * d1[i]).abs() <= 1e-15 * (1.0 + d1[i].abs()));
            let f = |x: f64| -w[i] * obj(x, logp_old[i], adv[i]) / b as f64;
            let (lo, hi) = (f(logp[i] - h), f(logp[i] + h));
            let rho = (logp[i] - logp_old[i]).exp();
            // away from the kinks (the clip bounds, the dual-clip bound), where the derivative jumps
            let near_kink = (rho - (1.0 - eps)).abs() < 1e-4 || (rho - (1.0 + eps)).abs() < 1e-4
                || dual.is_some_and(|c| (rho - c).abs() < 1e-4);
            if !near_kink {
                prop_assert!((d[i] - (hi - lo) / (2.0 * h)).abs() <= 1e-6 * (1.0 + d[i].abs()), "sample {i}: {} vs {}", d[i], (hi - lo) / (2.0 * h));
            }
        }
        // a zero weight takes the sample out of the loss: the same as leaving it out, rescaled
        if b > 1 {
            let mut w0 = w.clone();
            w0[0] = 0.0;
            let st0 = clipped_surrogate(&logp, &logp_old, &adv, &w0, &p, &mut d);
            prop_assert_eq!(d[0], 0.0);
            let rest = clipped_surrogate(&logp[1..], &logp_old[1..], &adv[1..], &w[1..], &p, &mut d[1..]);
            prop_assert!((st0.loss - rest.loss * (b - 1) as f64 / b as f64).abs() <= 1e-12 * (1.0 + st0.loss.abs()));
        }
    }

    #[test]
    fn outside_the_clip_range_in_the_improving_direction_the_gradient_is_zero(
        a in 0.01..5.0f64, excess in 0.01..3.0f64, eps in 0.05..0.5f64, negative: bool,
    ) {
        let p = SurrogateParams { clip_range: eps, dual_clip: None, max_log_ratio: 20.0 };
        // A > 0 with rho > 1 + eps, or A < 0 with rho < 1 - eps: the clipped term is active
        let (adv, rho) = if negative { (-a, (1.0 - eps) * (-excess).exp()) } else { (a, (1.0 + eps) * excess.exp()) };
        let mut d = [1.0];
        let st = clipped_surrogate(&[rho.ln()], &[0.0], &[adv], &[1.0], &p, &mut d);
        prop_assert_eq!(d[0], 0.0);
        prop_assert_eq!(st.clipped, 1);
        // ...while on the pessimistic side the gradient flows: rho A with rho beyond the range
        let (adv2, rho2) = if negative { (-a, (1.0 + eps) * excess.exp()) } else { (a, (1.0 - eps) * (-excess).exp()) };
        let st2 = clipped_surrogate(&[rho2.ln()], &[0.0], &[adv2], &[1.0], &p, &mut d);
        prop_assert!((d[0] + rho2 * adv2).abs() < 1e-9);
        prop_assert_eq!(st2.clipped, 1);
    }

    #[test]
    fn the_guard_keeps_non_finite_numbers_out_of_the_loss(
        raw in prop::collection::vec(prop_oneof![
            4 => -50.0..50.0f64,
            1 => Just(f64::NAN), 1 => Just(f64::INFINITY), 1 => Just(f64::NEG_INFINITY), 1 => Just(-1e308)
        ], 1..50),
        orig in prop::collection::vec(-50.0..50.0f64, 50),
        bound in prop::option::of(0.5..20.0f64),
        adv in -5.0..5.0f64,
    ) {
        // what the guard keeps goes into the loss, which must then be finite with a finite gradient
        let kept: Vec<(f64, f64)> = raw.iter().zip(&orig).filter(|(g, o)| guard(**g, **o, bound).is_none()).map(|(g, o)| (*g, *o)).collect();
        for (g, o) in &kept {
            prop_assert!(g.is_finite() && (g - o).is_finite());
            if let Some(b) = bound { prop_assert!(g - o >= -b); }
        }
        if !kept.is_empty() {
            let logp_old: Vec<f64> = kept.iter().map(|k| k.0).collect();
            let logp: Vec<f64> = kept.iter().map(|k| k.1).collect();
            let p = SurrogateParams { clip_range: 0.2, dual_clip: Some(3.0), max_log_ratio: 20.0 };
            let mut d = vec![0.0; kept.len()];
            let st = clipped_surrogate(&logp, &logp_old, &vec![adv; kept.len()], &vec![1.0; kept.len()], &p, &mut d);
            prop_assert!(st.loss.is_finite() && st.approx_kl.is_finite());
            prop_assert!(d.iter().all(|x| x.is_finite()));
        }
    }

    #[test]
    fn value_loss_gradient_matches_finite_differences(
        v in prop::collection::vec(-3.0..3.0f64, 1..20), seed: u64, clip in prop::option::of(0.1..1.0f64),
    ) {
        let n = v.len();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut r = || rand::RngExt::random_range(&mut rng, -3.0..3.0f64);
        let old: Vec<f64> = (0..n).map(|_| r()).collect();
        let ret: Vec<f64> = (0..n).map(|_| r()).collect();
        let mut d = vec![0.0; n];
        value_loss(&v, &old, &ret, clip, 0.5, &mut d);
        let h = 1e-6;
        for i in 0..n {
            let mut vp = v.clone();
            vp[i] += h;
            let mut vm = v.clone();
            vm[i] -= h;
            let mut scratch = vec![0.0; n];
            let fd = (value_loss(&vp, &old, &ret, clip, 0.5, &mut scratch) - value_loss(&vm, &old, &ret, clip, 0.5, &mut scratch)) / (2.0 * h);
            // kinks of the max/clip are measure-zero; skip points within h of one
            let near_kink = clip.is_some_and(|c| ((v[i] - old[i]).abs() - c).abs() < 1e-4
                || (((v[i] - ret[i]).powi(2) - (old[i] + (v[i] - old[i]).clamp(-c, c) - ret[i]).powi(2)).abs() < 1e-4));
            if !near_kink {
                prop_assert!((fd - d[i]).abs() < 1e-6, "i {i}: fd {fd} vs {}", d[i]);
            }
        }
    }

    #[test]
    fn advantages_normalised_apart_have_mean_0_and_std_1_in_each_group(
        adv in prop::collection::vec(-50.0..50.0f64, 2..60), flags in prop::collection::vec(any::<bool>(), 60),
    ) {
        let group = &flags[..adv.len()];
        let mut out = adv.clone();
        normalize_advantages_by_group(&mut out, group);
        for g in [false, true] {
            let (a, o): (Vec<f64>, Vec<f64>) =
                adv.iter().zip(&out).zip(group).filter(|(_, f)| **f == g).map(|((a, o), _)| (*a, *o)).unzip();
            let m = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
            let sd = |x: &[f64]| (x.iter().map(|v| (v - m(x)).powi(2)).sum::<f64>() / x.len() as f64).sqrt();
            if a.len() < 2 {
                // a group of one is left alone
                prop_assert_eq!(a, o);
            } else if sd(&a) > 1e-3 {
                prop_assert!(m(&o).abs() < 1e-9, "group {} mean {}", g, m(&o));
                prop_assert!((sd(&o) - 1.0).abs() < 1e-6, "group {} std {}", g, sd(&o));
                // the order inside a group is kept
                for i in 0..a.len() {
                    for j in 0..a.len() {
                        prop_assert!(a[i] >= a[j] || o[i] <= o[j]);
                    }
                }
            }
        }
        // one group only: the same as normalising the whole minibatch
        let mut whole = adv.clone();
        normalize_advantages(&mut whole);
        let mut one = adv.clone();
        normalize_advantages_by_group(&mut one, &vec![true; adv.len()]);
        prop_assert_eq!(whole, one);
    }

    /// The KL-adapted learning rate stays in its bounds, never rises for a larger KL, moves by
    /// exactly the factor outside the band `[target / 2, 2 target]` and not at all inside it.
    #[test]
    fn the_adapted_learning_rate_stays_bounded_and_falls_with_the_kl(
        lr_exp in -6.0f64..-2.0,
        target in 1e-4f64..0.5,
        factor in 1.01f64..4.0,
        kl1 in 0.0f64..2.0,
        kl2 in 0.0f64..2.0,
    ) {
        let a = AdaptiveLr { target_kl: target, factor, min_lr: 1e-7, max_lr: None };
        let (max, lr) = (1e-2, 10f64.powf(lr_exp));
        let (n1, n2) = (adapt_to_kl(lr, kl1, &a, max), adapt_to_kl(lr, kl2, &a, max));
        for n in [n1, n2] {
            prop_assert!((a.min_lr..=max).contains(&n), "{} outside [{}, {}]", n, a.min_lr, max);
        }
        if kl1 <= kl2 {
            prop_assert!(n1 >= n2, "kl {} gave {}, kl {} gave {}", kl1, n1, kl2, n2);
        }
        let expected = if kl1 > 2.0 * target {
            lr / factor
        } else if kl1 < 0.5 * target {
            (lr * factor).min(max)
        } else {
            lr
        };
        prop_assert_eq!(n1, expected.clamp(a.min_lr, max));
    }
}

/// The distinct-goal key of `spread_goals`: coordinates rounded to multiples of 0.01.
fn goal_key(g: &[f64]) -> Vec<i64> {
    g.iter().map(|v| (v * 100.0).round() as i64).collect()
}

proptest! {
    #[test]
    fn spread_goals_are_distinct_achieved_goals_chosen_farthest_first(
        pts in prop::collection::vec((-1.0f64..1.0, -1.0f64..1.0), 1..60),
        n in 1usize..20,
        seed: u64,
    ) {
        let gd = 2;
        let achieved: Vec<f64> = pts.iter().flat_map(|&(x, y)| [x, y]).collect();
        // desired goals spanning the whole square: every achieved goal is inside the box
        let desired = [-1.0, -1.0, 1.0, 1.0];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let chosen = spread_goals(&achieved, &desired, gd, n, &mut rng);
        let rows: Vec<&[f64]> = chosen.chunks(gd).collect();
        let mut distinct: Vec<&[f64]> = Vec::new();
        for g in achieved.chunks(gd) {
            if !distinct.iter().any(|d| goal_key(d) == goal_key(g)) {
                distinct.push(g);
            }
        }
        prop_assert_eq!(rows.len(), n.min(distinct.len()));
        for (j, g) in rows.iter().enumerate() {
            // each is one of the kept distinct goals, and no two share a key
            prop_assert!(distinct.iter().any(|d| d == g), "{:?} is not a kept achieved goal", g);
            prop_assert!(rows[..j].iter().all(|h| goal_key(h) != goal_key(g)));
        }
        // the greedy rule, recomputed: after the first, each chosen goal is at least as far from
        // the ones before it as every goal not chosen yet
        let d2 = |a: &[f64], b: &[f64]| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2);
        let near = |g: &[f64], set: &[&[f64]]| set.iter().map(|h| d2(g, h)).fold(f64::INFINITY, f64::min);
        for j in 1..rows.len() {
            let mine = near(rows[j], &rows[..j]);
            for c in &distinct {
                if !rows[..j].iter().any(|h| h == c) {
                    prop_assert!(near(c, &rows[..j]) <= mine, "goal {} of the selection is not the farthest", j);
                }
            }
        }
    }

    #[test]
    fn spread_goals_prefer_the_desired_box_and_top_up_from_nearest_its_centre(
        inside in prop::collection::vec(0.0f64..1.0, 1..20),
        outside in prop::collection::vec(1.5f64..9.0, 1..20),
        extra in 0usize..30,
        seed: u64,
    ) {
        // 1-d goals; desired goals span [0, 1] (mean 0.5)
        let achieved: Vec<f64> = inside.iter().chain(&outside).copied().collect();
        let desired = [0.0, 1.0];
        let key_count = |xs: &[f64]| {
            let mut k: Vec<i64> = xs.iter().map(|v| (v * 100.0).round() as i64).collect();
            k.sort_unstable();
            k.dedup();
            k.len()
        };
        let (n_in, n_out) = (key_count(&inside), key_count(&outside));
        let n = n_in + extra;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let chosen = spread_goals(&achieved, &desired, 1, n, &mut rng);
        prop_assert_eq!(chosen.len(), n.min(n_in + n_out));
        prop_assert_eq!(chosen.iter().filter(|&&g| (0.0..=1.0).contains(&g)).count(), n_in);
        // the outside goals taken are the nearest to the centre
        let taken: Vec<f64> = chosen.iter().copied().filter(|&g| g > 1.0).collect();
        let left_out = outside.iter().filter(|&&g| !chosen.iter().any(|c| goal_key(&[*c]) == goal_key(&[g])));
        for g in left_out {
            prop_assert!(taken.iter().all(|t| t <= g), "{} left out, but {:?} taken", g, taken);
        }
    }
}

#[test]
fn spread_goals_of_a_line_go_to_an_end_second_and_of_nothing_are_empty() {
    let achieved: Vec<f64> = (0..=10).map(|i| i as f64 * 0.1).collect();
    let mut firsts = std::collections::BTreeSet::new();
    for seed in 0..40 {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let chosen = spread_goals(&achieved, &[0.0, 1.0], 1, 3, &mut rng);
        // from any first goal, the farthest is an end of the line
        assert!(chosen[1] == 0.0 || chosen[1] == 1.0, "seed {seed}: {chosen:?}");
        firsts.insert((chosen[0] * 10.0).round() as i64);
    }
    assert!(firsts.len() >= 5, "the first goal is drawn: {firsts:?}");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    assert!(spread_goals(&[], &[0.0], 1, 5, &mut rng).is_empty());
    assert!(spread_goals(&achieved, &[0.0, 1.0], 1, 0, &mut rng).is_empty());
}

#[test]
fn constant_goals_fill_the_piece_and_close_only_an_ending_one() {
    let (mut g, mut c) = (vec![0.0; 6], vec![true; 3]);
    constant_goals(&[1.5, -2.0], false, &mut g, &mut c);
    assert_eq!((g.clone(), c.clone()), (vec![1.5, -2.0, 1.5, -2.0, 1.5, -2.0], vec![false; 3]));
    constant_goals(&[0.5, 0.25], true, &mut g, &mut c);
    assert_eq!((g, c), (vec![0.5, 0.25, 0.5, 0.25, 0.5, 0.25], vec![false, false, true]));
}
