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
//! The preset's goal input is the offset (`goal_input: Relative`), which `BitFlip`'s period-2 bits
//! make `g XOR s`, the bits still to flip: 50 random-start bits pass 0.9 evaluation success in about
//! 8k steps. `--goal-input desired` gives the networks the goal itself instead, with which 50
//! random-start bits stay below 0.6 at 500k (see `docs/experiments.md`, "Bit flipping, twelfth").
//!
//! ```text
//! cargo run --release --example bit_flip -- --bits 50 --steps 50000 --out runs/bits50
//! ```

mod common;

use clap::Parser;
use hippo_rl::config::HippoConfig;
use hippo_rl::envs::{BitFlip, RewardType};
use hippo_rl::nn::CategoricalPolicy;
use std::process::ExitCode;

/// The networks' widths without `--hidden`, those of the bit-flip grid. With the goal as input
/// (`--goal-input desired`) the policy must tell, for each bit, whether state and goal differ,
/// which takes about two hidden units per bit: 32 random-start bits passed 0.9 evaluation success
/// within 300k steps on 3 of 3 seeds at 256 x 256 and ended at 0.66-0.73 at 128 x 128 (see
/// `docs/experiments.md`, "Bit flipping", seventh). With the preset's XOR input the width matters
/// far less: 128 x 128 passed 0.9 on 50 random-start bits in 10k steps (twelfth, one seed); a
/// step at 256 x 256 costs about 2.8 times one at 128 x 128.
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
    let preset = common::Preset {
        name: "bit-flip",
        source: "HippoConfig::bit_flip()",
        config: HippoConfig::bit_flip(),
        hidden: HIDDEN.to_vec(),
        log_std_init: None,
        ..common::Preset::defaults()
    };
    common::exit(common::train_from::<_, CategoricalPolicy>(&args.common, &name, &preset, |reward| match reward {
        RewardType::Sparse => Ok(BitFlip::new(bits)?.with_fixed_start(fixed)),
        other => Err(format!("BitFlip has a sparse reward only (--reward sparse), not {other}").into()),
    }))
}
