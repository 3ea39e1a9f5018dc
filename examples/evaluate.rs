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
use hippo_rl::env::GoalEnv;
use hippo_rl::envs::PointReach;
use hippo_rl::error::TrainError;
use hippo_rl::nn::{GaussianPolicy, Precision};
use hippo_rl::normalize::InputNorm;
use hippo_rl::policy::Policy;
use hippo_rl::trainer::{EvalEpisode, Evaluation, evaluate_each, evaluate_each_sampled};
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
    /// `highest_achieved_*`, each coordinate's highest value at any step.
    #[arg(long)]
    episodes_csv: Option<PathBuf>,
    /// FetchPickAndPlace only: start every episode with the block grasped (`GraspedStarts` with
    /// share 1), to see what a policy trained with `--grasped-starts` does from such starts. Not
    /// the task's own measure.
    #[arg(long)]
    grasped_starts: bool,
    /// Act with the policy's sampled actions, as the training rollouts do, instead of its mean:
    /// what exploration reaches (e.g. how often a block is lifted), not the policy's success. The
    /// goals are those of the deterministic run with the same `--seed`.
    #[arg(long)]
    sampled: bool,
}

/// The `--episodes-csv` table: a header and one row per episode.
fn episodes_csv(each: &[EvalEpisode]) -> String {
    let dim = each.first().map_or(0, |e| e.desired_goal.len());
    let mut header = vec!["episode".to_string(), "success".into(), "return".into()];
    for what in ["desired", "start_achieved", "final_achieved"] {
        header.extend((0..dim).map(|i| format!("{what}_{i}")));
    }
    header.push("first_success".into());
    header.extend((0..dim).map(|i| format!("highest_achieved_{i}")));
    let mut out = header.join(",") + "\n";
    for (i, e) in each.iter().enumerate() {
        let mut row = vec![i.to_string(), (e.success as u8).to_string(), e.ret.to_string()];
        for goal in [&e.desired_goal, &e.start_achieved, &e.final_achieved] {
            row.extend(goal.iter().map(|x| x.to_string()));
        }
        row.push(e.first_success.map_or(String::new(), |t| t.to_string()));
        row.extend(e.highest_achieved.iter().map(|x| x.to_string()));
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
    let t0 = std::time::Instant::now();
    // the policy in the precision it was trained in
    let (e, each) = match common::checkpoint_precision(ck)? {
        Precision::F64 => {
            policy.load_state("policy.", &ck.tensors).map_err(|e| e.in_file(path))?;
            episodes_of(args.sampled, &mut env, &mut policy, &norm, *episodes, &mut goals)?
        }
        Precision::F32 => {
            let mut policy = policy.cast::<f32>();
            policy.load_state("policy.", &ck.tensors).map_err(|e| e.in_file(path))?;
            episodes_of(args.sampled, &mut env, &mut policy, &norm, *episodes, &mut goals)?
        }
        other => return Err(format!("{}: the examples do not build {other} networks", path.display()).into()),
    };
    if let Some(file) = &args.episodes_csv {
        std::fs::write(file, episodes_csv(&each)).map_err(|e| format!("cannot write {}: {e}", file.display()))?;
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

/// The episodes of a deterministic evaluation, or of one with sampled actions.
fn episodes_of<E: GoalEnv, P: Policy>(
    sampled: bool,
    env: &mut E,
    policy: &mut P,
    norm: &InputNorm,
    episodes: usize,
    goals: &mut rand_chacha::ChaCha8Rng,
) -> Result<(Evaluation, Vec<EvalEpisode>), TrainError> {
    if sampled {
        evaluate_each_sampled(env, policy, norm, episodes, goals, 0)
    } else {
        evaluate_each(env, policy, norm, episodes, goals, 0)
    }
}

fn main() -> ExitCode {
    let args = Args::parse();
    common::exit(run(&args))
}
