//! Training speed on FetchReach next to the simulator's own speed, measured in one run on one
//! model, as paired comparisons of identical work (this machine's speed drifts by tens of per cent
//! within a minute, so every ratio is taken between measurements seconds apart):
//!
//! - **training / raw simulation**: each iteration of HIPPO with the paper's settings and 1 actor
//!   (collect, relabel, recompute, update; evaluation off) is followed by a raw `mj_step` loop that
//!   replays the very motion that iteration produced (its mocap targets, 20 substeps per env step,
//!   the fingers held as the env holds them, from the iteration's first reset on), so both sides
//!   simulate the same physics; the ratio of their env steps/s, per iteration;
//! - **2-thread scaling efficiency**: two 2-actor trainers with the same seed, one on 1 thread and
//!   one on 2, run iteration by iteration in turn (their results are checked bit-identical);
//!   speedup / 2 per iteration;
//! - the machine's ceiling: two raw loops at once on two threads, against one.
//!
//! Medians over the iterations after the first (which warms up), with their ranges.
//!
//! `cargo bench --features mujoco --bench fetch_reach_speed` (iterations: `HIPPO_RL_BENCH_ITERATIONS`,
//! default 8; about 2 minutes on 2 cores).

use hippo_rl::config::{Algo, HippoConfig};
use hippo_rl::env::{EnvSpec, GoalEnv, GoalObs, Step};
use hippo_rl::envs::{FetchReach, FetchReachError, RewardType};
use hippo_rl::nn::{GaussianPolicy, ValueNet};
use hippo_rl::stats::IterationStats;
use hippo_rl::trainer::Trainer;
use rand::{Rng, SeedableRng};
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// What one env call did, as the replays need it.
#[derive(Clone, Copy, PartialEq)]
enum Event {
    Reset,
    Step { action: [f64; 4], mocap_pos: [f64; 3], mocap_quat: [f64; 4] },
}

/// FetchReach that logs every reset and step.
#[derive(Clone)]
struct Recorded {
    env: FetchReach,
    log: Arc<Mutex<Vec<Event>>>,
}

impl GoalEnv for Recorded {
    type Error = FetchReachError;
    fn spec(&self) -> &EnvSpec {
        self.env.spec()
    }
    fn reset(&mut self, rng: &mut dyn Rng) -> Result<GoalObs, FetchReachError> {
        let obs = self.env.reset(rng)?;
        self.log.lock().unwrap().push(Event::Reset);
        Ok(obs)
    }
    fn step(&mut self, action: &[f64]) -> Result<Step, FetchReachError> {
        let s = self.env.step(action)?;
        let a = [action[0], action[1], action[2], action[3]];
        let (mocap_pos, mocap_quat) = (self.env.mocap_pos(), self.env.mocap_quat());
        self.log.lock().unwrap().push(Event::Step { action: a, mocap_pos, mocap_quat });
        Ok(s)
    }
    fn reward(&self, achieved: &[f64], desired: &[f64]) -> f64 {
        self.env.reward(achieved, desired)
    }
    fn is_success(&self, achieved: &[f64], desired: &[f64]) -> bool {
        self.env.is_success(achieved, desired)
    }
}

type Fetch = Trainer<Recorded, GaussianPolicy, ValueNet>;

/// A HIPPO trainer with the paper's settings and no evaluation, on `actors` recorded envs.
fn trainer(
    model: &Arc<hippo_rl::envs::FetchModel>,
    actors: usize,
    threads: usize,
    log: &Arc<Mutex<Vec<Event>>>,
) -> Result<Fetch, Box<dyn std::error::Error>> {
    let cfg = HippoConfig { algo: Algo::Hippo, seed: 1, eval_episodes: 0, ..HippoConfig::default() }.check()?;
    let make = || -> Result<Recorded, FetchReachError> {
        Ok(Recorded { env: FetchReach::new(model.clone(), RewardType::Sparse)?, log: Arc::clone(log) })
    };
    let envs = (0..actors).map(|_| make()).collect::<Result<Vec<_>, _>>()?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let policy = GaussianPolicy::new(10, 3, 4, &[64, 64], &mut rng);
    let value = ValueNet::new(10, 3, &[64, 64], &mut rng);
    Ok(Trainer::new(cfg, envs, None, policy, value)?.with_threads(threads)?)
}

/// Replays a one-actor log from its first reset with bare `mj_step`s (20 per env step, the fingers
/// held at 0 as the env holds them); returns env steps/s and the final `qpos`.
fn replay_raw(start: &FetchReach, events: &[Event]) -> (f64, Vec<f64>) {
    let first = events.iter().position(|e| *e == Event::Reset).unwrap_or(events.len());
    let start_state = start.mj_data().clone();
    let mut data = start_state.clone();
    let fingers = start.finger_qpos_indices();
    let t = Instant::now();
    let mut steps = 0usize;
    for e in &events[first..] {
        match e {
            Event::Reset => data = start_state.clone(),
            Event::Step { mocap_pos, mocap_quat, .. } => {
                data.mocap_pos_mut()[0] = *mocap_pos;
                data.mocap_quat_mut()[0] = *mocap_quat;
                for _ in 0..FetchReach::N_SUBSTEPS {
                    data.step();
                }
                for &f in &fingers {
                    data.qpos_mut()[f] = 0.0;
                }
                steps += 1;
            }
        }
    }
    (steps as f64 / t.elapsed().as_secs_f64(), data.qpos().to_vec())
}

/// Replays a one-actor log's actions from its first reset through the env; returns env steps/s
/// and the final `qpos`.
fn replay_env(env: &mut FetchReach, events: &[Event]) -> Result<(f64, Vec<f64>), FetchReachError> {
    let first = events.iter().position(|e| *e == Event::Reset).unwrap_or(events.len());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let t = Instant::now();
    let mut steps = 0usize;
    for e in &events[first..] {
        match e {
            Event::Reset => {
                env.reset(&mut rng)?;
            }
            Event::Step { action, .. } => {
                env.step(action)?;
                steps += 1;
            }
        }
    }
    Ok((steps as f64 / t.elapsed().as_secs_f64(), env.qpos().to_vec()))
}

/// Seconds of CPU time the hypervisor took from this machine so far (Linux `/proc/stat`).
fn steal_seconds() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/stat").ok()?;
    let steal: f64 = text.lines().next()?.split_whitespace().nth(8)?.parse().ok()?;
    Some(steal / 100.0) // USER_HZ
}

fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn summary(v: &[f64]) -> String {
    let (lo, hi) = v.iter().fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)));
    format!("median {:.3}, range {lo:.3}-{hi:.3} over {} iterations", median(v), v.len())
}

/// Stats without the wall-clock and memory fields, for comparing runs.
fn results(s: &IterationStats) -> IterationStats {
    let mut r = s.clone();
    (r.wall_s, r.iteration_s, r.collect_s, r.learn_s, r.eval_s, r.env_steps_per_s) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    r.rss_mib = None;
    r
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let iterations: usize = match std::env::var("HIPPO_RL_BENCH_ITERATIONS") {
        Ok(v) => v.parse().map_err(|_| format!("HIPPO_RL_BENCH_ITERATIONS={v} is not a number"))?,
        Err(_) => 8,
    };
    let iterations = iterations.max(2);
    let model = FetchReach::load_default_model()?;
    let mut start = FetchReach::new(model.clone(), RewardType::Sparse)?;
    start.reset(&mut rand_chacha::ChaCha8Rng::seed_from_u64(0))?;
    let mut env_copy = start.clone();
    let (log, quiet) = (Arc::new(Mutex::new(Vec::new())), Arc::new(Mutex::new(Vec::new())));
    let mut one = trainer(&model, 1, 1, &log)?;
    let mut one_2t = trainer(&model, 1, 2, &quiet)?;
    let mut two_1t = trainer(&model, 2, 1, &quiet)?;
    let mut two_2t = trainer(&model, 2, 2, &quiet)?;

    let names = [
        "raw mj_step replay of the iteration's motion, 1 thread",
        "raw replay, 2 copies at once on 2 threads (total)",
        "env alone, the same actions",
        "training, 1 actor, 1 thread",
        "training, 1 actor, 2 threads",
        "training, 2 actors, 1 thread",
        "training, 2 actors, 2 threads",
    ];
    let mut rates: Vec<Vec<f64>> = names.iter().map(|_| Vec::new()).collect();
    let (mut learn_share, mut ratio, mut ratio_2t, mut scaling, mut ceiling) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut same_motion, mut same_results) = (true, true);
    let steal_before = steal_seconds();
    for k in 0..iterations {
        log.lock().unwrap().clear();
        let a = one.train_iteration()?;
        let events = std::mem::take(&mut *log.lock().unwrap());
        let (raw, qpos) = replay_raw(&start, &events);
        let (env_rate, env_qpos) = replay_env(&mut env_copy, &events)?;
        same_motion &= qpos == env_qpos;
        let raw_2 = std::thread::scope(|s| {
            let x = s.spawn(|| replay_raw(&start, &events).0);
            let y = s.spawn(|| replay_raw(&start, &events).0);
            x.join().unwrap() + y.join().unwrap()
        });
        let b = one_2t.train_iteration()?;
        let c = two_1t.train_iteration()?;
        let d = two_2t.train_iteration()?;
        quiet.lock().unwrap().clear();
        same_results &= results(&a) == results(&b) && results(&c) == results(&d);
        if k == 0 {
            continue; // warm-up
        }
        let rate = |s: &IterationStats, actors: f64| 2048.0 * actors / s.iteration_s;
        for (v, x) in
            rates.iter_mut().zip([raw, raw_2, env_rate, rate(&a, 1.0), rate(&b, 1.0), rate(&c, 2.0), rate(&d, 2.0)])
        {
            v.push(x);
        }
        learn_share.push(a.learn_s / a.iteration_s);
        ratio.push(rate(&a, 1.0) / raw);
        ratio_2t.push(rate(&b, 1.0) / raw);
        scaling.push(c.iteration_s / d.iteration_s / 2.0);
        ceiling.push(raw_2 / raw / 2.0);
        eprintln!(
            "iteration {}: training / raw {:.3}, 2-thread efficiency {:.3}",
            k + 1,
            ratio.last().unwrap(),
            scaling.last().unwrap()
        );
    }
    let steal = steal_seconds().zip(steal_before).map(|(a, b)| a - b);

    println!("FetchReach, HIPPO with the paper's settings (2048 steps per actor per iteration), no evaluation");
    println!("| what | env steps/s (median) | ratio to raw (median) |");
    println!("|---|---|---|");
    let raw_m = median(&rates[0]);
    for (name, v) in names.iter().zip(&rates) {
        println!("| {name} | {:.0} | {:.3} |", median(v), median(v) / raw_m);
    }
    println!();
    println!("training / raw simulation, 1 actor, 1 thread: {}", summary(&ratio));
    println!("training / raw simulation, 1 actor, 2 threads: {}", summary(&ratio_2t));
    println!("share of a 1-actor iteration spent learning: {}", summary(&learn_share));
    println!("2-actor scaling efficiency, 1 -> 2 threads: {}", summary(&scaling));
    println!("raw simulation alone, 1 -> 2 threads: {}", summary(&ceiling));
    println!(
        "raw replays end in the env's exact state: {same_motion}; results identical on 1 and 2 threads: {same_results}"
    );
    if let Some(st) = steal {
        println!("CPU time taken by the host meanwhile: {st:.1} s");
    }
    Ok(())
}
