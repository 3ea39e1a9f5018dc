//! Data-parallel training over MPI (feature `mpi`). A test binary with its own `main`
//! (`harness = false`): every process of `mpirun -np K` runs it as one rank of the job, and each
//! check runs on every rank. `cargo xtask test` runs it under `mpirun -np 1` and `-np 2`; by hand:
//!
//! ```sh
//! cargo xtask mpi -np 2 -- test
//! ```
//!
//! Rank 0 collects 2 envs, every other rank 1, so a job of `K` ranks collects what a lone trainer
//! with `K + 1` envs does. The checks:
//! - every rank holds the same weights, normaliser and job-wide figures after every iteration, and
//!   with two ranks or more they are not rank 0's alone;
//! - two runs of the job are identical;
//! - the averaged gradient of a minibatch equals the gradient of the lone trainer on the union of
//!   the ranks' samples, to 1e-9 relative;
//! - a job learns what the lone trainer with every rank's envs learns: its weights and losses
//!   over three iterations, with goals drawn at random and replay, to 1e-9 relative;
//! - with one process, the job is the plain trainer bit for bit.

use hippo_rl::collective::{Collective, Mpi};
use hippo_rl::config::{HippoConfig, Minibatch};
use hippo_rl::envs::{PointReach, RewardType};
use hippo_rl::nn::{GaussianPolicy, ValueNet};
use hippo_rl::relabel::GoalStrategy;
use hippo_rl::stats::IterationStats;
use hippo_rl::trainer::Trainer;
use serde_json::Value;
use std::hash::{Hash, Hasher};
use std::process::ExitCode;
use std::sync::Arc;

mod support;
use support::data_parallel::{Recording, hippo, models, ppo};

type Group = Arc<Mpi>;
type Check = Result<(), String>;
type NamedCheck = (&'static str, fn(&Group) -> Check);

/// Envs of each rank: 2 on rank 0, 1 on the others.
fn envs_of(rank: usize) -> usize {
    if rank == 0 { 2 } else { 1 }
}

fn trainer(cfg: &HippoConfig, n_envs: usize) -> Trainer<PointReach, GaussianPolicy, ValueNet> {
    let (p, v) = models(cfg.seed);
    let env = PointReach::new(RewardType::Sparse);
    Trainer::new(cfg.clone().check().unwrap(), vec![env; n_envs], None, p, v).unwrap()
}

/// The weights of both models and the normaliser after an iteration, as bits and text.
#[derive(Debug, Clone, PartialEq)]
struct Snapshot {
    policy: Vec<u64>,
    value: Vec<u64>,
    norm: String,
}

fn snapshot(t: &Trainer<PointReach, GaussianPolicy, ValueNet>) -> Snapshot {
    let bits = |x: &[f64]| x.iter().map(|v| v.to_bits()).collect();
    Snapshot {
        policy: bits(&t.policy().params()),
        value: bits(t.value_fn().params()),
        norm: serde_json::to_string(t.input_norm()).unwrap(),
    }
}

fn without_timings(stats: &[IterationStats]) -> Value {
    let mut v = serde_json::to_value(stats).unwrap();
    for row in v.as_array_mut().unwrap() {
        row.as_object_mut().unwrap().retain(|k, _| !k.ends_with("_s") && !k.ends_with("_mib"));
    }
    v
}

type Run = (Vec<IterationStats>, Vec<Snapshot>);

fn iterate(mut t: Trainer<PointReach, GaussianPolicy, ValueNet>, iterations: usize) -> Result<Run, String> {
    let (mut stats, mut snaps) = (Vec::new(), Vec::new());
    for _ in 0..iterations {
        stats.push(t.train_iteration().map_err(|e| e.to_string())?);
        snaps.push(snapshot(&t));
    }
    Ok((stats, snaps))
}

fn job(group: &Group, cfg: &HippoConfig, iterations: usize) -> Result<Run, String> {
    let t = trainer(cfg, envs_of(group.rank())).with_collective(group.clone()).map_err(|e| e.to_string())?;
    iterate(t, iterations)
}

fn hash_of(x: &impl Hash) -> f64 {
    let mut h = std::collections::hash_map::DefaultHasher::new();
    x.hash(&mut h);
    f64::from_bits(h.finish())
}

/// What every rank must agree on after an iteration, as `f64` bit patterns for the exchange: the
/// weights, the normaliser and the job-wide figures of the update.
fn agreed(s: &IterationStats, snap: &Snapshot) -> Vec<f64> {
    let mut v = vec![hash_of(&snap.policy), hash_of(&snap.value), hash_of(&snap.norm)];
    for x in [s.policy_loss, s.value_loss, s.entropy, s.approx_kl, s.clip_fraction, s.learning_rate] {
        v.push(x);
    }
    v.extend([s.epochs as f64, s.guards.skipped_updates as f64, s.guards.kl_early_stop as f64, s.timesteps as f64]);
    v
}

/// The ranks whose `local` differs, bit for bit, from rank 0's.
fn differing_ranks(group: &Group, local: &[f64]) -> Result<Vec<usize>, String> {
    let mut all = vec![0.0; local.len() * group.size()];
    group.all_gather(local, &mut all).map_err(|e| e.to_string())?;
    let rows: Vec<Vec<u64>> = all.chunks(local.len().max(1)).map(|r| r.iter().map(|x| x.to_bits()).collect()).collect();
    Ok((1..rows.len()).filter(|&r| rows[r] != rows[0]).collect())
}

fn every_rank_holds_the_same_weights_after_every_iteration(group: &Group) -> Check {
    for cfg in [hippo(), ppo()] {
        let (stats, snaps) = job(group, &cfg, 3)?;
        for it in 0..3 {
            let off = differing_ranks(group, &agreed(&stats[it], &snaps[it]))?;
            if !off.is_empty() {
                return Err(format!("{:?}, iteration {}: ranks {off:?} differ from rank 0", cfg.algo, it + 1));
            }
        }
        if group.size() > 1 {
            let (_, alone) = iterate(trainer(&cfg, envs_of(group.rank())), 1)?;
            if alone[0] == snaps[0] {
                return Err(format!("{:?}: the job's weights are this rank's alone", cfg.algo));
            }
        }
    }
    Ok(())
}

fn two_runs_of_the_job_are_identical(group: &Group) -> Check {
    let cfg = hippo();
    let (a, b) = (job(group, &cfg, 2)?, job(group, &cfg, 2)?);
    if without_timings(&a.0) != without_timings(&b.0) {
        return Err("the stats differ".into());
    }
    if a.1 != b.1 {
        return Err("the weights differ".into());
    }
    Ok(())
}

type Recorded = (Vec<Vec<f64>>, Vec<Vec<f64>>, IterationStats, String);

/// One iteration with `n_envs` envs, as a rank of `group` when given: the policy's and the
/// critic's kept gradients of each step, the stats and the normaliser.
fn recorded(cfg: &HippoConfig, n_envs: usize, group: Option<&Group>) -> Result<Recorded, String> {
    let (p, v) = models(cfg.seed);
    let (p, v) = (Recording::new(p), Recording::new(v));
    let (ps, vs) = (Arc::clone(&p.seen), Arc::clone(&v.seen));
    let env = PointReach::new(RewardType::Sparse);
    let mut t = Trainer::new(cfg.clone().check().unwrap(), vec![env; n_envs], None, p, v).unwrap();
    if let Some(g) = group {
        t = t.with_collective(g.clone()).map_err(|e| e.to_string())?;
    }
    let st = t.train_iteration().map_err(|e| e.to_string())?;
    let norm = serde_json::to_string(t.input_norm()).unwrap();
    let (ps, vs) = (ps.lock().unwrap().clone(), vs.lock().unwrap().clone());
    Ok((ps, vs, st, norm))
}

fn close(a: &[f64], b: &[f64], what: &str) -> Check {
    if a.len() != b.len() {
        return Err(format!("{what}: {} values against {}", a.len(), b.len()));
    }
    let diff = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt();
    let size = b.iter().map(|y| y * y).sum::<f64>().sqrt();
    if diff <= 1e-9 * size { Ok(()) } else { Err(format!("{what}: |a - b| = {diff:e}, |b| = {size:e}")) }
}

fn the_averaged_gradient_is_the_gradient_of_the_union_of_the_ranks_samples(group: &Group) -> Check {
    // one minibatch of everything, one epoch: the lone trainer with every rank's envs computes
    // the gradient of the loss over the union; each rank computes it here for itself
    let union_envs: usize = (0..group.size()).map(envs_of).sum();
    for base in [ppo(), hippo()] {
        let cfg = HippoConfig { n_epochs: 1, minibatch: Minibatch::Count(1), ..base };
        let union = recorded(&cfg, union_envs, None)?;
        let mine = recorded(&cfg, envs_of(group.rank()), Some(group))?;
        if (mine.0.len(), mine.1.len(), union.0.len()) != (1, 1, 1) {
            return Err(format!("{:?}: {} and {} steps, expected 1", cfg.algo, mine.0.len(), union.0.len()));
        }
        close(&mine.0[0], &union.0[0], &format!("{:?} policy gradient", cfg.algo))?;
        close(&mine.1[0], &union.1[0], &format!("{:?} critic gradient", cfg.algo))?;
        if mine.3 != union.3 {
            return Err(format!("{:?}: the normaliser is not the union's", cfg.algo));
        }
    }
    Ok(())
}

fn a_job_learns_what_one_trainer_with_all_its_actors_learns(group: &Group) -> Check {
    // the same samples, relabelled with the same (random) goals, in the same minibatches, over
    // three iterations: the weights to 1e-9 relative
    let union_envs: usize = (0..group.size()).map(envs_of).sum();
    let mut cfg = hippo();
    cfg.hindsight.strategy = GoalStrategy::Future { k: 2 };
    cfg.hindsight.replay_iterations = 1;
    for cfg in [cfg, ppo()] {
        let (stats, snaps) = iterate(trainer(&cfg, union_envs), 3)?;
        let (g_stats, g_snaps) = job(group, &cfg, 3)?;
        let params =
            |s: &Snapshot| -> Vec<f64> { s.policy.iter().chain(&s.value).map(|&b| f64::from_bits(b)).collect() };
        for it in 0..3 {
            let what = format!("{:?}, iteration {}", cfg.algo, it + 1);
            close(&params(&g_snaps[it]), &params(&snaps[it]), &format!("{what}: weights"))?;
            let (a, b) = (&g_stats[it], &stats[it]);
            for (x, y) in [(a.policy_loss, b.policy_loss), (a.value_loss, b.value_loss), (a.approx_kl, b.approx_kl)] {
                close(&[x], &[y], &format!("{what}: losses and KL"))?;
            }
        }
    }
    Ok(())
}

fn a_job_of_one_process_is_the_plain_trainer(group: &Group) -> Check {
    if group.size() != 1 {
        return Ok(()); // checked under `mpirun -np 1`
    }
    for cfg in [hippo(), ppo()] {
        let (stats, snaps) = iterate(trainer(&cfg, envs_of(0)), 3)?;
        let (g_stats, g_snaps) = job(group, &cfg, 3)?;
        if without_timings(&g_stats) != without_timings(&stats) || g_snaps != snaps {
            return Err(format!("{:?}: the one-process job differs from the plain trainer", cfg.algo));
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    let group = match Mpi::init() {
        Ok(g) => Arc::new(g),
        Err(e) => {
            eprintln!("mpi test: {e}");
            return ExitCode::FAILURE;
        }
    };
    let (rank, size) = (group.rank(), group.size());
    let checks: [NamedCheck; 5] = [
        (
            "every rank holds the same weights after every iteration",
            every_rank_holds_the_same_weights_after_every_iteration,
        ),
        ("two runs of the job are identical", two_runs_of_the_job_are_identical),
        (
            "the averaged gradient is the gradient of the union of the ranks' samples",
            the_averaged_gradient_is_the_gradient_of_the_union_of_the_ranks_samples,
        ),
        (
            "a job learns what one trainer with all its actors learns",
            a_job_learns_what_one_trainer_with_all_its_actors_learns,
        ),
        ("a job of one process is the plain trainer", a_job_of_one_process_is_the_plain_trainer),
    ];
    let mut failed = 0.0;
    for (name, check) in checks {
        match check(&group) {
            Ok(()) => println!("rank {rank} of {size}: ok: {name}"),
            Err(e) => {
                println!("rank {rank} of {size}: FAILED: {name}: {e}");
                failed += 1.0;
            }
        }
    }
    // every rank's count, so that rank 0's summary covers the job
    let mut total = [0.0];
    if let Err(e) = group.gather_sum_in_rank_order(&[failed], &mut total) {
        eprintln!("rank {rank}: the final exchange failed: {e}");
        return ExitCode::FAILURE;
    }
    if rank == 0 {
        println!("mpi test, {size} process(es): {} checks, {} failed on some rank", checks.len(), total[0]);
    }
    if total[0] > 0.0 { ExitCode::FAILURE } else { ExitCode::SUCCESS }
}
