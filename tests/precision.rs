//! `f32` reference networks against the `f64` ones they are cast from: the same outputs and
//! gradients to `f32`'s accuracy, training that stays close to the `f64` run and learns as well,
//! checkpoints that keep the precision, and an `f64` checkpoint that an `f32` model refuses with an
//! error that names the precision.

use hippo_rl::checkpoint::{CheckpointError, Persist, Tensors};
use hippo_rl::config::{Algo, HippoConfig};
use hippo_rl::envs::{PointReach, RewardType};
use hippo_rl::nn::{CategoricalPolicy, GaussianPolicy, Mlp, Precision, Real, ValueNet};
use hippo_rl::policy::{Inputs, Policy, ValueFn};
use hippo_rl::trainer::Trainer;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::convert::Infallible;

fn uniform(rng: &mut ChaCha8Rng, n: usize, scale: f64) -> Vec<f64> {
    (0..n).map(|_| scale * rng.random_range(-1.0..1.0)).collect()
}

/// `|a - b| / |b|` over whole vectors (the norm of the difference over the norm).
fn rel_diff(a: &[f64], b: &[f64]) -> f64 {
    let d: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt();
    d / b.iter().map(|y| y * y).sum::<f64>().sqrt().max(1e-300)
}

fn widen<T: Real>(x: &[T]) -> Vec<f64> {
    x.iter().map(|v| v.to_f64()).collect()
}

#[test]
fn an_f32_network_computes_what_its_f64_original_does() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let (od, gd, ad, n) = (25, 3, 4, 139);
    for hidden in [&[64, 64][..], &[256, 256, 256][..]] {
        let p64 = GaussianPolicy::new(od, gd, ad, hidden, &mut rng).with_log_std_init(-0.5);
        let v64 = ValueNet::new(od, gd, hidden, &mut rng);
        let (mut p64, mut v64) = (p64, v64);
        let (mut p32, mut v32) = (p64.cast::<f32>(), v64.cast::<f32>());
        assert_eq!((p32.precision(), v32.precision()), (Precision::F32, Precision::F32));
        // weights rounded, not redrawn
        let w64 = p64.params();
        let w32 = widen(&p32.params());
        assert!(w64.iter().zip(&w32).all(|(a, b)| (a - b).abs() <= 1e-7 * a.abs().max(1e-30)));

        let (obs, goals) = (uniform(&mut rng, n * od, 2.0), uniform(&mut rng, n * gd, 2.0));
        let actions = uniform(&mut rng, n * ad, 1.0);
        let inputs = Inputs::new(&obs, &goals, od, gd);
        let run = |p: &mut dyn Policy<Error = Infallible>, v: &mut dyn ValueFn<Error = Infallible>| {
            let (mut lp, mut h, mut val) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
            p.forward_train(inputs, &actions, &mut lp, &mut h);
            v.forward_train(inputs, &mut val);
            let dlogp: Vec<f64> = (0..n).map(|i| ((i * 7 % 13) as f64 - 6.0) / (6.0 * n as f64)).collect();
            let dent = vec![-0.01 / n as f64; n];
            let dv: Vec<f64> = val.iter().map(|x| (x - 0.3) / n as f64).collect();
            let (gp, gv) = (p.backward(&dlogp, &dent).unwrap(), v.backward(&dv).unwrap());
            (lp, val, gp, gv)
        };
        let (lp64, val64, gp64, gv64) = run(&mut p64, &mut v64);
        let (lp32, val32, gp32, gv32) = run(&mut p32, &mut v32);
        assert!(rel_diff(&lp32, &lp64) < 1e-5, "{hidden:?}: log-probs differ by {}", rel_diff(&lp32, &lp64));
        assert!(rel_diff(&val32, &val64) < 1e-4, "{hidden:?}: values differ by {}", rel_diff(&val32, &val64));
        let (g64, g32) = (p64.grads(), widen(&p32.grads()));
        assert!(rel_diff(&g32, &g64) < 1e-4, "{hidden:?}: policy gradients differ by {}", rel_diff(&g32, &g64));
        let (h64, h32) = (v64.grads().to_vec(), widen(v32.grads()));
        assert!(rel_diff(&h32, &h64) < 1e-4, "{hidden:?}: critic gradients differ by {}", rel_diff(&h32, &h64));
        assert!((gp32 / gp64 - 1.0).abs() < 1e-4 && (gv32 / gv64 - 1.0).abs() < 1e-4, "squared norms");
        // and the step each takes moves the weights alike
        p64.apply_gradients(1.0, 1e-3);
        p32.apply_gradients(1.0, 1e-3);
        let step64: Vec<f64> = p64.params().iter().zip(&w64).map(|(a, b)| a - b).collect();
        let step32: Vec<f64> = widen(&p32.params()).iter().zip(&w32).map(|(a, b)| a - b).collect();
        assert!(rel_diff(&step32, &step64) < 1e-2, "{hidden:?}: Adam steps differ by {}", rel_diff(&step32, &step64));
    }
}

#[test]
fn a_categorical_policy_in_f32_agrees_with_f64() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut p64 = CategoricalPolicy::new(8, 8, 8, &[128, 128], &mut rng);
    let mut p32 = p64.cast::<f32>();
    let n = 64;
    let (obs, goals) = (uniform(&mut rng, n * 8, 1.0), uniform(&mut rng, n * 8, 1.0));
    let actions: Vec<f64> = (0..n).map(|i| (i % 8) as f64).collect();
    let inputs = Inputs::new(&obs, &goals, 8, 8);
    let (mut l64, mut h64, mut l32, mut h32) = (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    p64.log_prob(inputs, &actions, &mut l64, &mut h64);
    p32.log_prob(inputs, &actions, &mut l32, &mut h32);
    assert!(rel_diff(&l32, &l64) < 1e-5 && rel_diff(&h32, &h64) < 1e-5);
}

#[test]
fn the_f64_finite_difference_reference_still_holds_the_f32_gradient_to_f32_accuracy() {
    // the f64 network's gradient is checked against finite differences in tests/nn_gradients.rs;
    // here the f32 one is checked against central differences of the f64 network it came from
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut net = Mlp::new(5, &[16, 16], 2, 1.0, &mut rng);
    let x = faer::Mat::<f64>::from_fn(9, 5, |i, j| ((i * 5 + j) as f64 * 0.37).sin());
    let dy = faer::Mat::<f64>::from_fn(9, 2, |i, j| (i as f64 - 4.0) * 0.1 + j as f64 * 0.05);
    let mut net32 = net.cast::<f32>();
    let x32 = faer::Mat::<f32>::from_fn(9, 5, |i, j| x[(i, j)] as f32);
    let dy32 = faer::Mat::<f32>::from_fn(9, 2, |i, j| dy[(i, j)] as f32);
    net32.forward_train(x32.as_ref());
    net32.backward(dy32.as_ref());
    let g32 = widen(net32.grads());
    let loss = |net: &mut Mlp| {
        let y = net.forward(x.as_ref());
        (0..9).map(|i| (0..2).map(|j| y[(i, j)] * dy[(i, j)]).sum::<f64>()).sum::<f64>()
    };
    let mut fd = vec![0.0; net.num_params()];
    for (k, g) in fd.iter_mut().enumerate() {
        let p0 = net.params()[k];
        net.params_mut()[k] = p0 + 1e-6;
        let up = loss(&mut net);
        net.params_mut()[k] = p0 - 1e-6;
        let down = loss(&mut net);
        net.params_mut()[k] = p0;
        *g = (up - down) / 2e-6;
    }
    assert!(rel_diff(&g32, &fd) < 1e-5, "relative difference {}", rel_diff(&g32, &fd));
}

fn point_cfg(seed: u64, steps: u64) -> HippoConfig {
    HippoConfig { algo: Algo::Hippo, seed, total_timesteps: steps, eval_episodes: 10, ..HippoConfig::paper() }
}

fn trainer<T: Real>(seed: u64, steps: u64) -> Trainer<PointReach, GaussianPolicy<T>, ValueNet<T>> {
    let env = PointReach::new(RewardType::Sparse);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let policy = GaussianPolicy::new(6, 3, 3, &[64, 64], &mut rng).cast::<T>();
    let value = ValueNet::new(6, 3, &[64, 64], &mut rng).cast::<T>();
    Trainer::new(point_cfg(seed, steps).check().unwrap(), vec![env.clone()], Some(env), policy, value).unwrap()
}

#[test]
fn f32_training_follows_the_f64_run_and_learns_sparse_point_reach() {
    let (mut a, mut b) = (trainer::<f64>(1, 20_480), trainer::<f32>(1, 20_480));
    let first = (a.train_iteration().unwrap(), b.train_iteration().unwrap());
    // one iteration in: the same samples, and losses within f32's rounding of each other
    assert_eq!(first.0.samples_relabelled, first.1.samples_relabelled);
    for (x, y, what) in [
        (first.0.policy_loss, first.1.policy_loss, "policy loss"),
        (first.0.value_loss, first.1.value_loss, "value loss"),
        (first.0.entropy, first.1.entropy, "entropy"),
    ] {
        assert!((x - y).abs() <= 1e-4 * x.abs().max(1e-3), "{what}: f64 {x} vs f32 {y}");
    }
    // and the f32 run learns: HIPPO passes 0.9 on sparse PointReach within 20k steps
    let mut best: f64 = 0.0;
    let iterations = b.planned_iterations();
    for _ in 1..iterations {
        let st = b.train_iteration().unwrap();
        best = best.max(st.eval_success_rate.unwrap_or(0.0));
    }
    assert!(best >= 0.9, "f32 HIPPO reached only {best} eval success on sparse PointReach in 20k steps");
}

#[test]
fn an_f32_trainer_checkpoint_resumes_in_f32_and_an_f64_model_refuses_it() {
    let dir = std::env::temp_dir().join(format!("hippo-rl-test-precision-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let ck = dir.join("checkpoint.safetensors");
    let mut a = trainer::<f32>(4, 2048 * 4);
    a.train_iteration().unwrap();
    a.save_checkpoint(&ck, &BTreeMap::new()).unwrap();
    let rest_a: Vec<f64> = (0..2).map(|_| a.train_iteration().unwrap().policy_loss).collect();

    let env = PointReach::new(RewardType::Sparse);
    let fresh = trainer::<f32>(99, 2048 * 4);
    let (p, v) = (fresh.policy().clone(), fresh.value_fn().clone());
    let mut b = Trainer::load_checkpoint(&ck, vec![env.clone()], Some(env.clone()), p, v).unwrap();
    let rest_b: Vec<f64> = (0..2).map(|_| b.train_iteration().unwrap().policy_loss).collect();
    assert_eq!(rest_a, rest_b, "an f32 run resumes exactly");

    let other = trainer::<f64>(99, 2048 * 4);
    let (p, v) = (other.policy().clone(), other.value_fn().clone());
    let err = Trainer::load_checkpoint(&ck, vec![env.clone()], Some(env), p, v).err().expect("refused");
    let text = format!("{err}");
    assert!(text.contains("f32") && text.contains("f64") && text.contains("precision"), "{text}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn model_state_keeps_its_precision_and_f64_state_is_refused_by_f32_models() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let p64 = GaussianPolicy::new(3, 2, 2, &[8], &mut rng);
    let p32 = p64.cast::<f32>();
    let mut t32 = Tensors::new();
    p32.save_state("p.", &mut t32).unwrap();
    let mut back = GaussianPolicy::new(3, 2, 2, &[8], &mut rng).cast::<f32>();
    back.load_state("p.", &t32).unwrap();
    assert_eq!(back.params(), p32.params()); // bit for bit
    assert_eq!(back.adam(), p32.adam());

    let mut t64 = Tensors::new();
    p64.save_state("p.", &mut t64).unwrap();
    match back.load_state("p.", &t64) {
        Err(CheckpointError::Mismatch(m)) => assert!(m.contains("f64") && m.contains("f32"), "{m}"),
        other => panic!("an f64 state must not load into an f32 policy: {other:?}"),
    }
    let mut v64 = ValueNet::new(3, 2, &[8], &mut rng);
    let v32 = v64.cast::<f32>();
    let mut tv = Tensors::new();
    v32.save_state("v.", &mut tv).unwrap();
    assert!(matches!(v64.load_state("v.", &tv), Err(CheckpointError::Mismatch(_))));
    // widening back to f64 keeps every value
    let again = p32.cast::<f64>().cast::<f32>();
    assert_eq!(again.params(), p32.params());
}
