//! Checkpoints resume exactly: a run interrupted after a checkpoint and resumed gives the same
//! `metrics.csv` (wall-clock columns aside) as one that never stopped, on PointReach and (with
//! `--features mujoco`) FetchReach; the same seed gives the same metrics; checkpoints of other
//! shapes are refused with clear errors.

use hippo_rl::checkpoint::Persist;
use hippo_rl::checkpoint::{Checkpoint, CheckpointError};
use hippo_rl::config::{AdaptiveLr, Algo, CorrelatedNoise, HippoConfig, NoiseForm};
use hippo_rl::env::GoalEnv;
use hippo_rl::envs::{PointReach, RewardType};
use hippo_rl::nn::{CategoricalPolicy, GaussianPolicy, ValueNet};
use hippo_rl::policy::Policy;
mod support;

use hippo_rl::observe::{CSV_COLUMNS, CsvObserver};
use hippo_rl::trainer::Trainer;
use rand::SeedableRng;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use support::arithmetic_columns;

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hippo-rl-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The policies the resume tests run: Gaussian for boxes, categorical for discrete actions.
trait TestPolicy: Policy + Persist + Send + Sized {
    fn build(spec: &hippo_rl::env::EnvSpec, rng: &mut rand_chacha::ChaCha8Rng) -> Self;
}

impl TestPolicy for GaussianPolicy {
    fn build(spec: &hippo_rl::env::EnvSpec, rng: &mut rand_chacha::ChaCha8Rng) -> Self {
        GaussianPolicy::new(spec.obs_dim, spec.goal_dim, spec.action_dim(), &[32, 32], rng)
    }
}

impl TestPolicy for CategoricalPolicy {
    fn build(spec: &hippo_rl::env::EnvSpec, rng: &mut rand_chacha::ChaCha8Rng) -> Self {
        let hippo_rl::env::ActionSpace::Discrete { n } = spec.action_space else { panic!("a discrete env") };
        CategoricalPolicy::new(spec.obs_dim, spec.goal_dim, n, &[32, 32], rng)
    }
}

fn models_of<P: TestPolicy>(spec: &hippo_rl::env::EnvSpec, seed: u64) -> (P, ValueNet) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let policy = P::build(spec, &mut rng);
    let value = ValueNet::new(spec.obs_dim, spec.goal_dim, &[32, 32], &mut rng);
    (policy, value)
}

fn models(spec: &hippo_rl::env::EnvSpec, seed: u64) -> (GaussianPolicy, ValueNet) {
    models_of(spec, seed)
}

type T<E> = Trainer<E, GaussianPolicy, ValueNet>;

fn fresh_of<E: GoalEnv + Clone + Send, P: TestPolicy>(
    cfg: &HippoConfig,
    env: &E,
    n_envs: usize,
    threads: usize,
) -> Trainer<E, P, ValueNet> {
    let (p, v) = models_of::<P>(env.spec(), cfg.seed);
    let t = Trainer::new(cfg.check().unwrap(), vec![env.clone(); n_envs], Some(env.clone()), p, v).unwrap();
    t.with_threads(threads).unwrap()
}

fn fresh<E: GoalEnv + Clone + Send>(cfg: &HippoConfig, env: &E, n_envs: usize, threads: usize) -> T<E> {
    fresh_of(cfg, env, n_envs, threads)
}

fn resumed_of<E: GoalEnv + Clone + Send, P: TestPolicy>(
    path: &Path,
    env: &E,
    n_envs: usize,
    threads: usize,
) -> Trainer<E, P, ValueNet> {
    // models built from another seed: every weight must come from the checkpoint
    let (p, v) = models_of::<P>(env.spec(), 999);
    let t = Trainer::load_checkpoint(path, vec![env.clone(); n_envs], Some(env.clone()), p, v).unwrap();
    t.with_threads(threads).unwrap()
}

fn resumed<E: GoalEnv + Clone + Send>(path: &Path, env: &E, n_envs: usize, threads: usize) -> T<E> {
    resumed_of(path, env, n_envs, threads)
}

/// Runs `total` iterations straight, and again with a checkpoint after `at`, `lost` more
/// iterations that a crash throws away, then a resume (on other threads) to the end; returns both
/// CSVs' arithmetic columns.
fn straight_and_resumed<E: GoalEnv + Clone + Send>(
    name: &str,
    cfg: &HippoConfig,
    env: &E,
    n_envs: usize,
    plan: (usize, usize, usize),
) -> (Vec<Vec<String>>, Vec<Vec<String>>) {
    straight_and_resumed_of::<E, GaussianPolicy>(name, cfg, env, n_envs, plan)
}

fn straight_and_resumed_of<E: GoalEnv + Clone + Send, P: TestPolicy>(
    name: &str,
    cfg: &HippoConfig,
    env: &E,
    n_envs: usize,
    (total, at, lost): (usize, usize, usize),
) -> (Vec<Vec<String>>, Vec<Vec<String>>) {
    let dir = scratch(name);
    let (a, b, ck) = (dir.join("a.csv"), dir.join("b.csv"), dir.join("checkpoint.safetensors"));
    let mut csv = CsvObserver::create(&a).unwrap();
    fresh_of::<E, P>(cfg, env, n_envs, 1).run(total, &mut csv).unwrap();
    drop(csv);

    let mut csv = CsvObserver::create(&b).unwrap();
    let mut t = fresh_of::<E, P>(cfg, env, n_envs, 1);
    t.run(at, &mut csv).unwrap();
    t.save_checkpoint(&ck, &BTreeMap::new()).unwrap();
    t.run(lost, &mut csv).unwrap(); // written, then lost with the crash
    drop((t, csv));

    let mut t = resumed_of::<E, P>(&ck, env, n_envs, 2);
    assert_eq!(t.iteration(), at);
    let (mut csv, history) = CsvObserver::resume(&b, at).unwrap();
    assert_eq!(history.len(), at);
    t.run(total - at, &mut csv).unwrap();
    drop(csv);
    let out = (arithmetic_columns(&a), arithmetic_columns(&b));
    std::fs::remove_dir_all(&dir).unwrap();
    out
}

fn point_cfg(algo: Algo) -> HippoConfig {
    let mut cfg = HippoConfig {
        algo,
        seed: 7,
        n_steps: 256,
        total_timesteps: 256 * 2 * 6,
        eval_episodes: 3,
        eval_every: 2,
        ..HippoConfig::default()
    };
    cfg.hindsight.replay_iterations = 2;
    cfg
}

#[test]
fn resume_equals_uninterrupted_on_point_reach() {
    let env = PointReach::new(RewardType::Sparse);
    for algo in [Algo::Hippo, Algo::Ppo] {
        let (a, b) = straight_and_resumed(&format!("point-{algo}"), &point_cfg(algo), &env, 2, (6, 3, 2));
        assert_eq!(a.len(), 7, "header and 6 rows");
        assert_eq!(a, b, "{algo}: resumed metrics differ from the uninterrupted run");
        println!("{algo}: {} rows x {} columns identical after resuming at iteration 3", a.len() - 1, a[0].len());
    }
}

#[test]
fn correlated_noise_resumes_mid_episode_exactly_and_changes_the_run() {
    let env = PointReach::new(RewardType::Sparse);
    let (plain, _) = straight_and_resumed("point-plain", &point_cfg(Algo::Hippo), &env, 2, (6, 3, 2));
    for form in [NoiseForm::Marginal, NoiseForm::Conditional] {
        let mut cfg = point_cfg(Algo::Hippo);
        cfg.correlated_noise = Some(CorrelatedNoise::new(0.9).on_dims(&[0, 2]).with_form(form));
        // 256-step iterations: the checkpoint after iteration 3 falls inside an episode of 50 steps
        let (a, b) = straight_and_resumed(&format!("point-noise-{form:?}"), &cfg, &env, 2, (6, 3, 2));
        assert_eq!(a, b, "{form:?}: resumed metrics differ from the uninterrupted run");
        assert_ne!(a[1..], plain[1..], "{form:?}: the noise changes what the actors do");
    }
}

#[test]
fn resume_equals_uninterrupted_on_bit_flip_with_future_goals() {
    // a categorical policy, `Future` goals and episodes that end when the goal is reached
    let env = hippo_rl::envs::BitFlip::new(6).unwrap();
    let mut cfg = HippoConfig::bit_flip();
    (cfg.seed, cfg.n_steps, cfg.total_timesteps, cfg.eval_episodes) = (5, 128, 128 * 2 * 6, 4);
    assert!(matches!(cfg.hindsight.strategy, hippo_rl::relabel::GoalStrategy::Future { .. }));
    cfg.hindsight.replay_iterations = 1;
    let (a, b) = straight_and_resumed_of::<_, CategoricalPolicy>("bit-flip", &cfg, &env, 2, (6, 3, 2));
    assert_eq!(a.len(), 7, "header and 6 rows");
    assert_eq!(a, b, "resumed metrics differ from the uninterrupted run");
    // the run relabelled, and its episodes terminated: goals were reached under g and g'
    let col = |name: &str| a[0].iter().position(|c| c == name).unwrap();
    let relabelled: usize = a[1..].iter().map(|r| r[col("samples_relabelled")].parse::<usize>().unwrap()).sum();
    let episodes: u64 = a[6][col("episodes")].parse().unwrap();
    assert!(relabelled > 0 && episodes > 2 * 6 * 128 / 6, "{relabelled} relabelled samples, {episodes} episodes");
}

#[test]
fn natural_gradient_steps_resume_exactly_on_two_threads() {
    use hippo_rl::config::{NaturalGradient, PolicyStep};
    let env = PointReach::new(RewardType::Sparse);
    let mut cfg = point_cfg(Algo::Hippo);
    cfg.policy_step = PolicyStep::NaturalGradient(NaturalGradient::with_max_kl(0.01));
    let (a, b) = straight_and_resumed("point-natural-gradient", &cfg, &env, 2, (6, 3, 2));
    assert_eq!(a, b, "resumed metrics differ from the uninterrupted run");
    let col = |name: &str| a[0].iter().position(|c| c == name).unwrap();
    for r in &a[1..] {
        let kl: f64 = r[col("approx_kl")].parse().unwrap();
        assert!(kl > 0.0 && kl <= 0.015, "a step of KL {kl}");
    }
}

#[test]
fn an_adapted_learning_rate_moves_and_resumes_where_it_was() {
    let env = PointReach::new(RewardType::Sparse);
    // a target far below any update's KL: the base rate falls by the factor every iteration
    let mut cfg = point_cfg(Algo::Hippo);
    cfg.adaptive_lr = Some(AdaptiveLr { target_kl: 1e-9, factor: 2.0, ..AdaptiveLr::default() });
    let mut t = fresh(&cfg, &env, 2, 1);
    let stats = t.run(3, &mut hippo_rl::observe::FnObserver(|_: &_| {})).unwrap();
    let planned = t.planned_iterations();
    for (i, st) in stats.iter().enumerate() {
        let base = cfg.learning_rate / 2f64.powi(i as i32);
        let annealed = hippo_rl::schedule::linear_anneal(base, i + 1, planned);
        assert!(
            (st.learning_rate - annealed).abs() < 1e-15,
            "iteration {}: {} not {annealed}",
            i + 1,
            st.learning_rate
        );
    }
    assert_eq!(t.base_learning_rate(), cfg.learning_rate / 8.0);
    let (a, b) = straight_and_resumed("point-adaptive-lr", &cfg, &env, 2, (6, 3, 2));
    assert_eq!(a, b, "resumed metrics (the learning rate among them) differ from the uninterrupted run");
}

#[test]
fn a_damaged_checkpoint_is_refused_and_the_kept_previous_one_resumes_exactly() {
    let env = PointReach::new(RewardType::Sparse);
    let cfg = point_cfg(Algo::Hippo);
    let dir = scratch("damaged");
    let (a, b, ck) = (dir.join("a.csv"), dir.join("b.csv"), dir.join("checkpoint.safetensors"));
    let prev = hippo_rl::checkpoint::previous_path(&ck);
    let mut csv = CsvObserver::create(&a).unwrap();
    fresh(&cfg, &env, 2, 1).run(6, &mut csv).unwrap();
    drop(csv);

    // checkpoint after every iteration, as `--checkpoint-every 1` does, then the newest is damaged
    let mut csv = CsvObserver::create(&b).unwrap();
    let mut t = fresh(&cfg, &env, 2, 1);
    for _ in 0..4 {
        t.run(1, &mut csv).unwrap();
        t.save_checkpoint(&ck, &BTreeMap::new()).unwrap();
    }
    drop((t, csv));
    let mut bytes = std::fs::read(&ck).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x10; // one bit of some tensor
    std::fs::write(&ck, &bytes).unwrap();
    let (p, v) = models(env.spec(), 0);
    let e = T::load_checkpoint(&ck, vec![env.clone(); 2], Some(env.clone()), p, v).err().unwrap();
    let msg = e.to_string();
    assert!(
        matches!(&e, CheckpointError::Damaged { path, previous: Some(q), .. } if *path == ck.display().to_string() && *q == prev.display().to_string()),
        "{e}"
    );
    assert!(msg.contains("damaged") && msg.contains("resume from"), "{msg}");

    // the previous checkpoint is one iteration older and resumes to the same metrics
    let mut t = resumed(&prev, &env, 2, 2);
    assert_eq!(t.iteration(), 3);
    let (mut csv, history) = CsvObserver::resume(&b, 3).unwrap();
    assert_eq!(history.len(), 3);
    t.run(3, &mut csv).unwrap();
    drop(csv);
    assert_eq!(arithmetic_columns(&a), arithmetic_columns(&b));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_same_seed_gives_identical_metrics() {
    let env = PointReach::new(RewardType::Dense);
    let cfg = point_cfg(Algo::Hippo);
    let dir = scratch("same-seed");
    let run = |name: &str, threads| {
        let p = dir.join(name);
        let mut csv = CsvObserver::create(&p).unwrap();
        fresh(&cfg, &env, 2, threads).run(4, &mut csv).unwrap();
        drop(csv);
        arithmetic_columns(&p)
    };
    let (a, b) = (run("a.csv", 1), run("b.csv", 2));
    assert_eq!(a, b);
    let other = HippoConfig { seed: 8, ..cfg.clone() };
    let mut csv = CsvObserver::create(dir.join("c.csv")).unwrap();
    fresh(&other, &env, 2, 1).run(4, &mut csv).unwrap();
    drop(csv);
    assert_ne!(arithmetic_columns(&dir.join("c.csv")), a, "another seed must give other metrics");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn mismatched_models_envs_and_versions_are_refused_with_clear_errors() {
    let env = PointReach::new(RewardType::Sparse);
    let cfg = point_cfg(Algo::Hippo);
    let dir = scratch("mismatch");
    let path = dir.join("c.safetensors");
    let mut t = fresh(&cfg, &env, 2, 1);
    t.run(2, &mut ()).unwrap();
    t.save_checkpoint(&path, &BTreeMap::from([("env".to_string(), "PointReach".to_string())])).unwrap();
    let spec = env.spec().clone();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let mut tried = 0;

    // a policy of other hidden sizes
    let wide = GaussianPolicy::new(spec.obs_dim, spec.goal_dim, spec.action_dim(), &[64, 32], &mut rng);
    let (_, v) = models(&spec, 0);
    let e = T::load_checkpoint(&path, vec![env.clone(); 2], None, wide, v).err().unwrap();
    let msg = e.to_string();
    assert!(msg.contains("policy.mean.layers.0.weight") && msg.contains("[64, 9]") && msg.contains("[32, 9]"), "{msg}");
    assert!(msg.contains(&path.display().to_string()), "names the file: {msg}");
    tried += 1;

    // a policy with one more layer
    let deep = GaussianPolicy::new(spec.obs_dim, spec.goal_dim, spec.action_dim(), &[32, 32, 32], &mut rng);
    let (_, v) = models(&spec, 0);
    let e = T::load_checkpoint(&path, vec![env.clone(); 2], None, deep, v).err().unwrap();
    assert!(
        matches!(&e, CheckpointError::InFile { source, .. } if matches!(**source, CheckpointError::MissingTensor { .. } | CheckpointError::Shape { .. })),
        "{e}"
    );
    tried += 1;

    // fewer envs than the run had
    let (p, v) = models(&spec, 0);
    let e = T::load_checkpoint(&path, vec![env.clone()], None, p, v).err().unwrap();
    assert!(e.to_string().contains("saved with 2 envs, 1 were given"), "{e}");
    tried += 1;

    // another format version
    let mut ck = Checkpoint::read(&path).unwrap();
    assert_eq!(ck.user_metadata()["env"], "PointReach");
    ck.metadata.insert("format_version".into(), "3".into());
    let other = dir.join("v3.safetensors");
    ck.write(&other).unwrap();
    let (p, v) = models(&spec, 0);
    let e = T::load_checkpoint(&other, vec![env.clone(); 2], None, p, v).err().unwrap();
    assert!(e.to_string().contains("format version 3") && e.to_string().contains("reads versions 1 to 2"), "{e}");
    tried += 1;

    // a missing file
    let (p, v) = models(&spec, 0);
    let e = T::load_checkpoint(dir.join("nope"), vec![env.clone(); 2], None, p, v).err().unwrap();
    assert!(matches!(e, CheckpointError::Io { action: "read", .. }), "{e}");
    tried += 1;

    // an env that resets differently (another reward type has the same spec but not the same
    // rewards; another goal range gives other observations)
    let (p, v) = models(&spec, 0);
    let far = PointReach::new(RewardType::Sparse).with_goal_range(0.9);
    let e = T::load_checkpoint(&path, vec![far.clone(); 2], None, p, v).err().unwrap();
    assert!(
        matches!(&e, CheckpointError::InFile { source, .. } if matches!(**source, CheckpointError::EnvRestore { env_index: 0, .. })),
        "{e}"
    );
    tried += 1;
    println!("{tried} mismatched loads refused");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[cfg(feature = "mujoco")]
#[test]
fn resume_equals_uninterrupted_on_fetch_reach() {
    use hippo_rl::envs::FetchReach;
    let env = FetchReach::with_default_model(RewardType::Sparse).expect("run `cargo xtask setup` first");
    let mut cfg = HippoConfig {
        algo: Algo::Hippo,
        seed: 3,
        n_steps: 120, // not a multiple of 50: checkpoints fall mid-episode
        total_timesteps: 120 * 5,
        eval_episodes: 2,
        ..HippoConfig::default()
    };
    cfg.hindsight.replay_iterations = 1;
    let (a, b) = straight_and_resumed("fetch", &cfg, &env, 1, (5, 2, 1));
    assert_eq!(a.len(), 6);
    assert_eq!(a, b, "resumed FetchReach metrics differ from the uninterrupted run");
    println!("FetchReach: {} rows x {} columns identical after resuming at iteration 2", a.len() - 1, a[0].len());
}

/// The manipulation grids resume their runs: FetchPush with the manipulation preset (`Future`
/// goals, achieved goals dropped, `Terminal` segment ends) resumes exactly too.
#[cfg(feature = "mujoco")]
#[test]
fn resume_equals_uninterrupted_on_fetch_push_with_the_manipulation_preset() {
    use hippo_rl::envs::FetchPush;
    let env = FetchPush::with_default_model(RewardType::Sparse).expect("run `cargo xtask setup` first");
    let mut cfg = HippoConfig::fetch_manipulation();
    cfg.seed = 4;
    cfg.n_steps = 120; // checkpoints fall mid-episode
    cfg.total_timesteps = 120 * 5;
    cfg.eval_episodes = 2;
    cfg.eval_every = 2;
    cfg.hindsight.replay_iterations = 1;
    let (a, b) = straight_and_resumed("fetch-push", &cfg, &env, 1, (5, 2, 1));
    assert_eq!(a.len(), 6);
    assert_eq!(a, b, "resumed FetchPush metrics differ from the uninterrupted run");
    println!("FetchPush: {} rows x {} columns identical after resuming at iteration 2", a.len() - 1, a[0].len());
}

/// The documented tensor layout is enough to run the policy elsewhere (e.g. numpy):
/// `mean = W2 tanh(W1 tanh(W0 x + b0) + b1) + b2` on `x = clamp((in - mean) / sqrt(var + 1e-8))`.
#[test]
fn the_documented_tensor_layout_reproduces_the_policy() {
    use hippo_rl::checkpoint::Persist;
    use hippo_rl::policy::{Inputs, Policy};
    let env = PointReach::new(RewardType::Sparse);
    let mut t = fresh(&point_cfg(Algo::Hippo), &env, 1, 1);
    t.run(2, &mut ()).unwrap();
    let ck = t.checkpoint(&BTreeMap::new()).unwrap();
    let ts = &ck.tensors;
    let (od, gd) = (6, 3);
    let raw: Vec<f64> = (0..od + gd).map(|i| 0.3 * i as f64 - 1.0).collect();
    // normalise as documented
    let norm = |name: &str, x: &[f64]| -> Vec<f64> {
        let (m, v) = (
            ts.f64(&format!("norm.{name}.mean"), &[x.len()]).unwrap(),
            ts.f64(&format!("norm.{name}.var"), &[x.len()]).unwrap(),
        );
        let clip = ts.f64(&format!("norm.{name}.clip"), &[1]).unwrap()[0];
        x.iter().zip(m).zip(v).map(|((x, m), v)| ((x - m) / (v + 1e-8).sqrt()).clamp(-clip, clip)).collect()
    };
    let mut x = norm("obs", &raw[..od]);
    x.extend(norm("goal", &raw[od..]));
    let (nobs, ngoal) = (x[..od].to_vec(), x[od..].to_vec());
    for l in 0..3 {
        let shape = ts.shape(&format!("policy.mean.layers.{l}.weight")).unwrap().to_vec();
        let (out, inp) = (shape[0], shape[1]);
        let w = ts.f64(&format!("policy.mean.layers.{l}.weight"), &[out, inp]).unwrap();
        let b = ts.f64(&format!("policy.mean.layers.{l}.bias"), &[out]).unwrap();
        let y: Vec<f64> = (0..out).map(|o| b[o] + (0..inp).map(|i| w[o * inp + i] * x[i]).sum::<f64>()).collect();
        x = if l < 2 { y.iter().map(|v| v.tanh()).collect() } else { y };
    }
    let mut policy = models(env.spec(), 1).0;
    policy.load_state("policy.", ts).unwrap();
    let mut mode = [0.0; 3];
    policy.mode(Inputs::new(&nobs, &ngoal, od, gd), &mut mode);
    for (a, b) in mode.iter().zip(&x) {
        assert!((a - b).abs() < 1e-12, "{mode:?} vs {x:?}");
    }
    assert_eq!(policy.log_std(), t.policy().log_std());
}

/// Metrics written before 0.2 name the relabelled samples' columns `*vicarious*`: they resume under
/// today's names with every value, and parse as the same stats.
#[test]
fn metrics_with_the_old_column_names_resume_under_todays_names() {
    use hippo_rl::observe::{CSV_RENAMED_COLUMNS, csv_column_name, parse_csv_row, parse_csv_row_with};
    let dir = scratch("renamed-metrics");
    let (now, old) = (dir.join("now.csv"), dir.join("old.csv"));
    let mut csv = CsvObserver::create(&now).unwrap();
    fresh(&point_cfg(Algo::Hippo), &PointReach::new(RewardType::Sparse), 1, 1).run(3, &mut csv).unwrap();
    drop(csv);
    let text = std::fs::read_to_string(&now).unwrap();
    let (header, rows) = text.split_once('\n').unwrap();
    assert_eq!(header, CSV_COLUMNS.join(","));
    let old_header: Vec<&str> = CSV_COLUMNS
        .iter()
        .map(|&c| CSV_RENAMED_COLUMNS.iter().find(|(_, new)| *new == c).map_or(c, |&(old, _)| old))
        .collect();
    assert_eq!(old_header.iter().filter(|c| c.contains("vicarious")).count(), 3);
    std::fs::write(&old, format!("{}\n{rows}", old_header.join(","))).unwrap();
    for row in rows.lines() {
        let (a, b) = (parse_csv_row(row).unwrap(), parse_csv_row_with(&old_header, row).unwrap());
        assert_eq!(a.samples_relabelled, b.samples_relabelled);
        assert!(a.samples_relabelled > 0);
        assert_eq!(a.mean_relabelled_weight.to_bits(), b.mean_relabelled_weight.to_bits());
        assert_eq!(a.log_std_push_relabelled.to_bits(), b.log_std_push_relabelled.to_bits());
    }
    let (csv, history) = CsvObserver::resume(&old, 2).unwrap();
    drop(csv);
    assert_eq!(history.len(), 2);
    let resumed = std::fs::read_to_string(&old).unwrap();
    let want: String = text.lines().take(3).map(|l| format!("{l}\n")).collect();
    assert_eq!(resumed, want, "the header renamed, the rows as they were");
    assert_eq!(csv_column_name("samples_vicarious"), "samples_relabelled");
    assert_eq!(csv_column_name("entropy"), "entropy");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn metrics_of_an_older_version_resume_under_todays_header() {
    let dir = scratch("old-metrics");
    let (now, old) = (dir.join("now.csv"), dir.join("old.csv"));
    let mut csv = CsvObserver::create(&now).unwrap();
    fresh(&point_cfg(Algo::Hippo), &PointReach::new(RewardType::Sparse), 1, 1).run(3, &mut csv).unwrap();
    drop(csv);
    // the same metrics as a version without the four newest columns wrote them
    let newer = ["log_std_push_original", "log_std_push_relabelled", "skipped_succeeded", "ent_coef"];
    let keep: Vec<bool> = CSV_COLUMNS.iter().map(|c| !newer.contains(c)).collect();
    let text = std::fs::read_to_string(&now).unwrap();
    let strip = |l: &str| l.split(',').zip(&keep).filter(|(_, k)| **k).map(|(c, _)| c).collect::<Vec<_>>().join(",");
    let old_text: String = text.lines().map(|l| strip(l) + "\n").collect();
    std::fs::write(&old, &old_text).unwrap();

    let (csv, history) = CsvObserver::resume(&old, 2).unwrap();
    drop(csv);
    assert_eq!(history.len(), 2);
    assert!(
        history
            .iter()
            .all(|s| s.log_std_push_relabelled.is_nan() && s.ent_coef.is_nan() && s.guards.skipped_succeeded == 0)
    );
    let resumed = std::fs::read_to_string(&old).unwrap();
    let lines: Vec<&str> = resumed.lines().collect();
    assert_eq!(lines.len(), 3, "header and the 2 rows up to the checkpoint");
    assert_eq!(lines[0], CSV_COLUMNS.join(","));
    // every column the old file had reads back as it was written
    for (k, line) in lines.iter().enumerate() {
        assert_eq!(strip(line), old_text.lines().nth(k).unwrap());
    }
    // a header with a column this version does not know is refused
    std::fs::write(&old, old_text.replacen("iteration,", "iteration,novel,", 1)).unwrap();
    let err = CsvObserver::resume(&old, 2).err().expect("an unknown column is refused").to_string();
    assert!(err.contains("header"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
