//! `GoalInput::Relative`: everywhere the trainer feeds a network (sampling, the recomputation
//! under hindsight goals, the bootstrap values, the minibatches, the evaluation) the goal slot
//! holds `goal - achieved goal` of that very row, taken the short way round for coordinates with
//! a goal period (`BitFlip`'s bits: `goal XOR state`); `Desired` keeps the goal itself;
//! checkpoints keep the choice and refuse a file that contradicts its config.

use hippo_rl::checkpoint::Checkpoint;
use hippo_rl::config::{GoalInput, HippoConfig};
use hippo_rl::env::GoalEnv;
use hippo_rl::envs::BitFlip;
use hippo_rl::error::TrainError;
use hippo_rl::nn::{CategoricalPolicy, ValueNet};
use hippo_rl::policy::{Inputs, Policy, ValueFn};
use hippo_rl::trainer::Trainer;
use rand::{Rng, SeedableRng};
use std::collections::BTreeMap;
use std::convert::Infallible;

mod support;

use support::LineBits;

const BITS: usize = 6;

/// What a model's goal rows should be. In `BitFlip` the observation is the state, which is also
/// the achieved goal.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Expect {
    /// The goal: bits.
    Desired,
    /// `g - s` on the real line (an env without goal periods): -1, 0 or 1, and `g - s + s` is a
    /// bit vector again.
    Signed,
    /// `g XOR s` (period 2): bits, 1 exactly where state and goal differ.
    Xor,
}

/// What the rows a model was given looked like.
#[derive(Default, Debug)]
struct Seen {
    rows: usize,
    /// Rows with an entry that the expected goal input cannot hold.
    bad: usize,
    /// Entries where the goal is 0 and the state 1: -1 in a signed offset, 1 in a wrapped one.
    down: usize,
    calls: usize,
}

impl Seen {
    fn look(&mut self, inputs: &Inputs<'_>, expect: Expect) {
        self.calls += 1;
        for i in 0..inputs.len() {
            let (s, g) = (inputs.obs_row(i), inputs.goal_row(i));
            let bit = |x: f64| x == 0.0 || x == 1.0;
            let ok = match expect {
                Expect::Desired => g.iter().all(|&x| bit(x)),
                Expect::Signed => g.iter().zip(s).all(|(&d, &x)| (d == -1.0 || bit(d)) && bit(d + x)),
                Expect::Xor => g.iter().zip(s).all(|(&d, &x)| bit(d) && bit(x)),
            };
            self.rows += 1;
            self.bad += usize::from(!ok);
            self.down += g
                .iter()
                .zip(s)
                .filter(|&(&d, &x)| match expect {
                    Expect::Desired => false,
                    Expect::Signed => d == -1.0,
                    Expect::Xor => d == 1.0 && x == 1.0,
                })
                .count();
        }
    }
}

struct SpyPolicy {
    inner: CategoricalPolicy,
    expect: Expect,
    seen: Seen,
}

impl Policy for SpyPolicy {
    type Error = Infallible;

    fn action_dim(&self) -> usize {
        self.inner.action_dim()
    }
    fn sample(
        &mut self,
        inputs: Inputs<'_>,
        rng: &mut dyn Rng,
        actions: &mut [f64],
        logp: &mut [f64],
    ) -> Result<(), Infallible> {
        self.seen.look(&inputs, self.expect);
        self.inner.sample(inputs, rng, actions, logp)
    }
    fn mode(&mut self, inputs: Inputs<'_>, actions: &mut [f64]) -> Result<(), Infallible> {
        self.seen.look(&inputs, self.expect);
        self.inner.mode(inputs, actions)
    }
    fn log_prob(
        &mut self,
        inputs: Inputs<'_>,
        actions: &[f64],
        logp: &mut [f64],
        entropy: &mut [f64],
    ) -> Result<(), Infallible> {
        self.seen.look(&inputs, self.expect);
        self.inner.log_prob(inputs, actions, logp, entropy)
    }
    fn forward_train(
        &mut self,
        inputs: Inputs<'_>,
        actions: &[f64],
        logp: &mut [f64],
        entropy: &mut [f64],
    ) -> Result<(), Infallible> {
        self.seen.look(&inputs, self.expect);
        self.inner.forward_train(inputs, actions, logp, entropy)
    }
    fn backward(&mut self, dlogp: &[f64], dentropy: &[f64]) -> Result<f64, Infallible> {
        self.inner.backward(dlogp, dentropy)
    }
    fn apply_gradients(&mut self, scale: f64, lr: f64) -> Result<(), Infallible> {
        self.inner.apply_gradients(scale, lr)
    }
}

struct SpyValue {
    inner: ValueNet,
    expect: Expect,
    seen: Seen,
}

impl ValueFn for SpyValue {
    type Error = Infallible;

    fn value(&mut self, inputs: Inputs<'_>, out: &mut [f64]) -> Result<(), Infallible> {
        self.seen.look(&inputs, self.expect);
        self.inner.value(inputs, out)
    }
    fn forward_train(&mut self, inputs: Inputs<'_>, out: &mut [f64]) -> Result<(), Infallible> {
        self.seen.look(&inputs, self.expect);
        self.inner.forward_train(inputs, out)
    }
    fn backward(&mut self, dvalue: &[f64]) -> Result<f64, Infallible> {
        self.inner.backward(dvalue)
    }
    fn apply_gradients(&mut self, scale: f64, lr: f64) -> Result<(), Infallible> {
        self.inner.apply_gradients(scale, lr)
    }
}

fn config(goal_input: GoalInput) -> HippoConfig {
    let mut cfg =
        HippoConfig { seed: 3, n_steps: 128, total_timesteps: 128 * 4, eval_every: 1, ..HippoConfig::bit_flip() };
    cfg.eval_episodes = 5;
    cfg.goal_input = goal_input;
    cfg.hindsight.replay_iterations = 2; // old rollouts are recomputed too
    cfg
}

fn spies(expect: Expect, seed: u64) -> (SpyPolicy, SpyValue) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let policy = CategoricalPolicy::new(BITS, BITS, BITS, &[16], &mut rng);
    let value = ValueNet::new(BITS, BITS, &[16], &mut rng);
    (
        SpyPolicy { inner: policy, expect, seen: Seen::default() },
        SpyValue { inner: value, expect, seen: Seen::default() },
    )
}

fn look_at<E: GoalEnv + Clone + Send>(env: E, goal_input: GoalInput, expect: Expect) {
    let cfg = config(goal_input).check().unwrap();
    let (p, v) = spies(expect, 1);
    let mut t = Trainer::new(cfg, vec![env.clone()], Some(env), p, v).unwrap();
    let n = t.planned_iterations();
    t.run(n, &mut ()).unwrap();
    assert_eq!(t.input_norm().goal_input(), goal_input);
    let (ps, vs) = (&t.policy().seen, &t.value_fn().seen);
    eprintln!("{expect:?}: policy {ps:?}, critic {vs:?}");
    for (who, s) in [("policy", ps), ("critic", vs)] {
        assert!(s.rows > 1000 && s.calls > 10, "{expect:?}: the {who} saw too little: {s:?}");
        assert_eq!(s.bad, 0, "{expect:?}: the {who} got rows that are not {expect:?} goals: {s:?}");
        if expect != Expect::Desired {
            assert!(
                s.down > 0,
                "{expect:?}: the {who} never got the offset of a bit the goal has at 0 and the state at 1: {s:?}"
            );
        }
    }
}

#[test]
fn every_row_the_networks_get_carries_the_chosen_goal_input() {
    look_at(BitFlip::new(BITS).unwrap(), GoalInput::Desired, Expect::Desired);
    look_at(LineBits::new(BITS), GoalInput::Relative, Expect::Signed);
    // BitFlip's goal coordinates have period 2: the offset is the XOR, never -1
    look_at(BitFlip::new(BITS).unwrap(), GoalInput::Relative, Expect::Xor);
}

#[test]
fn the_wrapped_offset_changes_the_run_and_bad_periods_are_refused() {
    let run = |spec_env: Option<LineBits>| {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let p = CategoricalPolicy::new(BITS, BITS, BITS, &[16], &mut rng);
        let v = ValueNet::new(BITS, BITS, &[16], &mut rng);
        let cfg = config(GoalInput::Relative).check().unwrap();
        match spec_env {
            Some(env) => Trainer::new(cfg, vec![env.clone()], Some(env), p, v).unwrap().run(2, &mut ()).unwrap(),
            None => {
                let env = BitFlip::new(BITS).unwrap();
                Trainer::new(cfg, vec![env.clone()], Some(env), p, v).unwrap().run(2, &mut ()).unwrap()
            }
        }
    };
    let (xor, signed) = (run(None), run(Some(LineBits::new(BITS))));
    assert_ne!(xor.last().unwrap().value_loss, signed.last().unwrap().value_loss, "the goal periods changed nothing");

    for (periods, says) in [
        (vec![Some(2.0); BITS - 1], "5 goal periods for 6 goal coordinates"),
        (vec![None, None, Some(0.0), None, None, None], "goal coordinate 2 the period 0"),
        (vec![Some(f64::NAN); BITS], "goal coordinate 0 the period NaN"),
    ] {
        let mut env = LineBits::new(BITS);
        env.1.goal_periods = periods;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let p = CategoricalPolicy::new(BITS, BITS, BITS, &[16], &mut rng);
        let v = ValueNet::new(BITS, BITS, &[16], &mut rng);
        let e =
            Trainer::new(config(GoalInput::Relative).check().unwrap(), vec![env], None, p, v).err().expect("refused");
        assert!(matches!(e, TrainError::Setup(_)), "{e}");
        assert!(e.to_string().contains(says), "{e}");
    }
}

#[test]
fn relative_runs_differ_from_desired_ones_and_checkpoints_keep_the_choice() {
    let env = BitFlip::new(BITS).unwrap();
    let dir = std::env::temp_dir().join(format!("hippo-rl-test-goal-input-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("c.safetensors");
    let run = |goal_input: GoalInput| {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let p = CategoricalPolicy::new(BITS, BITS, BITS, &[16], &mut rng);
        let v = ValueNet::new(BITS, BITS, &[16], &mut rng);
        let cfg = config(goal_input).check().unwrap();
        let mut t = Trainer::new(cfg, vec![env.clone()], Some(env.clone()), p, v).unwrap();
        let stats = t.run(2, &mut ()).unwrap();
        (t, stats)
    };
    let (t, rel) = run(GoalInput::Relative);
    let (_, des) = run(GoalInput::Desired);
    assert_ne!(rel.last().unwrap().value_loss, des.last().unwrap().value_loss, "the goal input changed nothing");
    t.save_checkpoint(&path, &BTreeMap::new()).unwrap();

    let models = || {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        (CategoricalPolicy::new(BITS, BITS, BITS, &[16], &mut rng), ValueNet::new(BITS, BITS, &[16], &mut rng))
    };
    let (p, v) = models();
    let back = Trainer::load_checkpoint(&path, vec![env.clone()], None, p, v).unwrap();
    assert_eq!(back.input_norm().goal_input(), GoalInput::Relative);
    assert_eq!(back.config().goal_input, GoalInput::Relative);

    // a file whose normaliser says otherwise than its config is refused
    for (value, says) in [(0u8, "Desired"), (7, "not 0 or 1")] {
        let mut ck = Checkpoint::read(&path).unwrap();
        ck.tensors.insert_u8("norm.goal_input", &[1], &[value]);
        let other = dir.join(format!("edited-{value}.safetensors"));
        ck.write(&other).unwrap();
        let (p, v) = models();
        let e = Trainer::load_checkpoint(&other, vec![env.clone()], None, p, v).err().expect("refused");
        assert!(e.to_string().contains(says), "{e}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
