//! Train PPO or HIPPO on a Fetch task (MuJoCo 3.17, faithful to gymnasium-robotics `Fetch*-v4`):
//! reach, push, slide or pick-and-place; writes `metrics.csv`, `summary.json` and `curve.svg`.
//!
//! ```text
//! cargo xtask setup      # once: MuJoCo and the Fetch assets
//! cargo run --release --features mujoco --example fetch -- --task push --algo hippo --reward sparse --steps 2000000 --seed 1 --out runs/push
//! ```
//!
//! Without `--preset`, each task trains with the preset that did best on it here: `defaults` for
//! reach (`HippoConfig::default()`, 64 x 64 networks, std 1), `fetch-slide` for slide
//! (`HippoConfig::fetch_slide()`, 3 x 256 networks in f32, initial log-std -0.5; it learns slide,
//! not yet to the target), `fetch` for push (`HippoConfig::fetch()`, 64 x 64 networks, initial
//! log-std -0.5; it solves push) and `fetch-pick-and-place` for pick-and-place
//! (`HippoConfig::fetch_pick_and_place()`, 64 x 64 networks, initial log-std `-0.5,-0.5,-0.5,-3`
//! and mean `0,0,0,-0.05`; it learns the goals on the table, not yet those in the air).
//! The run says at its start which one it uses; `--config`, `--hidden`, `--precision` and
//! `--log-std-init` replace parts of it. With `--resume DIR` the task comes from the checkpoint (a `--task` that disagrees
//! is an error).
//!
//! `--end-at-success` trains and evaluates on another task: each episode ends at its first success
//! (HTRPO's monitor), so an object that passes through the target counts. Its runs are recorded as
//! `FetchSlideEndAtSuccess` and so on, never as the Fetch-v4 task.
//!
//! `--grasped-starts` (pick-and-place only) trains with half of the episodes started with the
//! block between the closed fingers (`GraspedStarts`, as HER did) and evaluates on the plain
//! task. Its runs are recorded as `FetchPickAndPlaceGraspedStarts`: a labelled variant, not a
//! result on `FetchPickAndPlace-v4`.

mod common;

use clap::{Parser, ValueEnum};
use hippo_rl::checkpoint::Checkpoint;
use hippo_rl::env::GoalEnv;
use hippo_rl::envs::{EndAtSuccess, Fetch, FetchTask, GraspedStarts, PickAndPlace, Push, Reach, Slide};
use rand::SeedableRng;
use std::error::Error;
use std::process::ExitCode;

#[derive(Clone, Copy, PartialEq, Eq, Debug, ValueEnum)]
enum Task {
    Reach,
    Push,
    Slide,
    PickAndPlace,
}

/// The `--preset` values.
#[derive(Clone, Copy, PartialEq, Eq, Debug, ValueEnum)]
enum PresetArg {
    /// The preset the grids ran for the task: `defaults` for reach, `fetch` for push,
    /// `fetch-slide` for slide, `fetch-pick-and-place` for pick-and-place.
    Task,
    /// `HippoConfig::default()`, 64 x 64 networks, std 1.
    Defaults,
    /// `HippoConfig::paper()`, 64 x 64 networks, std 1.
    Paper,
    /// `HippoConfig::fetch_manipulation()`, 64 x 64 networks, initial log-std -0.5.
    FetchManipulation,
    /// `HippoConfig::fetch()`, 64 x 64 networks, initial log-std -0.5.
    Fetch,
    /// `HippoConfig::fetch_slide()`, 3 x 256 networks in f32, initial log-std -0.5.
    FetchSlide,
    /// `HippoConfig::fetch_pick_and_place()`, 64 x 64 networks, initial log-std
    /// `-0.5,-0.5,-0.5,-3` and mean `0,0,0,-0.05` (a policy of four action dimensions).
    FetchPickAndPlace,
}

impl Task {
    /// The preset that the grids proved for this task (docs/results.md for reach,
    /// docs/results-manipulation.md for the others).
    fn preset(self) -> common::Preset {
        common::Preset::for_fetch_task(self.env_name()).unwrap_or_else(common::Preset::defaults)
    }

    /// The env name recorded in summaries and checkpoints (gymnasium's, without version).
    fn env_name(self) -> &'static str {
        match self {
            Task::Reach => Reach::PARAMS.name,
            Task::Push => Push::PARAMS.name,
            Task::Slide => Slide::PARAMS.name,
            Task::PickAndPlace => PickAndPlace::PARAMS.name,
        }
    }

    /// The task and its variant, from a recorded env name.
    fn from_env_name(name: &str) -> Option<(Task, Variant)> {
        let (base, variant) = [(END_AT_SUCCESS, Variant::EndAtSuccess), (GRASPED_STARTS, Variant::GraspedStarts)]
            .into_iter()
            .find_map(|(suffix, v)| name.strip_suffix(suffix).map(|b| (b, v)))
            .unwrap_or((name, Variant::Plain));
        let task =
            [Task::Reach, Task::Push, Task::Slide, Task::PickAndPlace].into_iter().find(|t| t.env_name() == base)?;
        (variant != Variant::GraspedStarts || task == Task::PickAndPlace).then_some((task, variant))
    }
}

/// Which task a run trains on: the Fetch-v4 task, or an easier variant recorded under its own name.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Variant {
    /// `Fetch*-v4` itself.
    Plain,
    /// Each episode ends at its first success, in training and evaluation (`--end-at-success`).
    EndAtSuccess,
    /// Half of the training episodes start grasped; evaluation on the plain task (`--grasped-starts`).
    GraspedStarts,
}

/// What a run with `--end-at-success` appends to its env's name (`FetchSlideEndAtSuccess`).
const END_AT_SUCCESS: &str = "EndAtSuccess";

/// What a run with `--grasped-starts` appends to its env's name (`FetchPickAndPlaceGraspedStarts`).
const GRASPED_STARTS: &str = "GraspedStarts";

/// The share of training episodes a `--grasped-starts` run starts grasped (HER's half).
const GRASPED_SHARE: f64 = 0.5;

/// Train PPO or HIPPO on a Fetch task; writes DIR/metrics.csv, DIR/summary.json and DIR/curve.svg
/// (and DIR/checkpoint.safetensors with --checkpoint-every).
#[derive(Parser)]
struct FetchArgs {
    /// The Fetch task (default reach; with --resume, the checkpoint's).
    #[arg(long, value_enum)]
    task: Option<Task>,
    /// Train nothing: draw this many starts (resets, with --seed) and write the share that are
    /// already solved (the achieved goal within the threshold of the goal) to OUT/start_solved.json.
    #[arg(long, value_name = "EPISODES", conflicts_with = "resume")]
    start_solved: Option<u64>,
    /// The defaults the run trains with (settings, widths, initial log-std); a resumed run keeps
    /// its checkpoint's settings.
    #[arg(long, value_enum, default_value = "task", conflicts_with = "resume")]
    preset: PresetArg,
    /// End each episode at its first success, in training and evaluation (HTRPO's episodes: an
    /// object that passes through the target counts). Another, easier task than Fetch*-v4; its runs
    /// are recorded as e.g. `FetchSlideEndAtSuccess`. A resumed run keeps its checkpoint's.
    #[arg(long, conflicts_with = "resume")]
    end_at_success: bool,
    /// Pick-and-place only: start half of the training episodes with the block between the closed
    /// fingers (HER's help for exploring the grasp), and evaluate on the plain task. An easier
    /// task than FetchPickAndPlace-v4; its runs are recorded as `FetchPickAndPlaceGraspedStarts`.
    #[arg(long, conflicts_with_all = ["resume", "end_at_success"])]
    grasped_starts: bool,
    #[command(flatten)]
    common: common::Args,
}

/// The share of drawn starts that are already successes: what a policy that never moves the object
/// scores, about.
fn start_solved<T: FetchTask>(args: &common::Args, episodes: u64) -> Result<(), Box<dyn Error>> {
    if episodes == 0 {
        return Err("--start-solved needs at least 1 episode".into());
    }
    let out = args.out.clone().ok_or("--out is needed")?;
    std::fs::create_dir_all(&out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
    let mut env = Fetch::<T>::with_default_model(args.reward_type())?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(args.seed);
    let mut solved = 0u64;
    for _ in 0..episodes {
        let obs = env.reset(&mut rng)?;
        solved += u64::from(env.is_success(&obs.achieved_goal, &obs.desired_goal));
    }
    let share = solved as f64 / episodes as f64;
    let file = out.join("start_solved.json");
    let json = serde_json::json!({ "env": T::PARAMS.name, "episodes": episodes, "solved": solved, "share": share, "seed": args.seed });
    std::fs::write(&file, format!("{json}\n"))?;
    println!("{}: {solved} of {episodes} drawn starts already solved ({share:.4}); {}", T::PARAMS.name, file.display());
    Ok(())
}

fn run<T: FetchTask>(args: &common::Args, preset: &common::Preset, variant: Variant) -> Result<(), Box<dyn Error>> {
    let model = Fetch::<T>::load_default_model()?; // loaded once, shared by every env
    if variant == Variant::EndAtSuccess {
        let name = format!("{}{END_AT_SUCCESS}", T::PARAMS.name);
        return common::train_from::<_, hippo_rl::nn::GaussianPolicy>(args, &name, preset, |reward| {
            Ok(EndAtSuccess::new(Fetch::<T>::new(model.clone(), reward)?))
        });
    }
    common::train_from::<_, hippo_rl::nn::GaussianPolicy>(args, T::PARAMS.name, preset, |reward| {
        Ok(Fetch::<T>::new(model.clone(), reward)?)
    })
}

/// FetchPickAndPlace trained with grasped starts, evaluated without.
fn run_grasped(args: &common::Args, preset: &common::Preset) -> Result<(), Box<dyn Error>> {
    let model = Fetch::<PickAndPlace>::load_default_model()?;
    let name = format!("{}{GRASPED_STARTS}", PickAndPlace::PARAMS.name);
    let with_share = |share: f64| {
        let model = model.clone();
        move |reward| Ok(GraspedStarts::new(Fetch::<PickAndPlace>::new(model.clone(), reward)?, share)?)
    };
    common::train_and_evaluate_on::<_, hippo_rl::nn::GaussianPolicy>(
        args,
        &name,
        preset,
        with_share(GRASPED_SHARE),
        with_share(0.0),
    )
}

fn main() -> ExitCode {
    let args = FetchArgs::parse();
    common::exit((|| {
        let (task, variant) = match &args.common.resume {
            Some(dir) => {
                let path = common::checkpoint_path(dir);
                let ck = Checkpoint::read(&path)?;
                let env = ck.user_metadata().get("env").cloned().unwrap_or_default();
                let saved = Task::from_env_name(&env)
                    .ok_or_else(|| format!("{} was saved by a run on `{env}`, not a Fetch task", path.display()))?;
                if let Some(asked) = args.task.filter(|&t| t != saved.0) {
                    return Err(format!("--task {asked:?} but {} was saved by a run on {env}", path.display()).into());
                }
                saved
            }
            None => {
                let task = args.task.unwrap_or(Task::Reach);
                let variant = if args.end_at_success {
                    Variant::EndAtSuccess
                } else if args.grasped_starts {
                    if task != Task::PickAndPlace {
                        return Err(format!("--grasped-starts is for --task pick-and-place, not {task:?}").into());
                    }
                    Variant::GraspedStarts
                } else {
                    Variant::Plain
                };
                (task, variant)
            }
        };
        if let Some(n) = args.start_solved {
            return match task {
                Task::Reach => start_solved::<Reach>(&args.common, n),
                Task::Push => start_solved::<Push>(&args.common, n),
                Task::Slide => start_solved::<Slide>(&args.common, n),
                Task::PickAndPlace => start_solved::<PickAndPlace>(&args.common, n),
            };
        }
        let preset = match args.preset {
            PresetArg::Task => task.preset(),
            PresetArg::Defaults => common::Preset::defaults(),
            PresetArg::Paper => common::Preset::paper(),
            PresetArg::FetchManipulation => common::Preset::fetch_manipulation(),
            PresetArg::Fetch => common::Preset::fetch(),
            PresetArg::FetchSlide => common::Preset::fetch_slide(),
            PresetArg::FetchPickAndPlace => common::Preset::fetch_pick_and_place(),
        };
        match task {
            Task::PickAndPlace if variant == Variant::GraspedStarts => run_grasped(&args.common, &preset),
            Task::Reach => run::<Reach>(&args.common, &preset, variant),
            Task::Push => run::<Push>(&args.common, &preset, variant),
            Task::Slide => run::<Slide>(&args.common, &preset, variant),
            Task::PickAndPlace => run::<PickAndPlace>(&args.common, &preset, variant),
        }
    })())
}
