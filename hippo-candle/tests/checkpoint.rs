//! The candle nets in checkpoints: a run resumes exactly, and the tensors are the reference nets'
//! (a checkpoint of one loads into the other).

use hippo_candle::{CandleGaussianPolicy, CandleValueNet};
use hippo_rl::checkpoint::{CheckpointError, Persist, Tensors};
use hippo_rl::config::HippoConfig;
use hippo_rl::envs::{PointReach, RewardType};
use hippo_rl::nn::{GaussianPolicy, ValueNet};
use hippo_rl::policy::{Inputs, Policy, ValueFn};
use hippo_rl::trainer::Trainer;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;

type CandleTrainer = Trainer<PointReach, CandleGaussianPolicy, CandleValueNet>;

fn models(seed: u64) -> (CandleGaussianPolicy, CandleValueNet) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let policy = CandleGaussianPolicy::new(6, 3, 3, &[16, 16], &mut rng).unwrap();
    let value = CandleValueNet::new(6, 3, &[16, 16], &mut rng).unwrap();
    (policy, value)
}

fn cfg() -> HippoConfig {
    HippoConfig { n_steps: 128, total_timesteps: 128 * 6, eval_episodes: 2, seed: 3, ..HippoConfig::default() }
}

/// The stats as JSON without their wall-clock and memory fields.
fn arithmetic(stats: &[hippo_rl::stats::IterationStats]) -> serde_json::Value {
    let mut v = serde_json::to_value(stats).unwrap();
    for row in v.as_array_mut().unwrap() {
        row.as_object_mut().unwrap().retain(|k, _| !k.ends_with("_s") && !k.ends_with("_mib"));
    }
    v
}

#[test]
fn a_candle_run_resumes_exactly_from_a_checkpoint() {
    let env = PointReach::new(RewardType::Sparse);
    let (policy, value) = models(1);
    let mut straight: CandleTrainer =
        Trainer::new(cfg().check().unwrap(), vec![env.clone()], Some(env.clone()), policy, value).unwrap();
    straight.run(2, &mut ()).unwrap();
    let ck = straight.checkpoint(&BTreeMap::new()).unwrap();
    let after = straight.run(3, &mut ()).unwrap();

    // other initial weights: everything must come from the checkpoint
    let (policy, value) = models(99);
    let mut resumed: CandleTrainer =
        Trainer::from_checkpoint(&ck, vec![env.clone()], Some(env), policy, value).unwrap();
    assert_eq!(resumed.iteration(), 2);
    let again = resumed.run(3, &mut ()).unwrap();
    assert_eq!(arithmetic(&after), arithmetic(&again));
    assert_eq!(resumed.policy().params().unwrap(), straight.policy().params().unwrap());
    assert_eq!(resumed.value_fn().params().unwrap(), straight.value_fn().params().unwrap());
}

#[test]
fn checkpoints_move_between_the_candle_and_the_reference_nets() {
    let (od, gd, ad) = (6, 3, 3);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut reference = GaussianPolicy::new(od, gd, ad, &[16, 8], &mut rng).with_log_std_init(-0.4);
    let mut critic = ValueNet::new(od, gd, &[16, 8], &mut rng);
    let n = 9;
    let obs: Vec<f64> = (0..n * od).map(|i| (i as f64 * 0.37).sin()).collect();
    let goals: Vec<f64> = (0..n * gd).map(|i| (i as f64 * 0.11).cos()).collect();
    let actions: Vec<f64> = (0..n * ad).map(|i| (i as f64 * 0.23).sin() * 0.5).collect();
    let inputs = Inputs::new(&obs, &goals, od, gd);
    let (mut l, mut h, mut v) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    // two reference steps, so that the Adam moments and step count are not their initial values
    for _ in 0..2 {
        reference.forward_train(inputs, &actions, &mut l, &mut h).unwrap();
        reference.step(n);
        critic.forward_train(inputs, &mut v).unwrap();
        critic.step(n);
    }
    let mut saved = Tensors::new();
    reference.save_state("policy.", &mut saved).unwrap();
    critic.save_state("value.", &mut saved).unwrap();

    // reference -> candle: the same weights, then the same next step (the moments came along)
    let (mut cp, mut cv) = {
        let mut r = ChaCha8Rng::seed_from_u64(77);
        (
            CandleGaussianPolicy::new(od, gd, ad, &[16, 8], &mut r).unwrap(),
            CandleValueNet::new(od, gd, &[16, 8], &mut r).unwrap(),
        )
    };
    cp.load_state("policy.", &saved).unwrap();
    cv.load_state("value.", &saved).unwrap();
    assert_eq!(cp.params().unwrap(), reference.params());
    assert_eq!(cv.params().unwrap(), critic.params().to_vec());
    for _ in 0..2 {
        reference.forward_train(inputs, &actions, &mut l, &mut h).unwrap();
        cp.forward_train(inputs, &actions, &mut l, &mut h).unwrap();
        critic.forward_train(inputs, &mut v).unwrap();
        cv.forward_train(inputs, &mut v).unwrap();
        reference.step(n);
        cp.step(n);
        critic.step(n);
        cv.step(n);
    }
    let worst = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
    // after a step the two optimisers' last bits may differ; a lost moment would move a weight by ~lr
    assert!(worst(&cp.params().unwrap(), &reference.params()) < 1e-12);
    assert!(worst(&cv.params().unwrap(), critic.params()) < 1e-12);

    // candle -> reference
    let mut back = Tensors::new();
    cp.save_state("policy.", &mut back).unwrap();
    cv.save_state("value.", &mut back).unwrap();
    let mut r = ChaCha8Rng::seed_from_u64(78);
    let mut reference2 = GaussianPolicy::new(od, gd, ad, &[16, 8], &mut r);
    let mut critic2 = ValueNet::new(od, gd, &[16, 8], &mut r);
    reference2.load_state("policy.", &back).unwrap();
    critic2.load_state("value.", &back).unwrap();
    assert_eq!(reference2.params(), cp.params().unwrap());
    assert_eq!(critic2.params().to_vec(), cv.params().unwrap());
    assert_eq!(reference2.adam().steps(), 4);
    // and its moments came along: one more step of each stays with the reference that never moved
    for (p, c) in [(&mut reference, &mut critic), (&mut reference2, &mut critic2)] {
        p.forward_train(inputs, &actions, &mut l, &mut h).unwrap();
        p.step(n);
        c.forward_train(inputs, &mut v).unwrap();
        c.step(n);
    }
    assert!(worst(&reference2.params(), &reference.params()) < 1e-12);
    assert!(worst(critic2.params(), critic.params()) < 1e-12);

    // a checkpoint of other sizes is refused, and the net is unchanged
    let mut small = Tensors::new();
    GaussianPolicy::new(od, gd, ad, &[4], &mut r).save_state("policy.", &mut small).unwrap();
    let before = cp.params().unwrap();
    let err = cp.load_state("policy.", &small).unwrap_err();
    assert!(matches!(err, CheckpointError::Shape { .. } | CheckpointError::MissingTensor { .. }), "{err}");
    assert_eq!(cp.params().unwrap(), before);
}

/// One surrogate step of a model with a fixed upstream gradient.
trait Step {
    fn step(&mut self, n: usize);
}

impl Step for GaussianPolicy {
    fn step(&mut self, n: usize) {
        self.backward(&vec![0.3; n], &vec![0.01; n]).unwrap();
        self.apply_gradients(1.0, 1e-2).unwrap();
    }
}

impl Step for CandleGaussianPolicy {
    fn step(&mut self, n: usize) {
        self.backward(&vec![0.3; n], &vec![0.01; n]).unwrap();
        self.apply_gradients(1.0, 1e-2).unwrap();
    }
}

impl Step for ValueNet {
    fn step(&mut self, n: usize) {
        self.backward(&vec![-0.2; n]).unwrap();
        self.apply_gradients(1.0, 1e-2).unwrap();
    }
}

impl Step for CandleValueNet {
    fn step(&mut self, n: usize) {
        self.backward(&vec![-0.2; n]).unwrap();
        self.apply_gradients(1.0, 1e-2).unwrap();
    }
}
