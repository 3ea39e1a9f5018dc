//! Train PPO or HIPPO on FetchReach (MuJoCo 3.17, faithful to gymnasium-robotics `FetchReach-v4`);
//! writes `metrics.csv`, `summary.json` and `curve.svg`.
//!
//! ```text
//! cargo xtask setup      # once: MuJoCo and the Fetch assets
//! cargo run --release --features mujoco --example fetch_reach -- --algo hippo --reward sparse --steps 100000 --seed 1 --out runs/fr
//! ```

mod common;

use clap::Parser;
use hippo_rl::envs::FetchReach;
use std::process::ExitCode;

fn main() -> ExitCode {
    let args = common::Args::parse();
    common::exit((|| {
        let model = FetchReach::load_default_model()?; // loaded once, shared by every env
        common::train(&args, "FetchReach", |reward| Ok(FetchReach::new(model.clone(), reward)?))
    })())
}
