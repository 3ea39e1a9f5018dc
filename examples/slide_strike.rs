//! A scripted strike on FetchSlide, no learning: how far, and which way, the puck goes when the
//! gripper is placed behind it on the line to the goal and strikes along that line.
//!
//! ```text
//! cargo run --release --features mujoco --example slide_strike
//! cargo run --release --features mujoco --example slide_strike -- --starts 5 --csv strikes.csv
//! ```
//!
//! For each of a few starts drawn by the env, and for each strike (a speed, the action's length
//! in the goal's direction, held for a number of steps), the gripper is placed at the puck's
//! height 4.5 cm behind the puck, shifted sideways by an offset of -3 to +3 mm, and strikes. The
//! table gives, per strike, the range of where the puck ends along the goal's line and across it
//! (and, for the offsets within 1 mm, the widest spread across it of one start), and the largest change across it between two
//! offsets 0.25 mm apart: how finely a policy has to place the gripper before a strike of that
//! speed. The env is deterministic: the same start and
//! offset give the same end.

use clap::Parser;
use hippo_rl::env::{GoalEnv, GoalObs};
use hippo_rl::envs::{FetchSlide, RewardType};
use hippo_rl::stats::goal_distance;
use rand::SeedableRng;
use std::error::Error;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

/// Scripted strikes on FetchSlide.
#[derive(Parser)]
struct Args {
    /// Starts (object and goal) drawn by the env; each is replayed for every strike and offset.
    #[arg(long, default_value_t = 3)]
    starts: usize,
    /// Seed of the starts.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Also write one row per scripted episode to this CSV file.
    #[arg(long)]
    csv: Option<PathBuf>,
}

/// The strikes tried: the action's length along the goal's direction, and for how many steps.
const STRIKES: [(f64, usize); 4] = [(1.0, 3), (1.0, 1), (0.75, 3), (0.5, 5)];
/// The gripper's distance behind the puck's centre before the strike (m).
const BEHIND: f64 = 0.045;
/// Sideways offsets of the gripper before the strike, in quarter millimetres.
const OFFSETS_QMM: std::ops::RangeInclusive<i32> = -12..=12;
/// Placement tolerance before the strike (m).
const PLACED: f64 = 0.0005;

/// Where one scripted episode left the puck.
struct Outcome {
    /// Along the start-to-goal line and across it (left positive), from the puck's start (m).
    along: f64,
    aside: f64,
    /// The goal's distance from the puck's start (m).
    distance: f64,
    success: bool,
    reached: bool,
    /// Whether the gripper got placed before the episode's 50 steps ran out.
    struck: bool,
}

/// A unit step of the action towards `target`, clipped to the action's box.
fn step_to(grip: &[f64], target: [f64; 3]) -> [f64; 4] {
    let a = |i: usize| ((target[i] - grip[i]) / 0.05).clamp(-1.0, 1.0);
    [a(0), a(1), a(2), 0.0]
}

fn strike(
    env: &mut FetchSlide,
    start: &GoalObs,
    speed: f64,
    steps: usize,
    offset: f64,
) -> Result<Outcome, Box<dyn Error>> {
    let mut o = env.reset_with_object(&start.achieved_goal[..2], &start.desired_goal)?;
    let (p0, g) = (o.achieved_goal.clone(), o.desired_goal.clone());
    let distance = goal_distance(&p0[..2], &g[..2]);
    let (ux, uy) = ((g[0] - p0[0]) / distance, (g[1] - p0[1]) / distance);
    let (mut phase, mut struck_for, mut reached) = (0, 0, false);
    for _ in 0..env.spec().max_episode_steps {
        let (grip, obj) = (&o.observation[0..3], &o.observation[3..6]);
        let behind = [obj[0] - ux * BEHIND - uy * offset, obj[1] - uy * BEHIND + ux * offset, obj[2]];
        let action = match phase {
            // above the point behind the puck, clear of it
            0 => {
                let above = [behind[0], behind[1], obj[2] + 0.06];
                if goal_distance(&grip[..2], &above[..2]) < PLACED && (grip[2] - above[2]).abs() < 0.01 {
                    phase = 1;
                }
                step_to(grip, above)
            }
            // down to the puck's height
            1 => {
                if goal_distance(grip, &behind) < PLACED {
                    phase = 2;
                }
                step_to(grip, behind)
            }
            2 => {
                struck_for += 1;
                if struck_for == steps {
                    phase = 3;
                }
                [ux * speed, uy * speed, step_to(grip, behind)[2], 0.0]
            }
            // lift away and let the puck slide
            _ => [0.0, 0.0, 0.3, 0.0],
        };
        o = env.step(&action)?.obs;
        reached |= env.is_success(&o.achieved_goal, &o.desired_goal);
    }
    let (mx, my) = (o.achieved_goal[0] - p0[0], o.achieved_goal[1] - p0[1]);
    Ok(Outcome {
        along: mx * ux + my * uy,
        aside: my * ux - mx * uy,
        distance,
        success: env.is_success(&o.achieved_goal, &o.desired_goal),
        reached,
        struck: struck_for > 0,
    })
}

fn run(args: &Args) -> Result<(), Box<dyn Error>> {
    if args.starts == 0 {
        return Err("--starts must be at least 1".into());
    }
    let mut env = FetchSlide::with_default_model(RewardType::Sparse)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(args.seed);
    let starts: Vec<GoalObs> = (0..args.starts).map(|_| env.reset(&mut rng)).collect::<Result<_, _>>()?;
    let mut csv = String::from("start,speed,steps,offset_mm,goal_distance,along,aside,success,reached\n");
    println!(
        "| strike: speed x steps | episodes (struck) | end along the goal's line (m): min, max | across it (m): min, max | \
         spread across it, placed within 1 mm of the line: largest of a start (m) | largest change across between offsets 0.25 mm apart (m) | success | reached at some step |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for (speed, steps) in STRIKES {
        let (mut along, mut aside, mut near_spread, mut jump) = (Vec::new(), Vec::new(), 0.0f64, 0.0f64);
        let (mut n, mut struck, mut successes, mut reached) = (0, 0, 0, 0);
        for (i, start) in starts.iter().enumerate() {
            let (mut last, mut near): (Option<f64>, Vec<f64>) = (None, Vec::new());
            for q in OFFSETS_QMM {
                let offset = q as f64 * 0.25e-3;
                let e = strike(&mut env, start, speed, steps, offset)?;
                let _ = writeln!(
                    csv,
                    "{i},{speed},{steps},{:.2},{:.4},{:.4},{:.4},{},{}",
                    offset * 1e3,
                    e.distance,
                    e.along,
                    e.aside,
                    e.success as u8,
                    e.reached as u8
                );
                n += 1;
                (successes, reached) = (successes + e.success as usize, reached + e.reached as usize);
                if !e.struck {
                    last = None;
                    continue;
                }
                struck += 1;
                along.push(e.along);
                aside.push(e.aside);
                if q.abs() <= 4 {
                    near.push(e.aside);
                }
                if let Some(prev) = last {
                    jump = jump.max((e.aside - prev).abs());
                }
                last = Some(e.aside);
            }
            if let (Some(lo), Some(hi)) = (near.iter().copied().reduce(f64::min), near.iter().copied().reduce(f64::max))
            {
                near_spread = near_spread.max(hi - lo);
            }
        }
        let range = |v: &[f64]| {
            let (lo, hi) = v.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &x| (l.min(x), h.max(x)));
            if v.is_empty() { "-".to_string() } else { format!("{lo:.3}, {hi:.3}") }
        };
        println!(
            "| {speed} x {steps} | {n} ({struck}) | {} | {} | {near_spread:.3} | {jump:.3} | {:.2} | {:.2} |",
            range(&along),
            range(&aside),
            successes as f64 / n as f64,
            reached as f64 / n as f64
        );
    }
    let distances: Vec<String> =
        starts.iter().map(|s| format!("{:.3}", goal_distance(&s.achieved_goal[..2], &s.desired_goal[..2]))).collect();
    println!(
        "\nstarts: {} (seed {}), the goal's distance from the puck (m): {}",
        args.starts,
        args.seed,
        distances.join(", ")
    );
    if let Some(path) = &args.csv {
        std::fs::write(path, csv).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
        println!("episodes: {}", path.display());
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(&Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
