//! Faults injected on purpose: NaN from the env and from the models, env errors mid-rollout,
//! random and damaged checkpoint files, and a writer killed while it saves. Each test prints how
//! many inputs it tried.

use hippo_rl::checkpoint::{Checkpoint, CheckpointError, Persist, Tensors};
use hippo_rl::config::{Algo, EnvFaults, HippoConfig};
use hippo_rl::env::{EnvSpec, GoalEnv, GoalObs, Step};
use hippo_rl::envs::{PointReach, RewardType};
use hippo_rl::error::{Location, ModelRole, TrainError};
use hippo_rl::nn::{GaussianPolicy, ValueNet};
use hippo_rl::policy::{Inputs, Policy, ValueFn};
use hippo_rl::trainer::Trainer;
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

fn cfg() -> HippoConfig {
    let mut c = HippoConfig {
        algo: Algo::Hippo,
        seed: 5,
        n_steps: 64,
        total_timesteps: 64 * 2 * 20,
        n_epochs: 2,
        eval_episodes: 1,
        ..HippoConfig::default()
    };
    c.hindsight.replay_iterations = 1;
    c
}

fn models(seed: u64) -> (GaussianPolicy, ValueNet) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (GaussianPolicy::new(6, 3, 3, &[8, 8], &mut rng), ValueNet::new(6, 3, &[8, 8], &mut rng))
}

// ---------------------------------------------------------------- env faults

#[derive(Debug, thiserror::Error)]
enum Injected {
    #[error("injected failure at env step {0}")]
    Fail(usize),
    #[error(transparent)]
    Inner(<PointReach as GoalEnv>::Error),
}

/// What to inject, and at which of the env's own steps (counted over its life, from 0).
#[derive(Clone, Copy, Debug, PartialEq)]
enum Fault {
    NanObservation,
    NanReward,
    InfGoal,
    StepError,
    /// Every step after the first fault fails too (a broken env).
    Always,
}

#[derive(Clone)]
struct FaultyEnv {
    inner: PointReach,
    fault: Fault,
    at: usize,
    steps: usize,
}

impl FaultyEnv {
    fn new(fault: Fault, at: usize) -> Self {
        FaultyEnv { inner: PointReach::new(RewardType::Sparse), fault, at, steps: 0 }
    }
}

impl GoalEnv for FaultyEnv {
    type Error = Injected;
    fn spec(&self) -> &EnvSpec {
        self.inner.spec()
    }
    fn reset(&mut self, rng: &mut dyn Rng) -> Result<GoalObs, Injected> {
        self.inner.reset(rng).map_err(Injected::Inner)
    }
    fn step(&mut self, action: &[f64]) -> Result<Step, Injected> {
        let k = self.steps;
        self.steps += 1;
        let mut s = self.inner.step(action).map_err(Injected::Inner)?;
        let hit = k == self.at || (self.fault == Fault::Always && k >= self.at);
        if hit {
            match self.fault {
                Fault::NanObservation => s.obs.observation[2] = f64::NAN,
                Fault::NanReward => s.reward = f64::NAN,
                Fault::InfGoal => s.obs.achieved_goal[0] = f64::INFINITY,
                Fault::StepError | Fault::Always => return Err(Injected::Fail(k)),
            }
        }
        Ok(s)
    }
    fn reward(&self, a: &[f64], d: &[f64]) -> f64 {
        self.inner.reward(a, d)
    }
    fn is_success(&self, a: &[f64], d: &[f64]) -> bool {
        self.inner.is_success(a, d)
    }
}

fn train_faulty(
    fault: Fault,
    at: usize,
    env_faults: EnvFaults,
    threads: usize,
) -> Result<Vec<hippo_rl::stats::IterationStats>, TrainError> {
    let mut c = cfg();
    c.env_faults = env_faults;
    let (p, v) = models(1);
    // env 1 is faulty; env 0 and the evaluation env are healthy
    let envs = vec![FaultyEnv::new(fault, usize::MAX), FaultyEnv::new(fault, at)];
    let mut t =
        Trainer::new(c.check().unwrap(), envs, Some(FaultyEnv::new(fault, usize::MAX)), p, v)?.with_threads(threads)?;
    t.run(3, &mut ())
}

#[test]
fn env_faults_stop_with_where_or_reset_and_go_on() {
    let mut tried = 0;
    for fault in [Fault::NanObservation, Fault::NanReward, Fault::InfGoal, Fault::StepError] {
        for threads in [1, 2] {
            // step 70 of env 1 is step 6 of iteration 2
            let e = train_faulty(fault, 70, EnvFaults::Stop, threads).unwrap_err();
            let want = Location::new(2, 1, 6);
            match &e {
                TrainError::EnvNonFinite { at, .. } | TrainError::Env { at, .. } => {
                    assert_eq!(*at, want, "{fault:?}: {e}")
                }
                other => panic!("{fault:?}: unexpected error {other}"),
            }
            let msg = e.to_string();
            assert!(msg.contains("iteration 2, env 1, step 6") && msg.contains("env_faults"), "{msg}");
            tried += 1;

            let st = train_faulty(fault, 70, EnvFaults::Reset, threads).unwrap();
            let resets: Vec<usize> = st.iter().map(|s| s.guards.env_resets).collect();
            assert_eq!(resets, vec![0, 1, 0], "{fault:?}");
            assert_eq!(st[1].env_faults.len(), 1);
            assert!(st[1].env_faults[0].starts_with("iteration 2, env 1, step 6"), "{:?}", st[1].env_faults);
            // every actor still collected its 64 steps, and learning stayed finite
            assert!(st.iter().all(|s| s.samples_original == 128 && s.policy_loss.is_finite()));
            tried += 1;
        }
    }
    // a broken env faults again right after its reset: stop even with Reset
    let e = train_faulty(Fault::Always, 70, EnvFaults::Reset, 1).unwrap_err();
    assert!(matches!(&e, TrainError::Env { at, .. } if at.step == 6 && at.env_index == 1), "{e}");
    tried += 1;
    println!("{tried} env-fault runs checked");
}

// ---------------------------------------------------------------- model faults

/// Wraps a policy and makes chosen calls return NaN.
struct NanPolicy {
    inner: GaussianPolicy,
    nan_sample_after: usize,
    nan_forward_train: bool,
    nan_logp: bool,
    nan_grad_norm_call: Option<usize>,
    samples: usize,
    backwards: usize,
    discards: usize,
    fail: FailOn,
}

/// The models' own error, injected on the `n`-th call (1-based) of one method.
#[derive(Debug, thiserror::Error)]
#[error("injected {call} failure on call {n}")]
struct ModelFault {
    call: &'static str,
    n: usize,
}

/// Fails the `n`-th call of `call`, counting calls per method.
#[derive(Default)]
struct FailOn {
    target: Option<(&'static str, usize)>,
    calls: BTreeMap<&'static str, usize>,
}

impl FailOn {
    fn call(&mut self, call: &'static str) -> Result<(), ModelFault> {
        let n = self.calls.entry(call).or_default();
        *n += 1;
        match self.target {
            Some((c, k)) if c == call && k == *n => Err(ModelFault { call, n: k }),
            _ => Ok(()),
        }
    }
}

impl Policy for NanPolicy {
    type Error = ModelFault;

    fn action_dim(&self) -> usize {
        self.inner.action_dim()
    }
    fn sample(
        &mut self,
        inputs: Inputs<'_>,
        rng: &mut dyn Rng,
        actions: &mut [f64],
        logp: &mut [f64],
    ) -> Result<(), ModelFault> {
        self.fail.call("sample")?;
        let Ok(()) = self.inner.sample(inputs, rng, actions, logp);
        self.samples += 1;
        if self.samples > self.nan_sample_after {
            actions[0] = f64::NAN;
        }
        Ok(())
    }
    fn mode(&mut self, inputs: Inputs<'_>, actions: &mut [f64]) -> Result<(), ModelFault> {
        self.fail.call("mode")?;
        let Ok(()) = self.inner.mode(inputs, actions);
        Ok(())
    }
    fn log_prob(
        &mut self,
        inputs: Inputs<'_>,
        actions: &[f64],
        logp: &mut [f64],
        entropy: &mut [f64],
    ) -> Result<(), ModelFault> {
        self.fail.call("log_prob")?;
        let Ok(()) = self.inner.log_prob(inputs, actions, logp, entropy);
        Ok(())
    }
    fn forward_train(
        &mut self,
        inputs: Inputs<'_>,
        actions: &[f64],
        logp: &mut [f64],
        entropy: &mut [f64],
    ) -> Result<(), ModelFault> {
        self.fail.call("forward_train")?;
        let Ok(()) = self.inner.forward_train(inputs, actions, logp, entropy);
        if self.nan_forward_train {
            entropy[0] = f64::NAN; // the loss becomes NaN
        }
        if self.nan_logp {
            logp[0] = f64::NAN; // one sample's ratio is NaN
        }
        Ok(())
    }
    fn backward(&mut self, dlogp: &[f64], dentropy: &[f64]) -> Result<f64, ModelFault> {
        self.fail.call("backward")?;
        let Ok(g) = self.inner.backward(dlogp, dentropy);
        self.backwards += 1;
        Ok(if self.nan_grad_norm_call == Some(self.backwards) { f64::NAN } else { g })
    }
    fn apply_gradients(&mut self, scale: f64, lr: f64) -> Result<(), ModelFault> {
        self.fail.call("apply_gradients")?;
        let Ok(()) = self.inner.apply_gradients(scale, lr);
        Ok(())
    }
    fn discard_gradients(&mut self) {
        self.discards += 1;
        self.inner.discard_gradients()
    }
    fn bound_log_std(&mut self, min: f64, max: f64) -> Result<usize, ModelFault> {
        self.fail.call("bound_log_std")?;
        let Ok(n) = self.inner.bound_log_std(min, max);
        Ok(n)
    }
}

struct NanValue {
    inner: ValueNet,
    nan_values: bool,
    fail: FailOn,
}

impl ValueFn for NanValue {
    type Error = ModelFault;

    fn value(&mut self, inputs: Inputs<'_>, out: &mut [f64]) -> Result<(), ModelFault> {
        self.fail.call("value")?;
        let Ok(()) = self.inner.value(inputs, out);
        if self.nan_values && !out.is_empty() {
            out[0] = f64::NAN;
        }
        Ok(())
    }
    fn forward_train(&mut self, inputs: Inputs<'_>, out: &mut [f64]) -> Result<(), ModelFault> {
        self.fail.call("forward_train")?;
        let Ok(()) = self.inner.forward_train(inputs, out);
        Ok(())
    }
    fn backward(&mut self, dvalue: &[f64]) -> Result<f64, ModelFault> {
        self.fail.call("backward")?;
        let Ok(g) = self.inner.backward(dvalue);
        Ok(g)
    }
    fn apply_gradients(&mut self, scale: f64, lr: f64) -> Result<(), ModelFault> {
        self.fail.call("apply_gradients")?;
        let Ok(()) = self.inner.apply_gradients(scale, lr);
        Ok(())
    }
    fn discard_gradients(&mut self) {
        self.inner.discard_gradients()
    }
}

impl Persist for NanPolicy {
    fn save_state(&self, prefix: &str, out: &mut Tensors) -> Result<(), CheckpointError> {
        self.inner.save_state(prefix, out)
    }
    fn load_state(&mut self, prefix: &str, from: &Tensors) -> Result<(), CheckpointError> {
        self.inner.load_state(prefix, from)
    }
}

impl Persist for NanValue {
    fn save_state(&self, prefix: &str, out: &mut Tensors) -> Result<(), CheckpointError> {
        self.inner.save_state(prefix, out)
    }
    fn load_state(&mut self, prefix: &str, from: &Tensors) -> Result<(), CheckpointError> {
        self.inner.load_state(prefix, from)
    }
}

fn nan_models() -> (NanPolicy, NanValue) {
    let (p, v) = models(2);
    (
        NanPolicy {
            inner: p,
            nan_sample_after: usize::MAX,
            nan_forward_train: false,
            nan_logp: false,
            nan_grad_norm_call: None,
            samples: 0,
            backwards: 0,
            discards: 0,
            fail: FailOn::default(),
        },
        NanValue { inner: v, nan_values: false, fail: FailOn::default() },
    )
}

fn point_trainer(p: NanPolicy, v: NanValue) -> Trainer<PointReach, NanPolicy, NanValue> {
    let env = PointReach::new(RewardType::Sparse);
    Trainer::new(cfg().check().unwrap(), vec![env.clone(); 2], Some(env), p, v).unwrap()
}

#[test]
fn non_finite_model_outputs_never_reach_the_weights() {
    // a NaN loss in every minibatch: every update is skipped, the weights stay bit-identical
    let (mut p, v) = nan_models();
    p.nan_forward_train = true;
    let mut t = point_trainer(p, v);
    let before = (t.policy().inner.params(), t.value_fn().inner.params().to_vec(), t.policy().inner.adam().clone());
    let st = t.train_iteration().unwrap();
    let minibatches = 2 * 32; // 2 epochs of Count(32)
    assert_eq!(st.guards.skipped_updates, minibatches);
    let after = (t.policy().inner.params(), t.value_fn().inner.params().to_vec(), t.policy().inner.adam().clone());
    assert!(before.0.iter().zip(&after.0).all(|(a, b)| a.to_bits() == b.to_bits()), "policy weights moved");
    assert!(before.1.iter().zip(&after.1).all(|(a, b)| a.to_bits() == b.to_bits()), "critic weights moved");
    assert_eq!(before.2, after.2, "Adam state moved");

    // one NaN gradient norm: that minibatch alone is skipped, the rest trains and stays finite
    let (mut p, v) = nan_models();
    p.nan_grad_norm_call = Some(5);
    let mut t = point_trainer(p, v);
    let st = t.train_iteration().unwrap();
    assert_eq!(st.guards.skipped_updates, 1);
    assert!(t.policy().inner.params().iter().all(|w| w.is_finite()));
    assert!(t.policy().inner.params() != models(2).0.params(), "the other minibatches trained");

    // a NaN log-probability in a sample: that sample gives no gradient (counted), the rest trains
    let (mut p, v) = nan_models();
    p.nan_logp = true;
    let mut t = point_trainer(p, v);
    let st = t.train_iteration().unwrap();
    assert_eq!((st.guards.skipped_updates, st.guards.log_ratio_clamped), (0, minibatches));
    assert!(t.policy().inner.params().iter().all(|w| w.is_finite()));

    // a NaN action: a typed error that says where
    let (mut p, v) = nan_models();
    p.nan_sample_after = 128 + 3; // 2 actors x 64 steps, then env 0 and 1 at step 0, env 0 at step 1
    let mut t = point_trainer(p, v);
    t.train_iteration().unwrap();
    let e = t.train_iteration().unwrap_err();
    assert!(matches!(e, TrainError::PolicyNonFinite { at } if at == Location::new(2, 1, 1)), "{e}");

    // a NaN value: a typed error naming the iteration
    let (p, mut v) = nan_models();
    v.nan_values = true;
    let e = point_trainer(p, v).train_iteration().unwrap_err();
    assert!(matches!(e, TrainError::ModelNonFinite { iteration: 1, .. }), "{e}");
    println!("5 model faults checked");
}

/// The `TrainError::Model` fields of `e`, or a panic that shows `e`.
fn model_error(e: &TrainError) -> (ModelRole, &'static str, usize, String) {
    match e {
        TrainError::Model { model, call, iteration, source } => (*model, *call, *iteration, source.to_string()),
        other => panic!("expected a model error, got: {other}"),
    }
}

#[test]
fn model_errors_reach_the_caller_and_leave_the_trainer_usable() {
    // the policy fails in its 5th backward pass: iteration 1, mid-update
    let (mut p, v) = nan_models();
    p.fail.target = Some(("backward", 5));
    let mut t = point_trainer(p, v);
    let e = t.train_iteration().unwrap_err();
    assert_eq!(
        model_error(&e),
        (ModelRole::Policy, "backward", 1, "injected backward failure on call 5".to_string()),
        "{e}"
    );
    assert!(e.to_string().contains("policy failed in `backward` during iteration 1"), "{e}");
    assert!(std::error::Error::source(&e).is_some(), "the model's error is the source");
    // the four minibatches before it were applied, and the kept gradients were dropped
    assert!(t.policy().inner.params() != models(2).0.params(), "earlier minibatches trained");
    assert!(t.policy().discards >= 1, "the failing minibatch's gradients were discarded");
    assert!(t.policy().inner.params().iter().all(|w| w.is_finite()));
    // usable: the next iteration collects afresh and trains every minibatch
    let st = t.train_iteration().unwrap();
    assert_eq!((st.iteration, st.guards.skipped_updates, st.epochs), (2, 0, 2));
    assert!(st.policy_loss.is_finite() && st.value_loss.is_finite());
    assert_eq!(t.timesteps(), 2 * 2 * 64, "the failed iteration's collection still counts");
    // and it still checkpoints and resumes
    let ck = t.checkpoint(&BTreeMap::new()).unwrap();
    let (p2, v2) = nan_models();
    let env = PointReach::new(RewardType::Sparse);
    let mut resumed = Trainer::from_checkpoint(&ck, vec![env.clone(); 2], Some(env), p2, v2).unwrap();
    assert_eq!(resumed.train_iteration().unwrap().iteration, 3);

    // the critic fails in its first value call: the recomputation of iteration 1
    let (p, mut v) = nan_models();
    v.fail.target = Some(("value", 1));
    let e = point_trainer(p, v).train_iteration().unwrap_err();
    let (model, call, iteration, _) = model_error(&e);
    assert_eq!((model, call, iteration), (ModelRole::Critic, "value", 1), "{e}");

    // the critic fails in apply_gradients: the policy's half of that step is dropped too
    let (p, mut v) = nan_models();
    v.fail.target = Some(("apply_gradients", 3));
    let mut t = point_trainer(p, v);
    let e = t.train_iteration().unwrap_err();
    assert_eq!((model_error(&e).0, model_error(&e).1), (ModelRole::Critic, "apply_gradients"));
    assert!(t.policy().discards >= 1);
    t.train_iteration().unwrap();

    // the policy fails while sampling, with the actors on two threads: iteration 2
    let (mut p, v) = nan_models();
    p.fail.target = Some(("sample", 2 * 64 + 7));
    let mut t = point_trainer(p, v).with_threads(2).unwrap();
    t.train_iteration().unwrap();
    let e = t.train_iteration().unwrap_err();
    assert_eq!((model_error(&e).0, model_error(&e).1, model_error(&e).2), (ModelRole::Policy, "sample", 2));
    assert_eq!(t.train_iteration().unwrap().iteration, 3);

    // the policy fails in the evaluation's deterministic action
    let (mut p, v) = nan_models();
    p.fail.target = Some(("mode", 1));
    let e = point_trainer(p, v).train_iteration().unwrap_err();
    assert_eq!((model_error(&e).1, model_error(&e).2), ("mode", 1));
    println!("5 model errors checked");
}

// ---------------------------------------------------------------- damaged checkpoints

fn valid_checkpoint() -> Vec<u8> {
    let env = PointReach::new(RewardType::Sparse);
    let (p, v) = models(3);
    let mut t = Trainer::new(cfg().check().unwrap(), vec![env.clone(); 2], Some(env), p, v).unwrap();
    t.run(2, &mut ()).unwrap();
    t.checkpoint(&BTreeMap::from([("env".to_string(), "PointReach".to_string())])).unwrap().to_bytes().unwrap()
}

/// Loads bytes as far as they go: parse, then resume a trainer. Any panic fails the test.
fn load(bytes: &[u8]) -> Result<(), CheckpointError> {
    let ck = Checkpoint::from_bytes(bytes)?;
    let env = PointReach::new(RewardType::Sparse);
    let (p, v) = models(0);
    Trainer::from_checkpoint(&ck, vec![env.clone(); 2], Some(env), p, v).map(|_| ())
}

fn valid() -> &'static [u8] {
    static V: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    V.get_or_init(valid_checkpoint)
}

/// Runs `cases` random inputs through `check`; returns how many ran.
fn fuzz<S: Strategy>(cases: u32, strategy: S, check: impl Fn(S::Value) -> Result<(), TestCaseError>) -> u32
where
    S::Value: std::fmt::Debug,
{
    let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig {
        cases,
        failure_persistence: None,
        ..ProptestConfig::default()
    });
    let ran = AtomicUsize::new(0);
    runner
        .run(&strategy, |v| {
            ran.fetch_add(1, Ordering::Relaxed);
            check(v)
        })
        .unwrap();
    ran.load(Ordering::Relaxed) as u32
}

#[test]
fn random_bytes_never_panic_the_loader() {
    let strategy = (prop::collection::vec(any::<u8>(), 0..600), any::<bool>());
    let n = fuzz(3000, strategy, |(mut b, header)| {
        // half of the inputs start with a plausible header length, to get past the first check
        if header && b.len() >= 8 {
            let n = (b.len() - 8) as u64;
            b[..8].copy_from_slice(&n.to_le_bytes());
        }
        prop_assert!(load(&b).is_err());
        Ok(())
    });
    println!("{n} random byte strings refused without a panic");
}

#[test]
fn flipped_bytes_are_refused_without_a_panic() {
    let strategy = prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8);
    let n = fuzz(3000, strategy, |flips| {
        let mut b = valid().to_vec();
        for (i, x) in flips {
            let k = i.index(b.len());
            b[k] ^= x | 1;
        }
        // the checksum catches a change anywhere, a weight's bits included
        prop_assert!(load(&b).is_err(), "a checkpoint with changed bytes loaded");
        Ok(())
    });
    println!("{n} checkpoints with 1-7 changed bytes: every one refused, no panic");
}

/// The regions of a checkpoint file: (label, byte ranges).
fn regions(v: &[u8]) -> Vec<(String, Vec<std::ops::Range<usize>>)> {
    let n = u64::from_le_bytes(v[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&v[8..8 + n]).unwrap();
    let text = &v[8..8 + n];
    let find =
        |needle: &[u8]| text.windows(needle.len()).position(|w| w == needle).map(|i| 8 + i..8 + i + needle.len());
    let meta = header["__metadata__"].as_object().unwrap();
    let trainer = serde_json::to_string(&meta["trainer"]).unwrap();
    let trainer = find(trainer.as_bytes()).expect("the trainer entry as serialised");
    let checksum = find(serde_json::to_string(&meta["checksum"]).unwrap().as_bytes()).expect("the checksum entry");
    let mut out = vec![
        ("header length".to_string(), std::iter::once(0..8).collect()),
        ("trainer metadata (config, counters, generators)".to_string(), vec![trainer.clone()]),
        ("checksum entry".to_string(), vec![checksum.clone()]),
        ("rest of the header (tensor index, other metadata)".to_string(), {
            let (a, b) = if trainer.start < checksum.start { (trainer, checksum) } else { (checksum, trainer) };
            vec![8..a.start, a.end..b.start, b.end..8 + n]
        }),
    ];
    let mut kinds: BTreeMap<&str, Vec<std::ops::Range<usize>>> = BTreeMap::new();
    for (name, t) in header.as_object().unwrap().iter().filter(|(k, _)| *k != "__metadata__") {
        let o = t["data_offsets"].as_array().unwrap();
        let (a, b) = (o[0].as_u64().unwrap() as usize, o[1].as_u64().unwrap() as usize);
        if a == b {
            continue;
        }
        let kind = if name.contains(".adam.") {
            "Adam moments and steps"
        } else if name.starts_with("replay.") {
            "extended-replay rollouts"
        } else if name.starts_with("norm.") {
            "input normaliser"
        } else if name.starts_with("actors.") {
            "actors' observations and actions"
        } else {
            "network weights and log-std"
        };
        kinds.entry(kind).or_default().push(8 + n + a..8 + n + b);
    }
    out.extend(kinds.into_iter().map(|(k, r)| (k.to_string(), r)));
    out
}

#[test]
fn every_flip_of_one_to_three_bits_is_refused_in_every_region() {
    let v = valid();
    assert!(load(v).is_ok(), "the intact file loads");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(14);
    let mut report = Vec::new();
    let mut total = 0;
    for (label, ranges) in regions(v) {
        let bytes: Vec<usize> = ranges.iter().flat_map(|r| r.clone()).collect();
        assert!(!bytes.is_empty(), "{label} is empty");
        let (mut damaged, mut other) = (0, 0);
        for trial in 0..300 {
            let mut b = v.to_vec();
            let mut bits = std::collections::BTreeSet::new();
            while bits.len() < 1 + trial % 3 {
                bits.insert(bytes[rng.random_range(0..bytes.len())] * 8 + rng.random_range(0..8));
            }
            for bit in &bits {
                b[bit / 8] ^= 1 << (bit % 8);
            }
            match load(&b) {
                Ok(()) => panic!("{label}: bits {bits:?} flipped, and the file still loaded"),
                Err(CheckpointError::Damaged { .. }) => damaged += 1,
                Err(_) => other += 1,
            }
        }
        total += damaged + other;
        report.push(format!("{label} ({} bytes): {damaged} damaged, {other} unreadable", bytes.len()));
    }
    println!(
        "{total} flips of 1-3 bits in a {}-byte checkpoint, every one refused:\n  {}",
        v.len(),
        report.join("\n  ")
    );
}

/// A random JSON value, up to a small depth.
fn json_value() -> impl Strategy<Value = serde_json::Value> {
    use serde_json::Value;
    let leaf = prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        any::<i64>().prop_map(Value::from),
        any::<u64>().prop_map(Value::from),
        (-1e300f64..1e300).prop_map(Value::from),
        prop_oneof![Just(0u64), Just(1), Just(2), Just(49), Just(50), Just(64), Just(u64::MAX)].prop_map(Value::from),
        "[a-z]{0,6}".prop_map(Value::String),
    ];
    leaf.prop_recursive(3, 16, 4, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..4).prop_map(serde_json::Value::Array),
            prop::collection::btree_map("[a-z_]{1,8}", inner, 0..4)
                .prop_map(|m| serde_json::Value::Object(m.into_iter().collect())),
        ]
    })
}

/// Replaces the `k`-th leaf (in document order, wrapping) of `v` with `new`.
fn replace_leaf(v: &mut serde_json::Value, k: &mut usize, new: &serde_json::Value) -> bool {
    use serde_json::Value;
    match v {
        Value::Array(a) if !a.is_empty() => a.iter_mut().any(|x| replace_leaf(x, k, new)),
        Value::Object(o) if !o.is_empty() => o.values_mut().any(|x| replace_leaf(x, k, new)),
        _ => {
            if *k == 0 {
                *v = new.clone();
                true
            } else {
                *k -= 1;
                false
            }
        }
    }
}

fn count_leaves(v: &serde_json::Value) -> usize {
    match v {
        serde_json::Value::Array(a) if !a.is_empty() => a.iter().map(count_leaves).sum(),
        serde_json::Value::Object(o) if !o.is_empty() => o.values().map(count_leaves).sum(),
        _ => 1,
    }
}

#[test]
fn random_json_never_panics_the_loader() {
    let strategy = (any::<prop::sample::Index>(), json_value(), any::<bool>());
    let loaded = AtomicUsize::new(0);
    let n = fuzz(2000, strategy, |(leaf, new, whole)| {
        let mut ck = Checkpoint::from_bytes(valid()).unwrap();
        let mut state: serde_json::Value = serde_json::from_str(ck.meta("trainer").unwrap()).unwrap();
        if whole {
            state = new; // a random document
        } else {
            let mut k = leaf.index(count_leaves(&state));
            replace_leaf(&mut state, &mut k, &new); // one field of the real one changed
        }
        ck.metadata.insert("trainer".into(), state.to_string());
        loaded.fetch_add(load(&ck.to_bytes().unwrap()).is_ok() as usize, Ordering::Relaxed);
        Ok(())
    });
    println!(
        "{n} random or mutated trainer JSON documents: {} loaded, the rest refused, no panic",
        loaded.into_inner()
    );
}

#[test]
fn truncated_checkpoints_are_refused() {
    let v = valid();
    assert!(load(v).is_ok(), "the intact file loads");
    let mut tried = 0;
    let mut len = 0;
    while len < v.len() {
        let e = load(&v[..len]).expect_err("a truncated file must not load");
        assert!(matches!(e, CheckpointError::Format { .. }), "{len} bytes: {e}");
        tried += 1;
        len += if len < 4096 { 1 } else { 61 };
    }
    println!("{tried} truncated lengths of a {}-byte checkpoint refused", v.len());
}

// ---------------------------------------------------------------- killed while writing

const CHILD_DIR: &str = "HIPPO_RL_TEST_CHILD_DIR";

/// The child: trains and checkpoints in a loop until killed. Runs only when the parent test sets
/// the variable.
#[test]
fn child_checkpoint_writer() {
    let Some(dir) = std::env::var_os(CHILD_DIR) else { return };
    let dir = PathBuf::from(dir);
    let env = PointReach::new(RewardType::Sparse);
    let mut c = cfg();
    c.n_steps = 2048; // a few MB per checkpoint: writing takes a while
    c.n_epochs = 1;
    c.eval_episodes = 0;
    c.total_timesteps = u64::MAX / 4;
    c.hindsight.replay_iterations = 4;
    let (p, v) = models(4);
    let mut t = Trainer::new(c.check().unwrap(), vec![env.clone(); 2], None, p, v).unwrap();
    let path = dir.join("checkpoint.safetensors");
    loop {
        t.train_iteration().unwrap();
        for _ in 0..16 {
            t.save_checkpoint(&path, &BTreeMap::new()).unwrap();
        }
    }
}

#[test]
fn a_writer_killed_mid_write_leaves_a_loadable_checkpoint() {
    let dir = std::env::temp_dir().join(format!("hippo-rl-kill-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("checkpoint.safetensors");
    let exe = std::env::current_exe().unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let (kills, mut mid_write, mut iterations) = (16, 0, Vec::new());
    for k in 0..kills {
        let mut child = std::process::Command::new(&exe)
            .args(["--exact", "child_checkpoint_writer", "--test-threads", "1", "--nocapture"])
            .env(CHILD_DIR, &dir)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        // wait for a checkpoint, then kill at a random moment of the writing loop
        let t0 = std::time::Instant::now();
        while !path.exists() {
            assert!(t0.elapsed().as_secs() < 60, "the child never wrote a checkpoint");
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        let temp_exists = || {
            std::fs::read_dir(&dir)
                .unwrap()
                .filter_map(|e| e.ok())
                .any(|e| e.file_name().to_string_lossy().contains(".tmp-"))
        };
        if k % 2 == 0 {
            std::thread::sleep(std::time::Duration::from_millis(rng.random_range(20..400)));
        } else {
            // aim at a write: kill as soon as a temporary file shows up
            let t1 = std::time::Instant::now();
            while !temp_exists() && t1.elapsed().as_secs() < 20 {
                std::thread::yield_now();
            }
        }
        child.kill().unwrap(); // SIGKILL: no destructor, no flush
        child.wait().unwrap();
        let temp_left = temp_exists();
        mid_write += temp_left as usize;
        let env = PointReach::new(RewardType::Sparse);
        let (p, v) = models(0);
        let t = Trainer::load_checkpoint(&path, vec![env.clone(); 2], None, p, v)
            .unwrap_or_else(|e| panic!("after a kill the checkpoint must load: {e}"));
        iterations.push(t.iteration());
        // the next child starts from nothing
        for e in std::fs::read_dir(&dir).unwrap().flatten() {
            std::fs::remove_file(e.path()).unwrap();
        }
    }
    println!(
        "{kills} writers killed (half at a random moment, half as soon as a temporary file appeared), {mid_write} of them mid-write (the temporary file was left); every checkpoint loaded (iterations {iterations:?})"
    );
    assert!(mid_write > 0, "no kill landed mid-write: the test did not test the atomic write");
    let _ = std::fs::remove_dir_all(&dir);
}
