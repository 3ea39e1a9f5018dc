//! Data-parallel training over in-process ranks ([`ThreadGroup`]): a group of one is the lone
//! trainer bit for bit, every rank keeps the same weights, runs repeat exactly, and the averaged
//! gradient is the gradient of the union of the ranks' samples.

use hippo_rl::collective::{Collective, Local, ThreadGroup};
use hippo_rl::config::{HippoConfig, Minibatch};
use hippo_rl::envs::{PointReach, RewardType};
use hippo_rl::error::TrainError;
use hippo_rl::nn::{CategoricalPolicy, GaussianPolicy, ValueNet};
use hippo_rl::policy::{Inputs, Policy, ValueFn};
use hippo_rl::relabel::GoalStrategy;
use hippo_rl::stats::IterationStats;
use hippo_rl::trainer::Trainer;
use rand::{Rng, SeedableRng};
use serde_json::Value;
use std::convert::Infallible;
use std::sync::Arc;

mod support;
use support::data_parallel::{Recording, hippo, models, ppo};

/// The weights of both models and the normaliser, as bits.
#[derive(Debug, Clone, PartialEq)]
struct Snapshot {
    policy: Vec<u64>,
    value: Vec<u64>,
    norm: String,
}

fn snapshot<P: Policy + Send, V: ValueFn + Send>(
    t: &Trainer<PointReach, P, V>,
    params: impl Fn(&P, &V) -> (Vec<f64>, Vec<f64>),
) -> Snapshot {
    let (p, v) = params(t.policy(), t.value_fn());
    let bits = |x: Vec<f64>| x.into_iter().map(f64::to_bits).collect();
    Snapshot { policy: bits(p), value: bits(v), norm: serde_json::to_string(t.input_norm()).unwrap() }
}

fn reference_params(p: &GaussianPolicy, v: &ValueNet) -> (Vec<f64>, Vec<f64>) {
    (p.params(), v.params().to_vec())
}

/// The stats as JSON without their wall-clock and memory fields.
fn without_timings(stats: &[IterationStats]) -> Value {
    let mut v = serde_json::to_value(stats).unwrap();
    for row in v.as_array_mut().unwrap() {
        row.as_object_mut().unwrap().retain(|k, _| !k.ends_with("_s") && !k.ends_with("_mib"));
    }
    v
}

type Run = (Vec<IterationStats>, Vec<Snapshot>);

fn iterate(mut t: Trainer<PointReach, GaussianPolicy, ValueNet>, iterations: usize) -> Run {
    let (mut stats, mut snaps) = (Vec::new(), Vec::new());
    for _ in 0..iterations {
        stats.push(t.train_iteration().unwrap());
        snaps.push(snapshot(&t, reference_params));
    }
    (stats, snaps)
}

fn trainer(cfg: &HippoConfig, n_envs: usize) -> Trainer<PointReach, GaussianPolicy, ValueNet> {
    let (p, v) = models(cfg.seed);
    let env = PointReach::new(RewardType::Sparse);
    Trainer::new(cfg.clone().check().unwrap(), vec![env; n_envs], None, p, v).unwrap()
}

fn lone(cfg: &HippoConfig, n_envs: usize, iterations: usize) -> Run {
    iterate(trainer(cfg, n_envs), iterations)
}

/// One rank per entry of `envs` (its number of envs), each on its own thread.
fn job(cfg: &HippoConfig, envs: &[usize], iterations: usize) -> Vec<Run> {
    std::thread::scope(|s| {
        let ranks = ThreadGroup::ranks(envs.len()).into_iter().zip(envs);
        let handles: Vec<_> = ranks
            .map(|(rank, &n)| {
                s.spawn(move || {
                    let t = trainer(cfg, n).with_collective(Arc::new(rank)).unwrap();
                    iterate(t, iterations)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    })
}

/// The stats every rank must agree on: the update's, job-wide.
fn job_wide(s: &IterationStats) -> [u64; 10] {
    [
        s.policy_loss.to_bits(),
        s.value_loss.to_bits(),
        s.entropy.to_bits(),
        s.approx_kl.to_bits(),
        s.clip_fraction.to_bits(),
        s.learning_rate.to_bits(),
        s.epochs as u64,
        s.guards.skipped_updates as u64,
        s.guards.kl_early_stop as u64,
        s.timesteps,
    ]
}

#[test]
fn a_group_of_one_is_the_lone_trainer_bit_for_bit() {
    for cfg in [hippo(), ppo()] {
        let (stats, snaps) = lone(&cfg, 2, 3);
        let mut grouped = job(&cfg, &[2], 3);
        let (g_stats, g_snaps) = grouped.pop().unwrap();
        assert_eq!(without_timings(&g_stats), without_timings(&stats), "{:?}", cfg.algo);
        assert_eq!(g_snaps, snaps);
        let t = trainer(&cfg, 2).with_collective(Arc::new(Local)).unwrap();
        let (l_stats, l_snaps) = iterate(t, 3);
        assert_eq!(without_timings(&l_stats), without_timings(&stats));
        assert_eq!(l_snaps, snaps);
    }
}

#[test]
fn every_rank_holds_the_same_weights_after_every_iteration() {
    // three ranks too: a sum of two is the same in either order, one of three is not
    for (cfg, envs) in [(hippo(), &[2, 1][..]), (ppo(), &[1, 1]), (hippo(), &[1, 2, 1])] {
        let runs = job(&cfg, envs, 3);
        let r0 = &runs[0];
        for r in &runs[1..] {
            for it in 0..3 {
                assert_eq!(r0.1[it], r.1[it], "iteration {} of {:?} on {envs:?}", it + 1, cfg.algo);
                assert_eq!(job_wide(&r0.0[it]), job_wide(&r.0[it]), "iteration {}", it + 1);
            }
        }
        // the other ranks' samples count: the job is not rank 0 alone
        assert_ne!(r0.1[0], lone(&cfg, envs[0], 1).1[0]);
    }
}

/// The job-wide figures of an iteration.
fn job_figures(s: &IterationStats) -> [f64; 6] {
    [s.policy_loss, s.value_loss, s.entropy, s.approx_kl, s.clip_fraction, s.learning_rate]
}

/// The job's counts of an iteration: samples (original, relabelled), epochs, KL stops.
fn job_counts(stats: &[&IterationStats]) -> [usize; 4] {
    let sum = |f: fn(&IterationStats) -> usize| stats.iter().map(|s| f(s)).sum();
    [sum(|s| s.samples_original), sum(|s| s.samples_relabelled), stats[0].epochs, stats[0].guards.kl_early_stop]
}

#[test]
fn a_job_learns_what_one_trainer_with_all_its_actors_learns() {
    // the same samples, relabelled with the same draws, in the same minibatches: to rounding
    // goals drawn at random (the defaults' `Segment` goals draw nothing)
    let mut future = hippo();
    future.hindsight.strategy = GoalStrategy::Future { k: 2 };
    let mut replayed = future.clone();
    replayed.hindsight.replay_iterations = 1;
    for (cfg, envs) in [(future, &[1, 1][..]), (replayed, &[2, 1]), (hippo(), &[1, 2]), (ppo(), &[1, 2])] {
        let lone_run = lone(&cfg, envs.iter().sum(), 3);
        let runs = job(&cfg, envs, 3);
        let params =
            |t: &Snapshot| -> Vec<f64> { t.policy.iter().chain(&t.value).map(|&b| f64::from_bits(b)).collect() };
        for it in 0..3 {
            let what = format!("iteration {} of {:?} on {envs:?}", it + 1, cfg.algo);
            let ranks: Vec<&IterationStats> = runs.iter().map(|r| &r.0[it]).collect();
            assert_eq!(job_counts(&ranks), job_counts(&[&lone_run.0[it]]), "{what}: counts");
            for (k, (a, b)) in job_figures(ranks[0]).iter().zip(job_figures(&lone_run.0[it])).enumerate() {
                assert_close(&[*a], &[b], &format!("{what}: figure {k}"));
            }
            assert_close(&params(&runs[0].1[it]), &params(&lone_run.1[it]), &format!("{what}: weights"));
        }
        if cfg.algo == hippo().algo {
            assert!(lone_run.0.iter().all(|s| s.samples_relabelled > 0), "the test relabels");
        }
    }
}

#[test]
fn two_runs_of_a_job_are_identical() {
    let cfg = hippo();
    let (a, b) = (job(&cfg, &[2, 1], 2), job(&cfg, &[2, 1], 2));
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(without_timings(&x.0), without_timings(&y.0));
        assert_eq!(x.1, y.1);
    }
}

type Recorded = (Vec<Vec<f64>>, Vec<Vec<f64>>, IterationStats, String);

/// One iteration of a trainer with `n_envs` envs, as rank `rank` of a group when given; returns
/// the policy's and the critic's gradients of each step, the stats and the normaliser.
fn recorded(cfg: &HippoConfig, n_envs: usize, rank: Option<ThreadGroup>) -> Recorded {
    let (p, v) = models(cfg.seed);
    let (p, v) = (Recording::new(p), Recording::new(v));
    let (ps, vs) = (Arc::clone(&p.seen), Arc::clone(&v.seen));
    let env = PointReach::new(RewardType::Sparse);
    let mut t = Trainer::new(cfg.clone().check().unwrap(), vec![env; n_envs], None, p, v).unwrap();
    if let Some(rank) = rank {
        t = t.with_collective(Arc::new(rank)).unwrap();
    }
    let st = t.train_iteration().unwrap();
    let norm = serde_json::to_string(t.input_norm()).unwrap();
    let (ps, vs) = (ps.lock().unwrap().clone(), vs.lock().unwrap().clone());
    (ps, vs, st, norm)
}

fn assert_close(a: &[f64], b: &[f64], what: &str) {
    assert_eq!(a.len(), b.len());
    let diff = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt();
    let size = b.iter().map(|y| y * y).sum::<f64>().sqrt();
    assert!(diff <= 1e-9 * size, "{what}: |a - b| = {diff:e}, |b| = {size:e}");
}

#[test]
fn the_averaged_gradient_is_the_gradient_of_the_union_of_the_ranks_samples() {
    // one minibatch of everything: rank 0 has 2 envs, rank 1 one, and together they collect what
    // a lone trainer with 3 envs does; the averaged gradient must be that trainer's, whose loss
    // (advantages normalised over all 3 envs' samples) is over the union
    let cfg = HippoConfig { n_epochs: 1, minibatch: Minibatch::Count(1), ..ppo() };
    let union = recorded(&cfg, 3, None);
    let cfg = &cfg;
    let ranks: Vec<Recorded> = std::thread::scope(|s| {
        let hs: Vec<_> = ThreadGroup::ranks(2)
            .into_iter()
            .zip([2, 1])
            .map(|(r, n)| s.spawn(move || recorded(cfg, n, Some(r))))
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert_eq!(union.0.len(), 1);
    for r in &ranks {
        assert_eq!((r.0.len(), r.1.len()), (1, 1));
        assert_close(&r.0[0], &union.0[0], "policy gradient");
        assert_close(&r.1[0], &union.1[0], "critic gradient");
        assert_eq!(r.3, union.3, "the normaliser merges the ranks' batches as one trainer does its envs'");
        // at theta_old the policy loss is minus the mean normalised advantage: 0 up to rounding
        assert!((r.2.policy_loss - union.2.policy_loss).abs() < 1e-12);
        let figures = |s: &IterationStats| [s.value_loss, s.approx_kl, s.entropy, s.clip_fraction];
        assert_close(&figures(&r.2), &figures(&union.2), "value loss, kl, entropy, clip fraction");
    }
    assert_eq!(ranks[0].0, ranks[1].0);
    assert_eq!(ranks[0].1, ranks[1].1);
}

#[test]
fn a_non_finite_minibatch_on_one_rank_is_skipped_by_every_rank() {
    let cfg = HippoConfig { n_epochs: 2, minibatch: Minibatch::Count(4), ..ppo() };
    let cfg = &cfg;
    let runs: Vec<_> = std::thread::scope(|s| {
        let hs: Vec<_> = ThreadGroup::ranks(2)
            .into_iter()
            .map(|rank| {
                s.spawn(move || {
                    let (p, v) = models(cfg.seed);
                    let mut p = Recording::new(p);
                    // rank 1's third minibatch reports a NaN gradient norm
                    p.nan_at = (rank.rank() == 1).then_some(2);
                    let seen = Arc::clone(&p.seen);
                    let env = PointReach::new(RewardType::Sparse);
                    let t = Trainer::new(cfg.clone().check().unwrap(), vec![env], None, p, v).unwrap();
                    let mut t = t.with_collective(Arc::new(rank)).unwrap();
                    let st = t.train_iteration().unwrap();
                    let steps = seen.lock().unwrap().len();
                    (st.guards.skipped_updates, steps, t.policy().inner.params(), t.value_fn().params().to_vec())
                })
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert_eq!((runs[0].0, runs[0].1), (1, 7), "rank 0 skips the minibatch too, and steps on the other 7");
    assert_eq!((runs[1].0, runs[1].1), (1, 7));
    assert_eq!(runs[0].2, runs[1].2);
    assert_eq!(runs[0].3, runs[1].3);
}

/// A policy without the flat-gradient methods.
#[derive(Debug, Clone)]
struct Opaque(GaussianPolicy);

impl Policy for Opaque {
    type Error = Infallible;
    fn action_dim(&self) -> usize {
        self.0.action_dim()
    }
    fn sample(&mut self, i: Inputs<'_>, r: &mut dyn Rng, a: &mut [f64], l: &mut [f64]) -> Result<(), Infallible> {
        self.0.sample(i, r, a, l)
    }
    fn mode(&mut self, i: Inputs<'_>, a: &mut [f64]) -> Result<(), Infallible> {
        self.0.mode(i, a)
    }
    fn log_prob(&mut self, i: Inputs<'_>, a: &[f64], l: &mut [f64], h: &mut [f64]) -> Result<(), Infallible> {
        self.0.log_prob(i, a, l, h)
    }
    fn forward_train(&mut self, i: Inputs<'_>, a: &[f64], l: &mut [f64], h: &mut [f64]) -> Result<(), Infallible> {
        self.0.forward_train(i, a, l, h)
    }
    fn backward(&mut self, dl: &[f64], dh: &[f64]) -> Result<f64, Infallible> {
        self.0.backward(dl, dh)
    }
    fn apply_gradients(&mut self, scale: f64, lr: f64) -> Result<(), Infallible> {
        self.0.apply_gradients(scale, lr)
    }
}

#[test]
fn a_model_without_the_flat_gradient_is_refused_by_a_group_of_two() {
    let cfg = ppo().check().unwrap();
    let (p, v) = models(0);
    let env = PointReach::new(RewardType::Sparse);
    let t = Trainer::new(cfg.clone(), vec![env.clone()], None, Opaque(p.clone()), v.clone()).unwrap();
    let rank = ThreadGroup::ranks(2).remove(0);
    match t.with_collective(Arc::new(rank)) {
        Err(TrainError::Setup(msg)) => {
            assert!(msg.contains("gradient_len") && msg.contains("write_gradient"), "{msg}")
        }
        other => panic!("expected a setup error, got {:?}", other.map(|_| ())),
    }
    // alone, nothing is exchanged: accepted
    let t = Trainer::new(cfg, vec![env], None, Opaque(p), v).unwrap();
    assert!(t.with_collective(Arc::new(Local)).is_ok());
}

/// Checks a model's flat gradient: reading it and writing it back, or writing it twice over and
/// stepping with scale 1/2, or writing it without a backward, all step as the kept gradient does.
fn check_flat_gradient<M: Clone>(
    model: M,
    backward: impl Fn(&mut M),
    len: impl Fn(&M) -> usize,
    read: impl Fn(&M, &mut [f64]),
    write: impl Fn(&mut M, &[f64]),
    apply: impl Fn(&mut M, f64),
    params: impl Fn(&M) -> Vec<u64>,
) {
    let mut plain = model.clone();
    backward(&mut plain);
    let mut g = vec![0.0; len(&plain)];
    read(&plain, &mut g);
    assert!(g.iter().any(|&x| x != 0.0));
    let (mut back, mut doubled, mut fresh) = (model.clone(), model.clone(), model);
    backward(&mut back);
    write(&mut back, &g);
    backward(&mut doubled);
    write(&mut doubled, &g.iter().map(|x| 2.0 * x).collect::<Vec<_>>());
    write(&mut fresh, &g);
    apply(&mut plain, 1.0);
    apply(&mut back, 1.0);
    apply(&mut doubled, 0.5);
    apply(&mut fresh, 1.0);
    for (m, what) in [(&back, "written back"), (&doubled, "doubled, half the scale"), (&fresh, "without a backward")] {
        assert_eq!(params(m), params(&plain), "{what}");
    }
}

fn policy_check<P: Policy<Error = Infallible> + Clone>(pi: P, actions: &[f64], params: impl Fn(&P) -> Vec<u64>) {
    let (obs, goals) =
        ([0.3, -0.2, 0.5, 0.1, 0.0, 0.7, -0.4, 0.2, 0.9, -0.1, 0.3, 0.6], [0.1, 0.4, -0.3, 0.2, 0.0, 0.5]);
    let backward = |p: &mut P| {
        let (mut lp, mut h) = ([0.0; 2], [0.0; 2]);
        p.forward_train(Inputs::new(&obs, &goals, 6, 3), actions, &mut lp, &mut h).unwrap();
        p.backward(&[0.7, -1.3], &[0.01, 0.01]).unwrap();
    };
    check_flat_gradient(
        pi,
        backward,
        |p| p.gradient_len().unwrap(),
        |p, g| p.read_gradient(g).unwrap(),
        |p, g| p.write_gradient(g).unwrap(),
        |p, s| p.apply_gradients(s, 1e-2).unwrap(),
        params,
    );
}

fn value_check<V: ValueFn<Error = Infallible> + Clone>(v: V, params: impl Fn(&V) -> Vec<u64>) {
    let (obs, goals) =
        ([0.3, -0.2, 0.5, 0.1, 0.0, 0.7, -0.4, 0.2, 0.9, -0.1, 0.3, 0.6], [0.1, 0.4, -0.3, 0.2, 0.0, 0.5]);
    let backward = |m: &mut V| {
        let mut out = [0.0; 2];
        m.forward_train(Inputs::new(&obs, &goals, 6, 3), &mut out).unwrap();
        m.backward(&[0.5, -0.25]).unwrap();
    };
    check_flat_gradient(
        v,
        backward,
        |m| m.gradient_len().unwrap(),
        |m, g| m.read_gradient(g).unwrap(),
        |m, g| m.write_gradient(g).unwrap(),
        |m, s| m.apply_gradients(s, 1e-2).unwrap(),
        params,
    );
}

fn bits<T: Copy + Into<f64>>(x: &[T]) -> Vec<u64> {
    x.iter().map(|&v| v.into().to_bits()).collect()
}

#[test]
fn the_reference_nets_read_and_write_their_flat_gradient_exactly() {
    let (p, v) = models(3);
    let actions = [0.2, -0.1, 0.4, 0.0, 0.3, -0.5];
    policy_check(p.clone(), &actions, |p| bits(&p.params()));
    policy_check(p.cast::<f32>(), &actions, |p| bits(&p.params()));
    policy_check(p.with_state_dependent_std(), &actions, |p| bits(&p.params()));
    value_check(v.clone(), |v| bits(v.params()));
    value_check(v.cast::<f32>(), |v| bits(v.params()));
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let c = CategoricalPolicy::new(6, 3, 4, &[16], &mut rng);
    policy_check(c.clone(), &[1.0, 3.0], |p| bits(p.params()));
    policy_check(c.cast::<f32>(), &[1.0, 3.0], |p| bits(p.params()));
    // a group of one copies; the length is the parameter count
    assert_eq!(Policy::gradient_len(&models(0).0), Some(models(0).0.num_params()));
    let mut out = [0.0];
    Local.gather_sum_in_rank_order(&[1.5], &mut out).unwrap();
    assert_eq!(out, [1.5]);
}

#[test]
fn a_job_resumed_from_every_ranks_checkpoint_goes_on_exactly() {
    let cfg = hippo();
    let envs = [2usize, 1];
    let whole = job(&cfg, &envs, 4);
    let cfg = &cfg;
    // two iterations, each rank checkpoints, the job ends; then each rank is restored from its own
    let saved: Vec<hippo_rl::checkpoint::Checkpoint> = std::thread::scope(|s| {
        let hs: Vec<_> = ThreadGroup::ranks(2)
            .into_iter()
            .zip(envs)
            .map(|(rank, n)| {
                s.spawn(move || {
                    let mut t = trainer(cfg, n).with_collective(Arc::new(rank)).unwrap();
                    for _ in 0..2 {
                        t.train_iteration().unwrap();
                    }
                    t.checkpoint(&Default::default()).unwrap()
                })
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let restore = |ck: &hippo_rl::checkpoint::Checkpoint, n: usize| {
        let (p, v) = models(cfg.seed);
        let env = PointReach::new(RewardType::Sparse);
        Trainer::from_checkpoint(ck, vec![env; n], None, p, v).unwrap()
    };
    let resumed: Vec<Run> = std::thread::scope(|s| {
        let hs: Vec<_> = ThreadGroup::ranks(2)
            .into_iter()
            .zip(envs)
            .zip(&saved)
            .map(|((rank, n), ck)| s.spawn(move || iterate(restore(ck, n).with_collective(Arc::new(rank)).unwrap(), 2)))
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for (r, (w, x)) in whole.iter().zip(&resumed).enumerate() {
        assert_eq!(without_timings(&w.0[2..]), without_timings(&x.0), "rank {r}'s stats");
        assert_eq!(w.1[2..], x.1[..], "rank {r}'s weights");
    }
    // a rank's checkpoint trains only in its job again: not alone, not in a job of another size
    match restore(&saved[1], 1).train_iteration() {
        Err(TrainError::Setup(msg)) => assert!(msg.contains("rank 1 of a data-parallel job of 2"), "{msg}"),
        other => panic!("expected a setup error, got {:?}", other.map(|_| ())),
    }
    match restore(&saved[0], 2).with_collective(Arc::new(Local)) {
        Err(TrainError::Setup(msg)) => assert!(msg.contains("resume the job with 2 processes"), "{msg}"),
        other => panic!("expected a setup error, got {:?}", other.map(|_| ())),
    }
}
