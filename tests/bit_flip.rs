//! The bit-flip learning claim at a small size: on 8 bits, with the bit-flip preset
//! (`HippoConfig::bit_flip()`), HIPPO reaches deterministic-eval success of at least 0.9 within 10k
//! steps, where plain PPO stays near 0. Fixed seeds; the same code path for both.

use hippo_rl::config::{Algo, HippoConfig};
use hippo_rl::envs::BitFlip;
use hippo_rl::nn::{CategoricalPolicy, ValueNet};
use hippo_rl::stats::IterationStats;
use hippo_rl::trainer::Trainer;
use rand::SeedableRng;

mod support;

const BITS: usize = 8;
const BUDGET: u64 = 10_240;

fn train(algo: Algo, seed: u64) -> Vec<IterationStats> {
    // evaluated every iteration (the preset evaluates every 4th)
    let cfg =
        HippoConfig { algo, seed, total_timesteps: BUDGET, eval_every: 1, ..HippoConfig::bit_flip() }.check().unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let policy = CategoricalPolicy::new(BITS, BITS, BITS, &[64, 64], &mut rng);
    let value = ValueNet::new(BITS, BITS, &[64, 64], &mut rng);
    let env = BitFlip::new(BITS).unwrap();
    let mut t = Trainer::new(cfg, vec![env.clone()], Some(env), policy, value).unwrap();
    let n = t.planned_iterations();
    t.run(n, &mut ()).unwrap()
}

#[test]
fn hippo_learns_8_bit_flipping_where_ppo_does_not() {
    for seed in [1, 2] {
        let hippo = train(Algo::Hippo, seed);
        let ppo = train(Algo::Ppo, seed);
        let (h, p) = (support::final_eval(&hippo), support::final_eval(&ppo));
        let first = support::first_eval_0_9(&hippo);
        eprintln!("seed {seed}: hippo eval {h:.2} (first >= 0.9 at {first:?} steps), ppo eval {p:.2}");
        assert!(first.is_some(), "seed {seed}: HIPPO never reached eval success 0.9 in {BUDGET} steps");
        assert!(h >= 0.8, "seed {seed}: HIPPO final eval success {h} < 0.8");
        assert!(p <= 0.2, "seed {seed}: PPO final eval success {p} is not near 0");
        for s in hippo.iter().chain(&ppo) {
            assert!(s.policy_loss.is_finite() && s.value_loss.is_finite() && s.approx_kl.is_finite());
        }
    }
}
