//! The learning claim: on sparse PointReach, HIPPO reaches deterministic-eval success >= 0.9 within
//! a step budget at which plain PPO is at least 0.3 lower. Fixed seeds; the same code path for both.

use hippo_rl::config::{Algo, HippoConfig};
use hippo_rl::envs::{PointReach, RewardType};
use hippo_rl::nn::{GaussianPolicy, ValueNet};
use hippo_rl::stats::IterationStats;
use hippo_rl::trainer::Trainer;
use rand::SeedableRng;

mod support;

const BUDGET: u64 = 40_960;

fn train(algo: Algo, seed: u64) -> Vec<IterationStats> {
    let cfg = HippoConfig { algo, seed, total_timesteps: BUDGET, eval_episodes: 20, ..HippoConfig::default() }
        .check()
        .unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let policy = GaussianPolicy::new(6, 3, 3, &[64, 64], &mut rng);
    let value = ValueNet::new(6, 3, &[64, 64], &mut rng);
    let env = PointReach::new(RewardType::Sparse);
    let mut t = Trainer::new(cfg, vec![env.clone()], Some(env), policy, value).unwrap();
    let n = t.planned_iterations();
    t.run(n, &mut ()).unwrap()
}

#[test]
fn hippo_learns_sparse_point_reach_where_ppo_does_not() {
    for seed in [1, 2] {
        let hippo = train(Algo::Hippo, seed);
        let ppo = train(Algo::Ppo, seed);
        let (h, p) = (support::final_eval(&hippo), support::final_eval(&ppo));
        let first = support::first_eval_0_9(&hippo);
        eprintln!("seed {seed}: hippo eval {h:.2} (first >= 0.9 at {first:?} steps), ppo eval {p:.2}");
        assert!(first.is_some(), "seed {seed}: HIPPO never reached eval success 0.9 in {BUDGET} steps");
        assert!(h >= 0.9, "seed {seed}: HIPPO final eval success {h} < 0.9");
        assert!(p <= h - 0.3, "seed {seed}: PPO final eval success {p} is not 0.3 below HIPPO's {h}");
        for s in hippo.iter().chain(&ppo) {
            assert!(s.policy_loss.is_finite() && s.value_loss.is_finite() && s.approx_kl.is_finite());
            assert_eq!(s.guards.skipped_updates, 0);
        }
    }
}
