//! Pins the learning results of fixed-seed runs: every statistic of every iteration (wall-clock
//! fields aside) must match the recorded values in `tests/fixtures/pinned/`.
//!
//! Speed work must not change what is learned. The tolerance (relative 1e-9) only admits the
//! last-bit differences that another CPU's SIMD kernels can give; any change to the arithmetic of
//! the pipeline moves these numbers by far more. Re-record (`HIPPO_RL_BLESS=1 cargo test --test
//! pinned`) only for a change that is meant to change results, and say so in the changelog.

use hippo_rl::config::{Algo, HippoConfig};
use hippo_rl::env::GoalEnv;
use hippo_rl::envs::{PointReach, RewardType};
use hippo_rl::nn::{GaussianPolicy, ValueNet};
use hippo_rl::stats::IterationStats;
use hippo_rl::trainer::Trainer;
use rand::SeedableRng;
use serde_json::Value;
use std::path::PathBuf;

fn run<E: GoalEnv + Clone + Send>(
    cfg: HippoConfig,
    env: E,
    n_envs: usize,
    threads: usize,
    iterations: usize,
) -> Vec<IterationStats> {
    let spec = env.spec().clone();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
    let policy = GaussianPolicy::new(spec.obs_dim, spec.goal_dim, spec.action_dim(), &[64, 64], &mut rng);
    let value = ValueNet::new(spec.obs_dim, spec.goal_dim, &[64, 64], &mut rng);
    let t = Trainer::new(cfg.check().unwrap(), vec![env.clone(); n_envs], Some(env), policy, value).unwrap();
    let mut t = t.with_threads(threads).unwrap();
    t.run(iterations, &mut ()).unwrap()
}

/// The stats as JSON without their wall-clock and memory fields (`*_s`, `*_per_s`, `*_mib`).
fn without_timings(stats: &[IterationStats]) -> Value {
    let mut v = serde_json::to_value(stats).unwrap();
    for row in v.as_array_mut().unwrap() {
        row.as_object_mut().unwrap().retain(|k, _| !k.ends_with("_s") && !k.ends_with("_mib"));
    }
    v
}

/// Compares two JSON values, numbers to a relative tolerance; returns the first difference.
fn diff(path: &str, a: &Value, b: &Value) -> Option<String> {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            let close = x == y || (x - y).abs() <= 1e-9 * x.abs().max(y.abs());
            (!close).then(|| format!("{path}: {x:e} now, {y:e} recorded"))
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => {
            x.iter().zip(y).enumerate().find_map(|(i, (p, q))| diff(&format!("{path}[{i}]"), p, q))
        }
        (Value::Object(x), Value::Object(y)) if x.len() == y.len() => x.iter().find_map(|(k, p)| match y.get(k) {
            Some(q) => diff(&format!("{path}.{k}"), p, q),
            None => Some(format!("{path}.{k}: not recorded")),
        }),
        _ => (a != b).then(|| format!("{path}: {a} now, {b} recorded")),
    }
}

fn check(name: &str, stats: &[IterationStats]) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/pinned").join(format!("{name}.json"));
    let now = without_timings(stats);
    if std::env::var_os("HIPPO_RL_BLESS").is_some() {
        std::fs::write(&path, serde_json::to_string_pretty(&now).unwrap() + "\n").unwrap();
        eprintln!("recorded {}", path.display());
        return;
    }
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e}; record it with HIPPO_RL_BLESS=1", path.display()));
    let recorded: Value = serde_json::from_str(&text).unwrap();
    if let Some(d) = diff(name, &now, &recorded) {
        panic!("learning results changed: {d}");
    }
}

#[test]
fn hippo_on_point_reach_with_replay_is_unchanged() {
    // the paper's preset: recorded before the defaults changed, so it also shows that the change of
    // defaults moved nothing else
    let mut cfg = HippoConfig { algo: Algo::Hippo, seed: 7, eval_episodes: 5, ..HippoConfig::paper() };
    cfg.hindsight.replay_iterations = 2;
    check("point_reach_hippo", &run(cfg, PointReach::new(RewardType::Sparse), 1, 1, 4));
}

#[test]
fn ppo_on_dense_point_reach_is_unchanged() {
    let cfg = HippoConfig { algo: Algo::Ppo, seed: 3, eval_episodes: 5, ..HippoConfig::default() };
    check("point_reach_ppo_dense", &run(cfg, PointReach::new(RewardType::Dense), 1, 1, 2));
}

/// Two actors, on one thread and on two and three: the same numbers each time.
#[test]
fn hippo_with_two_actors_is_unchanged_on_any_number_of_threads() {
    let cfg = HippoConfig { algo: Algo::Hippo, seed: 5, n_steps: 1024, eval_episodes: 5, ..HippoConfig::paper() };
    for threads in [1, 2, 3] {
        check("point_reach_hippo_2_actors", &run(cfg.clone(), PointReach::new(RewardType::Sparse), 2, threads, 3));
    }
}

/// The crate's defaults (`Truncated { max: 1 }` weights, `Bootstrap` segment ends).
#[test]
fn hippo_with_the_defaults_on_point_reach_is_unchanged() {
    let cfg = HippoConfig { algo: Algo::Hippo, seed: 7, eval_episodes: 5, ..HippoConfig::default() };
    check("point_reach_hippo_defaults", &run(cfg, PointReach::new(RewardType::Sparse), 1, 1, 4));
}

/// One actor, learning on one thread and on two: the paper's preset and the defaults.
#[cfg(feature = "mujoco")]
#[test]
fn hippo_on_fetch_reach_is_unchanged_on_one_thread_and_two() {
    use hippo_rl::envs::FetchReach;
    let env = FetchReach::with_default_model(RewardType::Sparse).unwrap();
    for (name, base) in
        [("fetch_reach_hippo", HippoConfig::paper()), ("fetch_reach_hippo_defaults", HippoConfig::default())]
    {
        let cfg = HippoConfig { algo: Algo::Hippo, seed: 1, eval_episodes: 5, ..base };
        for threads in [1, 2] {
            check(name, &run(cfg.clone(), env.clone(), 1, threads, 2));
        }
    }
}

/// The categorical policy, `Future` goals on an env that terminates, and the `Relative` goal input
/// (`g XOR s` for BitFlip's period-2 bits): the bit-flip preset on 8 bits.
#[test]
fn hippo_on_bit_flip_with_the_preset_is_unchanged() {
    use hippo_rl::envs::BitFlip;
    use hippo_rl::nn::CategoricalPolicy;
    let env = BitFlip::new(8).unwrap();
    let cfg = HippoConfig { algo: Algo::Hippo, seed: 11, eval_episodes: 10, eval_every: 1, ..HippoConfig::bit_flip() };
    let spec = env.spec().clone();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
    let hippo_rl::env::ActionSpace::Discrete { n: n_actions } = spec.action_space else { panic!("a discrete env") };
    let policy = CategoricalPolicy::new(spec.obs_dim, spec.goal_dim, n_actions, &[64, 64], &mut rng);
    let value = ValueNet::new(spec.obs_dim, spec.goal_dim, &[64, 64], &mut rng);
    let mut t = Trainer::new(cfg.check().unwrap(), vec![env.clone()], Some(env), policy, value).unwrap();
    let stats = t.run(4, &mut ()).unwrap();
    assert!(stats.iter().map(|s| s.samples_relabelled).sum::<usize>() > 0, "no relabelled samples");
    check("bit_flip_hippo_preset", &stats);
}

/// A manipulation env with its preset (`Future` goals, achieved goals dropped, `Terminal` segment
/// ends, log-std starting at -0.5): FetchPush, short iterations.
#[cfg(feature = "mujoco")]
#[test]
fn hippo_on_fetch_push_with_the_manipulation_preset_is_unchanged() {
    use hippo_rl::envs::FetchPush;
    let env = FetchPush::with_default_model(RewardType::Sparse).unwrap();
    let mut cfg = HippoConfig::fetch_manipulation();
    cfg.seed = 2;
    cfg.n_steps = 500;
    cfg.eval_episodes = 3;
    cfg.eval_every = 1;
    let spec = env.spec().clone();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
    let policy = GaussianPolicy::new(spec.obs_dim, spec.goal_dim, spec.action_dim(), &[64, 64], &mut rng)
        .with_log_std_init(-0.5);
    let value = ValueNet::new(spec.obs_dim, spec.goal_dim, &[64, 64], &mut rng);
    let mut t = Trainer::new(cfg.check().unwrap(), vec![env.clone()], Some(env), policy, value).unwrap();
    let stats = t.run(3, &mut ()).unwrap();
    check("fetch_push_hippo_manipulation", &stats);
}
