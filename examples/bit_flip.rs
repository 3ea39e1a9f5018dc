//! Bit flipping (the HER paper's first benchmark): `--bits N` bits, action `i` flips bit `i`,
//! reward -1 until the state equals the goal. A categorical policy; every other flag is the
//! `point_reach` example's (see there), except `--reward`, which must stay `sparse`, and
//! `--hidden`, which defaults to `256,256` here. Without `--config` it trains with the bit-flip
//! preset, `HippoConfig::bit_flip()`; a `--config` file replaces the preset (its missing fields
//! take the crate's defaults).
//!
//! ```text
//! cargo run --release --example bit_flip -- --bits 16 --algo hippo --steps 100000 --out runs/bits16
//! ```
//!
//! A resumed run needs the `--bits` (and `--fixed-start`) it was started with.
//!
//! From random starts, add `--goal-input relative`: the networks then get `g XOR s`, the bits
//! still to flip (each bit has period 2 in `BitFlip`'s spec), and 50 random-start bits pass 0.9
//! evaluation success in about 8k steps instead of staying below 0.6 at 500k (see
//! `docs/experiments.md`, "Bit flipping, twelfth").
//!
//! ```text
//! cargo run --release --example bit_flip -- --bits 50 --goal-input relative --steps 50000 --out runs/bits50
//! ```

mod common;

use clap::Parser;
use hippo_rl::config::HippoConfig;
use hippo_rl::envs::{BitFlip, RewardType};
use hippo_rl::nn::CategoricalPolicy;
use std::process::ExitCode;

/// The networks' widths without `--hidden`. From a random start the policy must tell, for each
/// bit, whether state and goal differ, which takes about two hidden units per bit: with the preset
/// (its entropy bonus included), 32 random-start bits pass 0.9 evaluation success within 300k steps
/// on 3 of 3 seeds at 256 x 256 and end at 0.66-0.73 at 128 x 128 (see `docs/experiments.md`,
/// "Bit flipping", seventh). A step costs about 2.8 times what it costs at 128 x 128; smaller tasks
/// (all-zero starts, up to 16 random-start bits) learn with `--hidden 128,128` too, and so do 50
/// random-start bits with `--goal-input relative`, whose input already holds the XOR (twelfth).
const HIDDEN: [usize; 2] = [256, 256];

#[derive(Parser)]
struct BitFlipArgs {
    /// Number of bits (the episode lasts at most this many steps).
    #[arg(long, default_value_t = 16)]
    bits: usize,
    /// Start every episode from all zeros instead of a random state.
    #[arg(long)]
    fixed_start: bool,
    #[command(flatten)]
    common: common::Args,
}

fn main() -> ExitCode {
    let args = BitFlipArgs::parse();
    let name = format!("BitFlip{}{}", args.bits, if args.fixed_start { "FixedStart" } else { "" });
    let (bits, fixed) = (args.bits, args.fixed_start);
    let preset = HippoConfig::bit_flip();
    common::exit(common::train_from::<_, CategoricalPolicy>(
        &args.common,
        &name,
        &preset,
        &HIDDEN,
        |reward| match reward {
            RewardType::Sparse => Ok(BitFlip::new(bits)?.with_fixed_start(fixed)),
            RewardType::Dense => Err("BitFlip has a sparse reward only (--reward sparse)".into()),
        },
    ))
}
