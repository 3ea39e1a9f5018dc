//! `cargo xtask reproduce`: the paper's comparison (PPO and HIPPO on dense and sparse FetchReach,
//! several seeds) and the ablations, or with `--grid manipulation` PPO and HIPPO on sparse
//! FetchPush, FetchSlide and FetchPickAndPlace, run as `fetch` example processes, or with `--grid
//! bit-flip` PPO and HIPPO on bit flipping (`bit_flip` example processes), as planned from
//! [`crate::grid`], then summarised by
//! [`crate::report`] (`results.md`, `figure.svg`), [`crate::manipulation`]
//! (`results-manipulation.md`, `figure-manipulation.svg`) or [`crate::bit_flip`]
//! (`results-bit-flip.md`, `figure-bit-flip.svg`), each with `results.json`.
//!
//! Every run lives in `OUT/runs/NAME/` with its `config.json`, `metrics.csv`, `summary.json`,
//! `checkpoint.safetensors` and `log.txt`. A run whose `summary.json` exists is skipped; one with
//! only a checkpoint is resumed from it (bit-identical to an uninterrupted run). So a grid that was
//! stopped goes on where it was with the same command.

use crate::grid::*;
use crate::records::{merge_records, run_hidden, run_precision, run_std};
#[cfg(test)]
use hippo_rl::config::HippoConfig;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

type Result<T> = std::result::Result<T, String>;

pub const HELP: &str = "\
cargo xtask reproduce [--grid reach|manipulation|bit-flip] [--quick | --full] [--seeds N] [--steps N]
                      [--tasks LIST] [--bits LIST] [--starts LIST] [--ablate KINDS]
                      [--ablation-steps N] [--algos LIST] [--precision f32|f64] [--jobs N]
                      [--out DIR] [--docs] [--reuse-docs] [--report-only]

Runs {ppo, hippo} x {dense, sparse} x seeds on FetchReach at the paper's settings (the crate's
defaults), then writes OUT/results.md, OUT/figure.svg and OUT/results.json (one record per run).

  --grid manipulation  instead: {ppo, hippo} x sparse x seeds on FetchPush, FetchSlide and
                     FetchPickAndPlace, HIPPO with each task's preset (the Fetch preset on
                     FetchPush, the FetchSlide preset with 3 x 256 networks in f32, the
                     FetchPickAndPlace preset with its closing start), PPO with the
                     manipulation preset (see docs/results-manipulation.md),
                     3 seeds x 2M steps by default, into runs/reproduce-manipulation; writes
                     results-manipulation.md, figure-manipulation.svg and results.json
  --tasks LIST       with --grid manipulation: a comma-separated subset of push, slide,
                     pick-and-place (default all three)
  --task-budget LIST with --grid manipulation: seeds and steps per task instead of --seeds and
                     --steps, e.g. `slide=1x300000,pick-and-place=1x300000`
  --ppo-seeds N      with --grid manipulation: PPO on the first N of each task's seeds only
                     (default: all of them, as HIPPO), e.g. `--ppo-seeds 1` for the baseline
                     at the same budget on one seed
  --grid bit-flip    instead: {ppo, hippo} x seeds on bit flipping with the bit-flip preset
                     (`HippoConfig::bit_flip()`, see docs/results-bit-flip.md), and HIPPO with the
                     goal as given (the preset with `goal_input: Desired`), 3 seeds, 16, 32 and
                     50 bits with 100k, 300k and 500k steps (10k steps a bit for other sizes), from
                     random and from all-zero starts, into runs/reproduce-bit-flip; writes
                     results-bit-flip.md, figure-bit-flip.svg and results.json (no MuJoCo needed)
  --bits LIST        with --grid bit-flip: the sizes, e.g. `16,32` (default 16,32,50)
  --starts LIST      with --grid bit-flip: random, fixed or both (default both)

  --quick            2 seeds x 40k steps: checks the machinery (a few minutes on 2 cores); with
                     --grid bit-flip 1 seed x 20k steps
  (default)          3 seeds x 300k steps
  --full             6 seeds x 1M steps, as the paper
  --seeds N          seeds 1..=N instead of the preset's
  --steps N          env steps per run instead of the preset's
  --ablate KINDS     also run ablations on FetchReach, one seed each: a comma-separated list of h, n,
                     correction, segment-end, minibatch, guards, controls (sparse reward),
                     precision (dense reward: what makes HIPPO end precise), or all
  --ablation-steps N env steps per ablation run (default 300k; 40k with --quick)
  --algos LIST       a comma-separated subset of ppo, hippo (default both)
  --precision P      the networks' precision, f32 or f64 (default: the examples' default, f64);
                     --precision f32 runs are a comparison, not the published grids: it needs
                     --out and refuses --docs and --reuse-docs
  --jobs N           runs at once (default: the number of cores); each run uses one thread
  --out DIR          where runs and the report go (default runs/reproduce, runs/reproduce-quick
                     with --quick, runs/reproduce-full with --full)
  --docs             also copy the report and figure into docs/ (the committed results), merge
                     this grid's records into docs/results.json and keep each finished run's
                     config.json, metrics.csv and summary.json in docs/runs/GRID/NAME/ (as soon
                     as it finishes, so a grid that is stopped keeps what it finished); with
                     --bits, --starts or --tasks the report in docs/ still covers the whole grid,
                     the other runs taken from docs/runs/GRID/
  --reuse-docs       take the finished runs kept in docs/runs/GRID/ (same config, same steps)
                     instead of running them again, so that a grid can be finished over several
                     sessions or machines; without it every run is made here
  --report-only      write the report from the runs already there; run nothing

Runs whose summary.json exists are skipped; interrupted runs resume from their checkpoint.
";

#[derive(Debug, Clone)]
struct Options {
    grid: &'static str,
    /// `--bits`, `--starts` or `--tasks` chose part of the grid's sizes, starts or tasks.
    part: bool,
    tasks: Vec<&'static str>,
    /// `(task, seeds, steps)` overriding `seeds` and `steps` for that task.
    budgets: Vec<(&'static str, u64, u64)>,
    /// `--ppo-seeds`: the manipulation grid's PPO runs on at most this many of each task's seeds
    /// (`None`: on all of them).
    ppo_seeds: Option<u64>,
    /// Bit-flip sizes and starts (`--grid bit-flip`).
    bits: Vec<usize>,
    starts: Vec<&'static str>,
    /// `--steps` as given (the bit-flip grid's budgets depend on the size otherwise).
    steps_given: bool,
    seeds: u64,
    steps: u64,
    ablation_steps: u64,
    ablate: Vec<&'static str>,
    jobs: usize,
    out: PathBuf,
    docs: bool,
    reuse_docs: bool,
    report_only: bool,
    preset: &'static str,
    /// `--algos`: the algorithms to run (default both).
    algos: Vec<&'static str>,
    /// `--precision f32`: every run's networks in `f32` (`None`: the examples' default).
    precision: Option<&'static str>,
}

/// Adds the items of a comma-separated `flag` list to `out`, each one of `choices`, without repeats.
fn choose(flag: &str, list: Option<String>, choices: &[&'static str], out: &mut Vec<&'static str>) -> Result<()> {
    let list = list.ok_or_else(|| format!("{flag} needs a list"))?;
    for item in list.split(',').map(str::trim) {
        let c = *choices
            .iter()
            .find(|&&x| x == item)
            .ok_or_else(|| format!("{flag}: unknown value `{item}` (one of: {})", choices.join(", ")))?;
        if !out.contains(&c) {
            out.push(c);
        }
    }
    Ok(())
}

fn parse(args: &[OsString]) -> Result<Options> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut preset = "default";
    let mut grid = "reach";
    let mut tasks: Vec<&'static str> = Vec::new();
    let mut budgets: Vec<(&'static str, u64, u64)> = Vec::new();
    let mut ppo_seeds = None;
    let (mut bits, mut starts): (Vec<usize>, Vec<&'static str>) = (Vec::new(), Vec::new());
    let (mut seeds, mut steps, mut ablation_steps, mut jobs, mut out) = (None, None, None, None, None);
    let mut ablate = Vec::new();
    let (mut docs, mut reuse_docs, mut report_only) = (false, false, false);
    let (mut algos, mut precision) = (Vec::new(), None);
    let mut it = args.iter().map(|a| a.to_string_lossy().into_owned());
    let num = |flag: &str, v: Option<String>| -> Result<u64> {
        let v = v.ok_or_else(|| format!("{flag} needs a value"))?;
        let n: u64 = v.replace('_', "").parse().map_err(|_| format!("{flag} {v}: not a whole number"))?;
        if n == 0 { Err(format!("{flag} must be at least 1")) } else { Ok(n) }
    };
    while let Some(a) = it.next() {
        match a.as_str() {
            "--grid" => {
                grid = match it.next().as_deref() {
                    Some("reach") => "reach",
                    Some("manipulation") => "manipulation",
                    Some("bit-flip") => "bit-flip",
                    other => return Err(format!("--grid {other:?}: expected reach, manipulation or bit-flip")),
                }
            }
            "--bits" => {
                let v = it.next().ok_or("--bits needs a list")?;
                for b in v.split(',') {
                    let n: usize = b.trim().parse().map_err(|_| format!("--bits: `{b}` is not a whole number"))?;
                    if n == 0 {
                        return Err("--bits: a size must be at least 1".into());
                    }
                    if !bits.contains(&n) {
                        bits.push(n);
                    }
                }
            }
            "--starts" => choose("--starts", it.next(), &BIT_FLIP_STARTS, &mut starts)?,
            "--tasks" => choose("--tasks", it.next(), &MANIPULATION_TASKS, &mut tasks)?,
            "--task-budget" => {
                let v = it.next().ok_or("--task-budget needs a list")?;
                for item in v.split(',') {
                    let bad = || format!("--task-budget: `{item}` is not TASK=SEEDSxSTEPS");
                    let (t, b) = item.trim().split_once('=').ok_or_else(bad)?;
                    let task = *MANIPULATION_TASKS.iter().find(|&&x| x == t).ok_or_else(bad)?;
                    let (s, n) = b.split_once('x').ok_or_else(bad)?;
                    let s: u64 = s.parse().map_err(|_| bad())?;
                    let n: u64 = n.replace('_', "").parse().map_err(|_| bad())?;
                    if s == 0 || n == 0 {
                        return Err(bad());
                    }
                    budgets.push((task, s, n));
                }
            }
            "--ppo-seeds" => ppo_seeds = Some(num("--ppo-seeds", it.next())?),
            "--quick" => preset = "quick",
            "--full" => preset = "full",
            "--seeds" => seeds = Some(num("--seeds", it.next())?),
            "--steps" => steps = Some(num("--steps", it.next())?),
            "--ablation-steps" => ablation_steps = Some(num("--ablation-steps", it.next())?),
            "--jobs" => jobs = Some(num("--jobs", it.next())? as usize),
            "--out" => out = Some(PathBuf::from(it.next().ok_or("--out needs a folder")?)),
            "--docs" => docs = true,
            "--reuse-docs" => reuse_docs = true,
            "--report-only" => report_only = true,
            "--algos" => choose("--algos", it.next(), &ALGOS, &mut algos)?,
            "--precision" => {
                precision = match it.next().as_deref() {
                    Some("f32") => Some("f32"),
                    Some("f64") => None,
                    other => return Err(format!("--precision {other:?}: expected f32 or f64")),
                }
            }
            "--ablate" => {
                let v = it.next().ok_or("--ablate needs a list of kinds")?;
                for k in v.split(',') {
                    match k.trim() {
                        "all" => ablate.extend(ABLATION_KINDS),
                        k => ablate.push(*ABLATION_KINDS.iter().find(|&&x| x == k).ok_or_else(|| {
                            format!("--ablate: unknown kind `{k}` (kinds: {}, all)", ABLATION_KINDS.join(", "))
                        })?),
                    }
                }
            }
            "--help" | "-h" => return Err(String::new()),
            other => return Err(format!("unknown argument `{other}` (see `cargo xtask reproduce --help`)")),
        }
    }
    ablate.dedup();
    if precision.is_some() && (docs || reuse_docs || out.is_none()) {
        return Err("--precision f32 makes a comparison, not a published grid: give --out DIR, and leave out \
                    --docs and --reuse-docs"
            .into());
    }
    if algos.is_empty() {
        algos = ALGOS.to_vec();
    }
    // a run's algorithms in the grids' order, whatever order the list gave
    algos.sort_by_key(|a| ALGOS.iter().position(|x| x == a));
    if grid != "reach" && !ablate.is_empty() {
        return Err(format!("--ablate runs on FetchReach only; leave it out with --grid {grid}"));
    }
    if grid != "manipulation" && (!tasks.is_empty() || !budgets.is_empty() || ppo_seeds.is_some()) {
        return Err("--tasks, --task-budget and --ppo-seeds need --grid manipulation".into());
    }
    if grid != "bit-flip" && (!bits.is_empty() || !starts.is_empty()) {
        return Err("--bits and --starts need --grid bit-flip".into());
    }
    let part = (!bits.is_empty() && BIT_FLIP_SIZES.iter().any(|s| !bits.contains(&s.0)))
        || (!starts.is_empty() && starts.len() < BIT_FLIP_STARTS.len())
        || (!tasks.is_empty() && tasks.len() < MANIPULATION_TASKS.len());
    if bits.is_empty() {
        bits = BIT_FLIP_SIZES.iter().map(|s| s.0).collect();
    }
    if starts.is_empty() {
        starts = BIT_FLIP_STARTS.to_vec();
    }
    if tasks.is_empty() {
        tasks = MANIPULATION_TASKS.to_vec();
    }
    let (p_seeds, p_steps, p_abl, p_out) = match (grid, preset) {
        ("manipulation", "quick") => (1, 40_000, 40_000, "runs/reproduce-manipulation-quick"),
        ("manipulation", _) => (3, 2_000_000, 300_000, "runs/reproduce-manipulation"),
        ("bit-flip", "quick") => (1, 20_000, 0, "runs/reproduce-bit-flip-quick"),
        ("bit-flip", _) => (3, 0, 0, "runs/reproduce-bit-flip"),
        (_, "quick") => (2, 40_000, 40_000, "runs/reproduce-quick"),
        (_, "full") => (6, 1_000_000, 300_000, "runs/reproduce-full"),
        _ => (3, 300_000, 300_000, "runs/reproduce"),
    };
    Ok(Options {
        grid,
        part,
        tasks,
        budgets,
        ppo_seeds,
        bits,
        starts,
        steps_given: steps.is_some() || preset == "quick",
        seeds: seeds.unwrap_or(p_seeds),
        steps: steps.unwrap_or(p_steps),
        ablation_steps: ablation_steps.unwrap_or(p_abl),
        ablate,
        jobs: jobs.unwrap_or(cores).max(1),
        out: out.unwrap_or_else(|| PathBuf::from(p_out)),
        docs,
        reuse_docs,
        report_only,
        preset,
        algos,
        precision,
    })
}

/// The runs of the grid and of the chosen ablations, with `--algos` and `--precision` applied.
fn plan(o: &Options) -> Vec<RunSpec> {
    let mut runs = grid_plan(o);
    runs.retain(|r| o.algos.contains(&r.algo));
    if let Some(p) = o.precision {
        // a run whose preset names its precision keeps it
        for r in runs.iter_mut().filter(|r| !r.extra.iter().any(|a| a == "--precision")) {
            r.extra.extend(["--precision".to_string(), p.to_string()]);
        }
    }
    runs
}

fn grid_plan(o: &Options) -> Vec<RunSpec> {
    let mut runs = Vec::new();
    if o.grid == "bit-flip" {
        for &bits in &o.bits {
            let steps = if o.steps_given { o.steps } else { bit_flip_budget(bits) };
            for &start in &o.starts {
                let fixed = start == "fixed";
                // PPO and HIPPO on the preset (the offset input), and HIPPO with the goal as given
                let lines = [
                    ("ppo", "", bit_flip_config()),
                    ("hippo", "", bit_flip_config()),
                    ("hippo", "-goal", bit_flip_goal_config()),
                ];
                for (algo, suffix, config) in lines {
                    for seed in 1..=o.seeds {
                        let mut extra = vec!["--bits".to_string(), bits.to_string()];
                        if fixed {
                            extra.push("--fixed-start".into());
                        }
                        extra.extend(["--hidden".to_string(), BIT_FLIP_HIDDEN.to_string()]);
                        runs.push(RunSpec {
                            name: format!("bits{bits}{}-{algo}{suffix}-s{seed}", if fixed { "-fixed" } else { "" }),
                            task: BIT_FLIP_TASK,
                            extra,
                            algo,
                            reward: "sparse",
                            seed,
                            steps,
                            ablation: None,
                            config: config.clone(),
                        });
                    }
                }
            }
        }
        return runs;
    }
    if o.grid == "manipulation" {
        for &task in &o.tasks {
            let (seeds, steps) = o.budgets.iter().find(|b| b.0 == task).map_or((o.seeds, o.steps), |b| (b.1, b.2));
            for algo in ["ppo", "hippo"] {
                let seeds = if algo == "ppo" { o.ppo_seeds.map_or(seeds, |n| n.min(seeds)) } else { seeds };
                for seed in 1..=seeds {
                    runs.push(RunSpec {
                        name: format!("{task}-{algo}-sparse-s{seed}"),
                        task,
                        extra: manipulation_args_for(task, algo),
                        algo,
                        reward: "sparse",
                        seed,
                        steps,
                        ablation: None,
                        config: manipulation_config_for(task, algo),
                    });
                }
            }
        }
        return runs;
    }
    // the paper's comparison, and on the dense reward the same with a state-dependent log-std for
    // both algorithms (the spread sets PPO's final training reward)
    for (reward, state_std) in [("dense", false), ("dense", true), ("sparse", false)] {
        for algo in ["ppo", "hippo"] {
            for seed in 1..=o.seeds {
                runs.push(RunSpec {
                    name: format!("{algo}-{reward}{}-s{seed}", if state_std { "-state-std" } else { "" }),
                    task: "reach",
                    extra: if state_std { vec![STATE_STD_ARG.to_string()] } else { Vec::new() },
                    algo,
                    reward,
                    seed,
                    steps: o.steps,
                    ablation: None,
                    config: if reward == "dense" { dense_eval("{}") } else { "{}".into() },
                });
            }
        }
    }
    let mut seen = std::collections::BTreeSet::new();
    for &kind in &o.ablate {
        let reward = ablation_reward(kind);
        for (label, algo, config) in ablation_variants(kind) {
            // the default variant of every kind is the same run: share it
            let name = if label.ends_with("(default)") && config_is_default(&config) {
                if o.ablation_steps == o.steps {
                    format!("{algo}-{reward}-s1") // the grid's own run
                } else if reward == "sparse" {
                    format!("abl-{algo}-default-s1")
                } else {
                    format!("abl-{algo}-{reward}-default-s1")
                }
            } else {
                format!("abl-{kind}-{}-s1", slug(&label))
            };
            let spec = RunSpec {
                name: name.clone(),
                task: "reach",
                extra: Vec::new(),
                algo,
                reward,
                seed: 1,
                steps: o.ablation_steps,
                ablation: Some((kind, label)),
                config: if reward == "dense" { dense_eval(&config) } else { config },
            };
            // every (kind, variant) is listed, for its table; runs shared by name run once
            if seen.insert((kind, name)) {
                runs.push(spec);
            }
        }
    }
    runs
}

/// Whether a variant's JSON only restates the crate's defaults (so it can share the baseline run).
fn config_is_default(config: &str) -> bool {
    same_config(config, "{}")
}

fn done(dir: &Path) -> bool {
    dir.join("summary.json").is_file()
}

/// The files of a finished run that `--docs` keeps in `docs/runs/GRID/NAME/`: enough to rewrite
/// every table, figure and record of the report (checkpoints and logs stay behind).
const KEPT: [&str; 3] = ["config.json", "metrics.csv", "summary.json"];

/// Whether the finished run in `dir` is the run `r` plans: the same config JSON, networks and
/// step budget (algo, task, reward and seed are in the name).
fn is_run_of(dir: &Path, r: &RunSpec) -> bool {
    if !done(dir) {
        return false;
    }
    let same_config = std::fs::read_to_string(dir.join("config.json")).is_ok_and(|c| same_config(&c, &r.config))
        && run_hidden(dir).as_deref() == Some(r.hidden())
        && run_precision(dir).as_deref() == Some(r.precision())
        && run_std(dir).as_deref() == Some(r.std());
    let steps = std::fs::read_to_string(dir.join("summary.json"))
        .ok()
        .and_then(|s| serde_json::from_str::<serde_json::Value>(&s).ok())
        .and_then(|v| v["config"]["total_timesteps"].as_u64());
    same_config && steps == Some(r.steps)
}

/// The planned runs whose folder in `out/runs/` was started with another config or other
/// networks: resuming or reporting them would pass one preset's run off as another's.
fn stale_runs(out: &Path, runs: &[&RunSpec]) -> Vec<String> {
    runs.iter()
        .filter(|r| {
            let dir = out.join("runs").join(&r.name);
            std::fs::read_to_string(dir.join("config.json")).is_ok_and(|c| !same_config(&c, &r.config))
                || run_hidden(&dir).is_some_and(|h| h != r.hidden())
                || run_precision(&dir).is_some_and(|p| p != r.precision())
                || run_std(&dir).is_some_and(|s| s != r.std())
        })
        .map(|r| r.name.clone())
        .collect()
}

fn copy_files(from: &Path, to: &Path, names: &[&str]) -> Result<()> {
    std::fs::create_dir_all(to).map_err(|e| format!("cannot create {}: {e}", to.display()))?;
    for name in names {
        let (a, b) = (from.join(name), to.join(name));
        std::fs::copy(&a, &b).map_err(|e| format!("cannot copy {} to {}: {e}", a.display(), b.display()))?;
    }
    Ok(())
}

/// The `start_solved-TASK.json` files in `dir`.
fn start_solved_files(dir: &Path) -> Vec<String> {
    let Ok(entries) = std::fs::read_dir(dir) else { return Vec::new() };
    let mut names: Vec<String> = entries
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.starts_with("start_solved-") && n.ends_with(".json"))
        .collect();
    names.sort();
    names
}

/// Copies the kept files of every finished planned run from `out/runs/` into `kept/` (and the
/// share-of-solved-starts files); returns how many runs were kept.
fn keep_runs(out: &Path, kept: &Path, runs: &[&RunSpec]) -> Result<usize> {
    let mut n = 0;
    for r in runs {
        let dir = out.join("runs").join(&r.name);
        if is_run_of(&dir, r) {
            copy_files(&dir, &kept.join(&r.name), &KEPT)?;
            n += 1;
        }
    }
    let solved = start_solved_files(out);
    copy_files(out, kept, &solved.iter().map(String::as_str).collect::<Vec<_>>())?;
    Ok(n)
}

/// Puts each planned run that `out` has not finished but `kept/` holds (same config and steps)
/// into `out/runs/`, and the kept share-of-solved-starts files `out` lacks; returns how many runs.
fn reuse_runs(out: &Path, kept: &Path, runs: &[&RunSpec]) -> Result<usize> {
    let mut n = 0;
    for r in runs {
        let (dir, from) = (out.join("runs").join(&r.name), kept.join(&r.name));
        if !done(&dir) && is_run_of(&from, r) {
            copy_files(&from, &dir, &KEPT)?;
            n += 1;
        }
    }
    let missing: Vec<String> = start_solved_files(kept).into_iter().filter(|f| !out.join(f).is_file()).collect();
    copy_files(kept, out, &missing.iter().map(String::as_str).collect::<Vec<_>>())?;
    Ok(n)
}

/// Env steps a run has recorded so far (rows of its metrics.csv times the steps per row).
fn progress(dir: &Path) -> u64 {
    let Ok(text) = std::fs::read_to_string(dir.join("metrics.csv")) else { return 0 };
    let mut lines = text.lines();
    let Some(header) = lines.next() else { return 0 };
    let Some(col) = header.split(',').position(|c| c == "timesteps") else { return 0 };
    lines.last().and_then(|l| l.split(',').nth(col)).and_then(|v| v.parse().ok()).unwrap_or(0)
}

fn fmt_duration(d: Duration) -> String {
    let s = d.as_secs();
    format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
}

/// The flags a resumed run needs besides `--resume`: the `bit_flip` example builds its env from
/// `--bits` and `--fixed-start` before it reads the checkpoint; every other setting (the networks
/// too) comes from the checkpoint, and the examples refuse it beside `--resume`.
fn resume_extra(r: &RunSpec) -> Vec<String> {
    if r.example() != "bit_flip" {
        return Vec::new();
    }
    let mut extra = Vec::new();
    if let Some(bits) = r.bits() {
        extra.extend(["--bits".to_string(), bits.to_string()]);
    }
    if r.fixed_start() {
        extra.push("--fixed-start".into());
    }
    extra
}

fn start(bin: &Path, root: &Path, out: &Path, r: &RunSpec) -> Result<Child> {
    let dir = out.join("runs").join(&r.name);
    std::fs::create_dir_all(&dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let log = std::fs::File::create(dir.join("log.txt")).map_err(|e| format!("cannot create log: {e}"))?;
    let log2 = log.try_clone().map_err(|e| e.to_string())?;
    let mut cmd = Command::new(bin);
    cmd.current_dir(root).stdout(Stdio::from(log)).stderr(Stdio::from(log2));
    if dir.join("checkpoint.safetensors").is_file() {
        cmd.args(["--resume".as_ref(), dir.as_os_str(), "--threads".as_ref(), "1".as_ref()]);
        cmd.args(resume_extra(r));
    } else {
        let cfg = dir.join("config.json");
        std::fs::write(&cfg, format!("{}\n", r.config)).map_err(|e| format!("cannot write {}: {e}", cfg.display()))?;
        if r.example() == "fetch" {
            cmd.args(["--task", r.task]);
        }
        cmd.args(["--algo", r.algo, "--reward", r.reward])
            .args(["--steps", &r.steps.to_string(), "--seed", &r.seed.to_string()])
            .arg("--out")
            .arg(&dir)
            .arg("--config")
            .arg(&cfg)
            .args(["--threads", "1", "--checkpoint-every", "10"])
            .args(&r.extra);
    }
    cmd.spawn().map_err(|e| format!("cannot start {}: {e}", bin.display()))
}

pub fn run(root: &Path, args: Vec<OsString>) -> Result<ExitCode> {
    let o = match parse(&args) {
        Ok(o) => o,
        Err(e) if e.is_empty() => {
            print!("{HELP}");
            return Ok(ExitCode::SUCCESS);
        }
        Err(e) => return Err(e),
    };
    let out = if o.out.is_absolute() { o.out.clone() } else { root.join(&o.out) };
    let runs = plan(&o);
    let kept = root.join("docs/runs").join(o.grid);
    let mut names = std::collections::BTreeSet::new();
    // a run shared by the grid and an ablation runs once
    let unique: Vec<&RunSpec> = runs.iter().filter(|r| names.insert(r.name.clone())).collect();
    if o.reuse_docs {
        let n = reuse_runs(&out, &kept, &unique)?;
        println!("reuse: {n} finished runs taken from docs/runs/{}/", o.grid);
    }
    let stale = stale_runs(&out, &unique);
    if !stale.is_empty() {
        return Err(format!(
            "{} run folders in {} were started with other settings than this grid's ({}{}): move them \
             away, or pass another --out",
            stale.len(),
            out.join("runs").display(),
            stale[..stale.len().min(3)].join(", "),
            if stale.len() > 3 { ", ..." } else { "" }
        ));
    }
    // the command that makes these runs (a --report-only rewrite shows the one that ran them)
    let command = std::iter::once("cargo xtask reproduce".to_string())
        .chain(args.iter().map(|a| a.to_string_lossy().into_owned()).filter(|a| a != "--report-only"))
        .collect::<Vec<_>>()
        .join(" ");
    if !o.report_only {
        // bit flipping is pure Rust: no MuJoCo to fetch
        let (example, features): (&str, &[&str]) = if o.grid == "bit-flip" {
            ("bit_flip", &["--features", "plot"])
        } else {
            ("fetch", &["--features", "mujoco"])
        };
        if o.grid != "bit-flip" {
            crate::setup(root, false)?;
        }
        let status = crate::cargo()
            .current_dir(root)
            .args(["build", "--release"])
            .args(features)
            .args(["--example", example])
            .status()
            .map_err(|e| format!("cannot run cargo: {e}"))?;
        if !status.success() {
            return Err(format!("building the {example} example failed"));
        }
        let bin = root.join("target/release/examples").join(example);
        if o.grid == "manipulation" {
            start_solved(&bin, root, &out, &o.tasks)?;
            if o.docs {
                keep_runs(&out, &kept, &[])?;
            }
        }
        let pending: Vec<&RunSpec> =
            unique.iter().copied().filter(|r| !done(&out.join("runs").join(&r.name))).collect();
        let total_steps: u64 = unique.iter().map(|r| r.steps).sum();
        println!(
            "reproduce ({} preset): {} runs ({} to do, {} done), {} env steps in all, {} at once, in {}",
            o.preset,
            unique.len(),
            pending.len(),
            unique.len() - pending.len(),
            total_steps,
            o.jobs,
            out.display()
        );
        let t0 = Instant::now();
        let steps_before: u64 = unique.iter().map(|r| progress(&out.join("runs").join(&r.name)).min(r.steps)).sum();
        let mut queue = pending.into_iter();
        let mut running: Vec<(&RunSpec, Child, Instant)> = Vec::new();
        let mut failed = Vec::new();
        let mut last_report = Instant::now();
        loop {
            while running.len() < o.jobs
                && let Some(r) = queue.next()
            {
                running.push((r, start(&bin, root, &out, r)?, Instant::now()));
            }
            if running.is_empty() {
                break;
            }
            std::thread::sleep(Duration::from_millis(500));
            let mut k = 0;
            while k < running.len() {
                match running[k].1.try_wait() {
                    Ok(Some(status)) => {
                        let (r, _, started) = running.remove(k);
                        let dir = out.join("runs").join(&r.name);
                        if status.success() && done(&dir) {
                            println!("  done: {} in {}", r.name, fmt_duration(started.elapsed()));
                            // kept at once, so that a grid cut short still keeps what it finished
                            if o.docs {
                                keep_runs(&out, &kept, &[r])?;
                            }
                        } else {
                            println!("  FAILED: {} ({status}); see {}", r.name, dir.join("log.txt").display());
                            failed.push(r.name.clone());
                        }
                    }
                    Ok(None) => k += 1,
                    Err(e) => return Err(format!("waiting for {}: {e}", running[k].0.name)),
                }
            }
            if last_report.elapsed() >= Duration::from_secs(30) {
                last_report = Instant::now();
                let now: u64 = unique.iter().map(|r| progress(&out.join("runs").join(&r.name)).min(r.steps)).sum();
                let finished = unique.iter().filter(|r| done(&out.join("runs").join(&r.name))).count();
                let rate = (now - steps_before.min(now)) as f64 / t0.elapsed().as_secs_f64().max(1e-9);
                let eta = if rate > 0.0 {
                    fmt_duration(Duration::from_secs_f64((total_steps - now.min(total_steps)) as f64 / rate))
                } else {
                    "?".into()
                };
                let active: Vec<String> = running
                    .iter()
                    .map(|(r, _, _)| {
                        let p = progress(&out.join("runs").join(&r.name));
                        format!("{} {:.0}%", r.name, 100.0 * p as f64 / r.steps as f64)
                    })
                    .collect();
                println!(
                    "[{}] {finished}/{} runs, {:.1}% of env steps, {:.0} env steps/s, eta {eta}; running: {}",
                    fmt_duration(t0.elapsed()),
                    unique.len(),
                    100.0 * now as f64 / total_steps.max(1) as f64,
                    rate,
                    active.join(", ")
                );
            }
        }
        if !failed.is_empty() {
            eprintln!("xtask: {} runs failed: {}", failed.len(), failed.join(", "));
        }
    }
    let commit = git_commit(root);
    // With --docs, the report and records in docs/ cover the whole grid, never a part of it: a
    // run of some sizes, starts or tasks reports them beside the runs kept in docs/runs/GRID/.
    let (report_runs, command) = if o.docs && o.part {
        let whole = whole_grid(&o);
        let whole_runs = plan(&whole);
        let mut names = std::collections::BTreeSet::new();
        let whole_unique: Vec<&RunSpec> = whole_runs.iter().filter(|r| names.insert(r.name.clone())).collect();
        let n = reuse_runs(&out, &kept, &whole_unique)?;
        let stale = stale_runs(&out, &whole_unique);
        if !stale.is_empty() {
            return Err(format!(
                "the report in docs/ covers the whole grid, but {} of its run folders in {} were started \
                 with other settings ({}{}): move them away, or pass another --out",
                stale.len(),
                out.join("runs").display(),
                stale[..stale.len().min(3)].join(", "),
                if stale.len() > 3 { ", ..." } else { "" }
            ));
        }
        println!(
            "docs: the report covers the whole {} grid ({n} more finished runs taken from docs/runs/{}/)",
            o.grid, o.grid
        );
        (whole_runs, whole_command(&args))
    } else {
        (runs.clone(), command)
    };
    let rep = if o.grid == "manipulation" {
        crate::manipulation::write(&out, &report_runs, &command, &commit, o.report_only)?
    } else if o.grid == "bit-flip" {
        crate::bit_flip::write(&out, &report_runs, &command, &commit, o.report_only)?
    } else {
        crate::report::write(&out, &report_runs, &command, &commit, o.report_only)?
    };
    // the exit status says whether the chosen runs are all there
    let missing_chosen = unique.iter().filter(|r| !done(&out.join("runs").join(&r.name))).count();
    println!("report: {}", rep.results.display());
    println!("figure: {}", rep.figure.display());
    println!("records: {}", rep.json.display());
    if o.docs {
        let docs = root.join("docs");
        for from in [&rep.results, &rep.figure] {
            let name = from.file_name().ok_or("a report file has no name")?;
            std::fs::copy(from, docs.join(name)).map_err(|e| format!("cannot copy {}: {e}", from.display()))?;
        }
        merge_records(&rep.json, &docs.join("results.json"), o.grid)?;
        let n = keep_runs(&out, &kept, &unique)?;
        println!(
            "copied into docs/, merged the {} grid's records into docs/results.json, kept {n} finished runs in docs/runs/{}/",
            o.grid, o.grid
        );
    }
    let missing = if o.docs && o.part { missing_chosen } else { rep.missing };
    Ok(if missing > 0 { ExitCode::FAILURE } else { ExitCode::SUCCESS })
}

/// The options of the whole grid that `o` chose part of: every start and task, and the grid's
/// sizes with any other size chosen.
fn whole_grid(o: &Options) -> Options {
    let mut bits: Vec<usize> = BIT_FLIP_SIZES.iter().map(|s| s.0).collect();
    bits.extend(o.bits.iter().filter(|b| !BIT_FLIP_SIZES.iter().any(|s| s.0 == **b)));
    Options { part: false, bits, starts: BIT_FLIP_STARTS.to_vec(), tasks: MANIPULATION_TASKS.to_vec(), ..o.clone() }
}

/// The command that makes the whole grid: `args` without the lists that chose part of it (and
/// without `--report-only`).
fn whole_command(args: &[OsString]) -> String {
    let mut words = vec!["cargo xtask reproduce".to_string()];
    let mut it = args.iter().map(|a| a.to_string_lossy().into_owned());
    while let Some(a) = it.next() {
        match a.as_str() {
            "--bits" | "--starts" | "--tasks" => {
                it.next();
            }
            "--report-only" => {}
            _ => words.push(a),
        }
    }
    words.join(" ")
}

/// Runs the example's `--start-solved` count for each task into `OUT/start_solved-TASK.json`
/// (skipped where the file exists): the share of drawn starts that are already successes.
fn start_solved(bin: &Path, root: &Path, out: &Path, tasks: &[&str]) -> Result<()> {
    std::fs::create_dir_all(out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
    for task in tasks {
        let file = out.join(format!("start_solved-{task}.json"));
        if file.is_file() {
            continue;
        }
        let status = Command::new(bin)
            .current_dir(root)
            .args(["--task", task, "--start-solved", "10000", "--seed", "1", "--out"])
            .arg(out.join(format!("start-solved-{task}")))
            .status()
            .map_err(|e| format!("cannot start {}: {e}", bin.display()))?;
        let made = out.join(format!("start-solved-{task}")).join("start_solved.json");
        if !status.success() || !made.is_file() {
            return Err(format!("counting the solved starts of {task} failed ({status})"));
        }
        std::fs::rename(&made, &file).map_err(|e| format!("cannot move {}: {e}", made.display()))?;
    }
    Ok(())
}

fn git_commit(root: &Path) -> String {
    let out = |args: &[&str]| {
        Command::new("git")
            .current_dir(root)
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    match out(&["rev-parse", "--short=12", "HEAD"]) {
        Some(c) => {
            let dirty = out(&["status", "--porcelain", "--untracked-files=no"]).is_some_and(|s| !s.is_empty());
            if dirty { format!("{c} (with uncommitted changes)") } else { c }
        }
        None => "unknown".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts(args: &[&str]) -> Options {
        parse(&args.iter().map(OsString::from).collect::<Vec<_>>()).unwrap()
    }

    #[test]
    fn presets_and_overrides() {
        let o = opts(&[]);
        assert_eq!((o.seeds, o.steps, o.ablation_steps), (3, 300_000, 300_000));
        let q = opts(&["--quick"]);
        assert_eq!((q.seeds, q.steps), (2, 40_000));
        let f = opts(&["--full", "--seeds", "2", "--steps", "5_000"]);
        assert_eq!((f.seeds, f.steps, f.ablation_steps), (2, 5_000, 300_000));
        assert!(parse(&[OsString::from("--ablate"), OsString::from("nope")]).unwrap_err().contains("unknown kind"));
        assert!(parse(&[OsString::from("--seeds"), OsString::from("0")]).is_err());
    }

    #[test]
    fn the_plan_has_the_grid_and_shares_default_ablation_runs_with_it() {
        let o = opts(&["--ablate", "all"]);
        let runs = plan(&o);
        let grid: Vec<_> = runs.iter().filter(|r| r.ablation.is_none()).collect();
        assert_eq!(grid.len(), 2 * 3 * 3, "dense, dense with a state-dependent log-std, sparse");
        for r in &grid {
            // dense runs are evaluated on 50 episodes; the state-dependent log-std is a dense line
            assert_eq!(r.config.contains("\"eval_episodes\":50"), r.reward == "dense", "{r:?}");
            assert_eq!(r.state_dependent_std(), r.name.contains("-state-std"), "{r:?}");
            assert!(!r.state_dependent_std() || r.reward == "dense");
        }
        let abl: Vec<_> = runs.iter().filter(|r| r.ablation.is_some()).collect();
        let defaults: Vec<_> = abl.iter().filter(|r| r.ablation.as_ref().unwrap().1.ends_with("(default)")).collect();
        for r in &defaults {
            // each kind's default row is the grid's own run of that reward
            let want = [format!("hippo-{}-s1", r.reward), format!("ppo-{}-s1", r.reward)];
            assert!(want.contains(&r.name), "{r:?}");
        }
        assert!(abl.iter().all(|r| (r.reward == "dense") == (r.ablation.as_ref().unwrap().0 == "precision")));
        for kind in ABLATION_KINDS {
            assert!(
                defaults.iter().any(|r| r.ablation.as_ref().unwrap().0 == kind),
                "the {kind} table has its default row"
            );
        }
        let mut names: Vec<_> = runs.iter().map(|r| r.name.clone()).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), 18 + 18 + 8, "18 grid runs, 18 sparse and 8 dense ablation variants of their own");
        assert!(abl.iter().all(|r| (r.reward == "dense") == r.config.contains("\"eval_episodes\":50")));
        // with another ablation budget the defaults get runs of their own
        let o = opts(&["--ablate", "h", "--ablation-steps", "1000"]);
        assert!(plan(&o).iter().any(|r| r.name == "abl-hippo-default-s1"));
        let o = opts(&["--ablate", "precision", "--ablation-steps", "1000"]);
        assert!(plan(&o).iter().any(|r| r.name == "abl-ppo-dense-default-s1" && r.reward == "dense"));
        assert_eq!(slug("Truncated { max: 1 }"), "truncated-max-1");
    }

    #[test]
    fn the_manipulation_grid_runs_every_task_with_its_preset() {
        let o = opts(&["--grid", "manipulation"]);
        assert_eq!((o.seeds, o.steps), (3, 2_000_000));
        let runs = plan(&o);
        assert_eq!(runs.len(), 3 * 2 * 3);
        assert!(runs.iter().all(|r| r.reward == "sparse" && r.ablation.is_none()));
        // HIPPO runs the FetchSlide preset (3 x 256 in f32) on slide and the Fetch preset on the
        // other two, PPO the manipulation preset
        for r in &runs {
            let (want, hidden, precision) = match (r.algo, r.task) {
                ("hippo", "slide") => (config_json(&HippoConfig::fetch_slide()), "256,256,256", "f32"),
                ("hippo", "pick-and-place") => (config_json(&HippoConfig::fetch_pick_and_place()), "64,64", "f64"),
                ("hippo", _) => (config_json(&HippoConfig::fetch()), "64,64", "f64"),
                _ => (manipulation_config(), "64,64", "f64"),
            };
            assert_eq!(r.config, want, "{}", r.name);
            assert_eq!((r.hidden(), r.precision()), (hidden, precision), "{}", r.name);
            // FetchPickAndPlace's HIPPO runs start as its preset does: the gripper's own noise, closing
            let start = if (r.algo, r.task) == ("hippo", "pick-and-place") {
                &PICK_AND_PLACE_START_ARGS[..]
            } else {
                &MANIPULATION_ARGS[..]
            };
            assert_eq!(&r.extra[..start.len()], start, "{}", r.name);
        }
        assert_ne!(config_json(&HippoConfig::fetch()), manipulation_config());
        // `--precision f32` makes every run f32, once
        let f32_runs = plan(&opts(&["--grid", "manipulation", "--precision", "f32", "--out", "x"]));
        for r in &f32_runs {
            assert_eq!(r.extra.iter().filter(|a| *a == "--precision").count(), 1, "{}", r.name);
            assert_eq!(r.precision(), "f32", "{}", r.name);
        }
        assert!(runs.iter().any(|r| r.name == "pick-and-place-hippo-sparse-s3" && r.task == "pick-and-place"));
        let push = plan(&opts(&["--grid", "manipulation", "--tasks", "push", "--seeds", "1"]));
        assert_eq!(
            push.iter().map(|r| r.name.as_str()).collect::<Vec<_>>(),
            ["push-ppo-sparse-s1", "push-hippo-sparse-s1"]
        );
        assert!(parse(&["--grid", "manipulation", "--ablate", "h"].map(OsString::from)).is_err());
        assert!(parse(&["--tasks", "push"].map(OsString::from)).is_err());
        let b = plan(&opts(&["--grid", "manipulation", "--task-budget", "slide=1x300_000"]));
        assert_eq!(b.iter().filter(|r| r.task == "push").count(), 6);
        let slide: Vec<_> = b.iter().filter(|r| r.task == "slide").collect();
        assert_eq!(slide.len(), 2);
        assert!(slide.iter().all(|r| r.steps == 300_000 && r.seed == 1));
        assert!(parse(&["--grid", "manipulation", "--task-budget", "slide=0x5"].map(OsString::from)).is_err());
        assert!(parse(&["--grid", "manipulation", "--task-budget", "slide=3"].map(OsString::from)).is_err());
        assert!(parse(&["--grid", "manipulation", "--tasks", "reach"].map(OsString::from)).is_err());
        // --ppo-seeds keeps PPO to the first seeds of each task, HIPPO on all of them
        let p = plan(&opts(&["--grid", "manipulation", "--ppo-seeds", "1", "--task-budget", "push=2x1000"]));
        let count = |task: &str, algo: &str| p.iter().filter(|r| r.task == task && r.algo == algo).count();
        assert_eq!((count("push", "ppo"), count("push", "hippo")), (1, 2));
        assert_eq!((count("slide", "ppo"), count("slide", "hippo")), (1, 3));
        assert!(p.iter().filter(|r| r.algo == "ppo").all(|r| r.seed == 1));
        assert!(p.iter().any(|r| r.name == "push-ppo-sparse-s1" && r.steps == 1000));
        let all = plan(&opts(&["--grid", "manipulation", "--ppo-seeds", "5"]));
        assert_eq!(all.len(), 3 * 2 * 3, "more PPO seeds than the task's are the task's");
        assert!(parse(&["--grid", "manipulation", "--ppo-seeds", "0"].map(OsString::from)).is_err());
        assert!(parse(&["--ppo-seeds", "1"].map(OsString::from)).is_err());
        // the config is one the crate accepts
        let v: serde_json::Value = serde_json::from_str(&manipulation_config()).unwrap();
        assert_eq!(v["hindsight"]["drop_achieved_goals"], true);
        // the FetchReach grid keeps its names, on task reach
        assert!(plan(&opts(&[])).iter().all(|r| r.task == "reach" && (r.extra.is_empty() || r.state_dependent_std())));
    }

    #[test]
    fn the_bit_flip_grid_runs_each_size_with_its_budget_from_both_starts() {
        let runs = plan(&opts(&["--grid", "bit-flip"]));
        assert_eq!(runs.len(), 3 * 2 * 3 * 3, "3 sizes x 2 starts x 3 lines x 3 seeds");
        assert!(runs.iter().all(|r| r.example() == "bit_flip" && r.reward == "sparse"));
        // PPO and HIPPO run the preset (the offset input); the "-goal" runs differ only in the goal input
        for r in &runs {
            let goal = r.name.contains("-hippo-goal-");
            assert_eq!(r.config, if goal { bit_flip_goal_config() } else { bit_flip_config() }, "{}", r.name);
            let series = BitFlipSeries::of(r);
            let want = match (r.algo, goal) {
                ("ppo", _) => BitFlipSeries::Ppo,
                (_, true) => BitFlipSeries::HippoGoal,
                _ => BitFlipSeries::HippoOffset,
            };
            assert_eq!(series, want, "{}", r.name);
        }
        let (offset, given) = (resolve(&bit_flip_config()).unwrap(), resolve(&bit_flip_goal_config()).unwrap());
        assert_eq!(offset.goal_input, hippo_rl::config::GoalInput::Relative);
        assert_eq!(HippoConfig { goal_input: offset.goal_input, ..given }, offset, "only the goal input differs");
        let r = runs.iter().find(|r| r.name == "bits32-fixed-hippo-s2").unwrap();
        assert_eq!(
            (r.bits(), r.fixed_start(), r.steps, r.env().as_str()),
            (Some(32), true, 300_000, "BitFlip32FixedStart")
        );
        let r = runs.iter().find(|r| r.name == "bits50-ppo-s3").unwrap();
        assert_eq!((r.bits(), r.fixed_start(), r.steps, r.env().as_str()), (Some(50), false, 500_000, "BitFlip50"));
        let few = plan(&opts(&["--grid", "bit-flip", "--bits", "8,16", "--starts", "fixed", "--seeds", "1"]));
        assert_eq!(
            few.iter().map(|r| (r.name.as_str(), r.steps)).collect::<Vec<_>>(),
            [
                ("bits8-fixed-ppo-s1", 80_000),
                ("bits8-fixed-hippo-s1", 80_000),
                ("bits8-fixed-hippo-goal-s1", 80_000),
                ("bits16-fixed-ppo-s1", 100_000),
                ("bits16-fixed-hippo-s1", 100_000),
                ("bits16-fixed-hippo-goal-s1", 100_000)
            ]
        );
        let again = plan(&opts(&["--grid", "bit-flip", "--bits", "8,8", "--starts", "fixed,fixed", "--seeds", "1"]));
        assert_eq!(again.len(), 3, "repeated sizes and starts plan their runs once");
        let given = plan(&opts(&["--grid", "bit-flip", "--steps", "5000"]));
        assert!(given.iter().all(|r| r.steps == 5_000));
        assert!(plan(&opts(&["--grid", "bit-flip", "--quick"])).iter().all(|r| r.steps == 20_000 && r.seed == 1));
        for bad in [
            &["--bits", "16"][..],
            &["--grid", "bit-flip", "--bits", "0"],
            &["--grid", "bit-flip", "--starts", "zeros"],
            &["--grid", "bit-flip", "--ablate", "h"],
            &["--grid", "bit-flip", "--tasks", "push"],
        ] {
            assert!(parse(&bad.iter().map(OsString::from).collect::<Vec<_>>()).is_err(), "{bad:?}");
        }
        // the Fetch runs keep their example and env names
        assert!(plan(&opts(&[])).iter().all(|r| r.example() == "fetch" && r.env() == "FetchReach"));
        let v: serde_json::Value = serde_json::from_str(&bit_flip_config()).unwrap();
        assert_eq!(v["normalize_inputs"], false);
        // a resumed bit-flip run is told its size and start again; a Fetch run is not
        let bits = plan(&opts(&["--grid", "bit-flip", "--bits", "32", "--starts", "fixed"]));
        assert_eq!(resume_extra(&bits[0]), ["--bits", "32", "--fixed-start"]);
        assert_eq!(bits[0].hidden(), BIT_FLIP_HIDDEN);
        let fetch = plan(&opts(&["--grid", "manipulation", "--tasks", "push"]));
        assert!(resume_extra(&fetch[0]).is_empty());
    }

    #[test]
    fn a_part_of_a_grid_is_known_and_its_whole_grid_is_the_full_plan() {
        assert!(!opts(&["--grid", "bit-flip"]).part);
        assert!(!opts(&["--grid", "bit-flip", "--bits", "16,32,50", "--starts", "random,fixed"]).part);
        assert!(opts(&["--grid", "bit-flip", "--starts", "fixed"]).part);
        assert!(opts(&["--grid", "bit-flip", "--bits", "32"]).part);
        assert!(opts(&["--grid", "manipulation", "--tasks", "push"]).part);
        assert!(!opts(&["--grid", "manipulation", "--tasks", "push,slide,pick-and-place"]).part);
        let names = |runs: Vec<RunSpec>| runs.into_iter().map(|r| r.name).collect::<Vec<_>>();
        let part = opts(&["--grid", "bit-flip", "--bits", "32", "--starts", "fixed", "--seeds", "2"]);
        assert_eq!(names(plan(&whole_grid(&part))), names(plan(&opts(&["--grid", "bit-flip", "--seeds", "2"]))));
        // a size outside the grid joins it
        let extra = whole_grid(&opts(&["--grid", "bit-flip", "--bits", "100"]));
        assert_eq!(extra.bits, [16, 32, 50, 100]);
        let args: Vec<OsString> = ["--grid", "manipulation", "--tasks", "push", "--docs", "--report-only"]
            .iter()
            .map(OsString::from)
            .collect();
        assert_eq!(whole_command(&args), "cargo xtask reproduce --grid manipulation --docs");
    }

    #[test]
    fn a_part_of_the_bit_flip_grid_reports_the_whole_grid_into_docs() {
        // the kept 16-bit runs of the committed grid, from both starts, as runs of the current
        // preset (the committed ones may have been run with an earlier one)
        let committed = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/runs/bit-flip");
        let tmp = std::env::temp_dir().join(format!("hippo-xtask-part-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        let (kept, out) = (tmp.join("docs/runs/bit-flip"), tmp.join("out"));
        let all16 = plan(&opts(&["--grid", "bit-flip", "--bits", "16"]));
        for r in &all16 {
            // the goal-as-given line has no kept runs yet: its offset runs' metrics stand in
            let source = committed.join(r.name.replace("-hippo-goal-", "-hippo-"));
            let mut dirs = vec![kept.join(&r.name)];
            // the output folder has made only the all-zero starts
            if r.fixed_start() {
                dirs.push(out.join("runs").join(&r.name));
            }
            for dir in dirs {
                copy_files(&source, &dir, &KEPT).unwrap();
                std::fs::write(dir.join("config.json"), format!("{}\n", r.config)).unwrap();
            }
        }
        let args: Vec<OsString> =
            ["--grid", "bit-flip", "--bits", "16", "--starts", "fixed", "--docs", "--report-only", "--out"]
                .iter()
                .map(OsString::from)
                .chain([out.clone().into_os_string()])
                .collect();
        // 32 and 50 bits are missing from the whole grid, but the chosen runs are all there
        assert_eq!(run(&tmp, args).unwrap(), ExitCode::SUCCESS);
        let doc: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(tmp.join("docs/results.json")).unwrap()).unwrap();
        let envs: std::collections::BTreeMap<String, usize> =
            doc["records"].as_array().unwrap().iter().fold(Default::default(), |mut m, r| {
                *m.entry(r["env"].as_str().unwrap().to_string()).or_default() += 1;
                m
            });
        assert_eq!(envs.get("BitFlip16"), Some(&9), "the random starts kept in docs/ stay: {envs:?}");
        assert_eq!(envs.get("BitFlip16FixedStart"), Some(&9), "{envs:?}");
        let report = std::fs::read_to_string(tmp.join("docs/results-bit-flip.md")).unwrap();
        assert!(report.contains("cargo xtask reproduce --grid bit-flip --docs"), "the whole grid's command");
        std::fs::remove_dir_all(&tmp).unwrap();
    }

    #[test]
    fn kept_runs_come_back_only_for_the_same_config_and_steps() {
        let tmp = std::env::temp_dir().join(format!("hippo-xtask-keep-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        let (out, kept, fresh) = (tmp.join("out"), tmp.join("kept"), tmp.join("fresh"));
        let runs = plan(&opts(&["--grid", "manipulation", "--tasks", "push", "--seeds", "1"]));
        let refs: Vec<&RunSpec> = runs.iter().collect();
        let write = |dir: &Path, config: &str, steps: u64| {
            std::fs::create_dir_all(dir).unwrap();
            std::fs::write(dir.join("config.json"), format!("{config}\n")).unwrap();
            std::fs::write(dir.join("metrics.csv"), "iteration,timesteps\n1,2048\n").unwrap();
            let summary = format!(r#"{{"config": {{"total_timesteps": {steps}}}}}"#);
            std::fs::write(dir.join("summary.json"), summary).unwrap();
        };
        // the PPO run is finished as planned; the HIPPO run ran with another budget
        write(&out.join("runs/push-ppo-sparse-s1"), &manipulation_config(), 2_000_000);
        let hippo = runs.iter().find(|r| r.algo == "hippo").unwrap();
        write(&out.join("runs/push-hippo-sparse-s1"), &hippo.config, 1_000);
        std::fs::write(out.join("start_solved-push.json"), "{}").unwrap();
        assert_eq!(keep_runs(&out, &kept, &refs).unwrap(), 1);
        assert!(kept.join("push-ppo-sparse-s1/metrics.csv").is_file());
        assert!(!kept.join("push-hippo-sparse-s1").exists());
        assert!(kept.join("start_solved-push.json").is_file());
        // a fresh output folder gets the kept run back, byte for byte
        assert_eq!(reuse_runs(&fresh, &kept, &refs).unwrap(), 1);
        for f in KEPT {
            let a = std::fs::read(out.join("runs/push-ppo-sparse-s1").join(f)).unwrap();
            assert_eq!(a, std::fs::read(fresh.join("runs/push-ppo-sparse-s1").join(f)).unwrap(), "{f}");
        }
        assert!(done(&fresh.join("runs/push-ppo-sparse-s1")) && !done(&fresh.join("runs/push-hippo-sparse-s1")));
        assert!(fresh.join("start_solved-push.json").is_file());
        // a changed preset makes the kept run a different run
        write(&kept.join("push-ppo-sparse-s1"), "{}", 2_000_000);
        let other = tmp.join("other");
        assert_eq!(reuse_runs(&other, &kept, &refs).unwrap(), 0);
        // and a run folder of the output started with other settings is named, not taken as done
        assert!(stale_runs(&out, &refs).is_empty());
        write(&out.join("runs/push-ppo-sparse-s1"), "{}", 2_000_000);
        assert_eq!(stale_runs(&out, &refs), vec!["push-ppo-sparse-s1".to_string()]);
        // so is a run with other networks than the plan's, finished or not
        let bits = plan(&opts(&["--grid", "bit-flip", "--bits", "16", "--starts", "fixed", "--seeds", "1"]));
        let bit_refs: Vec<&RunSpec> = bits.iter().collect();
        let dir = out.join("runs").join(&bits[0].name);
        write(&dir, &bit_flip_config(), bits[0].steps);
        assert_eq!(stale_runs(&out, &bit_refs), vec![bits[0].name.clone()], "a summary without widths is 64 x 64");
        assert!(!is_run_of(&dir, &bits[0]));
        let summary = |hidden: &str| {
            format!(r#"{{"config": {{"total_timesteps": {}}}, "metadata": {{"hidden": "{hidden}"}}}}"#, bits[0].steps)
        };
        std::fs::write(dir.join("summary.json"), summary(BIT_FLIP_HIDDEN)).unwrap();
        assert!(stale_runs(&out, &bit_refs).is_empty() && is_run_of(&dir, &bits[0]));
        // an unfinished run: its checkpoint's header names the widths
        std::fs::remove_file(dir.join("summary.json")).unwrap();
        let header = br#"{"__metadata__": {"user.hidden": "64,64"}}"#;
        let mut ck = (header.len() as u64).to_le_bytes().to_vec();
        ck.extend_from_slice(header);
        std::fs::write(dir.join("checkpoint.safetensors"), &ck).unwrap();
        assert_eq!(run_hidden(&dir).as_deref(), Some("64,64"));
        assert_eq!(stale_runs(&out, &bit_refs), vec![bits[0].name.clone()]);
        std::fs::remove_dir_all(&tmp).unwrap();
    }

    #[test]
    fn the_presets_come_from_the_crate_and_the_kept_runs_are_still_theirs() {
        for preset in
            [HippoConfig::fetch_manipulation(), HippoConfig::fetch(), HippoConfig::bit_flip(), HippoConfig::paper()]
        {
            assert_eq!(resolve(&config_json(&preset)), Some(preset));
        }
        assert_eq!(config_json(&HippoConfig::default()), "{}");
        assert!(config_is_default(r#"{"hindsight": {"importance": {"Truncated": {"max": 1.0}}}}"#));
        assert!(!config_is_default(r#"{"hindsight": {"importance": "None"}}"#));
        // every run kept in docs/runs/ for the published grids is a run of the grid as planned now
        let kept = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/runs");
        let grids = [
            ("reach", &["--ablate", "all"][..]),
            ("manipulation", &["--grid", "manipulation"]),
            ("bit-flip", &["--grid", "bit-flip"]),
        ];
        for (grid, args) in grids {
            let runs = plan(&opts(args));
            // the bit-flip grid's goal-as-given line is new: a run of it is checked once it is kept
            let not_yet = |r: &RunSpec| {
                r.task == BIT_FLIP_TASK
                    && BitFlipSeries::of(r) == BitFlipSeries::HippoGoal
                    && !kept.join(grid).join(&r.name).is_dir()
            };
            // a run shared by the grid and ablations is planned once per table, kept once
            let mut theirs_names = std::collections::BTreeSet::new();
            for r in &runs {
                let dir = kept.join(grid).join(&r.name);
                let theirs = !not_yet(r);
                assert_eq!(is_run_of(&dir, r), theirs, "{grid}/{}", r.name);
                if theirs {
                    theirs_names.insert(r.name.clone());
                }
            }
            let expected = theirs_names.len();
            assert!(expected >= 12, "{grid}: {expected} kept runs");
            let refs: Vec<&RunSpec> = runs.iter().collect();
            let tmp = std::env::temp_dir().join(format!("hippo-xtask-kept-{grid}-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&tmp);
            let n = reuse_runs(&tmp, &kept.join(grid), &refs).unwrap();
            assert_eq!(n, expected);
            assert!(stale_runs(&tmp, &refs).is_empty());
            std::fs::remove_dir_all(&tmp).unwrap();
        }
    }

    #[test]
    fn algos_and_precision_pick_and_mark_the_runs() {
        let runs = plan(&opts(&[
            "--grid",
            "manipulation",
            "--tasks",
            "push",
            "--algos",
            "hippo",
            "--precision",
            "f32",
            "--out",
            "x",
        ]));
        assert_eq!(runs.len(), 3, "HIPPO on 3 seeds");
        assert!(runs.iter().all(|r| r.algo == "hippo" && r.precision() == "f32"));
        assert!(runs[0].extra.ends_with(&["--precision".to_string(), "f32".to_string()]));
        let both = plan(&opts(&["--algos", "hippo,ppo"]));
        let names = |runs: &[RunSpec]| runs.iter().map(|r| r.name.clone()).collect::<Vec<_>>();
        assert_eq!(names(&both), names(&plan(&opts(&[]))), "the grid's order, both algorithms");
        assert!(both.iter().all(|r| r.precision() == "f64"));
        // an f32 comparison is not a published grid
        for bad in [&["--precision", "f32"][..], &["--precision", "f32", "--out", "x", "--docs"], &["--algos", "sac"]] {
            assert!(parse(&bad.iter().map(OsString::from).collect::<Vec<_>>()).is_err(), "{bad:?}");
        }
        // a run folder made in another precision is not this run
        let tmp = std::env::temp_dir().join(format!("hippo-xtask-precision-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        let dir = tmp.join("runs").join(&runs[0].name);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("config.json"), format!("{}\n", runs[0].config)).unwrap();
        let summary = |p: &str| {
            format!(r#"{{"config": {{"total_timesteps": {}}}, "metadata": {{"precision": "{p}"}}}}"#, runs[0].steps)
        };
        std::fs::write(dir.join("summary.json"), summary("f64")).unwrap();
        let refs: Vec<&RunSpec> = runs.iter().collect();
        assert_eq!(stale_runs(&tmp, &refs), vec![runs[0].name.clone()]);
        std::fs::write(dir.join("summary.json"), summary("f32")).unwrap();
        assert!(stale_runs(&tmp, &refs).is_empty() && is_run_of(&dir, &runs[0]));
        std::fs::remove_dir_all(&tmp).unwrap();
    }
}
