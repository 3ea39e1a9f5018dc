//! Train PPO or HIPPO on `PointReach`; writes `metrics.csv`, `summary.json` and `curve.svg`.
//!
//! ```text
//! cargo run --release --example point_reach -- --algo hippo --reward sparse --steps 200000 --seed 1 --out runs/h
//! ```

mod common;

use clap::Parser;
use hippo_rl::envs::PointReach;
use std::process::ExitCode;

fn main() -> ExitCode {
    let args = common::Args::parse();
    common::exit(common::train(&args, "PointReach", |reward| Ok(PointReach::new(reward))))
}
