//! The candle nets, trained by the unchanged `Trainer`, learn sparse PointReach as the reference
//! nets do (tests/learning.rs of hippo-rl): HIPPO reaches deterministic-eval success 0.9.

use hippo_candle::{CandleGaussianPolicy, CandleValueNet};
use hippo_rl::config::{Algo, HippoConfig};
use hippo_rl::envs::{PointReach, RewardType};
use hippo_rl::trainer::Trainer;
use rand::SeedableRng;

#[test]
fn hippo_with_candle_nets_learns_sparse_point_reach() {
    for seed in [1u64, 2] {
        let cfg = HippoConfig {
            algo: Algo::Hippo,
            seed,
            total_timesteps: 40_960,
            eval_episodes: 20,
            ..HippoConfig::default()
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let policy = CandleGaussianPolicy::new(6, 3, 3, &[64, 64], &mut rng).unwrap();
        let value = CandleValueNet::new(6, 3, &[64, 64], &mut rng).unwrap();
        let env = PointReach::new(RewardType::Sparse);
        let mut t = Trainer::new(cfg.check().unwrap(), vec![env.clone()], Some(env), policy, value).unwrap();
        let n = t.planned_iterations();
        let stats = t.run(n, &mut ()).unwrap();
        let evals: Vec<f64> = stats.iter().map(|s| s.eval_success_rate.unwrap()).collect();
        let last3 = evals.iter().rev().take(3).sum::<f64>() / 3.0;
        let first = stats.iter().find(|s| s.eval_success_rate.unwrap() >= 0.9).map(|s| s.timesteps);
        eprintln!("seed {seed}: first eval >= 0.9 at {first:?} steps, final (last 3) {last3:.2}, evals {evals:?}");
        assert!(first.is_some(), "seed {seed}: never reached 0.9: {evals:?}");
        assert!(last3 >= 0.9, "seed {seed}: final eval {last3} < 0.9");
        assert!(stats.iter().all(|s| s.policy_loss.is_finite() && s.guards.skipped_updates == 0));
    }
}

/// FetchReach (MuJoCo): sparse reward, where the reference nets reach 0.9 in one or two iterations.
#[cfg(feature = "mujoco")]
#[test]
fn hippo_with_candle_nets_learns_sparse_fetch_reach() {
    use hippo_rl::envs::FetchReach;
    let cfg = HippoConfig {
        algo: Algo::Hippo,
        seed: 1,
        total_timesteps: 300_000,
        eval_episodes: 20,
        ..HippoConfig::default()
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let env = FetchReach::with_default_model(RewardType::Sparse).unwrap();
    let policy = CandleGaussianPolicy::new(10, 3, 4, &[64, 64], &mut rng).unwrap();
    let value = CandleValueNet::new(10, 3, &[64, 64], &mut rng).unwrap();
    let mut t = Trainer::new(cfg.check().unwrap(), vec![env.clone()], Some(env), policy, value).unwrap();
    // four iterations (8,192 steps) of a 300k-step schedule, as the start of the reproduce grid's runs
    let stats = t.run(4, &mut ()).unwrap();
    let evals: Vec<f64> = stats.iter().map(|s| s.eval_success_rate.unwrap()).collect();
    eprintln!("FetchReach with candle nets, evals per 2,048 steps: {evals:?}");
    assert!(evals.iter().any(|&e| e >= 0.9), "never reached 0.9 in 8,192 steps: {evals:?}");
    assert!(evals.last().is_some_and(|&e| e >= 0.8), "fell back after reaching 0.9: {evals:?}");
}
