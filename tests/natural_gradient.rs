//! The natural-gradient policy step: its Fisher-vector product against per-sample gradients, its
//! steps within the KL bound, what it refuses, and that it learns sparse PointReach with hindsight.

use hippo_rl::config::{Algo, HippoConfig, NaturalGradient, PolicyStep};
use hippo_rl::envs::{PointReach, RewardType};
use hippo_rl::natural::{FisherScratch, fisher_vector_product, normalized_weights};
use hippo_rl::nn::{CategoricalPolicy, GaussianPolicy, ValueNet};
use hippo_rl::policy::{Inputs, Policy};
use hippo_rl::trainer::Trainer;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

mod support;

/// `sum_i w_i (g_i . v) g_i + damping v` from per-sample gradients, one row at a time.
fn fisher_by_rows<P: Policy>(
    p: &mut P,
    inputs: Inputs<'_>,
    actions: &[f64],
    ad: usize,
    w: &[f64],
    v: &[f64],
    damping: f64,
) -> Vec<f64> {
    let len = p.gradient_len().unwrap();
    let mut out: Vec<f64> = v.iter().map(|x| damping * x).collect();
    let (od, gd) = (inputs.obs_dim, inputs.goal_dim);
    for i in 0..inputs.len() {
        let row = Inputs::new(inputs.obs_row(i), inputs.goal_row(i), od, gd);
        let (mut l, mut h) = ([0.0], [0.0]);
        p.forward_train(row, &actions[i * ad..(i + 1) * ad], &mut l, &mut h).unwrap();
        p.backward(&[1.0], &[0.0]).unwrap();
        let mut g = vec![0.0; len];
        p.read_gradient(&mut g).unwrap();
        p.discard_gradients();
        let gv: f64 = g.iter().zip(v).map(|(a, b)| a * b).sum();
        for (o, gi) in out.iter_mut().zip(&g) {
            *o += w[i] * gv * gi;
        }
    }
    out
}

fn check_fisher<P: Policy>(mut p: P, ad: usize, discrete: usize, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (n, od, gd) = (12, 5, 2);
    let obs: Vec<f64> = (0..n * od).map(|_| rng.random_range(-1.0..1.0)).collect();
    let goals: Vec<f64> = (0..n * gd).map(|_| rng.random_range(-1.0..1.0)).collect();
    let actions: Vec<f64> = (0..n * ad)
        .map(|_| if discrete > 0 { rng.random_range(0..discrete) as f64 } else { rng.random_range(-1.0..1.0) })
        .collect();
    let w = normalized_weights(&(0..n).map(|_| rng.random_range(0.1..2.0)).collect::<Vec<_>>());
    let inputs = Inputs::new(&obs, &goals, od, gd);
    let len = p.gradient_len().unwrap();
    let mut theta = vec![0.0; len];
    p.read_params(&mut theta).unwrap();
    let v: Vec<f64> = (0..len).map(|_| rng.random_range(-1.0..1.0)).collect();
    let expected = fisher_by_rows(&mut p, inputs, &actions, ad, &w, &v, 1e-3);
    let (mut lp, mut h) = (vec![0.0; n], vec![0.0; n]);
    p.forward_train(inputs, &actions, &mut lp, &mut h).unwrap();
    let mut got = vec![0.0; len];
    fisher_vector_product(&mut p, inputs, &actions, &w, &theta, &v, 1e-3, &mut FisherScratch::default(), &mut got)
        .unwrap();
    let scale = expected.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    for (k, (a, b)) in got.iter().zip(&expected).enumerate() {
        assert!((a - b).abs() <= 1e-6 * scale, "component {k}: {a} against {b} (scale {scale})");
    }
    let mut after = vec![0.0; len];
    p.read_params(&mut after).unwrap();
    assert_eq!(after, theta, "the product leaves the parameters as they were");
}

#[test]
fn the_fisher_vector_product_matches_per_sample_gradients() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    check_fisher(GaussianPolicy::new(5, 2, 3, &[16, 16], &mut rng).with_log_std_init(-0.5), 3, 0, 1);
    check_fisher(GaussianPolicy::new(5, 2, 3, &[16, 16], &mut rng).with_state_dependent_std(), 3, 0, 2);
    check_fisher(CategoricalPolicy::new(5, 2, 4, &[16, 16], &mut rng), 1, 4, 3);
}

fn cfg(seed: u64, max_kl: f64) -> HippoConfig {
    HippoConfig {
        algo: Algo::Hippo,
        seed,
        total_timesteps: 40_960,
        eval_episodes: 20,
        policy_step: PolicyStep::NaturalGradient(NaturalGradient::with_max_kl(max_kl)),
        ..HippoConfig::default()
    }
}

fn trainer(c: HippoConfig, seed: u64) -> Trainer<PointReach, GaussianPolicy, ValueNet> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let policy = GaussianPolicy::new(6, 3, 3, &[64, 64], &mut rng);
    let value = ValueNet::new(6, 3, &[64, 64], &mut rng);
    let env = PointReach::new(RewardType::Sparse);
    Trainer::new(c.check().unwrap(), vec![env.clone()], Some(env), policy, value).unwrap()
}

#[test]
fn hippo_with_natural_gradient_steps_learns_sparse_point_reach_within_the_kl_bound() {
    let max_kl = 0.01;
    let mut t = trainer(cfg(1, max_kl), 1);
    let n = t.planned_iterations();
    let stats = t.run(n, &mut ()).unwrap();
    let taken = stats.iter().filter(|s| s.guards.skipped_updates == 0).count();
    for s in &stats {
        assert!(s.approx_kl.is_finite() && s.approx_kl <= 1.5 * max_kl, "KL {} beyond 1.5 max_kl", s.approx_kl);
        assert!(s.policy_loss.is_finite() && s.value_loss.is_finite());
        assert_eq!(s.clip_fraction, 0.0);
    }
    let (last, first) = (support::final_eval(&stats), support::first_eval_0_9(&stats));
    eprintln!("natural gradient: {taken} of {} steps taken, final eval {last:.2}, first 0.9 at {first:?}", stats.len());
    assert!(taken * 2 >= stats.len(), "the line search took only {taken} of {} steps", stats.len());
    assert!(first.is_some() && last >= 0.9, "final eval {last}, first 0.9 at {first:?}");
}

#[test]
fn a_policy_without_flat_parameters_or_a_bad_setting_is_refused() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let policy = support::data_parallel::Recording::new(GaussianPolicy::new(6, 3, 3, &[8], &mut rng));
    let value = ValueNet::new(6, 3, &[8], &mut rng);
    let env = PointReach::new(RewardType::Sparse);
    let e = Trainer::new(cfg(1, 0.01).check().unwrap(), vec![env.clone()], None, policy, value).err().unwrap();
    assert!(e.to_string().contains("has_flat_params"), "{e}");

    let mut bad = NaturalGradient::default();
    bad.max_kl = 0.0;
    let c = HippoConfig { policy_step: PolicyStep::NaturalGradient(bad), ..HippoConfig::default() };
    assert!(c.check().unwrap_err().to_string().contains("policy_step.NaturalGradient.max_kl"));
    let c = HippoConfig { adaptive_lr: Some(Default::default()), ..cfg(1, 0.01) };
    assert_eq!(c.check().unwrap_err().field, "adaptive_lr");
    // data-parallel training refuses it with a message (a group of one is the lone trainer)
    let mut group = hippo_rl::collective::ThreadGroup::ranks(2);
    let rank = group.remove(0);
    let e = trainer(cfg(1, 0.01), 1).with_collective(std::sync::Arc::new(rank)).err().unwrap();
    assert!(e.to_string().contains("does not take part in data-parallel training"), "{e}");
    assert!(trainer(cfg(1, 0.01), 1).with_collective(std::sync::Arc::new(hippo_rl::collective::Local)).is_ok());
    let json = r#"{"policy_step": {"NaturalGradient": {"max_kl": 2e-5, "damping": 0.01}}}"#;
    let read = HippoConfig::from_json(json).unwrap();
    let PolicyStep::NaturalGradient(ng) = read.policy_step else { panic!("read as {:?}", read.policy_step) };
    assert_eq!((ng.max_kl, ng.damping, ng.cg_iters), (2e-5, 0.01, 10));
}
