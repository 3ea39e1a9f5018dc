//! Each Fetch task's env against a bare `mj_step` loop over the same motion, measured in one run
//! as paired comparisons of identical work (this machine's speed drifts by tens of per cent within
//! a minute, so each ratio is taken between measurements made back to back).
//!
//! For every task (Reach, Push, Slide, PickAndPlace) and round: an episode block of random
//! actions (uniform in `[-1, 1]^4`, a fresh drawn start every 50 steps) is stepped through the env
//! while the mocap targets and gripper controls it sets are logged; then a raw loop replays that
//! motion from the same starts with bare `mj_step`s (20 per env step, the mocap and `ctrl` set as
//! logged, the fingers held at 0 where the task blocks them), and then the env runs the same
//! actions again. The ratio env steps/s / raw steps/s is taken per round, alternating which side
//! goes first; the raw replay must end in the env's exact `qpos`.
//!
//! `cargo bench --features mujoco --bench fetch_tasks_speed` (rounds: `HIPPO_RL_BENCH_ROUNDS`,
//! default 7, of 1,000 env steps each; about half a minute on 2 cores).

use hippo_rl::env::GoalEnv;
use hippo_rl::envs::{Fetch, FetchTask, PickAndPlace, Push, Reach, RewardType, Slide};
use mujoco_rs::prelude::MjData;
use mujoco_rs::prelude::MjModel;
use rand::{RngExt, SeedableRng};
use std::sync::Arc;
use std::time::Instant;

const STEPS_PER_ROUND: usize = 1000;

/// One env step as the raw replay needs it.
#[derive(Clone, Copy)]
struct Logged {
    /// The episode's first step: the replay restores the start state first.
    first: bool,
    mocap_pos: [f64; 3],
    mocap_quat: [f64; 4],
}

fn actions(seed: u64) -> Vec<[f64; 4]> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..STEPS_PER_ROUND).map(|_| std::array::from_fn(|_| rng.random_range(-1.0..=1.0))).collect()
}

/// What [`run_env`] returns: env steps/s, the episodes' start states, the log (with each step's
/// `ctrl`) and the final qpos.
type EnvRun = (f64, Vec<MjData<Arc<MjModel>>>, Vec<(Logged, Vec<f64>)>, Vec<f64>);

/// Steps the env through `actions` from fresh starts drawn with `seed`.
fn run_env<T: FetchTask>(env: &mut Fetch<T>, actions: &[[f64; 4]], seed: u64) -> EnvRun {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let (mut starts, mut log) = (Vec::new(), Vec::with_capacity(actions.len()));
    let t = Instant::now();
    let mut first = true;
    for a in actions {
        if first {
            env.reset(&mut rng).expect("reset");
            starts.push(env.mj_data().clone());
        }
        let step = env.step(a).expect("step");
        log.push((
            Logged { first, mocap_pos: env.mocap_pos(), mocap_quat: env.mocap_quat() },
            env.mj_data().ctrl().to_vec(),
        ));
        first = step.status.is_done();
    }
    let rate = actions.len() as f64 / t.elapsed().as_secs_f64();
    (rate, starts, log, env.qpos().to_vec())
}

/// Replays the log with bare `mj_step`s; returns steps/s and the final qpos.
fn run_raw<T: FetchTask>(
    starts: &[MjData<Arc<MjModel>>],
    log: &[(Logged, Vec<f64>)],
    fingers: [usize; 2],
) -> (f64, Vec<f64>) {
    let block = T::PARAMS.block_gripper;
    let mut data = starts[0].clone();
    let mut episode = 0;
    let t = Instant::now();
    for (k, (step, ctrl)) in log.iter().enumerate() {
        if step.first && k > 0 {
            episode += 1;
            data = starts[episode].clone();
        }
        data.mocap_pos_mut()[0] = step.mocap_pos;
        data.mocap_quat_mut()[0] = step.mocap_quat;
        data.ctrl_mut().copy_from_slice(ctrl);
        for _ in 0..Fetch::<T>::N_SUBSTEPS {
            data.step();
        }
        if block {
            for &f in &fingers {
                data.qpos_mut()[f] = 0.0;
            }
        }
    }
    (log.len() as f64 / t.elapsed().as_secs_f64(), data.qpos().to_vec())
}

fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn bench<T: FetchTask>(rounds: usize) -> Result<String, Box<dyn std::error::Error>> {
    let model = Fetch::<T>::load_default_model()?;
    let mut env = Fetch::<T>::new(model, RewardType::Sparse)?;
    let fingers = env.finger_qpos_indices();
    let (mut ratios, mut env_rates, mut raw_rates) = (Vec::new(), Vec::new(), Vec::new());
    let mut same = true;
    for r in 0..=rounds {
        let acts = actions(r as u64);
        // The logged motion, then raw and env in alternating order.
        let (_, starts, log, qpos) = run_env(&mut env, &acts, r as u64);
        let (raw, env_rate) = if r % 2 == 0 {
            let raw = run_raw::<T>(&starts, &log, fingers);
            (raw, run_env(&mut env, &acts, r as u64).0)
        } else {
            let e = run_env(&mut env, &acts, r as u64).0;
            (run_raw::<T>(&starts, &log, fingers), e)
        };
        same &= raw.1 == qpos;
        if r == 0 {
            continue; // warm-up
        }
        ratios.push(env_rate / raw.0);
        env_rates.push(env_rate);
        raw_rates.push(raw.0);
    }
    let (lo, hi) = ratios.iter().fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)));
    Ok(format!(
        "| {} | {:.0} | {:.0} | {:.3} | {lo:.3}-{hi:.3} | {same} |",
        T::PARAMS.name,
        median(&env_rates),
        median(&raw_rates),
        median(&ratios)
    ))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let rounds: usize = match std::env::var("HIPPO_RL_BENCH_ROUNDS") {
        Ok(v) => v.parse().map_err(|_| format!("HIPPO_RL_BENCH_ROUNDS={v} is not a number"))?,
        Err(_) => 7,
    };
    let rounds = rounds.max(1);
    let rows =
        [bench::<Reach>(rounds)?, bench::<Push>(rounds)?, bench::<Slide>(rounds)?, bench::<PickAndPlace>(rounds)?];
    println!(
        "Fetch envs against a bare mj_step loop over the same motion ({rounds} rounds of {STEPS_PER_ROUND} random-action steps)"
    );
    println!(
        "| task | env steps/s (median) | raw steps/s (median) | env / raw (median) | range | raw ends in the env's qpos |"
    );
    println!("|---|---|---|---|---|---|");
    for r in rows {
        println!("{r}");
    }
    Ok(())
}
