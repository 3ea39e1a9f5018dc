//! What the `point_reach` and `fetch_reach` examples share: the command line, the run with its
//! observers, the printed result and the plot.

use clap::{Parser, ValueEnum};
use hippo_rl::config::{Algo, HippoConfig};
use hippo_rl::env::GoalEnv;
use hippo_rl::envs::RewardType;
use hippo_rl::nn::{GaussianPolicy, ValueNet};
use hippo_rl::observe::{CsvObserver, CurveObserver, Observer, ProgressObserver, RunSummary, SummaryObserver};
use hippo_rl::trainer::Trainer;
use rand::SeedableRng;
use std::error::Error;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Clone, Copy, ValueEnum)]
pub enum AlgoArg {
    Ppo,
    Hippo,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum RewardArg {
    Sparse,
    Dense,
}

/// Train PPO or HIPPO on a goal env; writes DIR/metrics.csv, DIR/summary.json and DIR/curve.svg.
#[derive(Parser)]
pub struct Args {
    /// Algorithm.
    #[arg(long, value_enum, default_value = "hippo")]
    pub algo: AlgoArg,
    /// Reward type.
    #[arg(long, value_enum, default_value = "sparse")]
    pub reward: RewardArg,
    /// Env steps to train for.
    #[arg(long, default_value_t = 200_000)]
    pub steps: u64,
    /// Seed of every random draw.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output folder (created).
    #[arg(long)]
    pub out: PathBuf,
    /// A JSON config (any fields of `HippoConfig`; --algo, --steps and --seed override it).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Number of actors (envs). Changes the run: each actor has its own generator.
    #[arg(long, default_value_t = 1)]
    pub n_envs: usize,
    /// Threads for the env steps and the learning (default: all cores). Never changes the results.
    #[arg(long)]
    pub threads: Option<usize>,
}

impl Args {
    pub fn reward_type(&self) -> RewardType {
        match self.reward {
            RewardArg::Sparse => RewardType::Sparse,
            RewardArg::Dense => RewardType::Dense,
        }
    }
}

/// Prints an error with its chain of causes and turns it into an exit code.
pub fn exit(result: Result<(), Box<dyn Error>>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            let mut src = e.source();
            while let Some(s) = src {
                eprintln!("  caused by: {s}");
                src = s.source();
            }
            ExitCode::FAILURE
        }
    }
}

/// Trains on envs made by `make_env` and shows the result.
pub fn train<E: GoalEnv + Send>(
    args: &Args,
    env_name: &str,
    make_env: impl Fn() -> Result<E, Box<dyn Error>>,
) -> Result<(), Box<dyn Error>> {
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
    std::fs::create_dir_all(&args.out).map_err(|e| format!("cannot create {}: {e}", args.out.display()))?;

    let envs = (0..args.n_envs).map(|_| make_env()).collect::<Result<Vec<E>, _>>()?;
    let eval_env = make_env()?;
    let spec = eval_env.spec().clone();
    let mut init_rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
    let policy = GaussianPolicy::new(spec.obs_dim, spec.goal_dim, spec.action_dim(), &[64, 64], &mut init_rng);
    let value = ValueNet::new(spec.obs_dim, spec.goal_dim, &[64, 64], &mut init_rng);
    let threads = args.threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let mut trainer = Trainer::new(cfg.clone(), envs, Some(eval_env), policy, value)?.with_threads(threads)?;
    let iterations = trainer.planned_iterations();

    let reward = match args.reward {
        RewardArg::Sparse => "sparse",
        RewardArg::Dense => "dense",
    };
    let summary = RunSummary {
        algo: cfg.algo.to_string(),
        env: env_name.into(),
        reward: reward.into(),
        seed: cfg.seed,
        config: serde_json::to_value(cfg.get())?,
        ..Default::default()
    };
    let summary_path = args.out.join("summary.json");
    let curve = args.out.join("curve.svg");
    let title = format!("{} on {reward} {env_name}, seed {}", cfg.algo, cfg.seed);
    let mut observers: Vec<Box<dyn Observer>> = vec![
        Box::new(CurveObserver::new(&curve, title)),
        Box::new(CsvObserver::create(args.out.join("metrics.csv"))?),
        Box::new(SummaryObserver::new(&summary_path, summary)),
        Box::new(ProgressObserver::new(iterations as u64 * (cfg.n_steps * args.n_envs) as u64)),
    ];
    trainer.run(iterations, &mut observers)?;
    drop(observers); // flushes the CSV

    // show the result
    let s: RunSummary = serde_json::from_str(&std::fs::read_to_string(&summary_path)?)?;
    let f2 = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.2}"));
    println!(
        "{} on {} {}, seed {}: {} env steps in {:.1} s ({:.0} env steps/s; actors {}, threads {threads})",
        s.algo, s.reward, s.env, s.seed, s.timesteps, s.wall_s, s.env_steps_per_s, args.n_envs
    );
    let peak = s.peak_rss_mib.map_or("-".to_string(), |m| format!("{m:.0} MiB"));
    println!(
        "  time: collect {:.1} s, learn {:.1} s, eval {:.1} s; peak resident memory {peak}",
        s.collect_s, s.learn_s, s.eval_s
    );
    let reached = match s.steps_to_eval_success_0_9 {
        Some(at) => format!("reached 0.9 at {at} steps, lowest after that {}", f2(s.min_eval_success_after_0_9)),
        None => "never reached 0.9".to_string(),
    };
    println!(
        "  deterministic eval success {} ({reached}); training success {:.2}",
        f2(s.eval_success_rate),
        s.final_success_rate
    );
    let g = &s.guards;
    println!(
        "  guards: {} relabelled samples dropped by the log-ratio bound, {} non-finite, {} dual-clipped, {} skipped updates",
        g.dropped_log_ratio, g.dropped_non_finite, g.dual_clipped, g.skipped_updates
    );
    println!("  metrics: {}", args.out.join("metrics.csv").display());
    println!("  summary: {}", summary_path.display());
    println!("  curve:   {}", curve.display());
    Ok(())
}
