//! What the `point_reach` and `fetch_reach` examples share: the command line, the run with its
//! observers, the printed result and the plot.
#![allow(dead_code)] // each example uses part of it

use clap::{Parser, ValueEnum};
use hippo_rl::checkpoint::Checkpoint;
use hippo_rl::checkpoint::Persist;
use hippo_rl::config::{Algo, GoalInput, HippoConfig};
use hippo_rl::env::{EnvSpec, GoalEnv};
use hippo_rl::envs::RewardType;
use hippo_rl::nn::{CategoricalPolicy, GaussianPolicy, Precision, Real, ValueNet};
use hippo_rl::observe::{
    CsvObserver, CurveObserver, FnObserver, Observer, ProgressObserver, RunSummary, SummaryObserver,
};
use hippo_rl::policy::Policy;
use hippo_rl::stats::IterationStats;
use hippo_rl::trainer::{Checkpointing, RunEnd, RunOptions, StopFlag, Trainer};
use rand::SeedableRng;
use std::collections::BTreeMap;
use std::error::Error;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// The exit status of a run stopped by a signal (128 + SIGINT's number, as shells report it).
pub const INTERRUPTED_EXIT: u8 = 130;

/// A run that was stopped by a signal before its end: the message says how to resume.
#[derive(Debug)]
pub struct Interrupted(pub String);

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl Error for Interrupted {}

/// The MPI job this process is a rank of: with feature `mpi`, when it was started by `mpirun`
/// (OpenMPI), `mpiexec` (MPICH, Intel MPI) or `srun` (through PMI/PMIx); `None` otherwise, and
/// always without the feature. Every rank runs the same command line.
fn job_group() -> Result<Option<std::sync::Arc<dyn hippo_rl::collective::Collective + Send + Sync>>, Box<dyn Error>> {
    let launched = ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_RANK"].iter().any(|v| std::env::var_os(v).is_some());
    if !launched {
        return Ok(None);
    }
    #[cfg(feature = "mpi")]
    {
        Ok(Some(std::sync::Arc::new(hippo_rl::collective::Mpi::init()?)))
    }
    #[cfg(not(feature = "mpi"))]
    {
        eprintln!(
            "warning: started by an MPI launcher, but this example was built without the `mpi` feature: \
             every process trains on its own"
        );
        Ok(None)
    }
}

/// Catches SIGINT, SIGTERM and SIGHUP ([`StopFlag::on_ctrl_c`]): the first asks the run to stop
/// after the iteration in progress, a second one quits at once.
fn stop_flag() -> StopFlag {
    StopFlag::on_ctrl_c().unwrap_or_else(|e| {
        eprintln!("warning: {e}; an interrupt will stop the run without a checkpoint");
        StopFlag::new()
    })
}

#[derive(Clone, Copy, ValueEnum)]
pub enum AlgoArg {
    Ppo,
    Hippo,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum GoalInputArg {
    Desired,
    Relative,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum PrecisionArg {
    F32,
    F64,
}

impl PrecisionArg {
    /// The crate's name for it.
    pub fn precision(self) -> Precision {
        match self {
            PrecisionArg::F32 => Precision::F32,
            PrecisionArg::F64 => Precision::F64,
        }
    }
}

#[derive(Clone, Copy, ValueEnum)]
pub enum RewardArg {
    Sparse,
    Dense,
}

/// Train PPO or HIPPO on a goal env; writes DIR/metrics.csv, DIR/summary.json and DIR/curve.svg
/// (and DIR/checkpoint.safetensors with --checkpoint-every).
#[derive(Parser)]
pub struct Args {
    /// Algorithm.
    #[arg(long, value_enum, default_value = "hippo", conflicts_with = "resume")]
    pub algo: AlgoArg,
    /// Reward type.
    #[arg(long, value_enum, default_value = "sparse", conflicts_with = "resume")]
    pub reward: RewardArg,
    /// Env steps to train for.
    #[arg(long, default_value_t = 200_000, conflicts_with = "resume")]
    pub steps: u64,
    /// Seed of every random draw.
    #[arg(long, default_value_t = 1, conflicts_with = "resume")]
    pub seed: u64,
    /// Output folder (created). With --resume, defaults to the resumed folder.
    #[arg(long, required_unless_present = "resume")]
    pub out: Option<PathBuf>,
    /// A JSON config (any fields of `HippoConfig`; --algo, --steps, --seed and --goal-input
    /// override it).
    #[arg(long, conflicts_with = "resume")]
    pub config: Option<PathBuf>,
    /// What the networks get in their goal slot: the goal, or its offset from the achieved goal
    /// (`HippoConfig::goal_input`; the offset of a periodic goal coordinate, such as a bit, is taken
    /// the short way round) [default: the preset's or the --config file's].
    #[arg(long, value_enum, conflicts_with = "resume")]
    pub goal_input: Option<GoalInputArg>,
    /// Number of actors (envs). Changes the run: each actor has its own generator.
    #[arg(long, default_value_t = 1, conflicts_with = "resume")]
    pub n_envs: usize,
    /// Threads for the env steps and the learning (default: all cores). Never changes the results.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Save the whole training state to OUT/checkpoint.safetensors every K iterations (and at the
    /// end). A resumed run keeps the K it was saved with unless this is given.
    #[arg(long, value_name = "K")]
    pub checkpoint_every: Option<usize>,
    /// Go on with the run saved in DIR/checkpoint.safetensors, with its settings; the metrics
    /// written after that checkpoint are dropped and computed again, identically.
    #[arg(long, value_name = "DIR")]
    pub resume: Option<PathBuf>,
    /// Hidden layer widths of the policy and value networks, e.g. `256,256,256` [default: the
    /// preset's: 64,64, but 256,256,256 for FetchSlide and 256,256 for bit_flip].
    #[arg(long, value_parser = parse_hidden_arg, conflicts_with = "resume")]
    pub hidden: Option<Hidden>,
    /// The networks' precision: f64, or f32 for about twice the learning speed with wide networks
    /// (the same initial weights, rounded). A resumed run keeps its checkpoint's [default: the
    /// preset's: f64, but f32 for FetchSlide's].
    #[arg(long, value_enum, conflicts_with = "resume")]
    pub precision: Option<PrecisionArg>,
    /// Initial log standard deviation of the Gaussian policy (0: std 1): one value for every
    /// action dimension, or one per dimension, e.g. `-0.5,-0.5,-0.5,-3` for a gripper command
    /// that starts with less noise than the arm [default: the preset's, 0 but for the Fetch
    /// manipulation tasks' -0.5, and FetchPickAndPlace's `-0.5,-0.5,-0.5,-3`].
    #[arg(long, allow_hyphen_values = true, value_parser = parse_per_dimension_arg, conflicts_with = "resume")]
    pub log_std_init: Option<PerDimension>,
    /// Initial mean of the Gaussian policy, one value for every action dimension or one per
    /// dimension, e.g. `0,0,0,-0.05` for a gripper command that starts closing [default: the
    /// preset's: FetchPickAndPlace's `0,0,0,-0.05`, elsewhere the output layer's small start].
    #[arg(long, allow_hyphen_values = true, value_parser = parse_per_dimension_arg, conflicts_with = "resume")]
    pub mean_init: Option<PerDimension>,
    /// Make the Gaussian policy's log-std a function of the state and goal (extra network outputs,
    /// starting at `--log-std-init`) instead of one parameter per action dimension.
    #[arg(long, conflicts_with = "resume")]
    pub state_dependent_std: bool,
}

/// The hidden layer widths of the examples' networks where `--hidden` is not given.
pub const DEFAULT_HIDDEN: [usize; 2] = [64, 64];

/// What an example trains with where the command line does not say otherwise: the settings (which a
/// `--config` file replaces whole), the networks' widths (`--hidden`) and precision
/// (`--precision`), and the policy's initial log-std (`--log-std-init`). Its name is printed at the
/// start and kept in the run's metadata.
#[derive(Clone, Debug)]
pub struct Preset {
    /// Short name, e.g. `defaults` or `fetch-manipulation`.
    pub name: &'static str,
    /// Where the settings come from, e.g. `HippoConfig::default()`.
    pub source: &'static str,
    /// The settings.
    pub config: HippoConfig,
    /// Hidden layer widths.
    pub hidden: Vec<usize>,
    /// The networks' precision.
    pub precision: Precision,
    /// Initial log-std of a Gaussian policy, one value or one per action dimension; `None` for an
    /// example whose policy is not Gaussian.
    pub log_std_init: Option<PerDimension>,
    /// Initial mean of a Gaussian policy, one value or one per action dimension; `None` for the
    /// output layer's own small start.
    pub mean_init: Option<PerDimension>,
}

impl Preset {
    /// The crate's defaults with 64 x 64 networks and std 1.
    pub fn defaults() -> Preset {
        Preset {
            name: "defaults",
            source: "HippoConfig::default()",
            config: HippoConfig::default(),
            hidden: DEFAULT_HIDDEN.to_vec(),
            precision: Precision::F64,
            log_std_init: Some(PerDimension::uniform(0.0)),
            mean_init: None,
        }
    }

    /// The paper's settings, otherwise as [`Preset::defaults`].
    pub fn paper() -> Preset {
        Preset { name: "paper", source: "HippoConfig::paper()", config: HippoConfig::paper(), ..Preset::defaults() }
    }

    /// The manipulation preset: `HippoConfig::fetch_manipulation()`, 64 x 64 networks, initial
    /// log-std -0.5.
    pub fn fetch_manipulation() -> Preset {
        Preset {
            name: "fetch-manipulation",
            source: "HippoConfig::fetch_manipulation()",
            config: HippoConfig::fetch_manipulation(),
            log_std_init: Some(PerDimension::uniform(-0.5)),
            ..Preset::defaults()
        }
    }

    /// The Fetch preset: `HippoConfig::fetch()` (the manipulation preset with `Bootstrap` segment
    /// ends cut at the goal), 64 x 64 networks, initial log-std -0.5.
    pub fn fetch() -> Preset {
        Preset {
            name: "fetch",
            source: "HippoConfig::fetch()",
            config: HippoConfig::fetch(),
            ..Preset::fetch_manipulation()
        }
    }

    /// The FetchSlide preset: `HippoConfig::fetch_slide()` (the Fetch preset without
    /// `end_at_goal`, the step bounded to a KL of 0.03, 4,096 steps per update), 3 x 256 networks in
    /// `f32`, initial log-std -0.5.
    pub fn fetch_slide() -> Preset {
        Preset {
            name: "fetch-slide",
            source: "HippoConfig::fetch_slide()",
            config: HippoConfig::fetch_slide(),
            hidden: vec![256, 256, 256],
            precision: Precision::F32,
            ..Preset::fetch()
        }
    }

    /// The FetchPickAndPlace preset: `HippoConfig::fetch_pick_and_place()` (the Fetch preset with
    /// 4,096 steps per update and the goal's offset as the networks' goal input), 64 x 64 networks,
    /// an initial log-std of -0.5 on the arm's three commands and -3 on the gripper's, and an
    /// initial mean that closes the fingers (`0,0,0,-0.05`).
    pub fn fetch_pick_and_place() -> Preset {
        Preset {
            name: "fetch-pick-and-place",
            source: "HippoConfig::fetch_pick_and_place()",
            config: HippoConfig::fetch_pick_and_place(),
            log_std_init: Some(PerDimension(vec![-0.5, -0.5, -0.5, -3.0])),
            mean_init: Some(PerDimension(vec![0.0, 0.0, 0.0, -0.05])),
            ..Preset::fetch()
        }
    }

    /// The preset that the grids ran for a Fetch task (by its env name, e.g. `FetchPush`):
    /// [`Preset::defaults`] for FetchReach (docs/results.md), [`Preset::fetch`] for FetchPush,
    /// [`Preset::fetch_slide`] for FetchSlide and [`Preset::fetch_pick_and_place`] for
    /// FetchPickAndPlace (docs/results-manipulation.md); `None` for another name.
    pub fn for_fetch_task(env_name: &str) -> Option<Preset> {
        match env_name {
            "FetchReach" => Some(Preset::defaults()),
            "FetchPush" => Some(Preset::fetch()),
            "FetchSlide" => Some(Preset::fetch_slide()),
            "FetchPickAndPlace" => Some(Preset::fetch_pick_and_place()),
            _ => None,
        }
    }

    /// One line for the start of a run: which preset, and what the command line replaced. `cfg` is
    /// the config the run trains with; a `--config` file that holds the preset's settings is said
    /// to be the same as the preset.
    pub fn describe(&self, args: &Args, cfg: &HippoConfig) -> String {
        let mut parts = vec![format!("preset `{}`", self.name)];
        match &args.config {
            Some(p) => {
                let same = args.with_flags(self.config.clone()) == *cfg;
                let relation = if same { "the same as" } else { "not" };
                parts.push(format!("settings from {} ({relation} {})", p.display(), self.source));
            }
            None => parts.push(format!("settings {}", self.source)),
        }
        let hidden = args.hidden.as_ref().map_or(&self.hidden, |h| &h.0);
        let widths = hidden.iter().map(|w| w.to_string()).collect::<Vec<_>>().join("x");
        parts.push(format!("networks {widths}{}", if args.hidden.is_some() { " (--hidden)" } else { "" }));
        let precision = args.precision.map_or(self.precision, PrecisionArg::precision);
        parts.push(format!("precision {precision}{}", if args.precision.is_some() { " (--precision)" } else { "" }));
        if let Some(log_std) = args.log_std_init.as_ref().or(self.log_std_init.as_ref()) {
            let given = if args.log_std_init.is_some() { " (--log-std-init)" } else { "" };
            parts.push(format!("initial log-std {log_std}{given}"));
        }
        if let Some(mean) = args.mean_init.as_ref().or(self.mean_init.as_ref()) {
            let given = if args.mean_init.is_some() { " (--mean-init)" } else { "" };
            parts.push(format!("initial mean {mean}{given}"));
        }
        if let Some(input) = args.goal_input {
            let what = match input {
                GoalInputArg::Desired => "the goal",
                GoalInputArg::Relative => "the goal's offset",
            };
            parts.push(format!("goal input {what} (--goal-input)"));
        }
        parts.join(", ")
    }
}

/// Hidden layer widths (`--hidden 64,64`).
#[derive(Clone, Debug)]
pub struct Hidden(pub Vec<usize>);

/// One finite value for every action dimension, or one per dimension, as `--log-std-init` and
/// `--mean-init` take them. Written as the command line takes it, e.g. `-0.5` or `-0.5,-0.5,-0.5,-3`.
#[derive(Clone, Debug, PartialEq)]
pub struct PerDimension(pub Vec<f64>);

impl PerDimension {
    /// The same value for every dimension.
    pub fn uniform(value: f64) -> PerDimension {
        PerDimension(vec![value])
    }

    /// The values for a policy of `action_dim` dimensions, or why they do not fit it (`flag`
    /// names the option in the message).
    pub fn for_dims(&self, action_dim: usize, flag: &str) -> Result<Vec<f64>, String> {
        match self.0.as_slice() {
            [one] => Ok(vec![*one; action_dim]),
            many if many.len() == action_dim => Ok(many.to_vec()),
            many => {
                Err(format!("{flag} has {} values; give one, or one per action dimension ({action_dim})", many.len()))
            }
        }
    }
}

impl std::fmt::Display for PerDimension {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let parts = self.0.iter().map(f64::to_string).collect::<Vec<_>>();
        f.write_str(&parts.join(","))
    }
}

impl std::str::FromStr for PerDimension {
    type Err = String;

    fn from_str(text: &str) -> Result<PerDimension, String> {
        let values = text
            .split(',')
            .map(|part| match part.trim().parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                _ => Err(format!("{part:?} is not a finite number")),
            })
            .collect::<Result<Vec<f64>, String>>()?;
        Ok(PerDimension(values))
    }
}

fn parse_per_dimension_arg(text: &str) -> Result<PerDimension, String> {
    text.parse()
}

/// The checkpoint metadata value of `std` for a policy with a state-dependent log-std.
pub const STATE_DEPENDENT_STD: &str = "state-dependent";

fn parse_hidden_arg(text: &str) -> Result<Hidden, String> {
    parse_hidden(text).map(Hidden).map_err(|e| e.to_string())
}

impl Args {
    pub fn reward_type(&self) -> RewardType {
        match self.reward {
            RewardArg::Sparse => RewardType::Sparse,
            RewardArg::Dense => RewardType::Dense,
        }
    }

    /// The `--config` file's settings, or `base` without one, with the command line's flags.
    pub fn config(&self, base: &HippoConfig) -> Result<HippoConfig, Box<dyn Error>> {
        let cfg = match &self.config {
            Some(p) => {
                let text =
                    std::fs::read_to_string(p).map_err(|e| format!("cannot read config {}: {e}", p.display()))?;
                serde_json::from_str::<HippoConfig>(&text).map_err(|e| format!("config {}: {e}", p.display()))?
            }
            None => base.clone(),
        };
        Ok(self.with_flags(cfg))
    }

    /// `cfg` with what the command line sets: the algorithm, steps, seed and goal input.
    fn with_flags(&self, mut cfg: HippoConfig) -> HippoConfig {
        cfg.algo = match self.algo {
            AlgoArg::Ppo => Algo::Ppo,
            AlgoArg::Hippo => Algo::Hippo,
        };
        cfg.total_timesteps = self.steps;
        cfg.seed = self.seed;
        match self.goal_input {
            Some(GoalInputArg::Desired) => cfg.goal_input = GoalInput::Desired,
            Some(GoalInputArg::Relative) => cfg.goal_input = GoalInput::Relative,
            None => {}
        }
        cfg
    }
}

/// Parses the `user.hidden` entry of a checkpoint (`"64,64"`).
pub fn parse_hidden(text: &str) -> Result<Vec<usize>, Box<dyn Error>> {
    let hidden: Vec<usize> = text.split(',').map(|w| w.trim().parse::<usize>()).collect::<Result<_, _>>()?;
    if hidden.is_empty() || hidden.contains(&0) {
        return Err(format!("hidden layers `{text}` must be positive widths").into());
    }
    Ok(hidden)
}

/// Reads the reward type a checkpoint's run used.
pub fn checkpoint_reward(ck: &Checkpoint) -> Result<RewardType, Box<dyn Error>> {
    match ck.user_metadata().get("reward").map(String::as_str) {
        Some("sparse") => Ok(RewardType::Sparse),
        Some("dense") => Ok(RewardType::Dense),
        other => Err(format!("the checkpoint's `user.reward` is {other:?}, not sparse or dense").into()),
    }
}

/// The checkpoint file in a run folder (or the file itself).
pub fn checkpoint_path(dir: &Path) -> PathBuf {
    if dir.is_file() { dir.to_path_buf() } else { dir.join(CHECKPOINT_FILE) }
}

/// The checkpoint's name in a run folder.
pub const CHECKPOINT_FILE: &str = "checkpoint.safetensors";

/// Rank `r`'s checkpoint beside `path` (rank 0's): `checkpoint.rank-r.safetensors`.
pub fn rank_checkpoint(path: &Path, rank: usize) -> PathBuf {
    if rank == 0 {
        return path.to_path_buf();
    }
    let stem = path.file_stem().map_or_else(|| "checkpoint".into(), |s| s.to_string_lossy().into_owned());
    path.with_file_name(format!("{stem}.rank-{rank}.safetensors"))
}

/// The iteration a checkpoint file holds (`None` when it does not read).
fn checkpoint_iteration(path: &Path) -> Option<u64> {
    let ck = Checkpoint::read(path).ok()?;
    let state: serde_json::Value = serde_json::from_str(ck.meta("trainer").ok()?).ok()?;
    state["iteration"].as_u64()
}

/// Which of this rank's checkpoints (`path`, or the previous one kept beside it) the job resumes
/// from: the newest iteration that every rank has, since a job stopped while its ranks were
/// writing leaves some ranks one checkpoint ahead of the others.
fn job_checkpoint(path: &Path, group: &dyn hippo_rl::collective::Collective) -> Result<PathBuf, Box<dyn Error>> {
    let prev = hippo_rl::checkpoint::previous_path(path);
    let (now, before) = (checkpoint_iteration(path), checkpoint_iteration(&prev));
    let mine = [now.map_or(-1.0, |i| i as f64)];
    let mut all = vec![0.0; group.size()];
    group.all_gather(&mine, &mut all)?;
    let common = all.iter().copied().fold(f64::INFINITY, f64::min);
    if common < 0.0 {
        let missing: Vec<usize> = (0..all.len()).filter(|&r| all[r] < 0.0).collect();
        return Err(format!(
            "ranks {missing:?} of this job of {} have no readable checkpoint in {}: was the job saved with fewer \
             processes? Resume it with as many as it had",
            group.size(),
            path.parent().map_or_else(|| ".".into(), |d| d.display().to_string())
        )
        .into());
    }
    match (now, before) {
        (Some(i), _) if i as f64 == common => Ok(path.to_path_buf()),
        (_, Some(i)) if i as f64 == common => Ok(prev),
        _ => Err(format!(
            "rank {}: no checkpoint of iteration {common} (the newest that every rank has) in {} or {}",
            group.rank(),
            path.display(),
            prev.display()
        )
        .into()),
    }
}

/// Prints an error with its chain of causes and turns it into an exit code ([`INTERRUPTED_EXIT`]
/// for a run stopped by a signal).
pub fn exit(result: Result<(), Box<dyn Error>>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if e.is::<Interrupted>() => {
            eprintln!("{e}");
            ExitCode::from(INTERRUPTED_EXIT)
        }
        Err(e) => {
            let mut shown = e.to_string();
            eprintln!("error: {shown}");
            let mut src = e.source();
            while let Some(s) = src {
                let text = s.to_string();
                if !shown.contains(&text) {
                    eprintln!("  caused by: {text}");
                    shown = text;
                }
                src = s.source();
            }
            ExitCode::FAILURE
        }
    }
}

/// The policy network an example trains, built from the command line or for a checkpoint.
pub trait ExamplePolicy: Policy + Persist + Send + Sized {
    /// The precision of its network.
    type Scalar: Real;
    /// The same kind of policy in precision `U`.
    type Cast<U: Real>: ExamplePolicy<Scalar = U>;
    /// A fresh policy for `spec` with hidden layers `hidden`, from the command line's options.
    /// `log_std_init` is `--log-std-init`, or the preset's without it; `mean_init` likewise
    /// `--mean-init` or the preset's.
    fn build(
        spec: &EnvSpec,
        hidden: &[usize],
        args: &Args,
        log_std_init: &PerDimension,
        mean_init: Option<&PerDimension>,
        rng: &mut dyn rand::Rng,
    ) -> Result<Self, Box<dyn Error>>;
    /// An untrained policy of the shape that a checkpoint's metadata describes (its weights are
    /// loaded next).
    fn for_checkpoint(
        spec: &EnvSpec,
        hidden: &[usize],
        user: &BTreeMap<String, String>,
        rng: &mut dyn rand::Rng,
    ) -> Self;
    /// What [`ExamplePolicy::for_checkpoint`] needs to know, as checkpoint metadata.
    fn describe(&self, user: &mut BTreeMap<String, String>);
}

impl<T: Real> ExamplePolicy for GaussianPolicy<T> {
    type Scalar = T;
    type Cast<U: Real> = GaussianPolicy<U>;

    fn build(
        spec: &EnvSpec,
        hidden: &[usize],
        args: &Args,
        log_std_init: &PerDimension,
        mean_init: Option<&PerDimension>,
        rng: &mut dyn rand::Rng,
    ) -> Result<Self, Box<dyn Error>> {
        let log_std = log_std_init.for_dims(spec.action_dim(), "--log-std-init")?;
        if log_std.iter().any(|v| !v.is_finite()) {
            return Err("--log-std-init must be finite numbers".into());
        }
        let mut policy = GaussianPolicy::new(spec.obs_dim, spec.goal_dim, spec.action_dim(), hidden, rng);
        if args.state_dependent_std {
            policy = policy.with_state_dependent_std();
        }
        policy = policy.with_log_std_inits(&log_std);
        if let Some(mean) = mean_init {
            policy = policy.with_mean_init(&mean.for_dims(spec.action_dim(), "--mean-init")?);
        }
        Ok(policy.cast::<T>())
    }

    fn for_checkpoint(
        spec: &EnvSpec,
        hidden: &[usize],
        user: &BTreeMap<String, String>,
        rng: &mut dyn rand::Rng,
    ) -> Self {
        let policy = GaussianPolicy::new(spec.obs_dim, spec.goal_dim, spec.action_dim(), hidden, rng);
        match user.get("std").map(String::as_str) {
            Some(STATE_DEPENDENT_STD) => policy.with_state_dependent_std().cast::<T>(),
            _ => policy.cast::<T>(),
        }
    }

    fn describe(&self, user: &mut BTreeMap<String, String>) {
        if self.state_dependent_std() {
            user.insert("std".to_string(), STATE_DEPENDENT_STD.to_string());
        }
    }
}

impl<T: Real> ExamplePolicy for CategoricalPolicy<T> {
    type Scalar = T;
    type Cast<U: Real> = CategoricalPolicy<U>;

    fn build(
        spec: &EnvSpec,
        hidden: &[usize],
        args: &Args,
        _: &PerDimension,
        _: Option<&PerDimension>,
        rng: &mut dyn rand::Rng,
    ) -> Result<Self, Box<dyn Error>> {
        if args.log_std_init.is_some() || args.mean_init.is_some() || args.state_dependent_std {
            return Err("--log-std-init, --mean-init and --state-dependent-std are for a Gaussian policy; this env's \
                        actions are discrete"
                .into());
        }
        Ok(Self::for_checkpoint(spec, hidden, &BTreeMap::new(), rng))
    }

    fn for_checkpoint(spec: &EnvSpec, hidden: &[usize], _: &BTreeMap<String, String>, rng: &mut dyn rand::Rng) -> Self {
        let n = match spec.action_space {
            hippo_rl::env::ActionSpace::Discrete { n } => n,
            _ => spec.action_dim(),
        };
        CategoricalPolicy::new(spec.obs_dim, spec.goal_dim, n, hidden, rng).cast::<T>()
    }

    fn describe(&self, _: &mut BTreeMap<String, String>) {}
}

/// Trains a Gaussian policy on envs made by `make_env` (given the reward type) and shows the result.
pub fn train<E: GoalEnv + Send>(
    args: &Args,
    env_name: &str,
    make_env: impl Fn(RewardType) -> Result<E, Box<dyn Error>>,
) -> Result<(), Box<dyn Error>> {
    train_with::<E, GaussianPolicy>(args, env_name, make_env)
}

/// Trains a policy of type `P` on envs made by `make_env` and shows the result, with the crate's
/// default settings where no `--config` is given.
pub fn train_with<E: GoalEnv + Send, P: ExamplePolicy>(
    args: &Args,
    env_name: &str,
    make_env: impl Fn(RewardType) -> Result<E, Box<dyn Error>>,
) -> Result<(), Box<dyn Error>> {
    train_from::<E, P>(args, env_name, &Preset::defaults(), make_env)
}

/// The precision a run uses: `--precision`, else the preset's, or the checkpoint's when resuming
/// (`f64` for a checkpoint that does not say, written before `f32` networks existed).
pub fn run_precision(args: &Args, preset: &Preset) -> Result<Precision, Box<dyn Error>> {
    match &args.resume {
        Some(dir) => checkpoint_precision(&Checkpoint::read(checkpoint_path(dir))?),
        None => Ok(args.precision.map_or(preset.precision, PrecisionArg::precision)),
    }
}

/// The `user.precision` entry of a checkpoint (`f64` when there is none).
pub fn checkpoint_precision(ck: &Checkpoint) -> Result<Precision, Box<dyn Error>> {
    match ck.user_metadata().get("precision") {
        None => Ok(Precision::F64),
        Some(p) => Ok(p.parse::<Precision>()?),
    }
}

/// [`train_with`], with `preset` where the command line does not say otherwise (a config file
/// replaces its settings whole: the file's missing fields take the crate's defaults, not the
/// preset's). The networks are in the precision of [`run_precision`].
pub fn train_from<E: GoalEnv + Send, P: ExamplePolicy>(
    args: &Args,
    env_name: &str,
    preset: &Preset,
    make_env: impl Fn(RewardType) -> Result<E, Box<dyn Error>>,
) -> Result<(), Box<dyn Error>> {
    train_and_evaluate_on::<E, P>(args, env_name, preset, &make_env, &make_env)
}

/// [`train_from`], with the evaluation env made by `make_eval_env` instead: for a variant that
/// trains on an easier start distribution and is measured on the task's own.
pub fn train_and_evaluate_on<E: GoalEnv + Send, P: ExamplePolicy>(
    args: &Args,
    env_name: &str,
    preset: &Preset,
    make_env: impl Fn(RewardType) -> Result<E, Box<dyn Error>>,
    make_eval_env: impl Fn(RewardType) -> Result<E, Box<dyn Error>>,
) -> Result<(), Box<dyn Error>> {
    match run_precision(args, preset)? {
        Precision::F32 => train_in::<E, P::Cast<f32>>(args, env_name, preset, make_env, make_eval_env),
        Precision::F64 => train_in::<E, P::Cast<f64>>(args, env_name, preset, make_env, make_eval_env),
        other => Err(format!("the examples do not build {other} networks").into()),
    }
}

fn train_in<E: GoalEnv + Send, P: ExamplePolicy>(
    args: &Args,
    env_name: &str,
    preset: &Preset,
    make_env: impl Fn(RewardType) -> Result<E, Box<dyn Error>>,
    make_eval_env: impl Fn(RewardType) -> Result<E, Box<dyn Error>>,
) -> Result<(), Box<dyn Error>> {
    if args.checkpoint_every == Some(0) {
        return Err("--checkpoint-every must be at least 1".into());
    }
    let group = job_group()?;
    let (rank, ranks) = group.as_ref().map_or((0, 1), |g| (g.rank(), g.size()));
    let writes = rank == 0; // rank 0 alone evaluates and writes the run's files
    let threads = args.threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let mut checkpoint_every = args.checkpoint_every;
    let mut hidden = args.hidden.as_ref().map_or_else(|| preset.hidden.clone(), |h| h.0.clone());
    let mut preset_name = preset.name.to_string();
    // the Gaussian policy's initial log-std, kept in the metadata so that a run's directory says
    // how to start it again (the checkpoint's weights carry the std it has now, not where it began)
    let mut initial_log_std =
        preset.log_std_init.as_ref().map(|preset_value| args.log_std_init.clone().unwrap_or(preset_value.clone()));
    let mut initial_mean = args.mean_init.clone().or(preset.mean_init.clone());
    let (mut trainer, reward, out, history) = match &args.resume {
        Some(dir) => {
            let path = match &group {
                Some(g) if ranks > 1 => job_checkpoint(&rank_checkpoint(&checkpoint_path(dir), rank), g.as_ref())?,
                _ => checkpoint_path(dir),
            };
            let ck = Checkpoint::read(&path)?;
            let user = ck.user_metadata();
            let saved_ranks: usize = user.get("mpi_processes").map_or(Ok(1), |k| k.parse())?;
            if saved_ranks != ranks {
                return Err(format!(
                    "{} was saved by a job of {saved_ranks} process(es), this one has {ranks}: resume it with \
                     {saved_ranks} (mpirun -np {saved_ranks})",
                    path.display()
                )
                .into());
            }
            if user.get("env").map(String::as_str) != Some(env_name) {
                return Err(
                    format!("{} was saved by a run on {:?}, not {env_name}", path.display(), user.get("env")).into()
                );
            }
            let reward = checkpoint_reward(&ck)?;
            // a resumed run goes on checkpointing as it did, unless told otherwise
            if checkpoint_every.is_none() {
                checkpoint_every = user.get("checkpoint_every").and_then(|k| k.parse().ok());
            }
            hidden = parse_hidden(user.get("hidden").map_or("", String::as_str))?;
            // a checkpoint written before presets were named ran with the example's defaults
            preset_name = user.get("preset").cloned().unwrap_or_else(|| "unrecorded".to_string());
            initial_log_std = user.get("log_std_init").and_then(|v| v.parse().ok());
            initial_mean = user.get("mean_init").and_then(|v| v.parse().ok());
            let n_envs: usize = user.get("n_envs").map_or(Ok(0), |n| n.parse())?;
            let envs = (0..n_envs).map(|_| make_env(reward)).collect::<Result<Vec<E>, _>>()?;
            let eval_env = make_eval_env(reward)?;
            let spec = eval_env.spec().clone();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0); // overwritten by the checkpoint
            let policy = P::for_checkpoint(&spec, &hidden, &user, &mut rng);
            let value = ValueNet::new(spec.obs_dim, spec.goal_dim, &hidden, &mut rng).cast::<P::Scalar>();
            let mut trainer = Trainer::from_checkpoint(&ck, envs, writes.then_some(eval_env), policy, value)
                .map_err(|e| e.in_file(&path))?
                .with_threads(threads)?;
            if let Some(g) = group.clone() {
                trainer = trainer.with_collective(g)?;
            }
            let out = args.out.clone().unwrap_or_else(|| path.parent().map_or_else(|| ".".into(), Path::to_path_buf));
            std::fs::create_dir_all(&out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
            let history = if writes {
                let (csv, history) = CsvObserver::resume(out.join("metrics.csv"), trainer.iteration())?;
                eprintln!(
                    "resuming {} at iteration {} of {} ({} env steps done), settings from the checkpoint",
                    path.display(),
                    trainer.iteration(),
                    trainer.planned_iterations(),
                    trainer.timesteps()
                );
                Some((csv, history))
            } else {
                None
            };
            (trainer, reward, out, history)
        }
        None => {
            let cfg = args.config(&preset.config)?.check()?;
            if args.n_envs == 0 {
                return Err("--n-envs must be at least 1".into());
            }
            let out = args.out.clone().ok_or("--out is needed")?;
            if writes {
                std::fs::create_dir_all(&out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
            }
            let reward = args.reward_type();
            let envs = (0..args.n_envs).map(|_| make_env(reward)).collect::<Result<Vec<E>, _>>()?;
            let eval_env = make_eval_env(reward)?;
            let spec = eval_env.spec().clone();
            // every rank builds the same initial weights from the same seed
            let mut init_rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
            let log_std_init = args
                .log_std_init
                .clone()
                .unwrap_or_else(|| preset.log_std_init.clone().unwrap_or(PerDimension::uniform(0.0)));
            let policy = P::build(&spec, &hidden, args, &log_std_init, initial_mean.as_ref(), &mut init_rng)?;
            if writes {
                let job = if ranks > 1 {
                    let actors =
                        if args.n_envs == 1 { "1 actor".to_string() } else { format!("{} actors", args.n_envs) };
                    format!(" (MPI job of {ranks} processes, {actors} each)")
                } else {
                    String::new()
                };
                eprintln!("{env_name}: {}{job}", preset.describe(args, &cfg));
            }
            let value = ValueNet::new(spec.obs_dim, spec.goal_dim, &hidden, &mut init_rng).cast::<P::Scalar>();
            let mut trainer =
                Trainer::new(cfg, envs, writes.then_some(eval_env), policy, value)?.with_threads(threads)?;
            if let Some(g) = group {
                trainer = trainer.with_collective(g)?;
            }
            (trainer, reward, out, None)
        }
    };
    let cfg = trainer.config().clone();
    let iterations = trainer.planned_iterations();
    let n_envs = trainer.n_envs();
    let mut user = BTreeMap::from([
        ("env".to_string(), env_name.to_string()),
        ("reward".to_string(), reward.to_string()),
        ("hidden".to_string(), hidden.iter().map(|w| w.to_string()).collect::<Vec<_>>().join(",")),
        ("n_envs".to_string(), n_envs.to_string()),
        ("algo".to_string(), cfg.algo.to_string()),
        ("seed".to_string(), cfg.seed.to_string()),
        ("precision".to_string(), <P::Scalar as Real>::PRECISION.to_string()),
        ("preset".to_string(), preset_name),
    ]);
    if let Some(k) = checkpoint_every {
        user.insert("checkpoint_every".to_string(), k.to_string());
    }
    if let Some(log_std) = initial_log_std {
        user.insert("log_std_init".to_string(), log_std.to_string());
    }
    if let Some(mean) = initial_mean {
        user.insert("mean_init".to_string(), mean.to_string());
    }
    trainer.policy().describe(&mut user);
    if ranks > 1 {
        user.insert("mpi_processes".to_string(), ranks.to_string());
    }
    // a rank that fails ends the whole job: it exits at once, without finalising MPI, and the
    // launcher (mpirun) then stops the other ranks, which would otherwise wait on it for ever
    let or_end_job = |e: hippo_rl::error::TrainError| -> Box<dyn Error> {
        if ranks > 1 {
            eprintln!("error: rank {rank} of {ranks}: {e}; ending the MPI job");
            std::process::exit(1);
        }
        Box::new(e)
    };
    // each rank checkpoints its own actors: rank 0 to OUT/checkpoint.safetensors, rank r to
    // OUT/checkpoint.rank-r.safetensors, all at the same iterations
    let ck_path = rank_checkpoint(&out.join(CHECKPOINT_FILE), rank);
    let checkpointing = checkpoint_every.map(|k| Checkpointing::new(&ck_path, k).with_metadata(user.clone()));
    if !writes {
        // the other ranks train alongside rank 0 and write nothing but their checkpoints
        std::fs::create_dir_all(&out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
        let mut opts = RunOptions::default();
        if let Some(c) = checkpointing {
            opts = opts.checkpoint(c);
        }
        trainer.run_to_end(&opts, &mut ()).map_err(or_end_job)?;
        return Ok(());
    }

    let reward = reward.to_string();
    let mut summary = RunSummary::new(cfg.algo.to_string(), env_name);
    summary.reward = reward.clone();
    summary.seed = cfg.seed;
    summary.config = serde_json::to_value(cfg.get())?;
    summary.metadata = user.clone();
    let summary_path = out.join("summary.json");
    let curve = out.join("curve.svg");
    let title = format!("{} on {reward} {env_name}, seed {}", cfg.algo, cfg.seed);
    let mut observers: Vec<Box<dyn Observer>> =
        vec![Box::new(CurveObserver::new(&curve, title)), Box::new(SummaryObserver::new(&summary_path, summary))];
    let csv = match history {
        Some((csv, history)) => {
            for s in &history {
                observers.observe(s)?; // the curve and summary catch up on the kept rows
            }
            csv
        }
        None => CsvObserver::create(out.join("metrics.csv"))?,
    };
    observers.push(Box::new(csv));
    observers.push(Box::new(ProgressObserver::new(iterations as u64 * (cfg.n_steps * n_envs * ranks) as u64)));
    // a signal reaches the ranks at different moments: a job stops as a whole (mpirun ends it,
    // and it resumes from the last checkpoint that every rank wrote)
    let mut opts = if ranks > 1 { RunOptions::default() } else { RunOptions::default().stop_on(stop_flag()) };
    if let Some(c) = checkpointing {
        opts = opts.checkpoint(c);
    }
    observers.push(Box::new(FnObserver(|st: &IterationStats| {
        for f in &st.env_faults {
            eprintln!("env fault, env reset: {f}");
        }
    })));
    if let RunEnd::Stopped { iteration, checkpoint } = trainer.run_to_end(&opts, &mut observers).map_err(or_end_job)? {
        drop(observers); // flushes the CSV; the summary and curve are written by the finished run
        let resume = match checkpoint {
            Some(path) => format!("checkpoint written to {}; resume with `--resume {}`", path.display(), out.display()),
            None => "no checkpoint was written (run with --checkpoint-every K to be able to resume); \
                     metrics.csv holds the iterations done"
                .to_string(),
        };
        return Err(Box::new(Interrupted(format!(
            "stopped by a signal after iteration {iteration} of {iterations} ({} env steps): {resume}",
            trainer.timesteps()
        ))));
    }
    drop(observers); // flushes the CSV
    let args_out = out;

    // show the result
    let s: RunSummary = serde_json::from_str(&std::fs::read_to_string(&summary_path)?)?;
    let f2 = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.2}"));
    println!(
        "{} on {} {}, seed {}: {} env steps in {:.1} s ({:.0} env steps/s; actors {}, threads {threads}{})",
        s.algo,
        s.reward,
        s.env,
        s.seed,
        s.timesteps,
        s.wall_s,
        s.env_steps_per_s,
        n_envs,
        if ranks > 1 { format!(", in each of {ranks} MPI processes") } else { String::new() }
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
    println!("  metrics: {}", args_out.join("metrics.csv").display());
    println!("  summary: {}", summary_path.display());
    println!("  curve:   {}", curve.display());
    if checkpoint_every.is_some() {
        println!("  checkpoint: {}", ck_path.display());
    }
    Ok(())
}
