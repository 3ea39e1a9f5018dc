//! Loads a trained policy from a checkpoint, on its own, and reports its deterministic success
//! over K fresh episodes.
//!
//! ```text
//! cargo run --release --example point_reach -- --steps 100000 --out runs/pr --checkpoint-every 10
//! cargo run --release --example evaluate -- --checkpoint runs/pr --episodes 100
//! cargo run --release --features mujoco --example evaluate -- --checkpoint runs/fetch_reach --episodes 100
//! ```
//!
//! Only the policy's tensors (`policy.*`) and the input normaliser's (`norm.*`) are read; the
//! env's name, reward type and the network's hidden sizes come from the checkpoint's `user.*`
//! metadata, which the training examples write.

mod common;

use clap::Parser;
use hippo_rl::checkpoint::{Checkpoint, Persist};
use hippo_rl::config::CorrelatedNoise;
use hippo_rl::env::{ActionSpace, GoalEnv};
use hippo_rl::envs::PointReach;
use hippo_rl::error::TrainError;
use hippo_rl::nn::{GaussianPolicy, Precision};
use hippo_rl::normalize::InputNorm;
use hippo_rl::policy::Policy;
use hippo_rl::trainer::{EvalEpisode, Evaluation, evaluate_each, evaluate_each_sampled, evaluate_each_with_noise};
use rand::SeedableRng;
use std::error::Error;
use std::path::PathBuf;
use std::process::ExitCode;

/// Evaluate a checkpoint's policy with deterministic (mean) actions.
#[derive(Parser)]
struct Args {
    /// A checkpoint file, or a run folder holding `checkpoint.safetensors`.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Episodes to run.
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Seed of the episodes' goals.
    #[arg(long, default_value_t = 12345)]
    seed: u64,
    /// Also write one row per episode to this CSV file: success, return, and the desired goal,
    /// the achieved goal at the reset and at the end, one column per coordinate,
    /// `first_success`, the first step that reached the goal (empty if none did), and
    /// `highest_achieved_*`, each coordinate's highest value at any step. For FetchPush,
    /// FetchSlide and FetchPickAndPlace also where the gripper went: `gripper_closest`, its
    /// closest distance to the object at any step, `gripper_first_near`, the first step that ended
    /// with it within 5 cm of the object (empty if none did), `gripper_final_*`, its place at the
    /// end, and `gripper_final_to_object`, its distance from the object there. Last, for every
    /// env, `actions_out_of_bounds`, the share of the policy's action components beyond the
    /// action space's bounds (which the env clips), and `action_mean_0..`, each component's mean.
    #[arg(long)]
    episodes_csv: Option<PathBuf>,
    /// FetchPickAndPlace only: start every episode with the block grasped (`GraspedStarts` with
    /// share 1), to see what a policy trained with `--grasped-starts` does from such starts. Not
    /// the task's own measure.
    #[arg(long)]
    grasped_starts: bool,
    /// Act with the policy's sampled actions, as the training rollouts do, instead of its mean:
    /// what exploration reaches (e.g. how often a block is lifted), not the policy's success. The
    /// goals are those of the deterministic run with the same `--seed`. A run trained with
    /// `correlated_noise` is sampled with its noise held the same way.
    #[arg(long)]
    sampled: bool,
}

/// A gripper this near the object (m) is at it: the block's half-size is 2.5 cm.
const NEAR_THE_OBJECT: f64 = 0.05;

/// Where the gripper went in an episode of a Fetch task with an object, from its observations
/// (the gripper's place first, the object's place relative to the gripper at 6..9): its closest
/// distance to the object, the first step ending within [`NEAR_THE_OBJECT`] of it, its last place
/// and its last distance to the object.
fn gripper_cells(observations: &[Vec<f64>]) -> Vec<String> {
    let apart = |o: &Vec<f64>| o[6..9].iter().map(|x| x * x).sum::<f64>().sqrt();
    let closest = observations.iter().map(apart).fold(f64::INFINITY, f64::min);
    // observation 0 is the reset's: step t ends with observation t + 1
    let first_near = observations.iter().skip(1).position(|o| apart(o) < NEAR_THE_OBJECT);
    let last = observations.last().expect("an episode has its reset's observation");
    let mut cells = vec![closest.to_string(), first_near.map_or(String::new(), |t| t.to_string())];
    cells.extend(last[0..3].iter().map(|x| x.to_string()));
    cells.push(apart(last).to_string());
    cells
}

/// The share of an episode's action components beyond `bounds`, and each component's mean.
fn action_cells(actions: &[Vec<f64>], bounds: &ActionSpace, dim: usize) -> Vec<String> {
    let n = actions.len().max(1) as f64;
    let mut clipped = vec![0.0; dim];
    let out: usize = actions
        .iter()
        .map(|a| {
            bounds.clip_into(a, &mut clipped);
            a.iter().zip(&clipped).filter(|(x, c)| x != c).count()
        })
        .sum();
    let mut cells = vec![(out as f64 / (n * dim.max(1) as f64)).to_string()];
    cells.extend((0..dim).map(|i| (actions.iter().map(|a| a[i]).sum::<f64>() / n).to_string()));
    cells
}

/// The `--episodes-csv` table: a header and one row per episode; with the gripper's columns
/// ([`gripper_cells`]) where `with_gripper`.
fn episodes_csv(each: &[EvalEpisode], with_gripper: bool, bounds: &ActionSpace) -> String {
    let dim = each.first().map_or(0, |e| e.desired_goal.len());
    let mut header = vec!["episode".to_string(), "success".into(), "return".into()];
    for what in ["desired", "start_achieved", "final_achieved"] {
        header.extend((0..dim).map(|i| format!("{what}_{i}")));
    }
    header.push("first_success".into());
    header.extend((0..dim).map(|i| format!("highest_achieved_{i}")));
    if with_gripper {
        header.extend(
            ["gripper_closest", "gripper_first_near", "gripper_final_0", "gripper_final_1", "gripper_final_2"]
                .map(String::from),
        );
        header.push("gripper_final_to_object".into());
    }
    let adim = each.first().and_then(|e| e.actions.first()).map_or(0, Vec::len);
    header.push("actions_out_of_bounds".into());
    header.extend((0..adim).map(|i| format!("action_mean_{i}")));
    let mut out = header.join(",") + "\n";
    for (i, e) in each.iter().enumerate() {
        let mut row = vec![i.to_string(), (e.success as u8).to_string(), e.ret.to_string()];
        for goal in [&e.desired_goal, &e.start_achieved, &e.final_achieved] {
            row.extend(goal.iter().map(|x| x.to_string()));
        }
        row.push(e.first_success.map_or(String::new(), |t| t.to_string()));
        row.extend(e.highest_achieved.iter().map(|x| x.to_string()));
        if with_gripper {
            row.extend(gripper_cells(&e.observations));
        }
        row.extend(action_cells(&e.actions, bounds, adim));
        out += &(row.join(",") + "\n");
    }
    out
}

fn run(args: &Args) -> Result<(), Box<dyn Error>> {
    if args.episodes == 0 {
        return Err("--episodes must be at least 1".into());
    }
    let path = common::checkpoint_path(&args.checkpoint);
    let ck = Checkpoint::read(&path)?;
    let user = ck.user_metadata();
    let env_name = user.get("env").cloned().unwrap_or_default();
    let reward = common::checkpoint_reward(&ck)?;
    if args.grasped_starts {
        return match env_name.as_str() {
            #[cfg(feature = "mujoco")]
            "FetchPickAndPlace" | "FetchPickAndPlaceGraspedStarts" => {
                eprintln!("{}: evaluating from grasped starts only (not FetchPickAndPlace's measure)", path.display());
                let env = hippo_rl::envs::FetchPickAndPlace::with_default_model(reward)?;
                report(args, &ck, &path, hippo_rl::envs::GraspedStarts::new(env, 1.0)?)
            }
            _ => Err(format!("--grasped-starts is for FetchPickAndPlace, not `{env_name}`").into()),
        };
    }
    // trained on episodes cut at their first success (HTRPO's), measured on the plain task's whole
    // episodes: the share that reached the goal at some step (`first_success`) is the cut episodes'
    let env_name = match env_name.strip_suffix("EndAtSuccess") {
        Some(task) if task.starts_with("Fetch") => {
            eprintln!(
                "{}: trained on episodes cut at their first success; evaluating on {task}'s whole episodes (the \
                 --episodes-csv column first_success gives the cut episodes' success)",
                path.display()
            );
            task.to_string()
        }
        _ => env_name,
    };
    match env_name.as_str() {
        "PointReach" => report(args, &ck, &path, PointReach::new(reward)),
        #[cfg(feature = "mujoco")]
        "FetchReach" => report(args, &ck, &path, hippo_rl::envs::FetchReach::with_default_model(reward)?),
        #[cfg(feature = "mujoco")]
        "FetchPush" => report(args, &ck, &path, hippo_rl::envs::FetchPush::with_default_model(reward)?),
        #[cfg(feature = "mujoco")]
        "FetchSlide" => report(args, &ck, &path, hippo_rl::envs::FetchSlide::with_default_model(reward)?),
        #[cfg(feature = "mujoco")]
        "FetchPickAndPlace" => report(args, &ck, &path, hippo_rl::envs::FetchPickAndPlace::with_default_model(reward)?),
        // trained with grasped starts, measured on the plain task's starts
        #[cfg(feature = "mujoco")]
        "FetchPickAndPlaceGraspedStarts" => {
            eprintln!("{}: trained with grasped starts; evaluating on FetchPickAndPlace's own starts", path.display());
            report(args, &ck, &path, hippo_rl::envs::FetchPickAndPlace::with_default_model(reward)?)
        }
        // trained with every goal on the table (the pick_and_place_parts example), measured on the
        // plain task: `cargo xtask aim` splits its successes by goals on the table and in the air
        #[cfg(feature = "mujoco")]
        "FetchPickAndPlaceTableGoals" => {
            eprintln!(
                "{}: trained with every goal on the table; evaluating on FetchPickAndPlace's own goals",
                path.display()
            );
            report(args, &ck, &path, hippo_rl::envs::FetchPickAndPlace::with_default_model(reward)?)
        }
        #[cfg(feature = "mujoco")]
        name @ ("FetchPickAndPlaceClosedFingers" | "FetchPickAndPlaceTableGoalsClosedFingers") => Err(format!(
            "{}: `{name}` was trained with its fingers held closed, so its fourth action means nothing on \
             FetchPickAndPlace; the periodic evaluations in its metrics.csv (on the variant) are its measure",
            path.display()
        )
        .into()),
        #[cfg(not(feature = "mujoco"))]
        name if name.starts_with("Fetch") => {
            Err(format!("this checkpoint is of {name}: rebuild with `--features mujoco`").into())
        }
        other => Err(format!("{}: unknown env `{other}` in its `user.env` metadata", path.display()).into()),
    }
}

fn report<E: GoalEnv>(args: &Args, ck: &Checkpoint, path: &std::path::Path, mut env: E) -> Result<(), Box<dyn Error>> {
    let user = ck.user_metadata();
    let hidden = common::parse_hidden(user.get("hidden").map_or("", String::as_str))?;
    let spec = env.spec().clone();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let mut policy = GaussianPolicy::new(spec.obs_dim, spec.goal_dim, spec.action_dim(), &hidden, &mut rng);
    if user.get("std").map(String::as_str) == Some(common::STATE_DEPENDENT_STD) {
        policy = policy.with_state_dependent_std();
    }
    let mut norm = InputNorm::new(spec.obs_dim, spec.goal_dim, 10.0, true);
    norm.load_state("norm.", &ck.tensors).map_err(|e| e.in_file(path))?;
    let (episodes, mut goals) = (&args.episodes, rand_chacha::ChaCha8Rng::seed_from_u64(args.seed));
    let acting = match (args.sampled, trained_noise(ck)?) {
        (false, _) => Acting::Mode,
        (true, None) => Acting::Sampled,
        (true, Some(noise)) => {
            eprintln!(
                "{}: sampling with the noise held over steps (rho {}, dimensions {}), as it trained",
                path.display(),
                noise.rho,
                noise.dims.as_ref().map_or("all".to_string(), |d| format!("{d:?}"))
            );
            Acting::Held(noise)
        }
    };
    let t0 = std::time::Instant::now();
    // the policy in the precision it was trained in
    let (e, each) = match common::checkpoint_precision(ck)? {
        Precision::F64 => {
            policy.load_state("policy.", &ck.tensors).map_err(|e| e.in_file(path))?;
            episodes_of(&acting, &mut env, &mut policy, &norm, *episodes, &mut goals)?
        }
        Precision::F32 => {
            let mut policy = policy.cast::<f32>();
            policy.load_state("policy.", &ck.tensors).map_err(|e| e.in_file(path))?;
            episodes_of(&acting, &mut env, &mut policy, &norm, *episodes, &mut goals)?
        }
        other => return Err(format!("{}: the examples do not build {other} networks", path.display()).into()),
    };
    if let Some(file) = &args.episodes_csv {
        // the Fetch tasks with an object: the gripper's place, then the object's, then the object's
        // place relative to the gripper
        let with_gripper = user
            .get("env")
            .is_some_and(|e| ["FetchPush", "FetchSlide", "FetchPickAndPlace"].iter().any(|t| e.starts_with(t)))
            && spec.obs_dim == 25;
        std::fs::write(file, episodes_csv(&each, with_gripper, &spec.action_space))
            .map_err(|e| format!("cannot write {}: {e}", file.display()))?;
        println!("episodes: {}", file.display());
    }
    println!(
        "{} ({} on {} {}, seed {}, trained {} env steps): {} success {:.3} over {episodes} episodes (goal reached at some step: {:.3}), mean \
         return {:.2}, final distance to the goal {:.3}, achieved goal moved {:.3} ({:.1} s)",
        path.display(),
        user.get("algo").map_or("?", String::as_str),
        user.get("reward").map_or("?", String::as_str),
        user.get("env").map_or("?", String::as_str),
        user.get("seed").map_or("?", String::as_str),
        user.get("timesteps").map_or("?", String::as_str),
        if args.sampled { "sampled-action" } else { "deterministic" },
        e.success_rate,
        e.reached_rate,
        e.mean_return,
        e.final_distance,
        e.goal_travel,
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

/// How the evaluated policy acts.
#[derive(Clone)]
enum Acting {
    /// Its mean.
    Mode,
    /// Its sampled actions, fresh noise every step.
    Sampled,
    /// Its sampled actions, the noise held over steps as the run's `correlated_noise` held it.
    Held(CorrelatedNoise),
}

/// The run's `correlated_noise`, from the trainer's state in the checkpoint's metadata (`None`
/// for a run without it, or a checkpoint that does not hold the trainer's state).
fn trained_noise(ck: &Checkpoint) -> Result<Option<CorrelatedNoise>, Box<dyn Error>> {
    let Ok(state) = ck.meta("trainer") else { return Ok(None) };
    let state: serde_json::Value = serde_json::from_str(state)?;
    match state.pointer("/config/correlated_noise") {
        None | Some(serde_json::Value::Null) => Ok(None),
        Some(v) => Ok(Some(serde_json::from_value(v.clone())?)),
    }
}

/// The episodes of a deterministic evaluation, or of one with sampled actions.
fn episodes_of<E: GoalEnv, P: Policy>(
    acting: &Acting,
    env: &mut E,
    policy: &mut P,
    norm: &InputNorm,
    episodes: usize,
    goals: &mut rand_chacha::ChaCha8Rng,
) -> Result<(Evaluation, Vec<EvalEpisode>), TrainError> {
    match acting {
        Acting::Mode => evaluate_each(env, policy, norm, episodes, goals, 0),
        Acting::Sampled => evaluate_each_sampled(env, policy, norm, episodes, goals, 0),
        Acting::Held(noise) => evaluate_each_with_noise(env, policy, norm, episodes, goals, 0, noise),
    }
}

fn main() -> ExitCode {
    let args = Args::parse();
    common::exit(run(&args))
}
