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
