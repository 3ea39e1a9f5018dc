//! Criterion benchmarks of the pieces of an iteration (`cargo bench --bench components`; add
//! `--features mujoco` for the FetchReach step). Sizes are those of FetchReach with the paper's
//! settings: 10 observation and 3 goal inputs, 4 actions, two hidden layers of 64.
//!
//! - `mlp/*`: policy and critic forward + backward (+ Adam step) on a minibatch of 64 (PPO's 2048
//!   samples in 32 minibatches), 128 (HIPPO's 4096) and on a whole 2048-sample batch;
//! - `infer_1_row/*`: what collection costs per step: one row through the policy (sample) and the
//!   critic, with 64 x 64 and 3 x 256 networks on FetchPush's sizes;
//! - `relabel_gae_2048`: segment goals (h = 10), relabelled rewards and statuses, and GAE, for
//!   2048 steps in episodes of 50;
//! - `update_phase`: one whole learning phase of a HIPPO iteration on PointReach, 2048 steps
//!   (relabelling, recomputation under g', GAE, 10 epochs of 32 minibatches);
//! - `env_step/*`: one env step with a fixed random action sequence, resets included.

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use hippo_rl::config::{Algo, HippoConfig};
use hippo_rl::env::{EpisodeStatus, GoalEnv};
use hippo_rl::envs::{PointReach, RewardType};
use hippo_rl::gae::gae;
use hippo_rl::nn::{GaussianPolicy, ValueNet};
use hippo_rl::policy::{Inputs, Policy, ValueFn};
use hippo_rl::relabel::{SegmentEnd, relabel_rewards, relabelled_status, segment_goals};
use hippo_rl::trainer::Trainer;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;

const OBS: usize = 10;
const GOAL: usize = 3;
const ACT: usize = 4;

fn uniform(rng: &mut ChaCha8Rng, n: usize) -> Vec<f64> {
    (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
}

fn mlp(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut policy = GaussianPolicy::new(OBS, GOAL, ACT, &[64, 64], &mut rng);
    let mut value = ValueNet::new(OBS, GOAL, &[64, 64], &mut rng);
    for rows in [64, 128, 2048] {
        let (obs, goals, actions) =
            (uniform(&mut rng, rows * OBS), uniform(&mut rng, rows * GOAL), uniform(&mut rng, rows * ACT));
        let upstream = uniform(&mut rng, rows);
        let (mut logp, mut ent, mut v) = (vec![0.0; rows], vec![0.0; rows], vec![0.0; rows]);
        c.bench_function(&format!("mlp/policy_forward_backward_adam/{rows}"), |b| {
            b.iter(|| {
                let inputs = Inputs::new(&obs, &goals, OBS, GOAL);
                policy.forward_train(inputs, &actions, &mut logp, &mut ent);
                let g2 = policy.backward(&upstream, &upstream);
                policy.apply_gradients(1.0, 1e-9);
                black_box(g2)
            })
        });
        c.bench_function(&format!("mlp/value_forward_backward_adam/{rows}"), |b| {
            b.iter(|| {
                value.forward_train(Inputs::new(&obs, &goals, OBS, GOAL), &mut v);
                let g2 = value.backward(&upstream);
                value.apply_gradients(1.0, 1e-9);
                black_box(g2)
            })
        });
    }
}

/// Collection's inference: one row (one actor) through the policy (sample) and the critic, for the
/// default 64 x 64 and HER's 3 x 256 networks, on FetchPush's sizes (25 + 3 inputs, 4 actions).
fn one_row_inference(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for hidden in [&[64, 64][..], &[256, 256, 256][..]] {
        let tag = hidden.iter().map(|w| w.to_string()).collect::<Vec<_>>().join("x");
        let mut policy = GaussianPolicy::new(25, 3, ACT, hidden, &mut rng);
        let mut value = ValueNet::new(25, 3, hidden, &mut rng);
        let (obs, goals) = (uniform(&mut rng, 25), uniform(&mut rng, 3));
        let (mut a, mut logp, mut v) = (vec![0.0; ACT], vec![0.0; 1], vec![0.0; 1]);
        c.bench_function(&format!("infer_1_row/{tag}"), |b| {
            b.iter(|| {
                let inputs = Inputs::new(&obs, &goals, 25, 3);
                policy.sample(inputs, &mut rng, &mut a, &mut logp);
                value.value(inputs, &mut v);
                black_box(v[0] + logp[0])
            })
        });
    }
}

fn relabel_gae(c: &mut Criterion) {
    let (n, ep) = (2048, 50);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let next_achieved = uniform(&mut rng, n * GOAL);
    let values = uniform(&mut rng, n);
    let next_values = uniform(&mut rng, n);
    let original: Vec<EpisodeStatus> =
        (0..n).map(|t| if (t + 1) % ep == 0 { EpisodeStatus::Truncated } else { EpisodeStatus::Running }).collect();
    let env = PointReach::new(RewardType::Sparse);
    let (mut goals, mut closes) = (vec![0.0; n * GOAL], vec![false; n]);
    let (mut rewards, mut status, mut adv) = (vec![0.0; n], vec![EpisodeStatus::Running; n], vec![0.0; n]);
    c.bench_function("relabel_gae_2048", |b| {
        b.iter(|| {
            for start in (0..n).step_by(ep) {
                let end = (start + ep).min(n);
                segment_goals(
                    &next_achieved[start * GOAL..end * GOAL],
                    GOAL,
                    10,
                    0,
                    end - start == ep,
                    &mut goals[start * GOAL..end * GOAL],
                    &mut closes[start..end],
                );
            }
            relabel_rewards(&next_achieved, &goals, GOAL, |a, d| env.reward(a, d), &mut rewards);
            relabelled_status(&original, &closes, SegmentEnd::Terminal, &mut status);
            gae(&rewards, &values, &next_values, &status, 0.99, 0.95, &mut adv);
            black_box(adv[0])
        })
    });
}

fn update_phase(c: &mut Criterion) {
    let cfg = HippoConfig { algo: Algo::Hippo, eval_episodes: 0, ..HippoConfig::default() }.check().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let policy = GaussianPolicy::new(6, 3, 3, &[64, 64], &mut rng);
    let value = ValueNet::new(6, 3, &[64, 64], &mut rng);
    let mut trainer = Trainer::new(cfg, vec![PointReach::new(RewardType::Sparse)], None, policy, value).unwrap();
    trainer.train_iteration().unwrap();
    let mut group = c.benchmark_group("update_phase");
    group.sample_size(10);
    group.bench_function("hippo_point_reach_2048_steps_10_epochs", |b| {
        b.iter(|| black_box(trainer.relearn_last_rollouts().unwrap().samples_relabelled))
    });
    group.finish();
}

/// Steps `env` through `actions` (one per iteration of the bench), resetting after each episode.
fn bench_env<E: GoalEnv>(c: &mut Criterion, name: &str, mut env: E) {
    let ad = env.spec().action_dim();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let actions = uniform(&mut rng, 4096 * ad);
    env.reset(&mut rng).unwrap();
    let mut k = 0;
    c.bench_function(name, |b| {
        b.iter_batched(
            || (),
            |()| {
                let s = env.step(&actions[k * ad..(k + 1) * ad]).unwrap();
                k = (k + 1) % 4096;
                if s.status.is_done() {
                    env.reset(&mut rng).unwrap();
                }
                black_box(s.reward)
            },
            BatchSize::SmallInput,
        )
    });
}

fn env_steps(c: &mut Criterion) {
    bench_env(c, "env_step/point_reach", PointReach::new(RewardType::Sparse));
    #[cfg(feature = "mujoco")]
    bench_env(c, "env_step/fetch_reach", hippo_rl::envs::FetchReach::with_default_model(RewardType::Sparse).unwrap());
}

criterion_group!(benches, mlp, one_row_inference, relabel_gae, update_phase, env_steps);
criterion_main!(benches);
