//! A scripted controller with feedback on FetchSlide, no learning: how often a reactive policy
//! that pushes the puck in contact, steering it at the goal, and lets go at a speed set by the
//! distance left, solves the task. A bound from below on what a policy could reach, to set
//! beside the learned ones.
//!
//! ```text
//! cargo run --release --features mujoco --example slide_carry
//! cargo run --release --features mujoco --example slide_carry -- --episodes 200 --seed 12345
//! ```
//!
//! Each episode: the gripper goes above a point behind the puck on the line from the puck to the
//! goal, down to the puck's height, then pushes. While it pushes, every step it aims again at the
//! point behind the puck on the puck's current line to the goal, a little further each step
//! (the push), so that it steers the puck. It lets go (stops and lifts) once the puck's speed `v`
//! (from its last two positions) is enough to slide the distance `d` left: `v^2 >= 2 a d`, with
//! `a` the deceleration tried (one table row per `a`). The env's own episodes (starts drawn by
//! its reset with `--seed`), the same for every row.

use clap::Parser;
use hippo_rl::env::{GoalEnv, GoalObs};
use hippo_rl::envs::{FetchSlide, RewardType};
use hippo_rl::stats::goal_distance;
use rand::SeedableRng;
use std::error::Error;
use std::process::ExitCode;

/// A feedback controller on FetchSlide.
#[derive(Parser)]
struct Args {
    /// Episodes (starts drawn by the env).
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Seed of the starts.
    #[arg(long, default_value_t = 12345)]
    seed: u64,
}

/// The gripper's distance behind the puck's centre while it pushes (m): the puck's radius and the
/// fingers' half width, about.
const BEHIND: f64 = 0.045;
/// The deceleration of a sliding puck tried (m/s^2), one row each.
const DECELERATIONS: [f64; 5] = [0.4, 0.5, 0.6, 0.8, 1.0];
/// How far the aim point runs ahead of the contact point each step while pushing (m), growing
/// by this much every step up to the action's 5 cm: the push accelerates the puck.
const PUSH_RAMP: f64 = 0.004;
/// The env's control step (s): 20 substeps of 2 ms.
const DT: f64 = 0.04;

/// A step of the action towards `target`, clipped to the action's box (5 cm per unit).
fn step_to(grip: &[f64], target: [f64; 3]) -> [f64; 4] {
    let a = |i: usize| ((target[i] - grip[i]) / 0.05).clamp(-1.0, 1.0);
    [a(0), a(1), a(2), 0.0]
}

/// How one episode ended.
struct Outcome {
    success: bool,
    reached: bool,
    distance: f64,
    /// The gripper's fastest step on the table's plane while it pushes (m/s), and its farthest reach along x (m).
    top_speed: f64,
    reach_x: f64,
}

fn episode(env: &mut FetchSlide, start: &GoalObs, decel: f64) -> Result<Outcome, Box<dyn Error>> {
    let mut o = env.reset_with_object(&start.achieved_goal[..2], &start.desired_goal)?;
    let g = o.desired_goal.clone();
    let distance = goal_distance(&o.achieved_goal[..2], &g[..2]);
    let (mut phase, mut push, mut reached) = (0, 0.0, false);
    let mut last_obj: Option<[f64; 2]> = None;
    let (mut top_speed, mut reach_x) = (0.0f64, f64::NEG_INFINITY);
    for _ in 0..env.spec().max_episode_steps {
        let (grip, obj) = (&o.observation[0..3], &o.observation[3..6]);
        let left = goal_distance(&obj[..2], &g[..2]).max(1e-9);
        let (ux, uy) = ((g[0] - obj[0]) / left, (g[1] - obj[1]) / left);
        let behind = [obj[0] - ux * BEHIND, obj[1] - uy * BEHIND, obj[2]];
        let speed = last_obj.map_or(0.0, |p| goal_distance(&p, &obj[..2]) / DT);
        last_obj = Some([obj[0], obj[1]]);
        let action = match phase {
            0 => {
                let above = [behind[0], behind[1], obj[2] + 0.06];
                if goal_distance(&grip[..2], &above[..2]) < 0.002 && (grip[2] - above[2]).abs() < 0.01 {
                    phase = 1;
                }
                step_to(grip, above)
            }
            1 => {
                if goal_distance(grip, &behind) < 0.002 {
                    phase = 2;
                }
                step_to(grip, behind)
            }
            2 if speed * speed >= 2.0 * decel * left => {
                phase = 3;
                [0.0, 0.0, 0.5, 0.0]
            }
            2 => {
                push = (push + PUSH_RAMP).min(0.05);
                step_to(grip, [behind[0] + ux * push, behind[1] + uy * push, obj[2]])
            }
            _ => [0.0, 0.0, 0.5, 0.0],
        };
        let (before, pushing) = ([grip[0], grip[1]], phase == 2);
        o = env.step(&action)?.obs;
        reached |= env.is_success(&o.achieved_goal, &o.desired_goal);
        if pushing {
            top_speed = top_speed.max(goal_distance(&before, &o.observation[0..2]) / DT);
        }
        reach_x = reach_x.max(o.observation[0]);
    }
    let success = env.is_success(&o.achieved_goal, &o.desired_goal);
    Ok(Outcome { success, reached, distance, top_speed, reach_x })
}

fn run(args: &Args) -> Result<(), Box<dyn Error>> {
    if args.episodes < 3 {
        return Err("--episodes must be at least 3".into());
    }
    let mut env = FetchSlide::with_default_model(RewardType::Sparse)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(args.seed);
    let starts: Vec<GoalObs> = (0..args.episodes).map(|_| env.reset(&mut rng)).collect::<Result<_, _>>()?;
    // the thirds of the starts by the goal's distance
    let mut by_distance: Vec<f64> =
        starts.iter().map(|s| goal_distance(&s.achieved_goal[..2], &s.desired_goal[..2])).collect();
    by_distance.sort_by(f64::total_cmp);
    let cut = [by_distance[args.episodes / 3], by_distance[2 * args.episodes / 3]];
    println!(
        "| deceleration assumed (m/s^2) | success | reached at some step | success, nearest third | middle third | farthest third | gripper's top speed pushing (m/s) | gripper's farthest x (m) |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for decel in DECELERATIONS {
        let (mut s, mut r, mut third, mut count) = (0, 0, [0usize; 3], [0usize; 3]);
        let (mut top, mut reach) = (0.0f64, f64::NEG_INFINITY);
        for start in &starts {
            let e = episode(&mut env, start, decel)?;
            let k = cut.iter().filter(|&&c| e.distance >= c).count();
            (s, r) = (s + e.success as usize, r + e.reached as usize);
            third[k] += e.success as usize;
            (top, reach) = (top.max(e.top_speed), reach.max(e.reach_x));
            count[k] += 1;
        }
        let rate = |a: usize, n: usize| a as f64 / n.max(1) as f64;
        println!(
            "| {decel} | {:.3} | {:.3} | {:.2} | {:.2} | {:.2} | {top:.2} | {reach:.3} |",
            rate(s, starts.len()),
            rate(r, starts.len()),
            rate(third[0], count[0]),
            rate(third[1], count[1]),
            rate(third[2], count[2])
        );
    }
    println!(
        "\nepisodes: {} (seed {}); the goal's distance from the puck: {:.3} to {:.3} m, thirds cut at {:.3} and {:.3} m",
        args.episodes,
        args.seed,
        by_distance[0],
        by_distance[args.episodes - 1],
        cut[0],
        cut[1]
    );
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
