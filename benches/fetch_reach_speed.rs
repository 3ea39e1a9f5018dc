//! FetchReach env steps per second with random actions, next to a raw `mj_step` loop over the same
//! model in the same run (20 substeps = one env step). Prints both and their ratio.
//!
//! The raw loop replays the same motion: from the same reset state, it sets the mocap target the
//! env set at each step and runs 20 bare `mj_step`s, so both sides simulate the same physics and the
//! ratio is the cost of the env's own work (action handling, the block-gripper callback and its
//! `mj_forward`, the observation).
//!
//! `cargo bench --features mujoco --bench fetch_reach_speed`

use hippo_rl::env::GoalEnv;
use hippo_rl::envs::{FetchReach, RewardType};
use rand::{RngExt, SeedableRng};
use std::time::Instant;

const ENV_STEPS: usize = 4000;
const ROUNDS: usize = 3;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let model = FetchReach::load_default_model()?;
    let mut env = FetchReach::new(model.clone(), RewardType::Sparse)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    env.reset(&mut rng)?;
    // the raw loop steps a copy of a freshly reset state, mocap where the reset left it
    let start_state = env.mj_data().clone();
    let mut actions = vec![[0.0f64; 4]; ENV_STEPS];
    for a in actions.iter_mut().flatten() {
        *a = rng.random_range(-1.0..1.0);
    }
    // the mocap targets the env sets, recorded once (they depend only on the actions)
    let mut targets = Vec::with_capacity(ENV_STEPS);
    env.reset(&mut rng)?;
    for a in &actions {
        let s = env.step(a)?;
        targets.push((env.mocap_pos(), env.mocap_quat(), s.status.is_done()));
        if s.status.is_done() {
            env.reset(&mut rng)?;
        }
    }
    let (mut best_env, mut best_raw) = (0.0f64, 0.0f64);
    for _ in 0..ROUNDS {
        // env: reset on truncation, as training does
        env.reset(&mut rng)?;
        let t = Instant::now();
        for a in &actions {
            let s = env.step(a)?;
            if s.status.is_done() {
                env.reset(&mut rng)?;
            }
        }
        best_env = best_env.max(ENV_STEPS as f64 / t.elapsed().as_secs_f64());

        let mut data = start_state.clone();
        let t = Instant::now();
        for (pos, quat, done) in &targets {
            data.mocap_pos_mut()[0] = *pos;
            data.mocap_quat_mut()[0] = *quat;
            for _ in 0..20 {
                data.step();
            }
            if *done {
                data = start_state.clone();
            }
        }
        best_raw = best_raw.max(ENV_STEPS as f64 * 20.0 / t.elapsed().as_secs_f64());
    }
    let raw_env_equiv = best_raw / 20.0;
    println!("FetchReach env, random actions: {best_env:.0} env steps/s (best of {ROUNDS} rounds of {ENV_STEPS})");
    println!("raw mj_step loop, same model:   {best_raw:.0} substeps/s = {raw_env_equiv:.0} env steps/s");
    println!("ratio env / raw: {:.3}", best_env / raw_env_equiv);
    Ok(())
}
