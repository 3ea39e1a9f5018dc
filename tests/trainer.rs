//! End-to-end facts about the trainer: batch composition, replay, reproducibility, and typed errors
//! on a misbehaving env.

use hippo_rl::config::{Algo, CorrelatedNoise, FutureReturn, HippoConfig, ImportanceCorrection, Minibatch, RareGoals};
use hippo_rl::env::{ActionSpace, EnvSpec, EpisodeStatus, GoalEnv, GoalObs, Step};
use hippo_rl::envs::{PointReach, RewardType};
use hippo_rl::error::TrainError;
use hippo_rl::nn::{GaussianPolicy, ValueNet};
use hippo_rl::policy::{Inputs, Policy};
use hippo_rl::relabel::{GoalStrategy, SegmentEnd};
use hippo_rl::stats::IterationStats;
use hippo_rl::trainer::Trainer;
use rand::{Rng, SeedableRng};

fn small(algo: Algo) -> HippoConfig {
    HippoConfig {
        algo,
        n_steps: 256,
        total_timesteps: 256 * 4,
        n_epochs: 2,
        eval_episodes: 2,
        ..HippoConfig::default()
    }
}

fn models(seed: u64) -> (GaussianPolicy, ValueNet) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (GaussianPolicy::new(6, 3, 3, &[16, 16], &mut rng), ValueNet::new(6, 3, &[16, 16], &mut rng))
}

fn run(cfg: HippoConfig, n_envs: usize, iterations: usize) -> Vec<IterationStats> {
    let (p, v) = models(cfg.seed);
    let env = PointReach::new(RewardType::Sparse);
    let mut t = Trainer::new(cfg.check().unwrap(), vec![env.clone(); n_envs], Some(env), p, v).unwrap();
    t.run(iterations, &mut ()).unwrap()
}

#[test]
fn ppo_has_no_relabelled_samples_and_hippo_doubles_the_batch() {
    let ppo = run(small(Algo::Ppo), 1, 2);
    assert!(ppo.iter().all(|s| s.samples_original == 256 && s.samples_relabelled == 0));
    let mut cfg = small(Algo::Hippo);
    cfg.hindsight.max_goal_log_ratio = None;
    let hippo = run(cfg, 1, 2);
    for s in &hippo {
        assert_eq!(s.samples_original, 256);
        assert_eq!(s.samples_relabelled + s.guards.dropped_non_finite, 256);
    }
}

#[test]
fn evaluation_runs_on_the_first_every_kth_and_the_last_planned_iteration() {
    let mut cfg = small(Algo::Hippo);
    cfg.total_timesteps = 256 * 6;
    cfg.eval_every = 4;
    let st = run(cfg, 1, 7);
    let evaluated: Vec<usize> = st.iter().filter(|s| s.eval_success_rate.is_some()).map(|s| s.iteration).collect();
    // iteration 7 runs past the plan: not the last planned one, nor a multiple of 4
    assert_eq!(evaluated, [1, 4, 6]);
    assert!(st.iter().all(|s| s.eval_success_rate.is_some() == s.eval_mean_return.is_some()));
}

#[test]
fn future_k_makes_k_copies_and_replay_adds_old_iterations() {
    let mut cfg = small(Algo::Hippo);
    cfg.hindsight.max_goal_log_ratio = None;
    cfg.hindsight.strategy = GoalStrategy::Future { k: 3 };
    assert!(run(cfg.clone(), 1, 1).iter().all(|s| s.samples_relabelled == 3 * 256));
    cfg.hindsight.strategy = GoalStrategy::Spread { k: 2, pool: 8 };
    assert!(run(cfg.clone(), 1, 1).iter().all(|s| s.samples_relabelled == 2 * 256));
    cfg.hindsight.strategy = GoalStrategy::Segment { horizon: 5 };
    cfg.hindsight.replay_iterations = 2;
    let st = run(cfg, 1, 4);
    let vic: Vec<usize> = st.iter().map(|s| s.samples_relabelled).collect();
    assert_eq!(vic, vec![256, 512, 768, 768]);
}

#[test]
fn the_same_seed_gives_the_same_run_and_another_seed_does_not() {
    let strip = |v: Vec<IterationStats>| -> Vec<(f64, f64, f64, Option<f64>)> {
        v.into_iter().map(|s| (s.mean_return, s.policy_loss, s.value_loss, s.eval_success_rate)).collect()
    };
    let mut cfg = small(Algo::Hippo);
    cfg.seed = 7;
    let a = strip(run(cfg.clone(), 2, 2));
    let b = strip(run(cfg.clone(), 2, 2));
    assert_eq!(a, b);
    cfg.seed = 8;
    assert_ne!(a, strip(run(cfg, 2, 2)));
}

#[test]
fn every_option_runs_stays_finite_and_does_what_it_says() {
    let mut runs = Vec::new();
    for importance in [
        ImportanceCorrection::None,
        ImportanceCorrection::Truncated { max: 2.0 },
        ImportanceCorrection::PerDecisionWeighted,
    ] {
        for segment_end in [SegmentEnd::Bootstrap, SegmentEnd::Terminal] {
            for strategy in [GoalStrategy::Segment { horizon: 10 }, GoalStrategy::Final, GoalStrategy::Future { k: 2 }]
            {
                let mut c = small(Algo::Hippo);
                c.hindsight.importance = importance;
                c.hindsight.segment_end = segment_end;
                c.hindsight.strategy = strategy;
                c.hindsight.max_goal_log_ratio = None; // every relabelled sample kept: the counts below are exact
                let st = run(c.clone(), 1, 2);
                for s in &st {
                    assert!(s.policy_loss.is_finite() && s.value_loss.is_finite() && s.approx_kl.is_finite(), "{c:?}");
                    assert!(s.mean_relabelled_weight.is_finite() && s.mean_relabelled_weight > 0.0, "{c:?}");
                    assert_eq!(s.epochs, 2);
                    // Future { k: 2 } makes two relabelled copies, the others one
                    let copies = if matches!(strategy, GoalStrategy::Future { .. }) { 2 } else { 1 };
                    assert_eq!(s.samples_relabelled + s.guards.dropped_non_finite, copies * 256, "{c:?}");
                    // the correction shows in the weights: none is exactly 1; truncated at most 2,
                    // and not all 1; per-decision products normalised to mean 1 at each episode
                    // step, so (with every sample kept) to mean 1 overall
                    let w = s.mean_relabelled_weight;
                    match importance {
                        ImportanceCorrection::None => assert_eq!(w, 1.0),
                        ImportanceCorrection::Truncated { .. } => assert!(w != 1.0 && w <= 2.0, "{w}"),
                        _ => assert!((w - 1.0).abs() < 1e-9, "{w}"),
                    }
                }
                runs.push(((importance, segment_end, strategy), st));
            }
        }
    }
    // each choice changes the run: same everything else, different losses
    let loss = |k: &(ImportanceCorrection, SegmentEnd, GoalStrategy)| {
        let st = &runs.iter().find(|r| &r.0 == k).unwrap().1;
        (st[0].policy_loss, st[0].value_loss)
    };
    for ((imp, end, strat), _) in &runs {
        let other_end = if *end == SegmentEnd::Bootstrap { SegmentEnd::Terminal } else { SegmentEnd::Bootstrap };
        assert_ne!(loss(&(*imp, *end, *strat)).1, loss(&(*imp, other_end, *strat)).1, "segment end, {imp:?} {strat:?}");
        let other_strat =
            if *strat == GoalStrategy::Final { GoalStrategy::Segment { horizon: 10 } } else { GoalStrategy::Final };
        assert_ne!(loss(&(*imp, *end, *strat)), loss(&(*imp, *end, other_strat)), "strategy, {imp:?} {end:?}");
        if *imp != ImportanceCorrection::None {
            assert_ne!(loss(&(*imp, *end, *strat)).0, loss(&(ImportanceCorrection::None, *end, *strat)).0, "{imp:?}");
        }
    }

    // the update's own switches
    let base = small(Algo::Hippo);
    let mut c = base.clone();
    c.minibatch = Minibatch::Size(50);
    c.guards.target_kl = Some(1e-9); // fires after the first epoch
    c.guards.dual_clip = None;
    c.clip_range_vf = None;
    c.normalize_inputs = false;
    let (with, without) = (run(base, 1, 2), run(c, 1, 2));
    for s in &without {
        assert!(s.policy_loss.is_finite() && s.value_loss.is_finite());
        assert_eq!((s.epochs, s.guards.kl_early_stop, s.guards.dual_clipped), (1, 1, 0));
    }
    assert!(with.iter().all(|s| s.epochs == 2 && s.guards.kl_early_stop == 0));
    assert_ne!(with[0].value_loss, without[0].value_loss);
}

#[test]
fn learning_rate_anneals_linearly() {
    let st = run(small(Algo::Ppo), 1, 4);
    let lrs: Vec<f64> = st.iter().map(|s| s.learning_rate).collect();
    for (i, lr) in lrs.iter().enumerate() {
        assert!((lr - 3e-4 * (1.0 - i as f64 / 4.0)).abs() < 1e-15);
    }
}

#[test]
fn the_entropy_bonus_anneals_linearly_with_anneal_ent() {
    let mut cfg = small(Algo::Ppo);
    cfg.ent_coef = 0.05;
    let constant = run(cfg.clone(), 1, 3);
    cfg.anneal_ent = true;
    let annealed = run(cfg.clone(), 1, 3);
    // the first iteration has the full bonus, so it is the constant run's; later ones are not
    assert_eq!(annealed[0].policy_loss, constant[0].policy_loss);
    assert_eq!(annealed[0].entropy, constant[0].entropy);
    assert_ne!(annealed[1].policy_loss, constant[1].policy_loss);
    // the stats record the coefficient each iteration used
    assert!(constant.iter().all(|s| s.ent_coef == 0.05));
    assert_eq!(annealed[0].ent_coef, 0.05);
    assert!(annealed[1].ent_coef < 0.05 && annealed[2].ent_coef < annealed[1].ent_coef);
    // the coefficient each iteration used: 0.05 * (1 - (i - 1) / 4)
    let (p, v) = models(cfg.seed);
    let env = PointReach::new(RewardType::Sparse);
    let mut t = Trainer::new(cfg.clone().check().unwrap(), vec![env.clone()], Some(env), p, v).unwrap();
    for i in 1..=4 {
        let st = t.train_iteration().unwrap();
        // (`ent_coef()` is the coefficient of the iteration last run)
        assert_eq!(st.ent_coef, t.ent_coef(), "iteration {i}");
        assert!((t.ent_coef() - 0.05 * (1.0 - (i as f64 - 1.0) / 4.0)).abs() < 1e-15, "iteration {i}");
    }
    // with anneal_ent_from 0.5 the bonus holds for the first half (iterations 1-3 of 4: progress
    // 0, 1/4, 1/2), then falls: iteration 4 (progress 3/4) has half of it
    let mut late = cfg.clone();
    late.anneal_ent_from = 0.5;
    let (p, v) = models(late.seed);
    let env = PointReach::new(RewardType::Sparse);
    let mut t = Trainer::new(late.clone().check().unwrap(), vec![env.clone()], Some(env), p, v).unwrap();
    let used: Vec<f64> = (0..4).map(|_| t.train_iteration().unwrap().ent_coef).collect();
    assert_eq!(&used[..3], &[0.05; 3]);
    assert!((used[3] - 0.025).abs() < 1e-15, "{used:?}");
    // and until it falls the run is the constant one's
    let late_run = run(late, 1, 3);
    assert_eq!(
        late_run.iter().map(|s| s.policy_loss).collect::<Vec<_>>(),
        constant.iter().map(|s| s.policy_loss).collect::<Vec<_>>()
    );
    // without a bonus the anneal changes nothing
    cfg.ent_coef = 0.0;
    let zero_annealed = run(cfg.clone(), 1, 2);
    cfg.anneal_ent = false;
    let zero = run(cfg, 1, 2);
    assert_eq!(
        zero_annealed.iter().map(|s| s.policy_loss).collect::<Vec<_>>(),
        zero.iter().map(|s| s.policy_loss).collect::<Vec<_>>()
    );
}

/// An env that misbehaves at a chosen step.
#[derive(Clone)]
struct Faulty {
    spec: EnvSpec,
    t: usize,
    fault_at: usize,
    fault: Fault,
}

#[derive(Clone, Copy)]
enum Fault {
    NanReward,
    ShortObservation,
    Error,
}

#[derive(Debug, thiserror::Error)]
#[error("the simulator exploded")]
struct Boom;

impl GoalEnv for Faulty {
    type Error = Boom;
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn reset(&mut self, _: &mut dyn Rng) -> Result<GoalObs, Boom> {
        Ok(GoalObs { observation: vec![0.0; 2], achieved_goal: vec![0.0], desired_goal: vec![1.0] })
    }
    fn step(&mut self, _: &[f64]) -> Result<Step, Boom> {
        self.t += 1;
        let mut obs = GoalObs { observation: vec![0.0; 2], achieved_goal: vec![0.0], desired_goal: vec![1.0] };
        let mut reward = -1.0;
        if self.t == self.fault_at {
            match self.fault {
                Fault::NanReward => reward = f64::NAN,
                Fault::ShortObservation => {
                    obs.observation.pop();
                }
                Fault::Error => return Err(Boom),
            }
        }
        Ok(Step { obs, reward, status: EpisodeStatus::Running })
    }
    fn reward(&self, a: &[f64], d: &[f64]) -> f64 {
        if (a[0] - d[0]).abs() > 0.1 { -1.0 } else { 0.0 }
    }
    fn is_success(&self, a: &[f64], d: &[f64]) -> bool {
        (a[0] - d[0]).abs() <= 0.1
    }
}

fn faulty(fault: Fault) -> TrainError {
    let spec = EnvSpec::new(2, 1, ActionSpace::uniform_box(1, -1.0, 1.0), 10);
    let env = Faulty { spec, t: 0, fault_at: 300, fault };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let p = GaussianPolicy::new(2, 1, 1, &[8], &mut rng);
    let v = ValueNet::new(2, 1, &[8], &mut rng);
    let mut t = Trainer::new(small(Algo::Hippo).check().unwrap(), vec![env], None, p, v).unwrap();
    t.train_iteration().unwrap();
    t.train_iteration().unwrap_err()
}

#[test]
fn env_faults_are_typed_errors_that_say_where() {
    let e = faulty(Fault::NanReward);
    assert!(matches!(e, TrainError::EnvNonFinite { what: "reward", .. }), "{e}");
    assert_eq!(
        e.to_string(),
        "env gave a non-finite `reward` at iteration 2, env 0, step 43: the env must return finite values \
         (or set `env_faults` to `Reset` to reset it and go on)"
    );
    let e = faulty(Fault::ShortObservation);
    assert!(matches!(e, TrainError::EnvShape { what: "observation", expected: 2, got: 1, .. }), "{e}");
    let e = faulty(Fault::Error);
    assert!(e.to_string().starts_with("env error at iteration 2, env 0, step 43: the simulator exploded"), "{e}");
}

/// Three actors on 1, 2 and 3 threads; actors 1 and 2 fail at the same step: the error is
/// actor 1's, wherever the envs ran.
#[test]
fn an_env_error_on_threads_names_the_lowest_failing_env() {
    let spec = EnvSpec::new(2, 1, ActionSpace::uniform_box(1, -1.0, 1.0), 10);
    for threads in [1, 2, 3] {
        let envs: Vec<Faulty> = [usize::MAX, 40, 40]
            .into_iter()
            .map(|at| Faulty { spec: spec.clone(), t: 0, fault_at: at, fault: Fault::Error })
            .collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let p = GaussianPolicy::new(2, 1, 1, &[8], &mut rng);
        let v = ValueNet::new(2, 1, &[8], &mut rng);
        let t = Trainer::new(small(Algo::Hippo).check().unwrap(), envs, None, p, v).unwrap();
        let mut t = t.with_threads(threads).unwrap();
        assert_eq!(t.threads(), threads);
        let e = t.train_iteration().unwrap_err();
        assert!(e.to_string().starts_with("env error at iteration 1, env 1, step 39:"), "{threads} threads: {e}");
    }
}

#[test]
fn zero_threads_is_a_setup_error() {
    let (p, v) = models(0);
    let env = PointReach::new(RewardType::Sparse);
    let t = Trainer::new(small(Algo::Ppo).check().unwrap(), vec![env], None, p, v).unwrap();
    let e = t.with_threads(0).err().unwrap();
    assert_eq!(e.to_string(), "setup: threads must be at least 1");
}

#[test]
fn mismatched_models_are_rejected_at_setup() {
    let env = PointReach::new(RewardType::Sparse);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let p = GaussianPolicy::new(6, 3, 2, &[8], &mut rng);
    let v = ValueNet::new(6, 3, &[8], &mut rng);
    let e = Trainer::new(small(Algo::Ppo).check().unwrap(), vec![env], None, p, v).err().unwrap();
    assert_eq!(e.to_string(), "setup: the policy's action_dim is 2 but the env's is 3");
}

#[test]
fn the_original_goal_control_doubles_the_batch_with_exact_copies() {
    for (importance, normalize_inputs) in [
        (ImportanceCorrection::None, true),
        (ImportanceCorrection::Truncated { max: 1.0 }, false),
        (ImportanceCorrection::Truncated { max: 1.0 }, true),
    ] {
        let mut cfg = small(Algo::Hippo);
        cfg.hindsight.strategy = GoalStrategy::Original;
        cfg.hindsight.importance = importance;
        cfg.normalize_inputs = normalize_inputs;
        let st = run(cfg, 1, 2);
        for s in &st {
            // g' = g: every copy has the ratio of its original, so the relabel guard drops none
            assert_eq!((s.samples_original, s.samples_relabelled), (256, 256));
            assert_eq!((s.guards.dropped_log_ratio, s.guards.dropped_non_finite), (0, 0));
            // weight 1 exactly, but where the truncated weight's denominator, the behaviour policy's
            // log-prob recorded at sampling, saw the input normaliser before this iteration's update
            let w = s.mean_relabelled_weight;
            if importance == ImportanceCorrection::None || !normalize_inputs {
                assert_eq!(w, 1.0, "{importance:?}, normalised inputs {normalize_inputs}");
            } else {
                assert!(w <= 1.0 && w > 0.98, "{importance:?}: {w}");
            }
        }
    }
}

/// PointReach whose achieved goal never moves (an object nobody touches): every hindsight goal is
/// the start, already achieved before each step.
#[derive(Clone)]
struct Untouched(PointReach);

impl GoalEnv for Untouched {
    type Error = <PointReach as GoalEnv>::Error;
    fn spec(&self) -> &EnvSpec {
        self.0.spec()
    }
    fn reset(&mut self, rng: &mut dyn Rng) -> Result<GoalObs, Self::Error> {
        let mut obs = self.0.reset(rng)?;
        obs.achieved_goal = vec![0.0; 3];
        Ok(obs)
    }
    fn step(&mut self, action: &[f64]) -> Result<Step, Self::Error> {
        let mut s = self.0.step(action)?;
        s.obs.achieved_goal = vec![0.0; 3];
        s.reward = self.reward(&s.obs.achieved_goal, &s.obs.desired_goal);
        Ok(s)
    }
    fn reward(&self, a: &[f64], d: &[f64]) -> f64 {
        self.0.reward(a, d)
    }
    fn is_success(&self, a: &[f64], d: &[f64]) -> bool {
        self.0.is_success(a, d)
    }
}

#[test]
fn drop_achieved_goals_drops_exactly_the_relabelled_steps_whose_goal_was_already_reached() {
    let mut cfg = small(Algo::Hippo);
    cfg.hindsight.max_goal_log_ratio = None;
    cfg.hindsight.drop_achieved_goals = true;
    // an achieved goal that never moves: every relabelled step is trivial, and all are dropped
    let (p, v) = models(cfg.seed);
    let env = Untouched(PointReach::new(RewardType::Sparse));
    let mut t = Trainer::new(cfg.clone().check().unwrap(), vec![env.clone()], Some(env), p, v).unwrap();
    for s in t.run(2, &mut ()).unwrap() {
        assert_eq!((s.samples_relabelled, s.guards.dropped_achieved), (0, 256));
        assert!(s.policy_loss.is_finite());
    }
    // a moving point: some are dropped (the end of each segment is near its goal), and every
    // relabelled step is either kept or counted
    for s in run(cfg.clone(), 1, 2) {
        assert!(s.guards.dropped_achieved > 0 && s.guards.dropped_achieved < 256, "{}", s.guards.dropped_achieved);
        assert_eq!(s.samples_relabelled + s.guards.dropped_achieved + s.guards.dropped_non_finite, 256);
    }
    // off (the default): nothing is dropped for it
    cfg.hindsight.drop_achieved_goals = false;
    assert!(run(cfg, 1, 2).iter().all(|s| s.guards.dropped_achieved == 0));
}

/// PointReach whose `is_success` is fixed: every piece counts as solved, or none does.
#[derive(Clone)]
struct Judged(PointReach, bool);

impl GoalEnv for Judged {
    type Error = <PointReach as GoalEnv>::Error;
    fn spec(&self) -> &EnvSpec {
        self.0.spec()
    }
    fn reset(&mut self, rng: &mut dyn Rng) -> Result<GoalObs, Self::Error> {
        self.0.reset(rng)
    }
    fn step(&mut self, action: &[f64]) -> Result<Step, Self::Error> {
        self.0.step(action)
    }
    fn reward(&self, a: &[f64], d: &[f64]) -> f64 {
        self.0.reward(a, d)
    }
    fn is_success(&self, _: &[f64], _: &[f64]) -> bool {
        self.1
    }
}

/// Two iterations of `cfg` on PointReach judged `solved` throughout (see [`Judged`]).
fn judged_run(cfg: &HippoConfig, solved: bool) -> Vec<IterationStats> {
    let (p, v) = models(cfg.seed);
    let env = Judged(PointReach::new(RewardType::Sparse), solved);
    let mut t = Trainer::new(cfg.clone().check().unwrap(), vec![env.clone()], Some(env), p, v).unwrap();
    t.run(2, &mut ()).unwrap()
}

#[test]
fn drop_unseen_goals_leaves_out_the_original_samples_of_goals_the_rollout_never_achieved() {
    let mut cfg = small(Algo::Hippo);
    cfg.hindsight.drop_unseen_goals = true;
    // no goal is ever achieved: no original sample is trained on, the relabelled ones are
    for s in judged_run(&cfg, false) {
        assert_eq!(s.samples_original, 0);
        assert!(s.samples_relabelled > 0 && s.policy_loss.is_finite() && s.value_loss.is_finite());
    }
    // every goal is: all of them are
    assert!(judged_run(&cfg, true).iter().all(|s| s.samples_original == 256));
    // off (the default), and for PPO: all of them
    let ppo = HippoConfig { algo: Algo::Ppo, ..cfg.clone() };
    assert!(judged_run(&ppo, false).iter().all(|s| s.samples_original == 256));
    cfg.hindsight.drop_unseen_goals = false;
    assert!(judged_run(&cfg, false).iter().all(|s| s.samples_original == 256));
}

#[test]
fn drop_solved_starts_leaves_out_the_original_samples_of_episodes_begun_at_their_goal() {
    let mut cfg = small(Algo::Hippo);
    cfg.hindsight.drop_solved_starts = true;
    // every start is solved: no original sample is trained on, the relabelled ones are
    for s in judged_run(&cfg, true) {
        assert_eq!(s.samples_original, 0);
        assert!(s.samples_relabelled > 0 && s.policy_loss.is_finite() && s.value_loss.is_finite());
    }
    // none is: all of them are
    assert!(judged_run(&cfg, false).iter().all(|s| s.samples_original == 256));
    // for PPO, and off (the default): all of them
    let ppo = HippoConfig { algo: Algo::Ppo, ..cfg.clone() };
    assert!(judged_run(&ppo, true).iter().all(|s| s.samples_original == 256));
    cfg.hindsight.drop_solved_starts = false;
    assert!(judged_run(&cfg, true).iter().all(|s| s.samples_original == 256));
    // on PointReach, whose starts are rarely at their goal, the option keeps nearly all of them
    let mut on = small(Algo::Hippo);
    on.hindsight.drop_solved_starts = true;
    let kept: usize = run(on, 1, 3).iter().map(|s| s.samples_original).sum();
    assert!(kept > 3 * 256 * 9 / 10, "{kept} of {}", 3 * 256);
}

#[test]
fn rare_goals_raise_the_relabelled_weights_within_their_cap_and_off_they_stay_one() {
    let mut cfg = small(Algo::Hippo);
    cfg.hindsight.importance = ImportanceCorrection::None;
    // off: every relabelled weight is 1
    for s in run(cfg.clone(), 1, 3) {
        assert_eq!(s.mean_relabelled_weight, 1.0);
    }
    // on: the mean lies in [1, cap], above 1 where the goals are spread unevenly, and the same
    // samples are trained on
    cfg.hindsight.rare_goals = Some(RareGoals { cell: 0.05, max_weight: 4.0 });
    let on = run(cfg.clone(), 1, 3);
    for s in &on {
        assert!((1.0..=4.0).contains(&s.mean_relabelled_weight), "{}", s.mean_relabelled_weight);
        assert!(s.policy_loss.is_finite() && s.value_loss.is_finite());
    }
    assert!(on.iter().any(|s| s.mean_relabelled_weight > 1.0));
    cfg.hindsight.rare_goals = None;
    let off = run(cfg, 1, 3);
    assert_eq!(on[0].samples_relabelled, off[0].samples_relabelled);
}

#[test]
fn relabel_failed_only_relabels_exactly_the_pieces_that_missed_their_goal() {
    let mut cfg = small(Algo::Hippo);
    cfg.hindsight.max_goal_log_ratio = None;
    cfg.hindsight.relabel_failed_only = true;
    for (solved, skipped) in [(true, 256), (false, 0)] {
        for s in judged_run(&cfg, solved) {
            assert_eq!(s.guards.skipped_succeeded, skipped, "solved = {solved}");
            assert_eq!(s.samples_relabelled + s.guards.dropped_non_finite, 256 - skipped);
            assert!(s.policy_loss.is_finite());
        }
    }
    // on the real env every relabelled step is either made or counted
    for s in run(cfg.clone(), 1, 3) {
        assert_eq!(s.samples_relabelled + s.guards.skipped_succeeded + s.guards.dropped_non_finite, 256);
    }
    // off (the default): nothing is skipped for it
    cfg.hindsight.relabel_failed_only = false;
    assert!(judged_run(&cfg, true).iter().all(|s| s.guards.skipped_succeeded == 0 && s.samples_relabelled > 0));
}

#[test]
fn end_at_goal_keeps_each_segment_up_to_its_first_success() {
    let mut cfg = small(Algo::Hippo);
    cfg.hindsight.max_goal_log_ratio = None;
    cfg.hindsight.end_at_goal = true;
    cfg.hindsight.strategy = GoalStrategy::Segment { horizon: 10 };
    let trainer = |cfg: &HippoConfig, solved: bool| {
        let (p, v) = models(cfg.seed);
        let env = Judged(PointReach::new(RewardType::Sparse), solved);
        Trainer::new(cfg.clone().check().unwrap(), vec![env.clone()], Some(env), p, v).unwrap()
    };
    // every step reaches its goal: each segment keeps its first step only
    for s in trainer(&cfg, true).run(2, &mut ()).unwrap() {
        let (kept, after) = (s.samples_relabelled + s.guards.dropped_non_finite, s.guards.dropped_after_goal);
        assert_eq!(kept + after, 256);
        // 256 steps make at least 26 ten-step segments, a few more where episodes and the rollout cut them
        assert!((26..60).contains(&kept), "{kept} segments");
        assert!(s.policy_loss.is_finite());
    }
    // no step reaches it: nothing is left out for it
    assert!(trainer(&cfg, false).run(2, &mut ()).unwrap().iter().all(|s| s.guards.dropped_after_goal == 0));
    // with `Future` goals every step is its own segment: nothing comes after a success
    cfg.hindsight.strategy = GoalStrategy::Future { k: 1 };
    assert!(trainer(&cfg, true).run(2, &mut ()).unwrap().iter().all(|s| s.guards.dropped_after_goal == 0));
    // off (the default): nothing is left out for it
    cfg.hindsight.strategy = GoalStrategy::Segment { horizon: 10 };
    cfg.hindsight.end_at_goal = false;
    assert!(trainer(&cfg, true).run(2, &mut ()).unwrap().iter().all(|s| s.guards.dropped_after_goal == 0));
}

#[test]
fn the_return_to_the_end_is_the_one_step_return_without_a_discount_and_differs_with_one() {
    let mut cfg = small(Algo::Hippo);
    cfg.hindsight.strategy = GoalStrategy::Future { k: 2 };
    cfg.hindsight.max_goal_log_ratio = None;
    let stats = |cfg: &HippoConfig| {
        let (p, v) = models(cfg.seed);
        let env = PointReach::new(RewardType::Sparse);
        Trainer::new(cfg.clone().check().unwrap(), vec![env.clone()], Some(env), p, v).unwrap().run(2, &mut ()).unwrap()
    };
    let bits = |s: &[IterationStats]| -> Vec<(u64, u64, usize)> {
        s.iter().map(|s| (s.policy_loss.to_bits(), s.value_loss.to_bits(), s.samples_relabelled)).collect()
    };
    // gamma 0: the way's return is its first reward, and the one-step target has no value after it
    cfg.gamma = 0.0;
    let one_step = stats(&cfg);
    cfg.hindsight.future_return = FutureReturn::ToEnd;
    assert_eq!(bits(&stats(&cfg)), bits(&one_step));
    // with a discount the later steps of the way count, and the critic only at its end
    cfg.gamma = 0.99;
    let to_end = stats(&cfg);
    cfg.hindsight.future_return = FutureReturn::OneStep;
    let one_step = stats(&cfg);
    assert!(to_end.iter().all(|s| s.policy_loss.is_finite() && s.value_loss.is_finite() && s.samples_relabelled > 0));
    assert_ne!(bits(&to_end), bits(&one_step));
}

#[test]
fn end_at_rest_ends_a_relabelled_trajectory_only_where_its_achieved_goal_stopped() {
    let mut cfg = small(Algo::Hippo);
    cfg.hindsight.max_goal_log_ratio = None;
    cfg.hindsight.end_at_goal = true;
    cfg.hindsight.strategy = GoalStrategy::Segment { horizon: 10 };
    let stats = |cfg: &HippoConfig| {
        let (p, v) = models(cfg.seed);
        // every step reaches its goal; PointReach's point moves at every step of a random policy
        let env = Judged(PointReach::new(RewardType::Sparse), true);
        Trainer::new(cfg.clone().check().unwrap(), vec![env.clone()], Some(env), p, v).unwrap().run(2, &mut ()).unwrap()
    };
    let every_arrival = stats(&cfg);
    // a tolerance no step's move is under: no arrival ends a trajectory
    cfg.hindsight.end_at_rest = Some(1e-12);
    assert!(stats(&cfg).iter().all(|s| s.guards.dropped_after_goal == 0 && s.samples_relabelled > 0));
    // one that every step's move is under: every arrival ends it, as without the tolerance
    cfg.hindsight.end_at_rest = Some(1e9);
    let all_at_rest = stats(&cfg);
    for (a, b) in every_arrival.iter().zip(&all_at_rest) {
        assert!(a.guards.dropped_after_goal > 0);
        assert_eq!(
            (a.guards.dropped_after_goal, a.samples_relabelled),
            (b.guards.dropped_after_goal, b.samples_relabelled)
        );
        assert_eq!(a.policy_loss.to_bits(), b.policy_loss.to_bits());
    }
}

#[test]
fn without_the_original_samples_the_update_is_over_the_relabelled_ones_alone() {
    let mut cfg = small(Algo::Hippo);
    cfg.hindsight.keep_original = false;
    for s in run(cfg.clone(), 1, 3) {
        assert_eq!(s.samples_original, 0);
        assert!(s.samples_relabelled > 0 && s.policy_loss.is_finite() && s.value_loss.is_finite());
    }
    // PPO has nothing else to train on: it keeps them
    let mut ppo = small(Algo::Ppo);
    ppo.hindsight.keep_original = false;
    assert!(run(ppo, 1, 2).iter().all(|s| s.samples_original == 256));
}

#[test]
fn shared_goals_relabel_every_piece_once_per_goal() {
    let mut cfg = small(Algo::Hippo);
    cfg.hindsight.max_goal_log_ratio = None;
    cfg.hindsight.strategy = GoalStrategy::Shared { goals: 3 };
    for s in run(cfg.clone(), 1, 3) {
        // PointReach's achieved goals are all distinct: three copies of the 256 steps
        assert_eq!(s.samples_relabelled + s.guards.dropped_non_finite, 3 * 256);
        assert!(s.policy_loss.is_finite());
    }
    // with the per-decision weights normalised per goal, and the trajectories cut at their goal
    cfg.hindsight.importance = ImportanceCorrection::PerDecisionWeighted;
    cfg.hindsight.end_at_goal = true;
    for s in run(cfg, 1, 3) {
        let made = s.samples_relabelled + s.guards.dropped_non_finite + s.guards.dropped_after_goal;
        assert_eq!(made, 3 * 256);
        assert!(s.policy_loss.is_finite() && s.mean_relabelled_weight.is_finite());
    }
}

#[test]
fn relabel_until_turns_hindsight_off_after_that_many_steps() {
    let mut cfg = small(Algo::Hippo);
    cfg.hindsight.max_goal_log_ratio = None;
    cfg.hindsight.relabel_until = Some(512);
    let st = run(cfg, 1, 4);
    let vic: Vec<usize> = st.iter().map(|s| s.samples_relabelled).collect();
    assert_eq!(vic, vec![256, 256, 0, 0]);
    assert!(st[2..].iter().all(|s| s.mean_relabelled_weight.is_nan() && s.log_std_push_relabelled.is_nan()));
    assert!(st[..2].iter().all(|s| s.log_std_push_relabelled.is_finite() && s.log_std_push_original.is_finite()));
}

#[test]
fn normalising_relabelled_advantages_apart_changes_the_update_and_stays_finite() {
    let mut cfg = small(Algo::Hippo);
    let base = run(cfg.clone(), 1, 2);
    cfg.hindsight.normalize_relabelled_apart = true;
    let apart = run(cfg, 1, 2);
    assert_eq!(base[0].samples_relabelled, apart[0].samples_relabelled, "the same batch");
    assert_ne!(base[0].policy_loss, apart[0].policy_loss, "a different update");
    assert!(apart.iter().all(|s| s.policy_loss.is_finite() && s.guards.skipped_updates == 0));
}

#[test]
fn the_guard_spares_exactly_the_positive_advantage_samples_it_would_drop() {
    // a guard this tight drops every relabelled sample less likely under g' than under g (about
    // half); sparing keeps those of positive advantage
    let mut cfg = small(Algo::Hippo);
    cfg.hindsight.max_goal_log_ratio = Some(1e-9);
    let base = run(cfg.clone(), 1, 1);
    cfg.hindsight.guard_spares_positive = true;
    let spared = run(cfg, 1, 1);
    let (b, s) = (&base[0].guards, &spared[0].guards);
    assert!(b.dropped_log_ratio > 0 && s.spared_log_ratio > 0, "{b:?} / {s:?}");
    assert!(s.dropped_log_ratio > 0, "some dropped samples have a non-positive advantage: {s:?}");
    assert_eq!(b.spared_log_ratio, 0);
    // the same iteration up to the guard: the dropped ones split into spared and still dropped
    assert_eq!(s.dropped_log_ratio + s.spared_log_ratio, b.dropped_log_ratio);
    assert_eq!(spared[0].samples_relabelled, base[0].samples_relabelled + s.spared_log_ratio);
    assert!(spared[0].policy_loss.is_finite());
}

/// An env whose achieved goal moves by 0.5 a step whatever the action, from 1 towards a goal at
/// 10: every 4-step episode travels 2 and ends 7 from its goal.
#[derive(Clone)]
struct Conveyor {
    spec: EnvSpec,
    at: f64,
    goal: f64,
}

impl Conveyor {
    fn obs(&self) -> GoalObs {
        GoalObs { observation: vec![self.at], achieved_goal: vec![self.at], desired_goal: vec![self.goal] }
    }
}

impl GoalEnv for Conveyor {
    type Error = Boom;
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn reset(&mut self, _: &mut dyn Rng) -> Result<GoalObs, Boom> {
        self.at = 1.0;
        Ok(self.obs())
    }
    fn step(&mut self, _: &[f64]) -> Result<Step, Boom> {
        self.at += 0.5;
        Ok(Step { obs: self.obs(), reward: -1.0, status: EpisodeStatus::Running })
    }
    fn reward(&self, a: &[f64], d: &[f64]) -> f64 {
        if (a[0] - d[0]).abs() > 0.1 { -1.0 } else { 0.0 }
    }
    fn is_success(&self, a: &[f64], d: &[f64]) -> bool {
        (a[0] - d[0]).abs() <= 0.1
    }
}

#[test]
fn the_distance_columns_measure_the_episodes_ends() {
    let env = Conveyor { spec: EnvSpec::new(1, 1, ActionSpace::uniform_box(1, -1.0, 1.0), 4), at: 0.0, goal: 10.0 };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let p = GaussianPolicy::new(1, 1, 1, &[8], &mut rng);
    let v = ValueNet::new(1, 1, &[8], &mut rng);
    // 3 steps an iteration per actor: episodes of 4 steps run across iterations, and none ends in
    // the first
    let cfg = HippoConfig { n_steps: 3, total_timesteps: 3 * 2 * 4, eval_episodes: 3, ..small(Algo::Hippo) };
    let mut t = Trainer::new(cfg.check().unwrap(), vec![env.clone(), env.clone()], Some(env), p, v).unwrap();
    let stats = t.run(4, &mut ()).unwrap();
    assert!(stats[0].final_distance.is_nan() && stats[0].goal_travel.is_nan(), "{:?}", stats[0]);
    for s in &stats[1..] {
        assert_eq!((s.final_distance, s.goal_travel), (7.0, 2.0), "iteration {}", s.iteration);
    }
    for s in &stats {
        assert_eq!((s.eval_final_distance, s.eval_goal_travel), (Some(7.0), Some(2.0)));
        // the object passes 10.0's neighbourhood at no step
        assert_eq!(s.eval_reached_rate, Some(0.0));
    }
}

#[test]
fn evaluate_each_gives_every_episode_and_the_same_means_as_evaluate() {
    use hippo_rl::normalize::InputNorm;
    use hippo_rl::trainer::{evaluate, evaluate_each};
    let mut env = Conveyor { spec: EnvSpec::new(1, 1, ActionSpace::uniform_box(1, -1.0, 1.0), 4), at: 0.0, goal: 10.0 };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let mut p = GaussianPolicy::new(1, 1, 1, &[8], &mut rng);
    let norm = InputNorm::new(1, 1, 10.0, true);
    let seeded = || rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let (e, each) = evaluate_each(&mut env, &mut p, &norm, 3, &mut seeded(), 0).unwrap();
    assert_eq!(e, evaluate(&mut env, &mut p, &norm, 3, &mut seeded(), 0).unwrap());
    assert_eq!(each.len(), 3);
    for ep in &each {
        assert_eq!((ep.success, ep.ret, ep.first_success), (false, -4.0, None));
        assert_eq!(
            (&ep.desired_goal[..], &ep.start_achieved[..], &ep.final_achieved[..]),
            (&[10.0][..], &[1.0][..], &[3.0][..])
        );
    }
    assert_eq!((e.success_rate, e.mean_return, e.final_distance, e.goal_travel), (0.0, -4.0, 7.0, 2.0));
    assert_eq!(e.reached_rate, 0.0);
    assert!(each.iter().all(|ep| ep.highest_achieved == [3.0]));
    // the observation of the reset and after each of the 4 steps, and the policy's own action at
    // each step (its mean, as `mode` gives it, before the env's clip)
    let (mut nobs, mut ngoal, mut mode) = ([0.0], [0.0], [0.0]);
    norm.normalize_obs(&[1.0], &mut nobs);
    norm.goal_rows(&[10.0], &[1.0], &mut ngoal);
    hippo_rl::Policy::mode(&mut p, hippo_rl::policy::Inputs::new(&nobs, &ngoal, 1, 1), &mut mode).unwrap();
    for ep in &each {
        assert_eq!(ep.observations, [[1.0], [1.5], [2.0], [2.5], [3.0]]);
        assert_eq!(ep.actions.len(), 4);
    }
    // the first action is the mean at the reset's inputs
    assert_eq!(each[0].actions[0], mode);
    // a goal the object passes through at its second step (1.0, then 1.5, 2.0, 2.5, 3.0): reached
    // at step 1, not held at the end
    env.goal = 2.0;
    let (e, each) = evaluate_each(&mut env, &mut p, &norm, 2, &mut seeded(), 0).unwrap();
    for ep in &each {
        assert_eq!((ep.success, ep.first_success), (false, Some(1)));
    }
    assert_eq!((e.success_rate, e.reached_rate), (0.0, 1.0));
    // `evaluate` counts it too, without the episodes
    assert_eq!(evaluate(&mut env, &mut p, &norm, 2, &mut seeded(), 0).unwrap().reached_rate, 1.0);
    // one reached at the last step is held at the end
    env.goal = 3.0;
    let (e, each) = evaluate_each(&mut env, &mut p, &norm, 1, &mut seeded(), 0).unwrap();
    assert_eq!((each[0].success, each[0].first_success), (true, Some(3)));
    assert_eq!((e.success_rate, e.reached_rate), (1.0, 1.0));
}

#[test]
fn a_sampled_evaluation_acts_with_the_noise_on_the_same_goals() {
    use hippo_rl::normalize::InputNorm;
    use hippo_rl::trainer::{evaluate_each, evaluate_each_sampled};
    let mut env = PointReach::new(RewardType::Sparse);
    let spec = env.spec().clone();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    // std 1 on every dimension and a mean near 0: the mean hardly moves the point, samples do
    let mut p = GaussianPolicy::new(spec.obs_dim, spec.goal_dim, spec.action_dim(), &[8], &mut rng);
    let norm = InputNorm::new(spec.obs_dim, spec.goal_dim, 10.0, true);
    let seeded = || rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let (mean, calm) = evaluate_each(&mut env, &mut p, &norm, 20, &mut seeded(), 0).unwrap();
    let (noisy, sampled) = evaluate_each_sampled(&mut env, &mut p, &norm, 20, &mut seeded(), 0).unwrap();
    assert_eq!(sampled.len(), 20);
    for (a, b) in calm.iter().zip(&sampled) {
        assert_eq!((&a.desired_goal, &a.start_achieved), (&b.desired_goal, &b.start_achieved));
        for ep in [a, b] {
            for i in 0..ep.highest_achieved.len() {
                let top = ep.highest_achieved[i];
                assert!(top >= ep.start_achieved[i] && top >= ep.final_achieved[i], "{ep:?}");
            }
        }
    }
    assert!(
        noisy.goal_travel > 3.0 * mean.goal_travel,
        "sampled {} against mean {}",
        noisy.goal_travel,
        mean.goal_travel
    );
    // the same seed gives the same sampled episodes
    let (_, again) = evaluate_each_sampled(&mut env, &mut p, &norm, 20, &mut seeded(), 0).unwrap();
    assert_eq!(again, sampled);
}

#[test]
fn the_travel_bonus_changes_what_is_learned_not_what_is_reported() {
    use hippo_rl::config::TravelBonus;
    // PointReach's achieved goal is the point itself, so it moves on every step
    for algo in [Algo::Ppo, Algo::Hippo] {
        let cfg = small(algo);
        let base = run(cfg.clone(), 1, 2);
        let mut with = cfg.clone();
        with.travel_bonus = Some(TravelBonus { scale: 5.0, max_step: 0.01, anneal_from: None });
        let bonus = run(with, 1, 2);
        // the first rollout is the same policy's: the same episodes, returns and successes
        assert_eq!(base[0].mean_return, bonus[0].mean_return, "{algo:?}");
        assert_eq!(base[0].success_rate, bonus[0].success_rate, "{algo:?}");
        assert_eq!(base[0].samples_relabelled, bonus[0].samples_relabelled, "{algo:?}");
        // the critic's targets carry the bonus
        assert_ne!(base[0].value_loss, bonus[0].value_loss, "{algo:?}");
        assert!(bonus.iter().all(|s| s.policy_loss.is_finite() && s.value_loss.is_finite()));
    }
    // annealed from the start, the bonus is the full scale on iteration 1 and 0 after the run's
    // last planned one
    let mut cfg = small(Algo::Hippo);
    cfg.travel_bonus = Some(TravelBonus { scale: 5.0, max_step: 0.01, anneal_from: Some(0.0) });
    let (p, v) = models(cfg.seed);
    let env = PointReach::new(RewardType::Sparse);
    let mut t = Trainer::new(cfg.check().unwrap(), vec![env.clone()], Some(env), p, v).unwrap();
    let mut scales = Vec::new();
    for _ in 0..5 {
        t.train_iteration().unwrap();
        scales.push(t.travel_scale());
    }
    assert_eq!(scales, vec![5.0, 3.75, 2.5, 1.25, 0.0]);
}

/// The reference Gaussian policy, recording what the trainer asks of it while sampling: the noise
/// it is given and whether that sample's log-probability is the policy's own; `takes` says whether
/// it offers `sample_with_noise`.
struct NoiseSpy {
    inner: GaussianPolicy,
    takes: bool,
    noise: Vec<f64>,
    fresh_samples: usize,
    worst_logp_gap: f64,
    /// Every fresh sample and every mean asked for, in order.
    samples: Vec<f64>,
    means: Vec<f64>,
}

impl Policy for NoiseSpy {
    type Error = std::convert::Infallible;
    fn action_dim(&self) -> usize {
        self.inner.action_dim()
    }
    fn sample(&mut self, i: Inputs<'_>, r: &mut dyn Rng, a: &mut [f64], l: &mut [f64]) -> Result<(), Self::Error> {
        self.fresh_samples += 1;
        self.inner.sample(i, r, a, l)?;
        self.samples.extend_from_slice(a);
        Ok(())
    }
    fn takes_noise(&self) -> bool {
        self.takes
    }
    fn sample_with_noise(&mut self, i: Inputs<'_>, n: &[f64], a: &mut [f64], l: &mut [f64]) -> Result<(), Self::Error> {
        self.inner.sample_with_noise(i, n, a, l)?;
        self.noise.extend_from_slice(n);
        let (mut own, mut h) = (vec![0.0; l.len()], vec![0.0; l.len()]);
        self.inner.log_prob(i, a, &mut own, &mut h)?;
        for (x, y) in l.iter().zip(&own) {
            self.worst_logp_gap = self.worst_logp_gap.max((x - y).abs());
        }
        Ok(())
    }
    fn mode(&mut self, i: Inputs<'_>, a: &mut [f64]) -> Result<(), Self::Error> {
        self.inner.mode(i, a)?;
        self.means.extend_from_slice(a);
        Ok(())
    }
    fn log_prob(&mut self, i: Inputs<'_>, a: &[f64], l: &mut [f64], h: &mut [f64]) -> Result<(), Self::Error> {
        self.inner.log_prob(i, a, l, h)
    }
    fn forward_train(&mut self, i: Inputs<'_>, a: &[f64], l: &mut [f64], h: &mut [f64]) -> Result<(), Self::Error> {
        self.inner.forward_train(i, a, l, h)
    }
    fn backward(&mut self, dl: &[f64], dh: &[f64]) -> Result<f64, Self::Error> {
        self.inner.backward(dl, dh)
    }
    fn apply_gradients(&mut self, scale: f64, lr: f64) -> Result<(), Self::Error> {
        self.inner.apply_gradients(scale, lr)
    }
}

impl NoiseSpy {
    fn new(inner: GaussianPolicy, takes: bool) -> Self {
        NoiseSpy {
            inner,
            takes,
            noise: Vec::new(),
            fresh_samples: 0,
            worst_logp_gap: 0.0,
            samples: Vec::new(),
            means: Vec::new(),
        }
    }
}

/// PointReach, keeping every action it receives.
#[derive(Clone)]
struct ActionLog(PointReach, std::sync::Arc<std::sync::Mutex<Vec<f64>>>);

impl GoalEnv for ActionLog {
    type Error = <PointReach as GoalEnv>::Error;
    fn spec(&self) -> &EnvSpec {
        self.0.spec()
    }
    fn reset(&mut self, rng: &mut dyn Rng) -> Result<GoalObs, Self::Error> {
        self.0.reset(rng)
    }
    fn step(&mut self, action: &[f64]) -> Result<Step, Self::Error> {
        self.1.lock().unwrap().extend_from_slice(action);
        self.0.step(action)
    }
    fn reward(&self, a: &[f64], d: &[f64]) -> f64 {
        self.0.reward(a, d)
    }
    fn is_success(&self, a: &[f64], d: &[f64]) -> bool {
        self.0.is_success(a, d)
    }
}

#[test]
fn the_conditional_form_acts_on_the_policys_own_sample_plus_the_carried_deviation() {
    use hippo_rl::config::NoiseForm;
    let mut cfg = small(Algo::Hippo);
    let rho = 0.8;
    cfg.correlated_noise = Some(CorrelatedNoise::new(rho).on_dims(&[0, 2]).with_form(NoiseForm::Conditional));
    let (mut inner, v) = models(5);
    inner.set_log_std(&[-2.0, -2.0, -2.0]); // the actions stay inside the box: no clip to undo
    let log = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let env = ActionLog(PointReach::new(RewardType::Sparse), log.clone());
    // takes_noise false: this form needs only sample and mode; no evaluation env, so every mode
    // call is the collector's
    let mut t = Trainer::new(cfg.check().unwrap(), vec![env], None, NoiseSpy::new(inner, false), v).unwrap();
    t.run(2, &mut ()).unwrap();
    let (spy, acted) = (t.policy(), log.lock().unwrap().clone());
    assert_eq!((spy.samples.len(), spy.means.len(), acted.len()), (512 * 3, 512 * 3, 512 * 3));
    assert!(acted.iter().all(|a| a.abs() < 1.0), "no action was clipped");
    let (mut worst, mut carried) = (0.0f64, 0.0f64);
    for t in 0..512 {
        for j in 0..3 {
            let k = t * 3 + j;
            let shift = if t % 50 == 0 || j == 1 { 0.0 } else { rho * (acted[k - 3] - spy.means[k - 3]) };
            worst = worst.max((acted[k] - (spy.samples[k] + shift)).abs());
            carried = carried.max(shift.abs());
        }
    }
    assert!(worst < 1e-12, "the env's action is the sample plus rho times the last deviation: off by {worst}");
    assert!(carried > 0.05, "something was carried ({carried})");
}

/// What the spy saw: the noise it was given, how many fresh samples it drew, the largest gap
/// between a recorded log-probability and the policy's own.
struct Seen {
    noise: Vec<f64>,
    fresh_samples: usize,
    worst_logp_gap: f64,
}

/// Two iterations of 256 steps on one PointReach actor (50-step episodes) with the spy.
fn noise_run(noise: Option<CorrelatedNoise>, takes: bool) -> Result<Seen, TrainError> {
    let mut cfg = small(Algo::Hippo);
    cfg.correlated_noise = noise;
    let (inner, v) = models(3);
    let spy = NoiseSpy::new(inner, takes);
    let env = PointReach::new(RewardType::Sparse);
    let mut t = Trainer::new(cfg.check().unwrap(), vec![env.clone()], Some(env), spy, v)?;
    t.run(2, &mut ()).unwrap();
    let spy = t.policy();
    Ok(Seen { noise: spy.noise.clone(), fresh_samples: spy.fresh_samples, worst_logp_gap: spy.worst_logp_gap })
}

#[test]
fn correlated_noise_is_standard_normal_correlated_rho_within_episodes_and_fresh_at_each_start() {
    let spy = noise_run(Some(CorrelatedNoise::new(0.9)), true).unwrap();
    assert_eq!(spy.fresh_samples, 0, "every action came from the given noise");
    let (d, len) = (3, 50);
    assert_eq!(spy.noise.len(), 512 * d);
    assert!(spy.worst_logp_gap < 1e-9, "the recorded log-probability is the policy's: gap {}", spy.worst_logp_gap);
    let rows: Vec<&[f64]> = spy.noise.chunks_exact(d).collect();
    let var = spy.noise.iter().map(|x| x * x).sum::<f64>() / spy.noise.len() as f64;
    // lag-1 products within episodes, and across an episode's end (where the noise starts afresh)
    let (mut within, mut n_within, mut across, mut n_across) = (0.0, 0.0, 0.0, 0.0);
    for t in 1..rows.len() {
        let p: f64 = (0..d).map(|j| rows[t][j] * rows[t - 1][j]).sum();
        if t % len == 0 {
            across += p;
            n_across += d as f64;
        } else {
            within += p;
            n_within += d as f64;
        }
    }
    let (within, across) = (within / n_within / var, across / n_across / var);
    println!("variance {var:.3}, lag-1 correlation within episodes {within:.3}, across their ends {across:.3}");
    // 1,536 values, about 150 independent ones at rho 0.9: the variance within 0.3 of 1
    assert!((var - 1.0).abs() < 0.3, "variance {var}");
    assert!((within - 0.9).abs() < 0.08, "lag-1 correlation {within}");
    // 30 pairs across episode ends: a fresh start's products average near 0, held noise near 0.9
    assert!(across.abs() < 0.5, "across episode ends {across}");

    // without it, the policy draws its own noise
    let spy = noise_run(None, true).unwrap();
    assert_eq!((spy.fresh_samples, spy.noise.len()), (512, 0));
}

#[test]
fn only_the_held_dimensions_are_correlated_and_a_dimension_past_the_action_is_a_setup_error() {
    let seen = noise_run(Some(CorrelatedNoise::new(0.9).on_dims(&[1])), true).unwrap();
    let rows: Vec<&[f64]> = seen.noise.chunks_exact(3).collect();
    let lag1 = |j: usize| {
        let pairs: Vec<f64> = (1..rows.len()).filter(|t| t % 50 != 0).map(|t| rows[t][j] * rows[t - 1][j]).collect();
        let var = rows.iter().map(|r| r[j] * r[j]).sum::<f64>() / rows.len() as f64;
        pairs.iter().sum::<f64>() / pairs.len() as f64 / var
    };
    let (l0, l1, l2) = (lag1(0), lag1(1), lag1(2));
    println!("lag-1 correlation per dimension, only dimension 1 held: {l0:.3}, {l1:.3}, {l2:.3}");
    // 500 pairs per dimension: fresh noise's correlation within 0.15 of 0
    assert!(l0.abs() < 0.15 && l2.abs() < 0.15, "{l0} {l2}");
    assert!((l1 - 0.9).abs() < 0.1, "{l1}");
    let e = noise_run(Some(CorrelatedNoise::new(0.9).on_dims(&[0, 3])), true).err().expect("a setup error");
    assert!(e.to_string().contains("dimension 3, and the action has 3"), "{e}");
}

#[test]
fn correlated_noise_with_a_policy_that_takes_none_is_a_setup_error() {
    let e = noise_run(Some(CorrelatedNoise::default()), false).err().expect("a setup error");
    assert!(matches!(e, TrainError::Setup(_)), "{e:?}");
    assert!(e.to_string().contains("correlated_noise") && e.to_string().contains("sample_with_noise"), "{e}");
}

#[test]
fn an_evaluation_with_held_noise_holds_it_within_episodes_on_the_deterministic_goals() {
    use hippo_rl::normalize::InputNorm;
    use hippo_rl::trainer::{evaluate_each, evaluate_each_with_noise};
    let (inner, _) = models(4);
    let mut spy = NoiseSpy::new(inner, true);
    let mut env = PointReach::new(RewardType::Sparse);
    let norm = InputNorm::new(6, 3, 10.0, false);
    let rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
    let noise = CorrelatedNoise::new(0.95);
    let (_, held) = evaluate_each_with_noise(&mut env, &mut spy, &norm, 6, &mut rng.clone(), 0, &noise).unwrap();
    let (_, plain) = evaluate_each(&mut env, &mut spy, &norm, 6, &mut rng.clone(), 0).unwrap();
    let goals = |e: &[hippo_rl::trainer::EvalEpisode]| e.iter().map(|x| x.desired_goal.clone()).collect::<Vec<_>>();
    assert_eq!(goals(&held), goals(&plain), "the same goals as the deterministic evaluation");
    assert_eq!((spy.noise.len(), spy.fresh_samples), (6 * 50 * 3, 0));
    assert!(spy.worst_logp_gap < 1e-9);
    let rows: Vec<&[f64]> = spy.noise.chunks_exact(3).collect();
    let lag1 = (1..rows.len())
        .filter(|t| t % 50 != 0)
        .map(|t| (0..3).map(|j| rows[t][j] * rows[t - 1][j]).sum::<f64>())
        .sum::<f64>()
        / (3.0 * (rows.len() - 6) as f64);
    let var = spy.noise.iter().map(|x| x * x).sum::<f64>() / spy.noise.len() as f64;
    println!("held evaluation noise: variance {var:.3}, lag-1 {:.3}", lag1 / var);
    assert!(lag1 / var > 0.85, "lag-1 correlation {}", lag1 / var);
    spy.takes = false;
    let e = evaluate_each_with_noise(&mut env, &mut spy, &norm, 1, &mut rng.clone(), 0, &noise).unwrap_err();
    assert!(matches!(e, TrainError::Setup(_)), "{e:?}");
    // the conditional form needs no given noise: the policy's own samples and its means
    let conditional = noise.with_form(hippo_rl::config::NoiseForm::Conditional);
    let (samples, means) = (spy.samples.len(), spy.means.len());
    let (_, cond) = evaluate_each_with_noise(&mut env, &mut spy, &norm, 2, &mut rng.clone(), 0, &conditional).unwrap();
    assert_eq!(goals(&cond), goals(&plain[..2]));
    assert_eq!((spy.samples.len() - samples, spy.means.len() - means), (100 * 3, 100 * 3));
}
