//! Train PPO or HIPPO on `PointReach` and write `metrics.csv` and `summary.json`.
//!
//! ```text
//! cargo run --release --example point_reach -- --algo hippo --reward sparse --steps 200000 --seed 1 --out runs/h
//! ```

use clap::{Parser, ValueEnum};
use hippo_rl::config::{Algo, HippoConfig};
use hippo_rl::envs::{PointReach, RewardType};
use hippo_rl::nn::{GaussianPolicy, ValueNet};
use hippo_rl::observe::{CsvObserver, Observer, ProgressObserver, RunSummary, SummaryObserver};
use hippo_rl::trainer::Trainer;
use rand::SeedableRng;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Clone, Copy, ValueEnum)]
enum AlgoArg {
    Ppo,
    Hippo,
}

#[derive(Clone, Copy, ValueEnum)]
enum RewardArg {
    Sparse,
    Dense,
}

/// Train PPO or HIPPO on the PointReach goal env.
#[derive(Parser)]
struct Args {
    /// Algorithm.
    #[arg(long, value_enum, default_value = "hippo")]
    algo: AlgoArg,
    /// Reward type.
    #[arg(long, value_enum, default_value = "sparse")]
    reward: RewardArg,
    /// Env steps to train for.
    #[arg(long, default_value_t = 200_000)]
    steps: u64,
    /// Seed of every random draw.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output folder (created).
    #[arg(long, default_value = "runs/point_reach")]
    out: PathBuf,
    /// A JSON config (fields of `HippoConfig`; --algo, --steps and --seed override it).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Number of actors (envs).
    #[arg(long, default_value_t = 1)]
    n_envs: usize,
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            let mut src = std::error::Error::source(&*e);
            while let Some(s) = src {
                eprintln!("  caused by: {s}");
                src = s.source();
            }
            ExitCode::FAILURE
        }
    }
}

fn run(args: Args) -> Result<(), Box<dyn std::error::Error>> {
    let mut cfg = match &args.config {
        Some(p) => {
            let text = std::fs::read_to_string(p).map_err(|e| format!("cannot read config {}: {e}", p.display()))?;
            serde_json::from_str::<HippoConfig>(&text).map_err(|e| format!("config {}: {e}", p.display()))?
        }
        None => HippoConfig::default(),
    };
    cfg.algo = match args.algo {
        AlgoArg::Ppo => Algo::Ppo,
        AlgoArg::Hippo => Algo::Hippo,
    };
    cfg.total_timesteps = args.steps;
    cfg.seed = args.seed;
    let cfg = cfg.check()?;
    if args.n_envs == 0 {
        return Err("--n-envs must be at least 1".into());
    }
    let reward = match args.reward {
        RewardArg::Sparse => RewardType::Sparse,
        RewardArg::Dense => RewardType::Dense,
    };
    std::fs::create_dir_all(&args.out).map_err(|e| format!("cannot create {}: {e}", args.out.display()))?;

    let env = PointReach::new(reward);
    let mut init_rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
    let policy = GaussianPolicy::new(6, 3, 3, &[64, 64], &mut init_rng);
    let value = ValueNet::new(6, 3, &[64, 64], &mut init_rng);
    let envs = vec![env.clone(); args.n_envs];
    let mut trainer = Trainer::new(cfg.clone(), envs, Some(env), policy, value)?;
    let iterations = trainer.planned_iterations();

    let summary = RunSummary {
        algo: cfg.algo.to_string(),
        env: "PointReach".into(),
        reward: match reward {
            RewardType::Sparse => "sparse".into(),
            RewardType::Dense => "dense".into(),
        },
        seed: cfg.seed,
        config: serde_json::to_value(cfg.get())?,
        ..Default::default()
    };
    let mut observers: Vec<Box<dyn Observer>> = vec![
        Box::new(CsvObserver::create(args.out.join("metrics.csv"))?),
        Box::new(SummaryObserver::new(args.out.join("summary.json"), summary)),
        Box::new(ProgressObserver::new(cfg.total_timesteps)),
    ];
    let stats = trainer.run(iterations, &mut observers)?;
    if let Some(last) = stats.last() {
        eprintln!(
            "{} on sparse={} PointReach: {} steps in {:.1}s ({:.0} steps/s), success {:.2}, eval success {}",
            cfg.algo,
            matches!(reward, RewardType::Sparse),
            last.timesteps,
            last.wall_s,
            last.env_steps_per_s,
            last.success_rate,
            last.eval_success_rate.map_or("-".into(), |e| format!("{e:.2}")),
        );
    }
    println!("{}", args.out.join("summary.json").display());
    Ok(())
}
