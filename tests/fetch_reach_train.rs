//! A short FetchReach training run: a few iterations with every observer, asserting finite stats and
//! that the metrics, summary and curve files are written.
#![cfg(feature = "mujoco")]

use hippo_rl::config::{Algo, HippoConfig};
use hippo_rl::envs::{FetchReach, RewardType};
use hippo_rl::nn::{GaussianPolicy, ValueNet};
use hippo_rl::observe::{CsvObserver, CurveObserver, Observer, RunSummary, SummaryObserver};
use hippo_rl::trainer::Trainer;
use rand::SeedableRng;

#[test]
fn fetch_reach_trains_for_a_few_iterations_and_writes_its_files() {
    let out = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("fetch_reach_smoke");
    std::fs::create_dir_all(&out).unwrap();
    let cfg =
        HippoConfig { algo: Algo::Hippo, n_steps: 256, total_timesteps: 768, eval_episodes: 2, ..Default::default() }
            .check()
            .unwrap();
    let model = FetchReach::load_default_model().unwrap();
    let envs = vec![FetchReach::new(model.clone(), RewardType::Sparse).unwrap()];
    let eval = FetchReach::new(model, RewardType::Sparse).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let policy = GaussianPolicy::new(10, 3, 4, &[64, 64], &mut rng);
    let value = ValueNet::new(10, 3, &[64, 64], &mut rng);
    let mut trainer = Trainer::new(cfg, envs, Some(eval), policy, value).unwrap();
    let summary = RunSummary::new("hippo", "FetchReach");
    let mut observers: Vec<Box<dyn Observer>> = vec![
        Box::new(CsvObserver::create(out.join("metrics.csv")).unwrap()),
        Box::new(SummaryObserver::new(out.join("summary.json"), summary)),
        Box::new(CurveObserver::new(out.join("curve.svg"), "smoke")),
    ];
    let stats = trainer.run(3, &mut observers).unwrap();
    drop(observers);
    assert_eq!(stats.len(), 3);
    for s in &stats {
        assert!(
            s.policy_loss.is_finite() && s.value_loss.is_finite() && s.approx_kl.is_finite() && s.entropy.is_finite()
        );
        assert!(s.samples_relabelled > 0);
        assert!(s.eval_success_rate.is_some(), "evaluated every iteration");
    }
    // the files hold what the run returned: every CSV row parses back to its iteration's stats
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 4, "header and one row per iteration");
    assert_eq!(lines[0], hippo_rl::observe::CSV_COLUMNS.join(","));
    let wall = hippo_rl::observe::CSV_WALL_CLOCK_COLUMNS;
    for (line, s) in lines[1..].iter().zip(&stats) {
        let back = hippo_rl::observe::parse_csv_row(line).unwrap();
        let mut same_but_clocks = back;
        same_but_clocks.wall_s = s.wall_s;
        same_but_clocks.iteration_s = s.iteration_s;
        same_but_clocks.collect_s = s.collect_s;
        same_but_clocks.learn_s = s.learn_s;
        same_but_clocks.eval_s = s.eval_s;
        same_but_clocks.env_steps_per_s = s.env_steps_per_s;
        same_but_clocks.rss_mib = s.rss_mib;
        same_but_clocks.env_faults = s.env_faults.clone();
        assert_eq!(&same_but_clocks, s, "row {} (wall-clock columns {wall:?} aside)", s.iteration);
    }
    let summary: RunSummary =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let last = stats.last().unwrap();
    assert_eq!((summary.timesteps, summary.iterations), (768, 3));
    assert_eq!(summary.eval_success_rate, last.eval_success_rate);
    assert_eq!((summary.final_success_rate, summary.final_mean_return), (last.success_rate, last.mean_return));
    let dropped: usize = stats.iter().map(|s| s.guards.dropped_non_finite).sum();
    assert_eq!(summary.guards.dropped_non_finite, dropped, "the run's totals");
    assert!(!summary.any_non_finite);
    let svg = std::fs::read_to_string(out.join("curve.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("deterministic eval success"));
}

/// FetchReach whose `k`-th step (over its life) first gets an absurd joint velocity, as a
/// diverging simulation would: MuJoCo warns, the env reports a fault.
struct Unstable {
    inner: FetchReach,
    at: usize,
    steps: usize,
}

impl hippo_rl::env::GoalEnv for Unstable {
    type Error = hippo_rl::envs::FetchReachError;
    fn spec(&self) -> &hippo_rl::env::EnvSpec {
        self.inner.spec()
    }
    fn reset(&mut self, rng: &mut dyn rand::Rng) -> Result<hippo_rl::env::GoalObs, Self::Error> {
        self.inner.reset(rng)
    }
    fn step(&mut self, action: &[f64]) -> Result<hippo_rl::env::Step, Self::Error> {
        if self.steps == self.at {
            self.inner.mj_data_mut().qvel_mut()[6] = 1e30;
        }
        self.steps += 1;
        self.inner.step(action)
    }
    fn reward(&self, a: &[f64], d: &[f64]) -> f64 {
        self.inner.reward(a, d)
    }
    fn is_success(&self, a: &[f64], d: &[f64]) -> bool {
        self.inner.is_success(a, d)
    }
}

#[test]
fn a_simulation_fault_stops_training_or_resets_the_env() {
    use hippo_rl::config::EnvFaults;
    use hippo_rl::error::{Location, TrainError};
    // quiet MuJoCo's warning printer and its MUJOCO_LOG.TXT file for this test binary
    // SAFETY: set before any MuJoCo call of this test; the other test of this binary does not warn.
    unsafe {
        mujoco_rs::prelude::set_log_config(
            mujoco_rs::prelude::log_config().with_logto_file(false).with_logto_console(false),
        )
    };
    let model = FetchReach::load_default_model().unwrap();
    let run = |faults: EnvFaults| {
        let mut cfg =
            HippoConfig { n_steps: 100, total_timesteps: 300, eval_episodes: 0, n_epochs: 1, ..Default::default() };
        cfg.env_faults = faults;
        let env = |at| Unstable { inner: FetchReach::new(model.clone(), RewardType::Sparse).unwrap(), at, steps: 0 };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let policy = GaussianPolicy::new(10, 3, 4, &[16], &mut rng);
        let value = ValueNet::new(10, 3, &[16], &mut rng);
        // env 0 at its step 130: iteration 2, step 30
        let mut t = Trainer::new(cfg.check().unwrap(), vec![env(130)], None, policy, value).unwrap();
        t.run(3, &mut ())
    };
    let e = run(EnvFaults::Stop).unwrap_err();
    assert!(matches!(&e, TrainError::Env { at, .. } if *at == Location::new(2, 0, 30)), "{e}");
    assert!(e.to_string().contains("BADQVEL"), "{e}");
    let st = run(EnvFaults::Reset).unwrap();
    assert_eq!(st.iter().map(|s| s.guards.env_resets).collect::<Vec<_>>(), vec![0, 1, 0]);
    assert!(st[1].env_faults[0].contains("BADQVEL"), "{:?}", st[1].env_faults);
    assert!(st.iter().all(|s| s.samples_original == 100 && s.policy_loss.is_finite()));
    println!("fault at iteration 2, step 30: Stop -> {e}; Reset -> {:?}", st[1].env_faults);
}
