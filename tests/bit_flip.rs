//! The bit-flip learning claims at a small size, fixed seeds, the same code path for all:
//! - on 16 random-start bits with the bit-flip preset (`HippoConfig::bit_flip()`, whose relative
//!   goal input `BitFlip`'s period-2 bits make `g XOR s`), HIPPO reaches deterministic-eval
//!   success of at least 0.9 within 10k steps, where plain PPO stays near 0. (On 8 bits the XOR
//!   input lets PPO find goals by chance and learn them within 10k steps too, so 8 bits no longer
//!   tell the two apart.)
//! - on 16 random-start bits the XOR offset learns within 4k steps where the goal itself and the
//!   signed offset `g - s` do not.

use hippo_rl::config::{Algo, GoalInput, HippoConfig};
use hippo_rl::env::GoalEnv;
use hippo_rl::envs::BitFlip;
use hippo_rl::nn::{CategoricalPolicy, ValueNet};
use hippo_rl::stats::IterationStats;
use hippo_rl::trainer::Trainer;
use rand::SeedableRng;

mod support;

use support::LineBits;

const BITS: usize = 16;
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
fn hippo_learns_16_bit_flipping_where_ppo_does_not() {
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

/// HIPPO with the preset on 16 random-start bits, 64 x 64 networks, for 4,096 steps.
fn train_16<E: GoalEnv + Clone + Send>(env: E, goal_input: GoalInput, seed: u64) -> Vec<IterationStats> {
    let cfg = HippoConfig { seed, total_timesteps: 4096, eval_every: 1, goal_input, ..HippoConfig::bit_flip() };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let policy = CategoricalPolicy::new(16, 16, 16, &[64, 64], &mut rng);
    let value = ValueNet::new(16, 16, &[64, 64], &mut rng);
    let mut t = Trainer::new(cfg.check().unwrap(), vec![env.clone()], Some(env), policy, value).unwrap();
    let n = t.planned_iterations();
    t.run(n, &mut ()).unwrap()
}

#[test]
fn the_xor_offset_learns_16_random_start_bits_where_the_goal_and_the_signed_offset_do_not() {
    for seed in [1, 2] {
        let xor = train_16(BitFlip::new(16).unwrap(), GoalInput::Relative, seed);
        let signed = train_16(LineBits::new(16), GoalInput::Relative, seed);
        let desired = train_16(BitFlip::new(16).unwrap(), GoalInput::Desired, seed);
        let best = |s: &[IterationStats]| s.iter().filter_map(|s| s.eval_success_rate).fold(0.0, f64::max);
        let (x, g, d) = (best(&xor), best(&signed), best(&desired));
        let first = support::first_eval_0_9(&xor);
        eprintln!("seed {seed}: best eval, g XOR s {x:.2} (first >= 0.9 at {first:?}), g - s {g:.2}, g {d:.2}");
        assert!(first.is_some(), "seed {seed}: the XOR offset never reached eval success 0.9 in 4,096 steps");
        assert!(support::final_eval(&xor) >= 0.9, "seed {seed}: the XOR offset did not stay at 0.9");
        assert!(g <= 0.5 && d <= 0.5, "seed {seed}: the signed offset ({g}) or the goal ({d}) learnt as fast");
    }
}
