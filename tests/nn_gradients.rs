//! Finite-difference checks of the hand-written backward passes in `hippo_rl::nn`, and of the
//! gradient bookkeeping of the surrogate-gradient protocol (overwrite, apply, discard).

use faer::Mat;
use hippo_rl::nn::{GaussianPolicy, Mlp, ValueNet};
use hippo_rl::policy::{Inputs, Policy, ValueFn};
use rand::rngs::ChaCha8Rng;
use rand::{RngExt, SeedableRng};

/// Central-difference step.
const H: f64 = 1e-5;

fn uniform(rng: &mut ChaCha8Rng, n: usize, scale: f64) -> Vec<f64> {
    (0..n).map(|_| scale * (2.0 * rng.random::<f64>() - 1.0)).collect()
}

/// Central differences of `f` at `params`, one coordinate at a time.
fn fd_gradient(params: &[f64], mut f: impl FnMut(&[f64]) -> f64) -> Vec<f64> {
    let mut p = params.to_vec();
    (0..p.len())
        .map(|k| {
            let x = p[k];
            p[k] = x + H;
            let up = f(&p);
            p[k] = x - H;
            let down = f(&p);
            p[k] = x;
            (up - down) / (2.0 * H)
        })
        .collect()
}

/// Asserts `|a - b| <= 1e-6 * max(|a|, |b|) + 1e-9` for every coordinate, and that the gradient is
/// not trivially zero (a check of zeros against zeros would prove nothing).
#[track_caller]
fn assert_close(analytic: &[f64], numeric: &[f64], what: &str) {
    assert_eq!(analytic.len(), numeric.len());
    let mut worst = 0.0_f64;
    for (k, (a, n)) in analytic.iter().zip(numeric).enumerate() {
        let err = (a - n).abs();
        let tol = 1e-6 * a.abs().max(n.abs()) + 1e-9;
        assert!(err <= tol, "{what}: gradient {k} is {a}, finite differences give {n}");
        worst = worst.max(err / (a.abs().max(n.abs()) + 1e-12));
    }
    let nonzero = analytic.iter().filter(|g| g.abs() > 1e-6).count();
    assert!(nonzero * 2 > analytic.len(), "{what}: only {nonzero} of {} gradient entries are non-zero", analytic.len());
    eprintln!("{what}: {} parameters, worst relative error {worst:.2e}", analytic.len());
}

fn sq_norm(g: &[f64]) -> f64 {
    g.iter().map(|x| x * x).sum()
}

// ---------------------------------------------------------------------------------------------
// Mlp

#[test]
fn mlp_backward_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(100);
    let (n, din, dout) = (5, 4, 3);
    let mut net = Mlp::new(din, &[7, 6], dout, 1.0, &mut rng);
    // Random biases too, so that their gradients are exercised away from zero.
    let p: Vec<f64> = net.params().iter().zip(uniform(&mut rng, net.num_params(), 0.3)).map(|(w, u)| w + u).collect();
    net.set_params(&p);
    let x = Mat::<f64>::from_fn(n, din, |_, _| 2.0 * rng.random::<f64>() - 1.0);
    let dy = Mat::<f64>::from_fn(n, dout, |_, _| 2.0 * rng.random::<f64>() - 1.0);

    net.zero_grads();
    net.forward_train(x.as_ref());
    let mut dx = Mat::<f64>::zeros(n, din);
    net.backward_with_input_grad(dy.as_ref(), dx.as_mut());
    let analytic = net.grads().to_vec();

    let mut probe = net.clone();
    let surrogate = |probe: &mut Mlp, x: &Mat<f64>| {
        let y = probe.forward(x.as_ref());
        let mut s = 0.0;
        for i in 0..n {
            for j in 0..dout {
                s += dy[(i, j)] * y[(i, j)];
            }
        }
        s
    };
    let numeric = fd_gradient(&p, |q| {
        probe.set_params(q);
        surrogate(&mut probe, &x)
    });
    assert_close(&analytic, &numeric, "Mlp parameters");
    assert!((net.grad_sq_norm() - sq_norm(&analytic)).abs() <= 1e-12 * sq_norm(&analytic));

    // dL/dinput as well.
    probe.set_params(&p);
    let xs: Vec<f64> = (0..n * din).map(|k| x[(k / din, k % din)]).collect();
    let numeric_dx = fd_gradient(&xs, |xq| {
        let xm = Mat::<f64>::from_fn(n, din, |i, j| xq[i * din + j]);
        surrogate(&mut probe, &xm)
    });
    let analytic_dx: Vec<f64> = (0..n * din).map(|k| dx[(k / din, k % din)]).collect();
    assert_close(&analytic_dx, &numeric_dx, "Mlp input");
}

#[test]
fn mlp_backward_matches_finite_differences_without_hidden_layers_and_with_deep_ones() {
    for hidden in [&[][..], &[3, 4, 5][..]] {
        let mut rng = ChaCha8Rng::seed_from_u64(101);
        let (n, din, dout) = (4, 3, 2);
        let mut net = Mlp::new(din, hidden, dout, 1.3, &mut rng);
        let p: Vec<f64> =
            net.params().iter().zip(uniform(&mut rng, net.num_params(), 0.3)).map(|(w, u)| w + u).collect();
        net.set_params(&p);
        let x = Mat::<f64>::from_fn(n, din, |_, _| 2.0 * rng.random::<f64>() - 1.0);
        let dy = Mat::<f64>::from_fn(n, dout, |_, _| 2.0 * rng.random::<f64>() - 1.0);
        net.forward_train(x.as_ref());
        net.backward(dy.as_ref());
        let analytic = net.grads().to_vec();
        let mut probe = net.clone();
        let numeric = fd_gradient(&p, |q| {
            probe.set_params(q);
            let y = probe.forward(x.as_ref());
            (0..n).flat_map(|i| (0..dout).map(move |j| (i, j))).map(|(i, j)| dy[(i, j)] * y[(i, j)]).sum()
        });
        assert_close(&analytic, &numeric, &format!("Mlp {hidden:?}"));
    }
}

#[test]
fn mlp_gradient_is_right_after_the_batch_grows_and_shrinks() {
    // Buffers are reused between batch sizes: a smaller batch after a larger one must not see
    // stale rows.
    let mut rng = ChaCha8Rng::seed_from_u64(102);
    let mut net = Mlp::new(2, &[5], 1, 1.0, &mut rng);
    let big = Mat::<f64>::from_fn(9, 2, |_, _| 2.0 * rng.random::<f64>() - 1.0);
    let small = Mat::<f64>::from_fn(3, 2, |i, j| big[(i, j)]);
    let dbig = Mat::<f64>::from_fn(9, 1, |i, _| if i < 3 { 1.0 } else { 0.0 });
    let dsmall = Mat::<f64>::from_fn(3, 1, |_, _| 1.0);
    net.forward_train(big.as_ref());
    net.backward(dbig.as_ref());
    let g_big = net.grads().to_vec();
    net.zero_grads();
    net.forward_train(small.as_ref());
    net.backward(dsmall.as_ref());
    for (a, b) in g_big.iter().zip(net.grads()) {
        assert!((a - b).abs() < 1e-14);
    }
}

// ---------------------------------------------------------------------------------------------
// GaussianPolicy

/// A policy with a fixed batch of inputs and actions, for gradient checks of any `Policy`.
struct PolicyCase<P> {
    pi: P,
    obs: Vec<f64>,
    goals: Vec<f64>,
    actions: Vec<f64>,
    n: usize,
}

const OBS: usize = 3;
const GOAL: usize = 2;
const ACT: usize = 2;

impl PolicyCase<GaussianPolicy> {
    fn new(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = 6;
        let mut pi = GaussianPolicy::new(OBS, GOAL, ACT, &[6, 5], &mut rng);
        // Move away from the init (output gain 0.01, log-std 0) so every term matters.
        let p: Vec<f64> = pi.params().iter().zip(uniform(&mut rng, pi.num_params(), 0.4)).map(|(w, u)| w + u).collect();
        pi.set_params(&p);
        PolicyCase {
            pi,
            obs: uniform(&mut rng, n * OBS, 1.5),
            goals: uniform(&mut rng, n * GOAL, 1.5),
            actions: uniform(&mut rng, n * ACT, 1.0),
            n,
        }
    }
}

impl PolicyCase<GaussianPolicy> {
    /// Checks the gradient kept by the last `backward(c, e)` against central differences of the
    /// surrogate over every parameter, and returns it.
    fn kept_gradient_matches_finite_differences(&self, c: &[f64], e: &[f64], what: &str) -> Vec<f64> {
        let analytic = self.pi.grads();
        let p = self.pi.params();
        let mut probe = self.pi.clone();
        let numeric = fd_gradient(&p, |q| {
            probe.set_params(q);
            self.surrogate(&mut probe, c, e)
        });
        assert_close(&analytic, &numeric, what);
        analytic
    }
}

impl<P: Policy> PolicyCase<P> {
    fn inputs(&self) -> Inputs<'_> {
        Inputs::new(&self.obs, &self.goals, OBS, GOAL)
    }

    /// Runs forward_train and backward(c, e) and returns the norm from backward.
    fn backward(&mut self, c: &[f64], e: &[f64]) -> f64 {
        let (mut lp, mut h) = (vec![0.0; self.n], vec![0.0; self.n]);
        let inputs = Inputs::new(&self.obs, &self.goals, OBS, GOAL);
        self.pi.forward_train(inputs, &self.actions, &mut lp, &mut h).unwrap();
        self.pi.backward(c, e).unwrap()
    }

    /// `sum_i c_i * logp_i + e_i * H_i` under `pi` (a probe copy with perturbed parameters).
    fn surrogate(&self, pi: &mut P, c: &[f64], e: &[f64]) -> f64 {
        let (mut lp, mut h) = (vec![0.0; self.n], vec![0.0; self.n]);
        pi.log_prob(self.inputs(), &self.actions, &mut lp, &mut h).unwrap();
        (0..self.n).map(|i| c[i] * lp[i] + e[i] * h[i]).sum()
    }
}

#[test]
fn policy_backward_matches_finite_differences() {
    let mut case = PolicyCase::new(200);
    let mut rng = ChaCha8Rng::seed_from_u64(201);
    let c = uniform(&mut rng, case.n, 1.0);
    let e = uniform(&mut rng, case.n, 1.0);
    let norm = case.backward(&c, &e);
    let analytic = case.kept_gradient_matches_finite_differences(&c, &e, "GaussianPolicy");
    // The log-std part specifically (the last ACT entries).
    let k = case.pi.num_params() - ACT;
    assert!(analytic[k..].iter().all(|g| g.abs() > 1e-6));
    assert!((norm - sq_norm(&analytic)).abs() <= 1e-12 * norm, "backward returned {norm}");
}

#[test]
fn state_dependent_log_std_backward_matches_finite_differences_and_stops_at_the_bounds() {
    for (bounds, clamps) in [((-5.0, 2.0), false), ((-0.15, 0.15), true)] {
        let mut case = PolicyCase::new(220);
        case.pi = case.pi.clone().with_state_dependent_std();
        // Give the new log-std outputs weights, so that they vary with the state.
        let mut rng = ChaCha8Rng::seed_from_u64(221);
        let p: Vec<f64> =
            case.pi.params().iter().zip(uniform(&mut rng, case.pi.num_params(), 0.3)).map(|(w, u)| w + u).collect();
        case.pi.set_params(&p);
        case.pi.bound_log_std(bounds.0, bounds.1).unwrap();
        let c = uniform(&mut rng, case.n, 1.0);
        let e = uniform(&mut rng, case.n, 1.0);
        let norm = case.backward(&c, &e);
        let clamped = case.pi.bound_log_std(bounds.0, bounds.1).unwrap();
        assert_eq!(clamped > 0, clamps, "{clamped} outputs clamped within {bounds:?}");
        let analytic = case.kept_gradient_matches_finite_differences(&c, &e, "GaussianPolicy, state-dependent");
        assert!((norm - sq_norm(&analytic)).abs() <= 1e-12 * norm, "backward returned {norm}");
        // The log-std outputs' biases (the last ACT parameters) get a gradient unless every row clamps.
        let k = case.pi.num_params() - ACT;
        assert!(analytic[k..].iter().any(|g| g.abs() > 1e-6));
    }
}

#[test]
fn a_state_dependent_log_std_starts_as_the_policy_it_replaces() {
    let case = PolicyCase::new(222);
    let mut before = case.pi.clone();
    let mut after = case.pi.clone().with_state_dependent_std();
    assert!(after.state_dependent_std() && after.log_std().is_empty());
    assert_eq!(after.num_params(), before.num_params() + ACT * 5);
    let (mut lp0, mut h0, mut lp1, mut h1) =
        (vec![0.0; case.n], vec![0.0; case.n], vec![0.0; case.n], vec![0.0; case.n]);
    before.log_prob(case.inputs(), &case.actions, &mut lp0, &mut h0);
    after.log_prob(case.inputs(), &case.actions, &mut lp1, &mut h1);
    for i in 0..case.n {
        assert!((lp0[i] - lp1[i]).abs() < 1e-12 && (h0[i] - h1[i]).abs() < 1e-12);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    #[rustfmt::skip]
    let (mut a0, mut a1, mut l0, mut l1) = (vec![0.0; case.n * ACT], vec![0.0; case.n * ACT], vec![0.0; case.n], vec![0.0; case.n]);
    before.sample(case.inputs(), &mut ChaCha8Rng::seed_from_u64(0), &mut a0, &mut l0);
    after.sample(case.inputs(), &mut rng, &mut a1, &mut l1);
    assert!(a0.iter().zip(&a1).all(|(x, y)| (x - y).abs() < 1e-12));
    // The init builder sets the bias of the log-std outputs.
    let mut low = after.clone().with_log_std_init(-1.0);
    low.log_prob(case.inputs(), &case.actions, &mut lp1, &mut h1);
    let d = ACT as f64;
    assert!(h1.iter().all(|h| (h - (-d + 0.5 * d * (1.0 + (2.0 * std::f64::consts::PI).ln()))).abs() < 1e-12));
}

#[test]
fn log_std_push_is_minus_the_derivative_along_a_common_log_std_shift() {
    let case = PolicyCase::new(210);
    let mut rng = ChaCha8Rng::seed_from_u64(211);
    let c = uniform(&mut rng, case.n, 1.0);
    let zero = vec![0.0; case.n];
    let mut probe = case.pi.clone();
    let (mut lp, mut h) = (vec![0.0; case.n], vec![0.0; case.n]);
    probe.log_prob(case.inputs(), &case.actions, &mut lp, &mut h);
    let push = hippo_rl::ppo::log_std_push(&c, &lp, &h);
    // L(s) = sum_i c_i logp_i with every log-std shifted by s; push = -dL/ds at 0
    let base = case.pi.log_std().to_vec();
    let mut at = |s: f64| {
        probe.set_log_std(&base.iter().map(|l| l + s).collect::<Vec<_>>());
        case.surrogate(&mut probe, &c, &zero)
    };
    let eps = 1e-6;
    let numeric = -(at(eps) - at(-eps)) / (2.0 * eps);
    assert!(push.abs() > 1e-3, "a push to measure: {push}");
    assert!((push - numeric).abs() <= 1e-6 * (1.0 + numeric.abs()), "push {push} against {numeric}");
}

#[test]
fn policy_entropy_gradient_reaches_only_log_std() {
    let mut case = PolicyCase::new(202);
    let zeros = vec![0.0; case.n];
    let e = vec![0.25; case.n];
    let norm = case.backward(&zeros, &e);
    let g = case.pi.grads();
    let k = case.pi.num_params() - ACT;
    assert!(g[..k].iter().all(|&x| x == 0.0));
    // dH/dlog_std_j = 1 for every row.
    for &x in &g[k..] {
        assert!((x - 0.25 * case.n as f64).abs() < 1e-12);
    }
    assert!((norm - ACT as f64 * (0.25 * case.n as f64).powi(2)).abs() < 1e-12);
}

#[test]
fn policy_backward_overwrites_instead_of_accumulating() {
    let mut case = PolicyCase::new(203);
    let mut rng = ChaCha8Rng::seed_from_u64(204);
    let (c1, e1) = (uniform(&mut rng, case.n, 1.0), uniform(&mut rng, case.n, 1.0));
    let (c2, e2) = (uniform(&mut rng, case.n, 1.0), uniform(&mut rng, case.n, 1.0));
    let mut fresh = PolicyCase::new(203);
    fresh.backward(&c2, &e2);
    let only_second = fresh.pi.grads();

    case.backward(&c1, &e1);
    case.backward(&c2, &e2);
    assert_eq!(case.pi.grads(), only_second);
    // Twice the same: not doubled.
    case.backward(&c2, &e2);
    assert_eq!(case.pi.grads(), only_second);
}

#[test]
fn policy_apply_with_scale_zero_leaves_weights_and_clears_the_gradient() {
    let mut case = PolicyCase::new(205);
    let mut rng = ChaCha8Rng::seed_from_u64(206);
    let (c, e) = (uniform(&mut rng, case.n, 1.0), uniform(&mut rng, case.n, 1.0));
    let before = case.pi.params();
    assert!(case.backward(&c, &e) > 0.0);
    // On Adam's first step a zero gradient (scale 0) moves nothing.
    case.pi.apply_gradients(0.0, 1e-3);
    assert_eq!(case.pi.params(), before);
    assert_eq!(case.pi.adam().steps(), 1);
    assert!(case.pi.grads().iter().all(|&g| g == 0.0));
    // Apply with nothing kept is a no-op (no step, no move).
    case.pi.apply_gradients(1.0, 1e-3);
    assert_eq!(case.pi.params(), before);
    assert_eq!(case.pi.adam().steps(), 1);
}

#[test]
fn policy_apply_steps_against_the_gradient() {
    let mut case = PolicyCase::new(207);
    let mut rng = ChaCha8Rng::seed_from_u64(208);
    let (c, e) = (uniform(&mut rng, case.n, 1.0), uniform(&mut rng, case.n, 1.0));
    let before = case.pi.params();
    case.backward(&c, &e);
    let g = case.pi.grads();
    let lr = 1e-3;
    case.pi.apply_gradients(0.5, lr);
    let after = case.pi.params();
    for k in 0..g.len() {
        let step = after[k] - before[k];
        let sg = 0.5 * g[k].abs();
        if sg > 1e-7 {
            // Adam's first step: -lr * sg / (sg + eps) * sign(g), i.e. about -lr * sign(g) whatever
            // the scale.
            let expect = -lr * sg / (sg + 1e-5) * g[k].signum();
            assert!((step - expect).abs() < 1e-9 * lr, "param {k}: step {step}, expected {expect}");
        }
    }
    assert!(case.pi.grads().iter().all(|&g| g == 0.0));
}

#[test]
fn policy_discard_keeps_weights_and_the_next_backward_starts_from_zero() {
    let mut rng = ChaCha8Rng::seed_from_u64(209);
    let n = PolicyCase::new(210).n;
    let (c1, e1) = (uniform(&mut rng, n, 1.0), uniform(&mut rng, n, 1.0));
    let (c2, e2) = (uniform(&mut rng, n, 1.0), uniform(&mut rng, n, 1.0));

    let mut case = PolicyCase::new(210);
    let before = case.pi.params();
    case.backward(&c1, &e1);
    case.pi.discard_gradients();
    assert_eq!(case.pi.params(), before);
    assert!(case.pi.grads().iter().all(|&g| g == 0.0));
    assert_eq!(case.pi.adam().steps(), 0);
    case.pi.apply_gradients(1.0, 1e-3);
    assert_eq!(case.pi.params(), before, "apply after discard must not move the weights");
    case.backward(&c2, &e2);
    case.pi.apply_gradients(1.0, 1e-3);

    let mut reference = PolicyCase::new(210);
    reference.backward(&c2, &e2);
    reference.pi.apply_gradients(1.0, 1e-3);
    assert_eq!(case.pi.params(), reference.pi.params());
}

// ---------------------------------------------------------------------------------------------
// ValueNet

struct ValueCase {
    v: ValueNet,
    obs: Vec<f64>,
    goals: Vec<f64>,
    n: usize,
}

impl ValueCase {
    fn new(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = 7;
        let mut v = ValueNet::new(OBS, GOAL, &[6, 5], &mut rng);
        let p: Vec<f64> = v.params().iter().zip(uniform(&mut rng, v.num_params(), 0.3)).map(|(w, u)| w + u).collect();
        v.set_params(&p);
        ValueCase { v, obs: uniform(&mut rng, n * OBS, 1.5), goals: uniform(&mut rng, n * GOAL, 1.5), n }
    }

    fn backward(&mut self, d: &[f64]) -> f64 {
        let mut out = vec![0.0; self.n];
        self.v.forward_train(Inputs::new(&self.obs, &self.goals, OBS, GOAL), &mut out);
        self.v.backward(d).unwrap()
    }
}

#[test]
fn value_backward_matches_finite_differences() {
    let mut case = ValueCase::new(300);
    let mut rng = ChaCha8Rng::seed_from_u64(301);
    let d = uniform(&mut rng, case.n, 1.0);
    let norm = case.backward(&d);
    let analytic = case.v.grads().to_vec();
    let mut probe = case.v.clone();
    let (obs, goals, n) = (case.obs.clone(), case.goals.clone(), case.n);
    let numeric = fd_gradient(case.v.params(), |q| {
        probe.set_params(q);
        let mut out = vec![0.0; n];
        probe.value(Inputs::new(&obs, &goals, OBS, GOAL), &mut out);
        out.iter().zip(&d).map(|(v, d)| v * d).sum()
    });
    assert_close(&analytic, &numeric, "ValueNet");
    assert!((norm - sq_norm(&analytic)).abs() <= 1e-12 * norm, "backward returned {norm}");
}

#[test]
fn value_backward_overwrites_apply_and_discard_behave() {
    let mut rng = ChaCha8Rng::seed_from_u64(302);
    let n = ValueCase::new(303).n;
    let (d1, d2) = (uniform(&mut rng, n, 1.0), uniform(&mut rng, n, 1.0));

    let mut fresh = ValueCase::new(303);
    fresh.backward(&d2);
    let only_second = fresh.v.grads().to_vec();

    let mut case = ValueCase::new(303);
    let before = case.v.params().to_vec();
    case.backward(&d1);
    case.backward(&d2);
    assert_eq!(case.v.grads(), &only_second[..]);

    case.v.discard_gradients();
    assert_eq!(case.v.params(), &before[..]);
    assert!(case.v.grads().iter().all(|&g| g == 0.0));

    case.backward(&d1);
    case.v.apply_gradients(0.0, 1e-3);
    assert_eq!(case.v.params(), &before[..]);
    assert!(case.v.grads().iter().all(|&g| g == 0.0));

    // A real step goes against the gradient.
    let g = {
        case.backward(&d2);
        case.v.grads().to_vec()
    };
    let pre = case.v.params().to_vec();
    case.v.apply_gradients(1.0, 1e-3);
    let moved =
        case.v.params().iter().zip(&pre).zip(&g).filter(|((a, b), g)| g.abs() > 1e-3 && (*a - *b) * **g >= 0.0).count();
    assert_eq!(moved, 0, "some parameters moved along their gradient");
    assert!(case.v.params().iter().zip(&pre).any(|(a, b)| a != b));
}

// ---------------------------------------------------------------------------------------------
// CategoricalPolicy

use hippo_rl::config::{Algo, HippoConfig};
use hippo_rl::env::{ActionSpace, EnvSpec, EpisodeStatus, GoalEnv, GoalObs, Step};
use hippo_rl::nn::CategoricalPolicy;
use hippo_rl::trainer::Trainer;

const CAT_ACTIONS: usize = 4;

impl PolicyCase<CategoricalPolicy> {
    fn categorical(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = 8;
        let mut pi = CategoricalPolicy::new(OBS, GOAL, CAT_ACTIONS, &[6, 5], &mut rng);
        // Move away from the near-uniform init (output gain 0.01) so every term matters.
        let p: Vec<f64> = pi.params().iter().zip(uniform(&mut rng, pi.num_params(), 0.5)).map(|(w, u)| w + u).collect();
        pi.set_params(&p);
        // Every action appears (two rows each), in a shuffled order.
        let actions = [2.0, 0.0, 3.0, 1.0, 1.0, 3.0, 0.0, 2.0].to_vec();
        PolicyCase { pi, obs: uniform(&mut rng, n * OBS, 1.5), goals: uniform(&mut rng, n * GOAL, 1.5), actions, n }
    }
}

#[test]
fn categorical_backward_matches_finite_differences() {
    let mut case = PolicyCase::categorical(400);
    let mut rng = ChaCha8Rng::seed_from_u64(401);
    let c = uniform(&mut rng, case.n, 1.0);
    let e = uniform(&mut rng, case.n, 1.0);
    let norm = case.backward(&c, &e);
    let analytic = case.pi.grads().to_vec();
    let p = case.pi.params().to_vec();
    let mut probe = case.pi.clone();
    let numeric = fd_gradient(&p, |q| {
        probe.set_params(q);
        case.surrogate(&mut probe, &c, &e)
    });
    assert_close(&analytic, &numeric, "CategoricalPolicy");
    assert!((norm - sq_norm(&analytic)).abs() <= 1e-12 * norm, "backward returned {norm}");
}

#[test]
fn categorical_logp_and_entropy_terms_match_finite_differences_separately() {
    let mut rng = ChaCha8Rng::seed_from_u64(402);
    let n = PolicyCase::categorical(403).n;
    let zeros = vec![0.0; n];
    let w = uniform(&mut rng, n, 1.0);
    for (c, e, what) in [(&w, &zeros, "CategoricalPolicy logp only"), (&zeros, &w, "CategoricalPolicy entropy only")] {
        let mut case = PolicyCase::categorical(403);
        let norm = case.backward(c, e);
        let analytic = case.pi.grads().to_vec();
        let p = case.pi.params().to_vec();
        let mut probe = case.pi.clone();
        let numeric = fd_gradient(&p, |q| {
            probe.set_params(q);
            case.surrogate(&mut probe, c, e)
        });
        assert_close(&analytic, &numeric, what);
        assert!((norm - sq_norm(&analytic)).abs() <= 1e-12 * norm, "{what}: backward returned {norm}");
    }
}

#[test]
fn categorical_backward_overwrites_apply_and_discard_behave() {
    let mut rng = ChaCha8Rng::seed_from_u64(404);
    let n = PolicyCase::categorical(405).n;
    let (c1, e1) = (uniform(&mut rng, n, 1.0), uniform(&mut rng, n, 1.0));
    let (c2, e2) = (uniform(&mut rng, n, 1.0), uniform(&mut rng, n, 1.0));

    let mut fresh = PolicyCase::categorical(405);
    fresh.backward(&c2, &e2);
    let only_second = fresh.pi.grads().to_vec();

    let mut case = PolicyCase::categorical(405);
    let before = case.pi.params().to_vec();
    case.backward(&c1, &e1);
    case.backward(&c2, &e2);
    assert_eq!(case.pi.grads(), &only_second[..]);
    case.backward(&c2, &e2);
    assert_eq!(case.pi.grads(), &only_second[..], "the same backward twice must not double");

    case.pi.discard_gradients();
    assert_eq!(case.pi.params(), &before[..]);
    assert!(case.pi.grads().iter().all(|&g| g == 0.0));
    case.pi.apply_gradients(1.0, 1e-3);
    assert_eq!(case.pi.params(), &before[..], "apply after discard must not move the weights");
    assert_eq!(case.pi.adam().steps(), 0);

    // On Adam's first step a zero gradient (scale 0) moves nothing, and the gradient is cleared.
    case.backward(&c1, &e1);
    case.pi.apply_gradients(0.0, 1e-3);
    assert_eq!(case.pi.params(), &before[..]);
    assert_eq!(case.pi.adam().steps(), 1);
    assert!(case.pi.grads().iter().all(|&g| g == 0.0));

    // A real step goes against the gradient.
    case.backward(&c2, &e2);
    let g = case.pi.grads().to_vec();
    let pre = case.pi.params().to_vec();
    case.pi.apply_gradients(1.0, 1e-3);
    let along = case
        .pi
        .params()
        .iter()
        .zip(&pre)
        .zip(&g)
        .filter(|((a, b), g)| g.abs() > 1e-3 && (*a - *b) * **g >= 0.0)
        .count();
    assert_eq!(along, 0, "some parameters moved along their gradient");
    assert!(case.pi.params().iter().zip(&pre).any(|(a, b)| a != b));
}

/// A 1-d chain of positions `0..=10`; actions left / stay / right (indices 0, 1, 2); the goal is a
/// random position; sparse reward 0 on the goal and -1 elsewhere; 20-step episodes, truncated.
#[derive(Clone)]
struct Chain {
    spec: EnvSpec,
    pos: i64,
    goal: i64,
    t: usize,
}

const CHAIN_MAX: i64 = 10;

impl Chain {
    fn new() -> Self {
        let spec = EnvSpec::new(1, 1, ActionSpace::Discrete { n: 3 }, 20);
        Chain { spec, pos: 0, goal: 0, t: 0 }
    }

    fn obs(&self) -> GoalObs {
        GoalObs {
            observation: vec![self.pos as f64],
            achieved_goal: vec![self.pos as f64],
            desired_goal: vec![self.goal as f64],
        }
    }
}

impl GoalEnv for Chain {
    type Error = std::convert::Infallible;

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, rng: &mut dyn rand::Rng) -> Result<GoalObs, Self::Error> {
        self.pos = rng.random_range(0..=CHAIN_MAX);
        self.goal = rng.random_range(0..=CHAIN_MAX);
        self.t = 0;
        Ok(self.obs())
    }

    fn step(&mut self, action: &[f64]) -> Result<Step, Self::Error> {
        let delta = (action[0] as i64).clamp(0, 2) - 1;
        self.pos = (self.pos + delta).clamp(0, CHAIN_MAX);
        self.t += 1;
        let obs = self.obs();
        let reward = self.reward(&obs.achieved_goal, &obs.desired_goal);
        let status =
            if self.t >= self.spec.max_episode_steps { EpisodeStatus::Truncated } else { EpisodeStatus::Running };
        Ok(Step { obs, reward, status })
    }

    fn reward(&self, achieved: &[f64], desired: &[f64]) -> f64 {
        if self.is_success(achieved, desired) { 0.0 } else { -1.0 }
    }

    fn is_success(&self, achieved: &[f64], desired: &[f64]) -> bool {
        (achieved[0] - desired[0]).abs() < 0.5
    }
}

/// Success rate of uniformly random actions on [`Chain`] (about 0.1).
fn chain_random_success(episodes: usize) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(500);
    let mut env = Chain::new();
    let mut successes = 0;
    for _ in 0..episodes {
        let mut obs = env.reset(&mut rng).unwrap();
        for _ in 0..env.spec().max_episode_steps {
            obs = env.step(&[rng.random_range(0..3usize) as f64]).unwrap().obs;
        }
        successes += env.is_success(&obs.achieved_goal, &obs.desired_goal) as usize;
    }
    successes as f64 / episodes as f64
}

#[test]
fn the_trainer_trains_a_categorical_policy_with_hindsight() {
    let iterations = 60;
    let cfg = HippoConfig {
        algo: Algo::Hippo,
        seed: 1,
        n_steps: 256,
        total_timesteps: 256 * iterations as u64,
        eval_episodes: 20,
        ..HippoConfig::default()
    }
    .check()
    .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let policy = CategoricalPolicy::new(1, 1, 3, &[32, 32], &mut rng);
    let value = ValueNet::new(1, 1, &[32, 32], &mut rng);
    let env = Chain::new();
    let mut t = Trainer::new(cfg, vec![env.clone()], Some(env), policy, value).unwrap();
    let start = std::time::Instant::now();
    let stats = t.run(iterations, &mut ()).unwrap();
    let elapsed = start.elapsed();
    for s in &stats {
        assert!(s.policy_loss.is_finite() && s.value_loss.is_finite() && s.approx_kl.is_finite(), "{s:?}");
        assert!(s.entropy.is_finite() && s.entropy > 0.0 && s.entropy <= 3f64.ln() + 1e-12, "{s:?}");
        assert!(s.samples_relabelled > 0, "no relabelled samples: {s:?}");
        assert_eq!(s.guards.skipped_updates, 0);
    }
    // Deterministic eval over the last five iterations (20 episodes each), against random actions.
    let last: f64 = stats.iter().rev().take(5).map(|s| s.eval_success_rate.unwrap()).sum::<f64>() / 5.0;
    let random = chain_random_success(2000);
    eprintln!("{iterations} iterations in {elapsed:.2?}: final eval success {last:.2}, random actions {random:.2}");
    assert!(random < 0.2, "random actions succeed {random}");
    assert!(last >= 0.8, "final eval success {last} (random actions: {random})");
    assert!(stats[stats.len() - 1].mean_return > stats[0].mean_return);
}
