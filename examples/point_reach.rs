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
    trainer.run(iterations, &mut observers)?;
    drop(observers); // flushes the CSV

    // show the result
    let path = args.out.join("summary.json");
    let text = std::fs::read_to_string(&path)?;
    let s: RunSummary = serde_json::from_str(&text)?;
    let f2 = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.2}"));
    println!(
        "{} on {} {}, seed {}: {} env steps in {:.1} s ({:.0} env steps/s)",
        s.algo, s.reward, s.env, s.seed, s.timesteps, s.wall_s, s.env_steps_per_s
    );
    println!(
        "  deterministic eval success {} (first >= 0.9 at {} steps, lowest after that {}); training success {:.2}",
        f2(s.eval_success_rate),
        s.steps_to_eval_success_0_9.map_or("never".to_string(), |v| v.to_string()),
        f2(s.min_eval_success_after_0_9),
        s.final_success_rate
    );
    let g = &s.guards;
    println!(
        "  guards: {} relabelled samples dropped by the log-ratio bound, {} non-finite, {} dual-clipped, {} skipped updates",
        g.dropped_log_ratio, g.dropped_non_finite, g.dual_clipped, g.skipped_updates
    );
    println!("  metrics: {}", args.out.join("metrics.csv").display());
    println!("  summary: {}", path.display());
    Ok(())
}
