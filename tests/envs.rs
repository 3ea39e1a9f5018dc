//! Tests of the ready-made envs (`hippo_rl::envs`) and, with feature `testing`, of the env
//! checkers in `hippo_rl::testing`.
//!
//! Run everything with `cargo test --features testing --test envs` (add `-- --nocapture` to see
//! the random-policy success rates).

use hippo_rl::env::{EpisodeStatus, GoalEnv};
use hippo_rl::envs::{PointReach, PointReachError, RewardType};
use proptest::prelude::*;
use rand::rngs::ChaCha8Rng;
use rand::{RngExt, SeedableRng};

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt()
}

fn random_action(rng: &mut ChaCha8Rng) -> [f64; 3] {
    [0; 3].map(|_| rng.random_range(-1.0..1.0))
}

#[test]
fn spec_is_fetchreach_shaped() {
    let env = PointReach::new(RewardType::Sparse);
    let spec = env.spec();
    assert_eq!(spec.obs_dim, 6);
    assert_eq!(spec.goal_dim, 3);
    assert_eq!(spec.action_dim(), 3);
    assert_eq!(spec.max_episode_steps, 50);
    assert_eq!(spec.action_space, hippo_rl::env::ActionSpace::uniform_box(3, -1.0, 1.0));
    assert_eq!(env.goal_range(), 0.3);
    assert_eq!(env.distance_threshold(), 0.05);
    assert!(env.workspace_half_width() > env.goal_range());
}

fn reward_consistency(reward_type: RewardType) {
    let mut env = PointReach::new(reward_type).with_goal_range(0.15);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut hits = 0;
    let mut steps = 0;
    for _ in 0..200 {
        env.reset(&mut rng).unwrap();
        loop {
            let step = env.step(&random_action(&mut rng)).unwrap();
            steps += 1;
            let (ag, g) = (&step.obs.achieved_goal, &step.obs.desired_goal);
            assert_eq!(step.reward.to_bits(), env.reward(ag, g).to_bits());
            let d = dist(ag, g);
            match reward_type {
                RewardType::Sparse => {
                    let expected = if d > 0.05 { -1.0 } else { 0.0 };
                    assert_eq!(step.reward, expected, "d = {d}");
                }
                RewardType::Dense => assert!((step.reward + d).abs() < 1e-15, "d = {d}"),
                other => panic!("no expected reward for {other}"),
            }
            assert_eq!(env.is_success(ag, g), d < 0.05);
            if env.is_success(ag, g) {
                hits += 1;
            }
            if step.status.is_done() {
                break;
            }
        }
    }
    assert_eq!(steps, 200 * 50);
    assert!(hits > 0, "no successful step at all: the test did not exercise success");
}

#[test]
fn sparse_reward_is_consistent() {
    reward_consistency(RewardType::Sparse);
}

#[test]
fn dense_reward_is_consistent() {
    reward_consistency(RewardType::Dense);
}

#[test]
fn sparse_reward_values() {
    let env = PointReach::new(RewardType::Sparse);
    assert_eq!(env.reward(&[0.0; 3], &[0.0; 3]), 0.0);
    assert_eq!(env.reward(&[0.0; 3], &[0.049, 0.0, 0.0]), 0.0);
    assert_eq!(env.reward(&[0.0; 3], &[0.051, 0.0, 0.0]), -1.0);
    assert_eq!(env.reward(&[0.0; 3], &[0.03, 0.03, 0.03]), -1.0); // d = 0.052
    assert!(env.is_success(&[0.0; 3], &[0.049, 0.0, 0.0]));
    assert!(!env.is_success(&[0.0; 3], &[0.051, 0.0, 0.0]));
    let dense = PointReach::new(RewardType::Dense);
    assert!((dense.reward(&[0.0; 3], &[0.3, 0.4, 0.0]) + 0.5).abs() < 1e-15);
    let loose = PointReach::new(RewardType::Sparse).with_distance_threshold(0.2);
    assert_eq!(loose.reward(&[0.0; 3], &[0.1, 0.1, 0.1]), 0.0);
    assert!(loose.is_success(&[0.0; 3], &[0.1, 0.1, 0.1]));
}

#[test]
fn truncates_exactly_at_step_50() {
    let mut env = PointReach::new(RewardType::Sparse);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for _ in 0..3 {
        env.reset(&mut rng).unwrap();
        for t in 1..=50 {
            let step = env.step(&random_action(&mut rng)).unwrap();
            assert_eq!(env.elapsed_steps(), t);
            if t < 50 {
                assert_eq!(step.status, EpisodeStatus::Running, "step {t}");
            } else {
                assert_eq!(step.status, EpisodeStatus::Truncated, "step {t}");
            }
        }
        assert_eq!(env.step(&[0.0; 3]), Err(PointReachError::EpisodeOver { steps: 50 }));
    }
    // Never Terminated, even when sitting on the goal.
    env.reset_with_goal(&[0.0; 3]).unwrap();
    for t in 1..=50 {
        let step = env.step(&[0.0; 3]).unwrap();
        assert_eq!(step.reward, 0.0);
        assert_ne!(step.status, EpisodeStatus::Terminated);
        assert_eq!(step.status.is_done(), t == 50);
    }
    let mut short = PointReach::new(RewardType::Dense).with_max_episode_steps(7);
    short.reset(&mut rng).unwrap();
    let statuses: Vec<_> = (0..7).map(|_| short.step(&[0.0; 3]).unwrap().status).collect();
    assert_eq!(statuses[..6], [EpisodeStatus::Running; 6]);
    assert_eq!(statuses[6], EpisodeStatus::Truncated);
}

#[test]
fn success_when_goal_is_the_start() {
    for reward_type in [RewardType::Sparse, RewardType::Dense] {
        let mut env = PointReach::new(reward_type);
        let obs = env.reset_with_goal(&[0.0; 3]).unwrap();
        assert_eq!(obs.observation, vec![0.0; 6]);
        assert_eq!(obs.achieved_goal, vec![0.0; 3]);
        assert_eq!(obs.desired_goal, vec![0.0; 3]);
        assert!(env.is_success(&obs.achieved_goal, &obs.desired_goal));
        let step = env.step(&[0.0; 3]).unwrap();
        assert!(env.is_success(&step.obs.achieved_goal, &step.obs.desired_goal));
        assert_eq!(step.reward, 0.0);
        // A small move stays within the threshold: 0.8 * 0.05 = 0.04 < 0.05.
        let step = env.step(&[1.0, 0.0, 0.0]).unwrap();
        assert!(env.is_success(&step.obs.achieved_goal, &step.obs.desired_goal));
        // A second one leaves it.
        let step = env.step(&[1.0, 0.0, 0.0]).unwrap();
        assert!(!env.is_success(&step.obs.achieved_goal, &step.obs.desired_goal));
        match reward_type {
            RewardType::Sparse => assert_eq!(step.reward, -1.0),
            RewardType::Dense => assert!((step.reward + 0.08).abs() < 1e-12),
            other => panic!("no expected reward for {other}"),
        }
    }
}

#[test]
fn lag_moves_toward_commanded_target_without_overshoot() {
    let k = PointReach::DEFAULT_FOLLOW_GAIN;
    let mut env = PointReach::new(RewardType::Dense);
    env.reset_with_goal(&[0.1, 0.1, 0.1]).unwrap();
    let step = env.step(&[1.0, -0.5, 0.0]).unwrap();
    let p = &step.obs.achieved_goal;
    let expected = [k * 0.05, -k * 0.025, 0.0];
    for i in 0..3 {
        assert!((p[i] - expected[i]).abs() < 1e-15, "{p:?} vs {expected:?}");
        // velocity = displacement of the step
        assert!((step.obs.observation[3 + i] - expected[i]).abs() < 1e-15);
        assert_eq!(step.obs.observation[i], p[i]);
    }
    // Actions are clipped to [-1, 1].
    let before = env.position();
    let step = env.step(&[10.0, 0.0, -3.0]).unwrap();
    let after = &step.obs.achieved_goal;
    assert!((after[0] - before[0] - k * 0.05).abs() < 1e-15);
    assert!((after[2] - before[2] + k * 0.05).abs() < 1e-15);

    // Every step moves strictly toward (a fraction k of the way to) the commanded target and
    // never beyond it, and the position never leaves the workspace box.
    let w = 0.1;
    let mut env = PointReach::new(RewardType::Sparse).with_workspace_half_width(w).with_goal_range(0.05);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for episode in 0..20 {
        env.reset(&mut rng).unwrap();
        for t in 0..50 {
            // half the episodes push hard into a corner
            let a = if episode % 2 == 0 { [1.0, 1.0, -1.0] } else { random_action(&mut rng) };
            let p = env.position();
            let commanded = [0, 1, 2].map(|i| (p[i] + 0.05 * a[i]).clamp(-w, w));
            let step = env.step(&a).unwrap();
            let q = &step.obs.achieved_goal;
            let before = dist(&p, &commanded);
            let after = dist(q, &commanded);
            assert!(after <= (1.0 - k) * before + 1e-15, "episode {episode} step {t}: {p:?} -> {q:?}");
            for i in 0..3 {
                assert!(q[i].abs() <= w, "left the box: {q:?}");
                // between p and the commanded target (no overshoot)
                let (lo, hi) = (p[i].min(commanded[i]), p[i].max(commanded[i]));
                assert!(q[i] >= lo - 1e-15 && q[i] <= hi + 1e-15, "overshoot: {p:?} -> {q:?}");
            }
        }
        if episode % 2 == 0 {
            // pushed into the corner, it converges to it without crossing
            let p = env.position();
            assert!((p[0] - w).abs() < 1e-6 && (p[1] - w).abs() < 1e-6 && (p[2] + w).abs() < 1e-6, "{p:?}");
        }
    }

    // Gain 1: no lag, the position is the commanded target.
    let mut env = PointReach::new(RewardType::Dense).with_follow_gain(1.0);
    env.reset_with_goal(&[0.0; 3]).unwrap();
    let step = env.step(&[1.0, 0.0, 0.0]).unwrap();
    assert_eq!(step.obs.achieved_goal, vec![0.05, 0.0, 0.0]);
}

#[test]
fn bad_actions_are_errors() {
    let mut env = PointReach::new(RewardType::Sparse);
    assert_eq!(env.step(&[0.0; 3]), Err(PointReachError::NotReset));
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    env.reset(&mut rng).unwrap();
    for len in [0, 1, 2, 4, 10] {
        let action = vec![0.0; len];
        assert_eq!(env.step(&action), Err(PointReachError::ActionLength { expected: 3, got: len }));
    }
    assert!(matches!(env.step(&[0.0, f64::NAN, 0.0]), Err(PointReachError::NonFiniteAction { index: 1, .. })));
    assert!(matches!(env.step(&[f64::INFINITY, 0.0, 0.0]), Err(PointReachError::NonFiniteAction { index: 0, .. })));
    // Rejected actions did not advance the episode.
    assert_eq!(env.elapsed_steps(), 0);
    assert_eq!(env.position(), [0.0; 3]);
    env.step(&[0.0; 3]).unwrap();
    assert_eq!(env.elapsed_steps(), 1);
    // Messages are readable.
    let msg = env.step(&[0.0; 2]).unwrap_err().to_string();
    assert!(msg.contains("length 2") && msg.contains("expected 3"), "{msg}");
}

#[test]
fn reset_with_goal_validates_the_goal() {
    let mut env = PointReach::new(RewardType::Sparse);
    assert_eq!(env.reset_with_goal(&[0.0; 2]), Err(PointReachError::GoalLength { expected: 3, got: 2 }));
    assert!(matches!(env.reset_with_goal(&[0.0, 0.0, f64::NAN]), Err(PointReachError::NonFiniteGoal { index: 2, .. })));
    assert!(matches!(
        env.reset_with_goal(&[0.0, 0.7, 0.0]),
        Err(PointReachError::GoalOutsideWorkspace { index: 1, .. })
    ));
    let obs = env.reset_with_goal(&[0.2, -0.1, 0.6]).unwrap();
    assert_eq!(obs.desired_goal, vec![0.2, -0.1, 0.6]);
    assert_eq!(env.goal(), [0.2, -0.1, 0.6]);
}

#[test]
fn reset_draws_goals_in_range() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for range in [0.0, 0.15, 0.3, 0.5] {
        let mut env = PointReach::new(RewardType::Sparse).with_goal_range(range);
        let mut max_abs: f64 = 0.0;
        for _ in 0..2000 {
            let obs = env.reset(&mut rng).unwrap();
            assert_eq!(obs.achieved_goal, vec![0.0; 3]);
            assert_eq!(obs.observation, vec![0.0; 6]);
            for &g in &obs.desired_goal {
                assert!(g.abs() <= range, "goal {g} outside range {range}");
                max_abs = max_abs.max(g.abs());
            }
        }
        // fills the cube
        assert!(max_abs >= 0.95 * range, "range {range}: max |g| = {max_abs}");
    }
    // Rejection of near goals.
    let mut env = PointReach::new(RewardType::Sparse).with_goal_range(0.06).with_reject_near_goals(true);
    for _ in 0..500 {
        let obs = env.reset(&mut rng).unwrap();
        assert!(!env.is_success(&obs.achieved_goal, &obs.desired_goal));
    }
    // Impossible: the whole goal cube lies within the threshold.
    let mut env = PointReach::new(RewardType::Sparse).with_goal_range(0.02).with_reject_near_goals(true);
    assert!(matches!(env.reset(&mut rng), Err(PointReachError::GoalSampling { .. })));
    // Start noise stays within its half-width.
    let mut env = PointReach::new(RewardType::Sparse).with_start_noise(0.01);
    for _ in 0..200 {
        let obs = env.reset(&mut rng).unwrap();
        assert!(obs.achieved_goal.iter().all(|p| p.abs() <= 0.01));
        assert_ne!(obs.achieved_goal, vec![0.0; 3]);
    }
}

#[test]
fn same_seed_same_trajectory() {
    let run = |seed: u64| {
        let mut env = PointReach::new(RewardType::Dense).with_start_noise(0.005);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out = Vec::new();
        for _ in 0..3 {
            out.push(env.reset(&mut rng).unwrap());
            loop {
                let step = env.step(&random_action(&mut rng)).unwrap();
                out.push(step.obs.clone());
                if step.status.is_done() {
                    break;
                }
            }
        }
        out
    };
    assert_eq!(run(5), run(5));
    assert_ne!(run(5), run(6));
}

/// Fraction of episodes a uniform random policy (i) ends in success, (ii) ever touches the goal.
fn random_policy_success(goal_range: f64, episodes: usize, seed: u64) -> (f64, f64) {
    let mut env = PointReach::new(RewardType::Sparse).with_goal_range(goal_range);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut final_hits, mut any_hits) = (0usize, 0usize);
    for _ in 0..episodes {
        env.reset(&mut rng).unwrap();
        let mut touched = false;
        loop {
            let step = env.step(&random_action(&mut rng)).unwrap();
            let success = env.is_success(&step.obs.achieved_goal, &step.obs.desired_goal);
            touched |= success;
            if step.status.is_done() {
                final_hits += success as usize;
                break;
            }
        }
        any_hits += touched as usize;
    }
    (final_hits as f64 / episodes as f64, any_hits as f64 / episodes as f64)
}

#[test]
fn random_policy_sparse_success_rate() {
    let episodes = 20_000;
    println!("random-policy sparse PointReach, {episodes} episodes of 50 steps:");
    // three standard errors of a rate measured on `episodes` episodes
    let margin = |p: f64| 3.0 * (p * (1.0 - p) / episodes as f64).sqrt();
    let mut previous: Option<f64> = None;
    for range in [0.15, 0.3, 0.5] {
        let (final_rate, any_rate) = random_policy_success(range, episodes, 42);
        println!(
            "  goal_range {range:.2}: success at episode end {:.4}, goal touched at least once {:.4}",
            final_rate, any_rate
        );
        // an episode neither ends at the goal nor sticks to it: a random walk that touches the
        // goal mostly leaves it again (fails if success ended episodes, or stayed once reached)
        assert!(
            any_rate > 2.0 * final_rate + margin(any_rate),
            "touched {any_rate}, ended on the goal {final_rate}: the walk should leave the goal"
        );
        // a farther goal is touched less often, by more than the noise
        if let Some(p) = previous {
            assert!(any_rate + margin(p) < p, "range {range}: touched {any_rate}, the smaller range {p}");
        }
        previous = Some(any_rate);
    }
    // sparse and hard at the default range: a random policy ends on the goal in under 1 % of episodes
    let (final_rate, _) = random_policy_success(PointReach::new(RewardType::Sparse).goal_range(), episodes, 43);
    assert!(final_rate < 0.01, "random success at episode end {final_rate} at the default goal range");
}

proptest! {
    #![proptest_config(ProptestConfig { failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn reward_matches_for_any_goal_and_action(
        seed in any::<u64>(),
        goal in proptest::collection::vec(-0.6..=0.6f64, 3),
        actions in proptest::collection::vec(proptest::collection::vec(-2.0..=2.0f64, 3), 1..50),
        dense in any::<bool>(),
    ) {
        let reward_type = if dense { RewardType::Dense } else { RewardType::Sparse };
        let mut env = PointReach::new(reward_type).with_start_noise(0.01);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        env.reset(&mut rng).unwrap();
        env.reset_with_goal(&goal).unwrap();
        for a in &actions {
            let step = env.step(a).unwrap();
            prop_assert_eq!(step.reward.to_bits(), env.reward(&step.obs.achieved_goal, &goal).to_bits());
            prop_assert!(step.obs.achieved_goal.iter().all(|p| p.abs() <= 0.6));
            prop_assert_eq!(step.status, EpisodeStatus::Running);
        }
    }
}

#[cfg(feature = "testing")]
mod checker {
    use super::*;
    use hippo_rl::env::{ActionSpace, EnvSpec, GoalObs, Step};
    use hippo_rl::testing::{
        CheckConfig, EnvCheckError, action_for, check_env, check_env_seed, goal_vec, random_action,
    };

    #[test]
    fn point_reach_passes_check_env() {
        let config = CheckConfig::default().with_bad_action_length_check(true);
        check_env(|| PointReach::new(RewardType::Sparse), &config).unwrap();
        check_env(|| PointReach::new(RewardType::Dense), &config).unwrap();
        check_env(
            || {
                PointReach::new(RewardType::Sparse)
                    .with_goal_range(0.15)
                    .with_start_noise(0.01)
                    .with_reject_near_goals(true)
                    .with_max_episode_steps(20)
            },
            &config.clone().with_reward_tolerance(0.0).with_episodes_per_case(3),
        )
        .unwrap();
        check_env_seed(|| PointReach::new(RewardType::Dense), 12345, &config).unwrap();
    }

    #[test]
    fn bit_flip_passes_check_env() {
        let config = CheckConfig::default().with_bad_action_length_check(true);
        for n in [1, 4, 16, 50] {
            check_env(|| hippo_rl::envs::BitFlip::new(n).unwrap(), &config).unwrap();
            check_env(|| hippo_rl::envs::BitFlip::new(n).unwrap().with_fixed_start(true), &config).unwrap();
        }
    }

    #[test]
    fn end_at_success_passes_check_env() {
        use hippo_rl::envs::{BitFlip, EndAtSuccess};
        let config = CheckConfig::default().with_bad_action_length_check(true);
        // near goals, so that random actions reach some of them and episodes end early
        let near = || PointReach::new(RewardType::Sparse).with_goal_range(0.05);
        check_env(|| EndAtSuccess::new(near()), &config).unwrap();
        check_env(|| EndAtSuccess::new(BitFlip::new(2).unwrap()), &config).unwrap();
    }

    /// A configurable faulty wrapper around PointReach.
    #[derive(Debug, Clone, Copy, PartialEq)]
    enum Fault {
        None,
        RewardOffset,
        NeverEnds,
        NonDeterministic,
        WrongObsLen,
        SelfNotSuccess,
        AcceptsBadLength,
        Panics,
        NanObs,
    }

    struct Faulty {
        inner: PointReach,
        fault: Fault,
        spec: EnvSpec,
        counter: u64,
    }

    impl Faulty {
        fn new(fault: Fault) -> Self {
            let inner = PointReach::new(RewardType::Dense);
            let mut spec = inner.spec().clone();
            if fault == Fault::NeverEnds {
                spec.max_episode_steps = 10;
            }
            Faulty { inner, fault, spec, counter: 0 }
        }
    }

    impl GoalEnv for Faulty {
        type Error = PointReachError;
        fn spec(&self) -> &EnvSpec {
            &self.spec
        }
        fn reset(&mut self, rng: &mut dyn rand::Rng) -> Result<GoalObs, PointReachError> {
            self.counter += 1;
            let mut obs = self.inner.reset(rng)?;
            if self.fault == Fault::NonDeterministic && self.counter > 2 {
                obs.desired_goal[0] += 1e-9;
                self.inner.reset_with_goal(&obs.desired_goal)?;
            }
            Ok(obs)
        }
        fn step(&mut self, action: &[f64]) -> Result<Step, PointReachError> {
            if self.fault == Fault::AcceptsBadLength && action.len() != 3 {
                return self.inner.step(&[0.0; 3]);
            }
            if self.fault == Fault::Panics && self.inner.elapsed_steps() == 30 {
                panic!("boom");
            }
            let mut step = self.inner.step(action)?;
            match self.fault {
                Fault::RewardOffset => step.reward += 1e-6,
                Fault::NeverEnds => step.status = EpisodeStatus::Running,
                Fault::WrongObsLen => step.obs.observation.push(0.0),
                Fault::NanObs if self.inner.elapsed_steps() == 17 => step.obs.observation[4] = f64::NAN,
                _ => {}
            }
            Ok(step)
        }
        fn reward(&self, achieved: &[f64], desired: &[f64]) -> f64 {
            self.inner.reward(achieved, desired)
        }
        fn is_success(&self, achieved: &[f64], desired: &[f64]) -> bool {
            if self.fault == Fault::SelfNotSuccess {
                return false;
            }
            self.inner.is_success(achieved, desired)
        }
    }

    #[test]
    fn check_relabelling_passes_point_reach_and_catches_an_inconsistent_reward() {
        use hippo_rl::relabel::GoalStrategy;
        use hippo_rl::testing::check_relabelling;
        let config = CheckConfig::default().with_cases(8);
        let strategies = [GoalStrategy::Segment { horizon: 7 }, GoalStrategy::Final, GoalStrategy::Future { k: 1 }];
        for strategy in strategies {
            check_relabelling(|| Faulty::new(Fault::None), strategy, &config).unwrap();
            let msg =
                check_relabelling(|| Faulty::new(Fault::RewardOffset), strategy, &config).unwrap_err().to_string();
            assert!(msg.contains("relabelling with the original goal gives"), "{msg}");
        }
        let msg = check_relabelling(|| Faulty::new(Fault::SelfNotSuccess), GoalStrategy::Final, &config)
            .unwrap_err()
            .to_string();
        assert!(msg.contains("is not a success"), "{msg}");
    }

    #[test]
    fn check_env_catches_faults() {
        let config = CheckConfig::default().with_cases(8).with_bad_action_length_check(true);
        check_env(|| Faulty::new(Fault::None), &config).unwrap();
        let cases = [
            (Fault::RewardOffset, "differs from reward"),
            (Fault::NeverEnds, "still Running"),
            (Fault::NonDeterministic, "not deterministic"),
            (Fault::WrongObsLen, "observation has length 7"),
            (Fault::SelfNotSuccess, "is_success(achieved_goal, achieved_goal) is false"),
            (Fault::AcceptsBadLength, "accepted an action of length"),
            (Fault::Panics, "boom"),
            (Fault::NanObs, "not finite"),
        ];
        for (fault, needle) in cases {
            let err = check_env(|| Faulty::new(fault), &config).unwrap_err();
            let msg = err.to_string();
            assert!(matches!(err, EnvCheckError::Failed { .. }), "{fault:?}: {msg}");
            assert!(msg.contains(needle), "{fault:?}: expected {needle:?} in {msg:?}");
        }
        // The bad-length check is opt-in.
        check_env(|| Faulty::new(Fault::AcceptsBadLength), &CheckConfig::default().with_cases(4)).unwrap();
    }

    #[test]
    fn check_env_rejects_bad_specs() {
        struct BadSpec(EnvSpec, PointReach);
        impl GoalEnv for BadSpec {
            type Error = PointReachError;
            fn spec(&self) -> &EnvSpec {
                &self.0
            }
            fn reset(&mut self, rng: &mut dyn rand::Rng) -> Result<GoalObs, PointReachError> {
                self.1.reset(rng)
            }
            fn step(&mut self, action: &[f64]) -> Result<Step, PointReachError> {
                self.1.step(action)
            }
            fn reward(&self, a: &[f64], d: &[f64]) -> f64 {
                self.1.reward(a, d)
            }
            fn is_success(&self, a: &[f64], d: &[f64]) -> bool {
                self.1.is_success(a, d)
            }
        }
        let make = || {
            let inner = PointReach::new(RewardType::Sparse);
            let mut spec = inner.spec().clone();
            spec.action_space = ActionSpace::Box { low: vec![1.0; 3], high: vec![-1.0; 3] };
            BadSpec(spec, inner)
        };
        assert!(matches!(check_env(make, &CheckConfig::default()), Err(EnvCheckError::Spec(_))));
    }

    proptest! {
        #![proptest_config(ProptestConfig { failure_persistence: None, ..ProptestConfig::default() })]

        #[test]
        fn strategies_stay_in_bounds(
            goal in goal_vec(4, 0.25),
            boxed in action_for(&ActionSpace::Box { low: vec![-1.0, 0.0, 2.0], high: vec![1.0, 0.5, 2.0] }),
            discrete in action_for(&ActionSpace::Discrete { n: 5 }),
        ) {
            prop_assert_eq!(goal.len(), 4);
            prop_assert!(goal.iter().all(|g| g.abs() <= 0.25));
            prop_assert_eq!(boxed.len(), 3);
            prop_assert!((-1.0..=1.0).contains(&boxed[0]));
            prop_assert!((0.0..=0.5).contains(&boxed[1]));
            prop_assert_eq!(boxed[2], 2.0);
            prop_assert_eq!(discrete.len(), 1);
            prop_assert!(discrete[0] >= 0.0 && discrete[0] < 5.0 && discrete[0].fract() == 0.0);
        }
    }

    #[test]
    fn random_action_in_bounds() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let space = ActionSpace::Box { low: vec![-1.0, f64::NEG_INFINITY], high: vec![1.0, 0.5] };
        for _ in 0..1000 {
            let a = random_action(&space, &mut rng);
            assert!((-1.0..=1.0).contains(&a[0]) && (-1.0..=0.5).contains(&a[1]));
        }
        let a = random_action(&ActionSpace::Discrete { n: 3 }, &mut rng);
        assert!(a.len() == 1 && a[0] < 3.0);
    }
}
