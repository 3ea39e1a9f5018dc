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
    let summary = RunSummary { algo: "hippo".into(), env: "FetchReach".into(), ..Default::default() };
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
        assert!(s.samples_vicarious > 0);
        assert!(s.eval_success_rate.is_some_and(|e| (0.0..=1.0).contains(&e)));
        assert!(s.mean_return.is_finite() && (-50.0..=0.0).contains(&s.mean_return), "{}", s.mean_return);
    }
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    assert_eq!(csv.lines().count(), 4, "header and one row per iteration");
    let summary: RunSummary =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary.timesteps, 768);
    assert!(!summary.any_non_finite);
    let svg = std::fs::read_to_string(out.join("curve.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("deterministic eval success"));
}
