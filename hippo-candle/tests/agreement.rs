//! The candle nets against the reference nets with the same weights: log-probabilities, entropies,
//! values, parameter gradients and one optimiser step agree to 1e-9 (both in f64).

use hippo_candle::{CandleGaussianPolicy, CandleValueNet};
use hippo_rl::nn::{GaussianPolicy, ValueNet};
use hippo_rl::policy::{Inputs, Policy, ValueFn};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

const TOL: f64 = 1e-9;

fn close(what: &str, a: &[f64], b: &[f64]) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    let worst = a.iter().zip(b).map(|(x, y)| (x - y).abs() / (1.0 + y.abs())).fold(0.0, f64::max);
    eprintln!("{what}: worst relative difference {worst:.1e}");
    assert!(worst <= TOL, "{what}: worst relative difference {worst:e}");
}

fn batch(rng: &mut ChaCha8Rng, n: usize, od: usize, gd: usize, ad: usize) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let mut u = |k: usize| (0..k).map(|_| rng.random_range(-2.0..2.0)).collect::<Vec<f64>>();
    (u(n * od), u(n * gd), u(n * ad))
}

#[test]
fn the_policy_agrees_with_the_reference_in_outputs_gradients_and_updates() {
    let (od, gd, ad) = (6, 3, 3);
    for (seed, hidden, n) in [(1u64, vec![64, 64], 64), (2, vec![16], 7), (3, vec![32, 8, 16], 1)] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut reference = GaussianPolicy::new(od, gd, ad, &hidden, &mut rng).with_log_std_init(-0.3);
        let mut candle = CandleGaussianPolicy::from_reference(&reference).unwrap();
        close("params", &candle.params().unwrap(), &reference.params());
        for step in 0..3 {
            let (obs, goals, actions) = batch(&mut rng, n, od, gd, ad);
            let inputs = Inputs::new(&obs, &goals, od, gd);
            let (mut lr_, mut hr, mut lc, mut hc) = (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
            reference.forward_train(inputs, &actions, &mut lr_, &mut hr);
            candle.forward_train(inputs, &actions, &mut lc, &mut hc).unwrap();
            close("log-probs", &lc, &lr_);
            close("entropies", &hc, &hr);
            let dlogp: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let dent: Vec<f64> = (0..n).map(|_| rng.random_range(-0.1..0.1)).collect();
            let (nr, nc) = (reference.backward(&dlogp, &dent).unwrap(), candle.backward(&dlogp, &dent).unwrap());
            close("gradients", &candle.gradient().unwrap().unwrap(), &reference.grads());
            close("gradient norms", &[nc], &[nr]);
            // one Adam step with a clipped gradient: the weights stay together
            let scale = if step == 1 { 0.5 } else { 1.0 };
            reference.apply_gradients(scale, 1e-3);
            candle.apply_gradients(scale, 1e-3).unwrap();
            close("params after a step", &candle.params().unwrap(), &reference.params());
            // inference and the mode agree too
            let (mut mr, mut mc) = (vec![0.0; n * ad], vec![0.0; n * ad]);
            reference.mode(inputs, &mut mr);
            candle.mode(inputs, &mut mc).unwrap();
            close("modes", &mc, &mr);
            reference.log_prob(inputs, &actions, &mut lr_, &mut hr);
            candle.log_prob(inputs, &actions, &mut lc, &mut hc).unwrap();
            close("log-probs after a step", &lc, &lr_);
        }
        // sampling with the same generator gives the same actions and log-probs
        let (obs, goals, _) = batch(&mut rng, n, od, gd, ad);
        let inputs = Inputs::new(&obs, &goals, od, gd);
        let (mut ar, mut ac, mut lr_, mut lc) = (vec![0.0; n * ad], vec![0.0; n * ad], vec![0.0; n], vec![0.0; n]);
        reference.sample(inputs, &mut ChaCha8Rng::seed_from_u64(9), &mut ar, &mut lr_);
        candle.sample(inputs, &mut ChaCha8Rng::seed_from_u64(9), &mut ac, &mut lc).unwrap();
        close("sampled actions", &ac, &ar);
        close("sampled log-probs", &lc, &lr_);
        // and with the noise given, as correlated exploration noise is
        assert!(candle.takes_noise());
        let noise: Vec<f64> = (0..n * ad).map(|_| rng.random_range(-3.0..3.0)).collect();
        reference.sample_with_noise(inputs, &noise, &mut ar, &mut lr_).unwrap();
        candle.sample_with_noise(inputs, &noise, &mut ac, &mut lc).unwrap();
        close("actions from given noise", &ac, &ar);
        close("log-probs from given noise", &lc, &lr_);
    }
}

#[test]
fn the_critic_agrees_with_the_reference_in_values_gradients_and_updates() {
    let (od, gd) = (10, 3);
    for (seed, hidden, n) in [(4u64, vec![64, 64], 64), (5, vec![8], 3)] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut reference = ValueNet::new(od, gd, &hidden, &mut rng);
        let mut candle = CandleValueNet::from_reference(&reference).unwrap();
        close("params", &candle.params().unwrap(), reference.params());
        for _ in 0..3 {
            let (obs, goals, _) = batch(&mut rng, n, od, gd, 0);
            let inputs = Inputs::new(&obs, &goals, od, gd);
            let (mut vr, mut vc) = (vec![0.0; n], vec![0.0; n]);
            reference.forward_train(inputs, &mut vr);
            candle.forward_train(inputs, &mut vc).unwrap();
            close("values", &vc, &vr);
            let dv: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let (nr, nc) = (reference.backward(&dv).unwrap(), candle.backward(&dv).unwrap());
            close("gradients", &candle.gradient().unwrap().unwrap(), reference.net().grads());
            close("gradient norms", &[nc], &[nr]);
            reference.apply_gradients(0.7, 3e-4);
            candle.apply_gradients(0.7, 3e-4).unwrap();
            close("params after a step", &candle.params().unwrap(), reference.params());
            reference.value(inputs, &mut vr);
            candle.value(inputs, &mut vc).unwrap();
            close("values after a step", &vc, &vr);
        }
    }
}

#[test]
fn discarded_gradients_leave_the_weights_alone_and_log_std_bounds_hold() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let mut p = CandleGaussianPolicy::new(4, 2, 2, &[8], &mut rng).unwrap().with_log_std_init(1.5).unwrap();
    let before = p.params().unwrap();
    let (obs, goals, actions) = batch(&mut rng, 5, 4, 2, 2);
    let (mut l, mut h) = (vec![0.0; 5], vec![0.0; 5]);
    p.forward_train(Inputs::new(&obs, &goals, 4, 2), &actions, &mut l, &mut h).unwrap();
    assert!(p.backward(&[1.0; 5], &[0.0; 5]).unwrap().is_finite());
    p.discard_gradients();
    p.apply_gradients(1.0, 1.0).unwrap();
    assert_eq!(p.params().unwrap(), before);
    assert!(p.gradient().unwrap().is_none());
    assert_eq!(p.bound_log_std(-1.0, 1.0).unwrap(), 2);
    assert_eq!(p.log_std().unwrap(), vec![1.0, 1.0]);
    assert_eq!(p.bound_log_std(-1.0, 1.0).unwrap(), 0);
}

#[test]
fn the_flat_gradient_is_the_reference_one_and_writing_it_back_steps_alike() {
    let (od, gd, ad, n) = (6, 3, 3, 9);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let reference = GaussianPolicy::new(od, gd, ad, &[16, 8], &mut rng).with_log_std_init(-0.3);
    let value = ValueNet::new(od, gd, &[16, 8], &mut rng);
    let (obs, goals, actions) = batch(&mut rng, n, od, gd, ad);
    let inputs = Inputs::new(&obs, &goals, od, gd);
    let dlogp: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
    let dent = vec![0.01; n];
    let policy_backward = |p: &mut CandleGaussianPolicy| {
        let (mut l, mut h) = (vec![0.0; n], vec![0.0; n]);
        p.forward_train(inputs, &actions, &mut l, &mut h).unwrap();
        p.backward(&dlogp, &dent).unwrap();
    };
    let value_backward = |v: &mut CandleValueNet| {
        let mut out = vec![0.0; n];
        v.forward_train(inputs, &mut out).unwrap();
        v.backward(&dlogp).unwrap();
    };
    // the policy: its flat gradient is the reference net's, in the same layout
    let mut r = reference.clone();
    let (mut l, mut h) = (vec![0.0; n], vec![0.0; n]);
    r.forward_train(inputs, &actions, &mut l, &mut h).unwrap();
    r.backward(&dlogp, &dent).unwrap();
    let mut want = vec![0.0; Policy::gradient_len(&r).unwrap()];
    r.read_gradient(&mut want).unwrap();
    let fresh = || CandleGaussianPolicy::from_reference(&reference).unwrap();
    let mut plain = fresh();
    assert_eq!(Policy::gradient_len(&plain), Some(want.len()));
    policy_backward(&mut plain);
    let mut g = vec![0.0; want.len()];
    plain.read_gradient(&mut g).unwrap();
    close("flat policy gradient", &g, &want);
    // read and written back, doubled and stepped at half the scale, written with no backward:
    // the same step, bit for bit
    let (mut back, mut doubled, mut unkept) = (fresh(), fresh(), fresh());
    policy_backward(&mut back);
    back.write_gradient(&g).unwrap();
    policy_backward(&mut doubled);
    doubled.write_gradient(&g.iter().map(|x| 2.0 * x).collect::<Vec<_>>()).unwrap();
    unkept.write_gradient(&g).unwrap();
    for (m, scale) in [(&mut plain, 1.0), (&mut back, 1.0), (&mut doubled, 0.5), (&mut unkept, 1.0)] {
        m.apply_gradients(scale, 1e-2).unwrap();
    }
    for m in [&back, &doubled, &unkept] {
        assert_eq!(m.params().unwrap(), plain.params().unwrap());
    }
    assert!(plain.write_gradient(&g[1..]).is_err());

    // the critic alike
    let fresh = || CandleValueNet::from_reference(&value).unwrap();
    let mut plain = fresh();
    value_backward(&mut plain);
    let mut g = vec![0.0; ValueFn::gradient_len(&plain).unwrap()];
    plain.read_gradient(&mut g).unwrap();
    let mut r = value.clone();
    let mut out = vec![0.0; n];
    r.forward_train(inputs, &mut out).unwrap();
    r.backward(&dlogp).unwrap();
    let mut want = vec![0.0; g.len()];
    r.read_gradient(&mut want).unwrap();
    close("flat critic gradient", &g, &want);
    let (mut back, mut unkept) = (fresh(), fresh());
    value_backward(&mut back);
    back.write_gradient(&g).unwrap();
    unkept.write_gradient(&g).unwrap();
    for m in [&mut plain, &mut back, &mut unkept] {
        m.apply_gradients(1.0, 1e-2).unwrap();
    }
    assert_eq!(back.params().unwrap(), plain.params().unwrap());
    assert_eq!(unkept.params().unwrap(), plain.params().unwrap());
}

#[test]
fn two_ranks_of_candle_nets_keep_the_same_weights() {
    use hippo_rl::collective::ThreadGroup;
    use hippo_rl::config::HippoConfig;
    use hippo_rl::envs::{PointReach, RewardType};
    use hippo_rl::trainer::Trainer;
    use std::sync::Arc;
    let cfg =
        HippoConfig { n_steps: 64, total_timesteps: 256, n_epochs: 2, eval_episodes: 0, ..HippoConfig::default() };
    let cfg = &cfg.check().unwrap();
    let weights: Vec<(Vec<f64>, Vec<f64>)> = std::thread::scope(|s| {
        let hs: Vec<_> = ThreadGroup::ranks(2)
            .into_iter()
            .map(|rank| {
                s.spawn(move || {
                    let mut rng = ChaCha8Rng::seed_from_u64(1);
                    let policy = CandleGaussianPolicy::new(6, 3, 3, &[16], &mut rng).unwrap();
                    let value = CandleValueNet::new(6, 3, &[16], &mut rng).unwrap();
                    let env = PointReach::new(RewardType::Sparse);
                    let t = Trainer::new(cfg.clone(), vec![env], None, policy, value).unwrap();
                    let mut t = t.with_collective(Arc::new(rank)).unwrap();
                    t.run(2, &mut ()).unwrap();
                    (t.policy().params().unwrap(), t.value_fn().params().unwrap())
                })
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert_eq!(weights[0], weights[1]);
}

#[test]
fn the_natural_gradient_step_sees_the_same_parameters_and_fisher_products() {
    use hippo_rl::natural::{FisherScratch, fisher_vector_product, normalized_weights};
    let (od, gd, ad, n) = (6, 3, 3, 9);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut reference = GaussianPolicy::new(od, gd, ad, &[16, 8], &mut rng).with_log_std_init(-0.5);
    let mut candle = CandleGaussianPolicy::from_reference(&reference).unwrap();
    assert!(candle.has_flat_params());
    let len = reference.gradient_len().unwrap();
    let (mut pr, mut pc) = (vec![0.0; len], vec![0.0; len]);
    reference.read_params(&mut pr).unwrap();
    candle.read_params(&mut pc).unwrap();
    close("flat params", &pc, &pr);
    let (obs, goals, actions) = batch(&mut rng, n, od, gd, ad);
    let inputs = Inputs::new(&obs, &goals, od, gd);
    let w = normalized_weights(&(0..n).map(|_| rng.random_range(0.5..1.5)).collect::<Vec<f64>>());
    let v: Vec<f64> = (0..len).map(|_| rng.random_range(-1.0..1.0)).collect();
    let (mut l, mut h) = (vec![0.0; n], vec![0.0; n]);
    let (mut fr, mut fc) = (vec![0.0; len], vec![0.0; len]);
    reference.forward_train(inputs, &actions, &mut l, &mut h).unwrap();
    fisher_vector_product(&mut reference, inputs, &actions, &w, &pr, &v, 1e-3, &mut FisherScratch::default(), &mut fr)
        .unwrap();
    candle.forward_train(inputs, &actions, &mut l, &mut h).unwrap();
    fisher_vector_product(&mut candle, inputs, &actions, &w, &pc, &v, 1e-3, &mut FisherScratch::default(), &mut fc)
        .unwrap();
    let scale = fr.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let worst = fr.iter().zip(&fc).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max) / scale;
    eprintln!("Fisher-vector products: worst difference {worst:.1e} of the largest entry");
    assert!(worst <= 1e-6, "Fisher-vector products differ by {worst:e} of the largest entry");
    // writing parameters moves the candle policy as it moves the reference
    let moved: Vec<f64> = pr.iter().zip(&v).map(|(p, x)| p + 0.01 * x).collect();
    reference.write_params(&moved).unwrap();
    candle.write_params(&moved).unwrap();
    let (mut lr_, mut lc, mut hr, mut hc) = (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    reference.log_prob(inputs, &actions, &mut lr_, &mut hr).unwrap();
    candle.log_prob(inputs, &actions, &mut lc, &mut hc).unwrap();
    close("log-probs after write_params", &lc, &lr_);
}
