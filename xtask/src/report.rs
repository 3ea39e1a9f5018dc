//! The report of `cargo xtask reproduce`: `results.md` and `figure.svg` from the runs'
//! `metrics.csv`. Everything in them is computed here; nothing is written by hand.

use crate::reproduce::{ABLATION_KINDS, LEGACY_HIDDEN, RunSpec, ablation_variants};
use crate::verdict::{Decision, NOT_ENOUGH, Outcome, Verdict, complete, fig, knob_decision, on_mean, range};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

type Result<T> = std::result::Result<T, String>;

/// What [`write`] produced.
pub struct Report {
    pub results: PathBuf,
    pub figure: PathBuf,
    /// `results.json`: one record per run.
    pub json: PathBuf,
    /// Runs of the plan that have no finished metrics.
    pub missing: usize,
}

/// One run's curves, from its metrics.csv.
#[derive(Default, Clone)]
pub struct Run {
    pub timesteps: Vec<f64>,
    pub mean_return: Vec<f64>,
    pub success: Vec<f64>,
    /// Evaluations: (timesteps, success).
    pub eval: Vec<(f64, f64)>,
    /// Evaluations: (timesteps, mean return of the deterministic episodes).
    pub eval_return: Vec<(f64, f64)>,
    /// Policy entropy per iteration.
    pub entropy: Vec<f64>,
    pub non_finite: bool,
    pub skipped_updates: u64,
    pub dropped_log_ratio: u64,
    pub dropped_achieved: u64,
    pub dual_clipped: u64,
    pub log_ratio_clamped: u64,
    pub max_kl: f64,
    /// The approximate KL of each iteration's update.
    pub kl: Vec<f64>,
    pub max_clip_fraction: f64,
    pub wall_s: f64,
}

/// Evaluations averaged over a window of this many, for the collapse test.
const WINDOW: usize = 5;

impl Run {
    pub fn read(path: &Path) -> Result<Run> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        let mut lines = text.lines();
        let header: Vec<&str> =
            lines.next().ok_or_else(|| format!("{} is empty", path.display()))?.split(',').collect();
        let col = |name: &str| {
            header.iter().position(|&c| c == name).ok_or_else(|| format!("{}: no column {name}", path.display()))
        };
        let c = [
            col("timesteps")?,
            col("mean_return")?,
            col("success_rate")?,
            col("eval_success_rate")?,
            col("policy_loss")?,
            col("value_loss")?,
            col("approx_kl")?,
            col("clip_fraction")?,
            col("skipped_updates")?,
            col("dropped_log_ratio")?,
            col("dual_clipped")?,
            col("log_ratio_clamped")?,
            col("wall_s")?,
            col("entropy")?,
            col("eval_mean_return")?,
        ];
        // absent from runs of before `drop_achieved_goals`
        let achieved_col = header.iter().position(|&c| c == "dropped_achieved");
        let mut r = Run { max_kl: 0.0, max_clip_fraction: 0.0, ..Default::default() };
        for line in lines {
            let cells: Vec<&str> = line.split(',').collect();
            let f = |k: usize| cells.get(c[k]).and_then(|v| v.parse::<f64>().ok()).unwrap_or(f64::NAN);
            let u = |k: usize| cells.get(c[k]).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
            let t = f(0);
            r.timesteps.push(t);
            r.mean_return.push(f(1));
            r.success.push(f(2));
            if let Some(e) = cells.get(c[3]).and_then(|v| v.parse::<f64>().ok()) {
                r.eval.push((t, e));
            }
            if let Some(e) = cells.get(c[14]).and_then(|v| v.parse::<f64>().ok()) {
                r.eval_return.push((t, e));
            }
            let (pl, vl, kl, ent) = (f(4), f(5), f(6), f(13));
            r.entropy.push(ent);
            r.non_finite |= ![pl, vl, kl, ent].iter().all(|x| x.is_finite());
            r.max_kl = r.max_kl.max(kl);
            r.kl.push(kl);
            r.max_clip_fraction = r.max_clip_fraction.max(f(7));
            r.skipped_updates += u(8);
            r.dropped_log_ratio += u(9);
            r.dropped_achieved +=
                achieved_col.and_then(|k| cells.get(k)).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
            r.dual_clipped += u(10);
            r.log_ratio_clamped += u(11);
            r.wall_s = f(12);
        }
        Ok(r)
    }

    /// First evaluation at or above 0.9.
    pub fn first_eval_0_9(&self) -> Option<f64> {
        self.eval.iter().find(|e| e.1 >= 0.9).map(|e| e.0)
    }

    /// Lowest single evaluation, and lowest mean of `WINDOW` consecutive evaluations, after the
    /// first one at or above 0.9.
    pub fn lows_after_0_9(&self) -> Option<(f64, f64)> {
        let i = self.eval.iter().position(|e| e.1 >= 0.9)?;
        let after: Vec<f64> = self.eval[i..].iter().map(|e| e.1).collect();
        let single = after.iter().copied().fold(f64::INFINITY, f64::min);
        let windowed = if after.len() >= WINDOW {
            after.windows(WINDOW).map(|w| w.iter().sum::<f64>() / WINDOW as f64).fold(f64::INFINITY, f64::min)
        } else {
            after.iter().sum::<f64>() / after.len() as f64
        };
        Some((single, windowed))
    }

    /// Collapsed: after first reaching 0.9, the mean of `WINDOW` consecutive evaluations fell
    /// below 0.8 (the spec's "stay >= 0.8", robust to single 10-episode evaluations).
    pub fn collapsed(&self) -> bool {
        self.lows_after_0_9().is_some_and(|(_, w)| w < 0.8)
    }

    /// Mean of the last `WINDOW` evaluations: the success at the budget.
    pub fn final_eval(&self) -> f64 {
        if self.eval.is_empty() {
            return f64::NAN; // no evaluation: no figure (printed as NaN, never as 0)
        }
        let k = self.eval.len().min(WINDOW);
        self.eval.iter().rev().take(k).map(|e| e.1).sum::<f64>() / k as f64
    }

    /// The highest evaluation; NaN without any.
    pub fn best_eval(&self) -> f64 {
        self.eval.iter().map(|e| e.1).fold(f64::NAN, f64::max)
    }

    /// Mean of the last `WINDOW` iterations' mean episode reward.
    pub fn final_return(&self) -> f64 {
        tail_mean(&self.mean_return)
    }

    /// Mean of the last `WINDOW` deterministic evaluation returns.
    pub fn final_eval_return(&self) -> f64 {
        tail_mean(&self.eval_return.iter().map(|e| e.1).collect::<Vec<_>>())
    }
}

/// A finished run's own records: its `config.json` (the overrides it was started with) and its
/// `summary.json` (the resolved config and the example's metadata).
#[derive(Clone, Debug, Default)]
pub struct Recorded {
    pub config: Option<String>,
    pub summary: serde_json::Value,
}

impl Recorded {
    pub fn read(dir: &Path) -> Recorded {
        let summary = std::fs::read_to_string(dir.join("summary.json"))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or(serde_json::Value::Null);
        let config = std::fs::read_to_string(dir.join("config.json")).ok().map(|c| c.trim().to_string());
        Recorded { config, summary }
    }

    /// A field of the resolved config (`summary.json`'s `config`), e.g. `eval_episodes`.
    pub fn setting(&self, field: &str) -> Option<&serde_json::Value> {
        self.summary["config"].get(field)
    }

    /// One of the example's metadata entries (`summary.json`'s `metadata`), e.g. `hidden`.
    pub fn metadata(&self, key: &str) -> Option<&str> {
        self.summary["metadata"].get(key)?.as_str()
    }
}

/// The records of the finished runs of `runs`, by name.
pub fn read_recorded(out: &Path, runs: &[&RunSpec]) -> BTreeMap<String, Recorded> {
    let mut m = BTreeMap::new();
    for r in runs {
        let dir = out.join("runs").join(&r.name);
        if dir.join("summary.json").is_file() {
            m.entry(r.name.clone()).or_insert_with(|| Recorded::read(&dir));
        }
    }
    m
}

/// One setting as a set of runs record it: the value they share, `varies (a, b)` where they
/// differ, "not enough runs" where none records it.
pub fn agreed(values: impl IntoIterator<Item = String>) -> String {
    let mut distinct: Vec<String> = Vec::new();
    for v in values {
        if !distinct.contains(&v) {
            distinct.push(v);
        }
    }
    match distinct.len() {
        0 => NOT_ENOUGH.to_string(),
        1 => distinct.remove(0),
        _ => format!("varies ({})", distinct.join(", ")),
    }
}

/// How often the runs evaluate, in words: `on 10 fresh episodes after every iteration`, `on 50
/// fresh episodes every 8 iterations`, from their resolved configs.
pub fn eval_schedule(recs: &[&Recorded]) -> String {
    if recs.is_empty() {
        return format!("({NOT_ENOUGH} to tell how often)");
    }
    let episodes = agreed(recs.iter().filter_map(|r| r.setting("eval_episodes")).map(|v| v.to_string()));
    let every = agreed(
        recs.iter()
            .filter_map(|r| r.setting("eval_every")?.as_u64())
            .map(|k| if k == 1 { "after every iteration".to_string() } else { format!("every {k} iterations") }),
    );
    format!("on {episodes} fresh episodes {every}")
}

/// The runs' evaluation episodes, for titles: `50`.
pub fn eval_episodes(recs: &[&Recorded]) -> String {
    agreed(recs.iter().filter_map(|r| r.setting("eval_episodes")).map(|v| v.to_string()))
}

/// The PPO settings the runs record, in words: `2048 steps per iteration, 10 epochs, 32
/// minibatches, lr 3e-4 annealed, clip 0.2`.
pub fn ppo_settings(recs: &[&Recorded]) -> String {
    let each = |f: &dyn Fn(&Recorded) -> Option<String>| agreed(recs.iter().filter_map(|r| f(r)));
    let minibatch = each(&|r| {
        let m = r.setting("minibatch")?;
        match (m.get("Count"), m.get("Size")) {
            (Some(n), _) => Some(format!("{n} minibatches")),
            (_, Some(n)) => Some(format!("minibatches of {n}")),
            _ => None,
        }
    });
    format!(
        "{} steps per iteration, {} epochs, {minibatch}, lr {}, clip {}",
        each(&|r| r.setting("n_steps").map(|v| v.to_string())),
        each(&|r| r.setting("n_epochs").map(|v| v.to_string())),
        each(&|r| {
            let lr = r.setting("learning_rate")?.as_f64()?;
            let annealed = r.setting("anneal_lr")?.as_bool()?;
            Some(format!("{lr:e}{}", if annealed { " annealed" } else { "" }))
        }),
        each(&|r| r.setting("clip_range").map(|v| v.to_string())),
    )
}

/// The networks' widths as the runs record them, `64 x 64`; a run that does not record them ran
/// [`LEGACY_HIDDEN`], which the words then say.
pub fn networks(recs: &[&Recorded]) -> String {
    let unrecorded = recs.iter().filter(|r| r.metadata("hidden").is_none()).count();
    let widths = agreed(recs.iter().map(|r| r.metadata("hidden").unwrap_or(LEGACY_HIDDEN).replace(',', " x ")));
    if unrecorded == 0 {
        widths
    } else {
        format!(
            "{widths} ({unrecorded} of {} runs do not record their widths: {}, as every grid ran before runs recorded them)",
            recs.len(),
            LEGACY_HIDDEN.replace(',', " x ")
        )
    }
}

/// The `config.json` the runs were started with, or `planned` where none finished.
pub fn started_with(recs: &[&Recorded], planned: &str) -> String {
    let c = agreed(recs.iter().filter_map(|r| r.config.clone()));
    if recs.is_empty() { planned.trim().to_string() } else { c }
}

/// How many actors the runs ran (`n_envs`).
pub fn actors(recs: &[&Recorded]) -> String {
    agreed(recs.iter().map(|r| r.metadata("n_envs").unwrap_or("1").to_string()))
}

/// gymnasium's env name of a task (`push` -> `FetchPush`).
pub fn env_name(task: &str) -> &'static str {
    match task {
        "push" => "FetchPush",
        "slide" => "FetchSlide",
        "pick-and-place" => "FetchPickAndPlace",
        _ => "FetchReach",
    }
}

fn num(x: f64) -> serde_json::Value {
    if x.is_finite() { serde_json::json!(x) } else { serde_json::Value::Null }
}

/// One `results.json` record: what the tables show for a run, from its own metrics.
/// `ppo_final_reward` is the final training reward of the PPO run of the same env, reward and seed
/// (dense runs), for `steps_to_ppo_final_reward`.
pub fn record(out: &Path, grid: &str, r: &RunSpec, d: &Run, ppo_final_reward: Option<f64>) -> serde_json::Value {
    let rec = Recorded::read(&out.join("runs").join(&r.name));
    let eval_episodes = rec.setting("eval_episodes").cloned().unwrap_or(serde_json::Value::Null);
    let ablation = r.ablation.as_ref().map(|(k, l)| format!("{k}: {l}"));
    serde_json::json!({
        "grid": grid,
        "grids": [grid],
        "name": r.name,
        "env": r.env(),
        "algo": r.algo,
        "reward": r.reward,
        "seed": r.seed,
        "ablation": ablation,
        "ablations": ablation.iter().collect::<Vec<_>>(),
        "config": serde_json::from_str::<serde_json::Value>(&r.config).unwrap_or(serde_json::Value::Null),
        "extra_args": r.extra,
        "planned_timesteps": r.steps,
        "timesteps": d.timesteps.last().map_or(0, |&t| t as u64),
        "eval_episodes": eval_episodes,
        "eval_success_rate": num(d.final_eval()),
        "last_eval_success_rate": d.eval.last().map_or(serde_json::Value::Null, |e| num(e.1)),
        "final_mean_reward": num(d.final_return()),
        "final_training_success_rate": num(tail_mean(&d.success)),
        "final_eval_return": num(d.final_eval_return()),
        "final_entropy": num(tail_mean(&d.entropy)),
        "steps_to_eval_success_0_9": d.first_eval_0_9().map(|t| t as u64),
        "lowest_eval_after_0_9": d.lows_after_0_9().map(|l| l.0),
        "steps_to_ppo_final_reward": ppo_final_reward.and_then(|lv| first_reach(&returns(d), lv)).map(|t| t as u64),
        "collapsed": d.collapsed(),
        "non_finite": d.non_finite,
        "skipped_updates": d.skipped_updates,
        "dropped_log_ratio": d.dropped_log_ratio,
        "dropped_achieved": d.dropped_achieved,
        "wall_s": num(d.wall_s),
    })
}

/// The format of `results.json`, version 2: `{"format": "hippo-rl results", "version": 2,
/// "generated_by", "commit" (a grid's own file) or "generated_by": {GRID: {"command", "commit"}}
/// (the merged `docs/results.json`), "records": [...]}`, one record per run (by name and env):
/// `grids` lists the grids it belongs to, `ablations` the ablation variants (`"kind: label"`) that
/// share it. `grid` (the first of `grids`) and `ablation` (the first of `ablations`, or null) are
/// kept for readers of version 1, which listed a run once per grid row and ablation variant.
/// Figures a run does not have (no evaluations) are null, never 0.
pub const RESULTS_VERSION: u64 = 2;

/// Folds records of the same run (name and env) into one, joining their `grids` and `ablations`;
/// records of version 1 (without the lists) are read as lists of their `grid` and `ablation`.
pub fn fold_records(records: Vec<serde_json::Value>) -> Vec<serde_json::Value> {
    let list = |r: &serde_json::Value, many: &str, one: &str| -> Vec<serde_json::Value> {
        match r.get(many).and_then(|v| v.as_array()) {
            Some(a) => a.clone(),
            None => r.get(one).filter(|v| !v.is_null()).cloned().into_iter().collect(),
        }
    };
    let mut out: Vec<serde_json::Value> = Vec::new();
    for r in records {
        let (grids, ablations) = (list(&r, "grids", "grid"), list(&r, "ablations", "ablation"));
        let same = out.iter_mut().find(|o| o["name"] == r["name"] && o["env"] == r["env"]);
        let o = match same {
            Some(o) => o,
            None => {
                let mut r = r;
                r["grids"] = serde_json::json!([]);
                r["ablations"] = serde_json::json!([]);
                out.push(r);
                out.last_mut().expect("just pushed")
            }
        };
        for (key, items) in [("grids", grids), ("ablations", ablations)] {
            let a = o[key].as_array_mut().expect("a list");
            for i in items {
                if !a.contains(&i) {
                    a.push(i);
                }
            }
        }
        o["grid"] = o["grids"].get(0).cloned().unwrap_or(serde_json::Value::Null);
        o["ablation"] = o["ablations"].get(0).cloned().unwrap_or(serde_json::Value::Null);
    }
    out
}

/// Writes `records` as `OUT/results.json` (see [`RESULTS_VERSION`]), one record per run.
pub fn write_records(out: &Path, command: &str, commit: &str, records: Vec<serde_json::Value>) -> Result<PathBuf> {
    let doc = serde_json::json!({
        "format": "hippo-rl results",
        "version": RESULTS_VERSION,
        "generated_by": command,
        "commit": commit,
        "records": fold_records(records),
    });
    let path = out.join("results.json");
    let text = serde_json::to_string_pretty(&doc).map_err(|e| e.to_string())?;
    std::fs::write(&path, text + "\n").map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    Ok(path)
}

/// Merges the records of `from` (one grid's `results.json`) into `into` (the committed
/// `docs/results.json`), replacing that grid's earlier records and keeping the others'; a file of
/// version 1 is rewritten as version 2.
pub fn merge_records(from: &Path, into: &Path, grid: &str) -> Result<()> {
    let read = |p: &Path| -> Result<serde_json::Value> {
        let text = std::fs::read_to_string(p).map_err(|e| format!("cannot read {}: {e}", p.display()))?;
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", p.display()))
    };
    let new = read(from)?;
    let old = if into.is_file() { read(into)? } else { serde_json::json!({}) };
    // the grid's earlier records go; a run it shared with another grid stays for that one
    let mut records: Vec<serde_json::Value> = Vec::new();
    for mut r in fold_records(old["records"].as_array().cloned().unwrap_or_default()) {
        let is_grid = |g: &serde_json::Value| g == grid;
        let mut grids = r["grids"].as_array().cloned().unwrap_or_default();
        if !grids.iter().any(is_grid) {
            records.push(r);
            continue;
        }
        grids.retain(|g| !is_grid(g));
        if !grids.is_empty() {
            r["grids"] = serde_json::Value::Array(grids);
            records.push(r);
        }
    }
    records.extend(new["records"].as_array().cloned().unwrap_or_default());
    let mut generated = old["generated_by"].clone();
    if !generated.is_object() {
        generated = serde_json::json!({});
    }
    generated[grid] = serde_json::json!({ "command": new["generated_by"], "commit": new["commit"] });
    let doc = serde_json::json!({
        "format": "hippo-rl results",
        "version": RESULTS_VERSION,
        "generated_by": generated,
        "records": fold_records(records),
    });
    let text = serde_json::to_string_pretty(&doc).map_err(|e| e.to_string())?;
    std::fs::write(into, text + "\n").map_err(|e| format!("cannot write {}: {e}", into.display()))
}

/// Mean of the last `WINDOW` finite values; NaN (printed as such, never as 0) when there are none.
pub fn tail_mean(v: &[f64]) -> f64 {
    let tail: Vec<f64> = v.iter().rev().filter(|x| x.is_finite()).take(WINDOW).copied().collect();
    if tail.is_empty() {
        return f64::NAN;
    }
    tail.iter().sum::<f64>() / tail.len() as f64
}

pub fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 { v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
    (m, var.sqrt())
}

/// Mean ± std over runs; `-` without runs or where a run has no figure.
pub fn pm(v: &[f64], digits: usize) -> String {
    if v.is_empty() || !v.iter().all(|x| x.is_finite()) {
        return "-".into();
    }
    let (m, s) = mean_std(v);
    format!("{m:.digits$} ± {s:.digits$}")
}

pub fn steps(x: Option<f64>) -> String {
    x.map_or("never".into(), |v| format!("{}", v as u64))
}

/// The seed-mean curve and its min and max, over iterations present in every run.
pub fn band(runs: &[&Run], values: impl Fn(&Run) -> Vec<(f64, f64)>) -> Vec<(f64, f64, f64, f64)> {
    let series: Vec<Vec<(f64, f64)>> = runs.iter().map(|r| values(r)).collect();
    let n = series.iter().map(Vec::len).min().unwrap_or(0);
    (0..n)
        .map(|i| {
            let ys: Vec<f64> = series.iter().map(|s| s[i].1).collect();
            let m = ys.iter().sum::<f64>() / ys.len() as f64;
            let lo = ys.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = ys.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            (series[0][i].0, m, lo, hi)
        })
        .collect()
}

/// The finished runs of `plan` in `out/runs/`, by name, and how many entries of `plan` have not
/// finished (a run that several entries share counts for each).
pub fn read_runs(out: &Path, plan: &[RunSpec]) -> Result<(BTreeMap<String, Run>, usize)> {
    let mut data: BTreeMap<String, Run> = BTreeMap::new();
    let mut missing = 0;
    for r in plan {
        if data.contains_key(&r.name) {
            continue;
        }
        let dir = out.join("runs").join(&r.name);
        if dir.join("summary.json").is_file() {
            data.insert(r.name.clone(), Run::read(&dir.join("metrics.csv"))?);
        } else {
            missing += 1;
        }
    }
    Ok((data, missing))
}

/// The line that says how many planned runs a report leaves out, if any.
pub fn write_missing(w: &mut String, missing: usize, planned: usize) {
    if missing > 0 {
        let _ = writeln!(
            w,
            "**{missing} of {planned} planned runs have not finished; the tables leave them out (marked \"not run\").**\n"
        );
    }
}

/// The section that quotes other methods' published results: `(method, task, figure, source)`.
pub fn write_published(w: &mut String, intro: &str, rows: &[(&str, &str, &str, &str)]) {
    let _ = writeln!(w, "\n## Published results of other methods (quoted, not run here)\n");
    let _ = writeln!(w, "{intro}\n");
    let _ = writeln!(w, "| method | task | reported | source |");
    let _ = writeln!(w, "|---|---|---|---|");
    for (m, t, f, s) in rows {
        let _ = writeln!(w, "| {m} | {t} | {f} | {s} |");
    }
}

/// Panels of evaluation success, PPO against HIPPO (seed mean and min-max band), `cols` to a
/// row; each panel is `(title, PPO runs, HIPPO runs)`. The legend goes in the upper left corner,
/// or the lower right one (for curves that climb to 1).
pub fn draw_eval_panels(
    path: &Path,
    panels: &[(String, Vec<&Run>, Vec<&Run>)],
    cols: usize,
    legend_upper_left: bool,
) -> std::result::Result<(), Box<dyn std::error::Error>> {
    use plotters::prelude::*;
    let cols = cols.max(1);
    let rows = panels.len().div_ceil(cols).max(1);
    let root =
        SVGBackend::new(path, (if cols == 1 { 900 } else { 600 * cols as u32 }, 330 * rows as u32)).into_drawing_area();
    root.fill(&WHITE)?;
    let areas = root.split_evenly((rows, cols));
    for (area, (title, ppo, hippo)) in areas.iter().zip(panels) {
        let max_x = ppo.iter().chain(hippo).filter_map(|r| r.timesteps.last().copied()).fold(1.0, f64::max);
        let mut chart = ChartBuilder::on(area)
            .caption(title, ("sans-serif", 17))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..max_x, 0.0..1.02)?;
        chart
            .configure_mesh()
            .x_desc("env steps")
            .y_desc("success rate")
            .x_label_formatter(&|x| format!("{x:.0}"))
            .draw()?;
        for (label, runs, color) in [("PPO", ppo, RGBColor(44, 160, 44)), ("HIPPO", hippo, RGBColor(255, 127, 14))] {
            let b = band(runs, evals);
            if b.is_empty() {
                continue;
            }
            let mut poly: Vec<(f64, f64)> = b.iter().map(|p| (p.0, p.3)).collect();
            poly.extend(b.iter().rev().map(|p| (p.0, p.2)));
            chart.draw_series(std::iter::once(Polygon::new(poly, color.mix(0.18).filled())))?;
            chart
                .draw_series(LineSeries::new(b.iter().map(|p| (p.0, p.1)), color.stroke_width(2)))?
                .label(format!("{label} (mean, min-max of {} seeds)", runs.len()))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
        }
        chart
            .configure_series_labels()
            .position(if legend_upper_left { SeriesLabelPosition::UpperLeft } else { SeriesLabelPosition::LowerRight })
            .border_style(BLACK)
            .background_style(WHITE.mix(0.8))
            .draw()?;
    }
    root.present()?;
    Ok(())
}

pub fn returns(r: &Run) -> Vec<(f64, f64)> {
    r.timesteps.iter().copied().zip(r.mean_return.iter().copied()).filter(|p| p.1.is_finite()).collect()
}

pub fn evals(r: &Run) -> Vec<(f64, f64)> {
    r.eval.clone()
}

/// First timestep where the moving average (3 iterations) of `curve` reaches `level`.
pub fn first_reach(curve: &[(f64, f64)], level: f64) -> Option<f64> {
    (0..curve.len()).find_map(|i| {
        let lo = i.saturating_sub(2);
        let w = &curve[lo..=i];
        let m = w.iter().map(|p| p.1).sum::<f64>() / w.len() as f64;
        (m >= level).then_some(curve[i].0)
    })
}

/// The hindsight settings a finished run recorded in its `summary.json` (goal strategy, importance
/// correction, segment end), as compact JSON.
fn hindsight_of(dir: &Path) -> Option<String> {
    let text = std::fs::read_to_string(dir.join("summary.json")).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    let h = &v["config"]["hindsight"];
    Some(format!(
        "`strategy` {}, `importance` {}, `segment_end` {}",
        h.get("strategy")?,
        h.get("importance")?,
        h.get("segment_end")?
    ))
}

pub fn write(out: &Path, plan: &[RunSpec], command: &str, commit: &str, rewritten: bool) -> Result<Report> {
    let (data, missing) = read_runs(out, plan)?;
    let grid: Vec<&RunSpec> = plan.iter().filter(|r| r.ablation.is_none()).collect();
    let seeds: Vec<u64> = {
        let mut s: Vec<u64> = grid.iter().map(|r| r.seed).collect();
        s.sort();
        s.dedup();
        s
    };
    let group = |algo: &str, reward: &str| -> Vec<&Run> {
        grid.iter().filter(|r| r.algo == algo && r.reward == reward).filter_map(|r| data.get(&r.name)).collect()
    };
    let planned = |algo: &str, reward: &str| grid.iter().filter(|r| r.algo == algo && r.reward == reward).count();
    // a claim comparing two groups of runs is decided only with every planned run of both
    let gate = |reward: &str, verdict: String| -> String {
        let (n, f) = (
            planned("ppo", reward) + planned("hippo", reward),
            group("ppo", reward).len() + group("hippo", reward).len(),
        );
        if complete(group("ppo", reward).len(), planned("ppo", reward))
            && complete(group("hippo", reward).len(), planned("hippo", reward))
        {
            verdict
        } else {
            format!("{NOT_ENOUGH} ({f} of {n} {reward} runs finished)")
        }
    };

    let recorded = read_recorded(out, &grid);
    let grid_recs: Vec<&Recorded> = recorded.values().collect();
    let mut md = String::new();
    let w = &mut md;
    let _ = writeln!(w, "# Results: PPO and HIPPO on FetchReach-v4\n");
    let _ = writeln!(
        w,
        "Generated by `{command}`{} at commit `{commit}`; do not edit by hand: rerun the command. \
         Env: FetchReach (MuJoCo 3.17, faithful to gymnasium-robotics `FetchReach-v4`), the paper's PPO \
         settings (the crate's defaults: {}), {} actor, evaluation of the deterministic policy {}. Seeds {:?}, \
         {} env steps per run. HIPPO's hindsight, as its runs record it: {}.\n",
        if rewritten { " (this report rewritten from its runs with `--report-only`)" } else { "" },
        ppo_settings(&grid_recs),
        actors(&grid_recs),
        eval_schedule(&grid_recs),
        seeds,
        grid.first().map_or(0, |r| r.steps),
        grid.iter()
            .find(|r| r.algo == "hippo")
            .and_then(|r| hindsight_of(&out.join("runs").join(&r.name)))
            .unwrap_or_else(|| "no HIPPO run finished".into())
    );
    let _ = writeln!(w, "![PPO and HIPPO on FetchReach](figure.svg)\n");
    let _ = writeln!(
        w,
        "Top: mean episode reward of the training episodes against env steps; bottom: deterministic \
         evaluation success. Lines are the mean over seeds, bands the min and max.\n"
    );
    if missing > 0 {
        let _ = writeln!(w, "**{missing} planned runs have not finished; the figures below leave them out.**\n");
    }

    // per run
    let _ = writeln!(w, "## Every run\n");
    let _ = writeln!(
        w,
        "\"final\" is the mean of the last {WINDOW} evaluations (success) or iterations (reward). \"collapsed\": \
         after first reaching 0.9, the mean of {WINDOW} consecutive evaluations fell below 0.8. \"-\": no \
         figure (no evaluations or iterations to average).\n"
    );
    let _ = writeln!(
        w,
        "| run | final eval success | final mean reward (training) | final eval return | final policy entropy | first eval >= 0.9 at | lowest eval after (single / {WINDOW}-mean) | collapsed | non-finite | skipped updates | wall s |"
    );
    let _ = writeln!(w, "|---|---|---|---|---|---|---|---|---|---|---|");
    for r in &grid {
        let Some(d) = data.get(&r.name) else {
            let _ = writeln!(w, "| {} | not finished | | | | | | | | | |", r.name);
            continue;
        };
        let lows = d.lows_after_0_9().map_or("-".into(), |(a, b)| format!("{a:.2} / {b:.2}"));
        let _ = writeln!(
            w,
            "| {} | {} | {} | {} | {} | {} | {lows} | {} | {} | {} | {:.0} |",
            r.name,
            fig(d.final_eval(), 2),
            fig(d.final_return(), 2),
            fig(d.final_eval_return(), 2),
            fig(tail_mean(&d.entropy), 2),
            steps(d.first_eval_0_9()),
            if d.collapsed() { "**yes**" } else { "no" },
            if d.non_finite { "**yes**" } else { "no" },
            d.skipped_updates,
            d.wall_s
        );
    }

    // dense: speed-up to PPO's final reward
    let (ppo_d, hippo_d) = (group("ppo", "dense"), group("hippo", "dense"));
    let mut claims: Vec<(String, String)> = Vec::new();
    if !ppo_d.is_empty() && !hippo_d.is_empty() {
        let _ = writeln!(w, "\n## Dense reward: how fast HIPPO reaches PPO's final reward\n");
        let ppo_curve: Vec<(f64, f64)> = band(&ppo_d, returns).iter().map(|p| (p.0, p.1)).collect();
        let hippo_curve: Vec<(f64, f64)> = band(&hippo_d, returns).iter().map(|p| (p.0, p.1)).collect();
        let level = tail_mean(&ppo_curve.iter().map(|p| p.1).collect::<Vec<_>>());
        let (tp, th) = (first_reach(&ppo_curve, level), first_reach(&hippo_curve, level));
        let ratio = match (tp, th) {
            (Some(a), Some(b)) if b > 0.0 => Some(a / b),
            _ => None,
        };
        let _ = writeln!(
            w,
            "On the seed-mean curves: PPO's final mean reward (last {WINDOW} iterations) is {level:.3}. Env steps \
             until the 3-iteration moving average first reaches it: PPO {}, HIPPO {}; ratio {}.\n",
            steps(tp),
            steps(th),
            ratio.map_or("-".into(), |x| format!("{x:.2}x"))
        );
        // per seed
        let mut ratios = Vec::new();
        let _ = writeln!(w, "| seed | PPO final reward | PPO reaches it at | HIPPO reaches it at | ratio |");
        let _ = writeln!(w, "|---|---|---|---|---|");
        for &s in &seeds {
            let find = |algo: &str| {
                grid.iter()
                    .find(|r| r.algo == algo && r.reward == "dense" && r.seed == s)
                    .and_then(|r| data.get(&r.name))
            };
            if let (Some(p), Some(h)) = (find("ppo"), find("hippo")) {
                let lv = p.final_return();
                let (a, b) = (first_reach(&returns(p), lv), first_reach(&returns(h), lv));
                let ratio = match (a, b) {
                    (Some(a), Some(b)) if b > 0.0 => {
                        ratios.push(a / b);
                        format!("{:.2}x", a / b)
                    }
                    _ => "-".into(),
                };
                let _ = writeln!(w, "| {s} | {lv:.3} | {} | {} | {ratio} |", steps(a), steps(b));
            }
        }
        let (pf, hf): (Vec<f64>, Vec<f64>) =
            (ppo_d.iter().map(|r| r.final_return()).collect(), hippo_d.iter().map(|r| r.final_return()).collect());
        let _ = writeln!(
            w,
            "\nRatio over seeds: {}. Final mean reward: PPO {}, HIPPO {} (mean ± std over seeds).\n",
            if ratios.is_empty() { "-".into() } else { pm(&ratios, 2) },
            pm(&pf, 3),
            pm(&hf, 3)
        );
        // the same on the deterministic evaluation return (no exploration noise), and the steps to
        // evaluation success 0.9
        let ppo_e: Vec<(f64, f64)> = band(&ppo_d, |r| r.eval_return.clone()).iter().map(|p| (p.0, p.1)).collect();
        let hippo_e: Vec<(f64, f64)> = band(&hippo_d, |r| r.eval_return.clone()).iter().map(|p| (p.0, p.1)).collect();
        let level_e = tail_mean(&ppo_e.iter().map(|p| p.1).collect::<Vec<_>>());
        let (ep, eh) = (first_reach(&ppo_e, level_e), first_reach(&hippo_e, level_e));
        let ratio_e = match (ep, eh) {
            (Some(a), Some(b)) if b > 0.0 => format!("{:.2}x", a / b),
            _ => "-".into(),
        };
        let s90 = |g: &[&Run]| g.iter().map(|r| r.first_eval_0_9().unwrap_or(f64::NAN)).collect::<Vec<f64>>();
        let (p90, h90) = (s90(&ppo_d), s90(&hippo_d));
        let ratio90: Vec<f64> = p90.iter().zip(&h90).map(|(a, b)| a / b).filter(|x| x.is_finite()).collect();
        let _ = writeln!(
            w,
            "The same measure on the deterministic evaluation return (the mean action, without exploration \
             noise): PPO's final is {}; env steps to reach it: PPO {}, HIPPO {}; ratio {ratio_e}. \
             Steps to evaluation success 0.9: PPO {}, HIPPO {}, a ratio of {} (per seed, mean ± std). \
             Final policy entropy: PPO {}, HIPPO {}.\n",
            fig(level_e, 3),
            steps(ep),
            steps(eh),
            pm(&p90, 0),
            pm(&h90, 0),
            if ratio90.is_empty() { "-".into() } else { pm(&ratio90, 2) },
            pm(&ppo_d.iter().map(|r| tail_mean(&r.entropy)).collect::<Vec<_>>(), 2),
            pm(&hippo_d.iter().map(|r| tail_mean(&r.entropy)).collect::<Vec<_>>(), 2),
        );
        let other_claim = (
            "Dense, another measure: HIPPO is faster to deterministic evaluation success 0.9".to_string(),
            if ratio90.is_empty() { "not measurable".into() } else { format!("{}x (per seed)", pm(&ratio90, 2)) },
        );
        let verdict = match ratio {
            Some(x) if x >= 3.0 => format!("held: {x:.2}x on the seed-mean curves (per seed {})", pm(&ratios, 2)),
            Some(x) if x > 1.0 => format!(
                "partly: HIPPO was faster, {x:.2}x on the seed-mean curves (per seed {}), short of 3-4x",
                pm(&ratios, 2)
            ),
            Some(x) => format!("did not hold: {x:.2}x"),
            None if tp.is_some() && th.is_none() => format!(
                "did not hold: HIPPO's training reward never reached PPO's final {level:.3} (HIPPO ended at {:.3}); \
                 see the next rows",
                mean_std(&hippo_d.iter().map(|r| r.final_return()).collect::<Vec<_>>()).0
            ),
            None => "not measurable (a curve never reached the level)".into(),
        };
        claims.push(("Dense: HIPPO reaches PPO's final performance 3-4x faster".to_string(), gate("dense", verdict)));
        let (pm_, ps) = mean_std(&pf);
        let (hm, hs) = mean_std(&hf);
        claims.push((
            "Dense: HIPPO then exceeds PPO".to_string(),
            gate(
                "dense",
                if !(hm.is_finite() && pm_.is_finite()) {
                    format!("{NOT_ENOUGH} (a run without a final reward)")
                } else if hm > pm_ {
                    format!("held: final mean reward {hm:.3} against {pm_:.3}")
                } else {
                    format!("did not hold: final mean reward {hm:.3} against PPO's {pm_:.3}")
                },
            ),
        ));
        claims.push((
            "Dense: HIPPO has less variance across seeds".to_string(),
            gate(
                "dense",
                if pf.len() < 2 || hf.len() < 2 {
                    "not measurable with one seed".to_string()
                } else if !(hs.is_finite() && ps.is_finite()) {
                    format!("{NOT_ENOUGH} (a run without a final reward)")
                } else if hs < ps {
                    format!("held: std of the final reward {hs:.3} against {ps:.3}")
                } else {
                    format!("did not hold: std of the final reward {hs:.3} against PPO's {ps:.3}")
                },
            ),
        ));
        claims.push((other_claim.0, gate("dense", other_claim.1)));
    } else if planned("ppo", "dense") + planned("hippo", "dense") > 0 {
        for c in [
            "Dense: HIPPO reaches PPO's final performance 3-4x faster",
            "Dense: HIPPO then exceeds PPO",
            "Dense: HIPPO has less variance across seeds",
        ] {
            claims.push((c.to_string(), gate("dense", String::new())));
        }
    }

    // sparse: success at the budget
    let (ppo_s, hippo_s) = (group("ppo", "sparse"), group("hippo", "sparse"));
    if !ppo_s.is_empty() && !hippo_s.is_empty() {
        let _ = writeln!(w, "\n## Sparse reward: success at the budget\n");
        let _ = writeln!(w, "| algo | final eval success | final training success | first eval >= 0.9 at (per seed) |");
        let _ = writeln!(w, "|---|---|---|---|");
        for (name, g) in [("PPO", &ppo_s), ("HIPPO", &hippo_s)] {
            let fe: Vec<f64> = g.iter().map(|r| r.final_eval()).collect();
            let ft: Vec<f64> = g.iter().map(|r| tail_mean(&r.success)).collect();
            let firsts: Vec<String> = g.iter().map(|r| steps(r.first_eval_0_9())).collect();
            let _ = writeln!(w, "| {name} | {} | {} | {} |", pm(&fe, 2), pm(&ft, 2), firsts.join(", "));
        }
        let pe: Vec<f64> = ppo_s.iter().map(|r| r.final_eval()).collect();
        let he: Vec<f64> = hippo_s.iter().map(|r| r.final_eval()).collect();
        let learned = ppo_s.iter().filter(|r| r.first_eval_0_9().is_some()).count();
        // a PPO seed that reached 0.9 decides "flat" on its own; the mean needs every seed
        let flat = if learned > 0 { Verdict::DidNotHold } else { on_mean(&pe, planned("ppo", "sparse"), |m| m <= 0.1) };
        claims.push((
            "Sparse: PPO stays flat".to_string(),
            match flat {
                Verdict::Held => format!("held: PPO's final eval success {}", pm(&pe, 2)),
                Verdict::DidNotHold => format!(
                    "did not hold: PPO's final eval success {}, {learned} of {} seeds reached 0.9",
                    pm(&pe, 2),
                    ppo_s.len()
                ),
                Verdict::NotEnoughRuns => {
                    format!("{NOT_ENOUGH} ({} of {} PPO runs finished)", ppo_s.len(), planned("ppo", "sparse"))
                }
            },
        ));
        claims.push((
            "Sparse: HIPPO learns".to_string(),
            match on_mean(&he, planned("hippo", "sparse"), |m| m >= 0.9) {
                Verdict::Held => format!("held: final eval success {}", pm(&he, 2)),
                Verdict::DidNotHold => format!("did not hold: {}", pm(&he, 2)),
                Verdict::NotEnoughRuns => {
                    format!("{NOT_ENOUGH} ({} of {} HIPPO runs finished)", hippo_s.len(), planned("hippo", "sparse"))
                }
            },
        ));
    } else if planned("ppo", "sparse") + planned("hippo", "sparse") > 0 {
        for c in ["Sparse: PPO stays flat", "Sparse: HIPPO learns"] {
            claims.push((c.to_string(), gate("sparse", String::new())));
        }
    }
    let data_in_grid = grid.iter().filter(|r| data.contains_key(&r.name)).count();
    let stable: Vec<String> = grid
        .iter()
        .filter_map(|r| data.get(&r.name).map(|d| (r, d)))
        .filter(|(_, d)| d.collapsed() || d.non_finite)
        .map(|(r, _)| r.name.clone())
        .collect();
    claims.push((
        "Stability (the spec's target): no run goes non-finite or collapses after reaching 0.9".to_string(),
        if stable.is_empty() && complete(data_in_grid, grid.len()) {
            "held for every run above".into()
        } else if stable.is_empty() {
            format!("{NOT_ENOUGH} ({data_in_grid} of {} runs finished, none collapsed)", grid.len())
        } else {
            format!("did not hold: {}", stable.join(", "))
        },
    ));
    let _ = writeln!(w, "\n## The paper's claims, here\n");
    let _ = writeln!(w, "| claim | here |");
    let _ = writeln!(w, "|---|---|");
    for (c, v) in &claims {
        let _ = writeln!(w, "| {c} | {v} |");
    }

    // ablations
    let abl: Vec<&RunSpec> = plan.iter().filter(|r| r.ablation.is_some()).collect();
    if !abl.is_empty() {
        let _ = writeln!(
            w,
            "\n## Ablations (FetchReach, seed 1, {} env steps each; sparse reward but for `precision`)\n",
            abl.first().map_or(0, |r| r.steps)
        );
        let _ = writeln!(
            w,
            "One seed per variant: differences of a few thousand steps are within seed-to-seed noise (compare the \
             grid's seeds above). Each variant changes one setting of the crate's defaults.\n"
        );
        for kind in ABLATION_KINDS {
            let rows: Vec<&&RunSpec> =
                abl.iter().filter(|r| r.ablation.as_ref().is_some_and(|a| a.0 == kind)).collect();
            if rows.is_empty() {
                continue;
            }
            let _ = writeln!(w, "### {kind}\n");
            if kind == "precision" {
                precision_table(w, &rows, &data);
                continue;
            }
            let _ = writeln!(
                w,
                "| variant | first eval >= 0.9 at | final eval | lowest eval after (single / {WINDOW}-mean) | collapsed | non-finite | skipped updates | dropped by relabel guard | dual-clipped | log-ratio clamped | max approx KL | max clip fraction | wall s |"
            );
            let _ = writeln!(w, "|---|---|---|---|---|---|---|---|---|---|---|---|---|");
            for r in rows {
                let label = &r.ablation.as_ref().map_or(String::new(), |a| a.1.clone());
                let Some(d) = data.get(&r.name) else {
                    let _ = writeln!(w, "| {label} | not finished | | | | | | | | | | | |");
                    continue;
                };
                let lows = d.lows_after_0_9().map_or("-".into(), |(a, b)| format!("{a:.2} / {b:.2}"));
                let _ = writeln!(
                    w,
                    "| {label} | {} | {} | {lows} | {} | {} | {} | {} | {} | {} | {:.3} | {:.2} | {:.0} |",
                    steps(d.first_eval_0_9()),
                    fig(d.final_eval(), 2),
                    if d.collapsed() { "**yes**" } else { "no" },
                    if d.non_finite { "**yes**" } else { "no" },
                    d.skipped_updates,
                    d.dropped_log_ratio,
                    d.dual_clipped,
                    d.log_ratio_clamped,
                    d.max_kl,
                    d.max_clip_fraction,
                    d.wall_s
                );
            }
            let _ = writeln!(w);
        }
        defaults_section(w, &abl, &data);
        let _ = writeln!(w, "The configs of every variant:\n");
        for kind in ABLATION_KINDS {
            for (label, algo, cfg) in ablation_variants(kind) {
                if abl.iter().any(|r| r.ablation.as_ref().is_some_and(|a| a.0 == kind && a.1 == label)) {
                    let _ = writeln!(w, "- {kind} / {label}: `--algo {algo} --config` `{cfg}`");
                }
            }
        }
    }
    let _ = writeln!(
        w,
        "\nEvery run's `metrics.csv`, `summary.json`, `config.json` and `log.txt` are in `{}/runs/` after the command.",
        out.file_name().map_or("runs/reproduce".into(), |n| format!("runs/{}", n.to_string_lossy()))
    );

    std::fs::create_dir_all(out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
    let results = out.join("results.md");
    std::fs::write(&results, md).map_err(|e| format!("cannot write {}: {e}", results.display()))?;
    let figure = out.join("figure.svg");
    let curves = [
        ("PPO dense", group("ppo", "dense"), plotters::style::RGBColor(31, 119, 180)),
        ("HIPPO dense", group("hippo", "dense"), plotters::style::RGBColor(214, 39, 40)),
        ("PPO sparse", group("ppo", "sparse"), plotters::style::RGBColor(44, 160, 44)),
        ("HIPPO sparse", group("hippo", "sparse"), plotters::style::RGBColor(255, 127, 14)),
    ];
    draw(&figure, &curves, &eval_episodes(&grid_recs)).map_err(|e| format!("cannot draw {}: {e}", figure.display()))?;
    let mut records = Vec::new();
    for r in plan {
        let Some(d) = data.get(&r.name) else { continue };
        let ppo_final = (r.reward == "dense")
            .then(|| {
                grid.iter()
                    .find(|p| p.algo == "ppo" && p.reward == "dense" && p.seed == r.seed)
                    .and_then(|p| data.get(&p.name))
                    .map(Run::final_return)
            })
            .flatten();
        records.push(record(out, "reach", r, d, ppo_final));
    }
    let json = write_records(out, command, commit, records)?;
    Ok(Report { results, figure, json, missing })
}

/// The `precision` kind's table (dense FetchReach): how soon each variant's training reward
/// reaches PPO's final one (the kind's PPO row), and where it ends.
fn precision_table(w: &mut String, rows: &[&&RunSpec], data: &BTreeMap<String, Run>) {
    let ppo = rows.iter().find(|r| r.algo == "ppo").and_then(|r| data.get(&r.name));
    let level = ppo.map(Run::final_return);
    let ppo_at = ppo.zip(level).and_then(|(p, lv)| first_reach(&returns(p), lv));
    let _ = writeln!(
        w,
        "Dense reward. PPO's final mean training reward (last {WINDOW} iterations) is {}; \"reaches it at\" is the \
         first step where a variant's 3-iteration moving average does, and \"x PPO\" that step over PPO's own. The \
         dense target: at most 1/3 of PPO's steps, and a final training reward and evaluation return at least PPO's.\n",
        level.map_or("-".into(), |l| format!("{l:.3}"))
    );
    let _ = writeln!(
        w,
        "| variant | final mean reward (training) | reaches PPO's final at | x PPO | final eval return | final policy entropy | first eval >= 0.9 at | collapsed | non-finite | wall s |"
    );
    let _ = writeln!(w, "|---|---|---|---|---|---|---|---|---|---|");
    for r in rows {
        let label = &r.ablation.as_ref().map_or(String::new(), |a| a.1.clone());
        let Some(d) = data.get(&r.name) else {
            let _ = writeln!(w, "| {label} | not finished | | | | | | | | |");
            continue;
        };
        let at = level.and_then(|lv| first_reach(&returns(d), lv));
        let ratio = at.zip(ppo_at).map_or("-".into(), |(a, p)| format!("{:.2}", a / p));
        let _ = writeln!(
            w,
            "| {label} | {} | {} | {ratio} | {} | {} | {} | {} | {} | {:.0} |",
            fig(d.final_return(), 3),
            if level.is_some() { steps(at) } else { "-".into() },
            fig(d.final_eval_return(), 3),
            fig(tail_mean(&d.entropy), 2),
            steps(d.first_eval_0_9()),
            if d.collapsed() { "**yes**" } else { "no" },
            if d.non_finite { "**yes**" } else { "no" },
            d.wall_s
        );
    }
    let _ = writeln!(w);
}

/// Each knob's default against its alternatives, from the ablation rows.
fn defaults_section(w: &mut String, abl: &[&RunSpec], data: &BTreeMap<String, Run>) {
    let _ = writeln!(w, "### The defaults, against the evidence\n");
    let _ = writeln!(
        w,
        "For each knob: the crate's default, and the alternatives that did better on this evidence, i.e. \
         reached 0.9 sooner without collapsing and without ending lower. A default is kept when every alternative \
         finished and none did better (\"{NOT_ENOUGH}\" until they have); with one seed, a faster alternative by \
         less than 2 iterations (4,096 steps) is not counted.\n"
    );
    let _ = writeln!(w, "| knob | default | default's result | alternatives that did better | decision |");
    let _ = writeln!(w, "|---|---|---|---|---|");
    let summary = |d: &Run| {
        format!(
            "0.9 at {}, final {}{}",
            steps(d.first_eval_0_9()),
            fig(d.final_eval(), 2),
            if d.collapsed() { ", collapsed" } else { "" }
        )
    };
    for kind in ABLATION_KINDS {
        if kind == "controls" || kind == "precision" {
            continue;
        }
        // every planned variant of the kind, finished or not
        let rows: Vec<(&str, Option<&Run>)> = abl
            .iter()
            .filter_map(|r| {
                let a = r.ablation.as_ref()?;
                (a.0 == kind).then(|| (a.1.as_str(), data.get(&r.name)))
            })
            .collect();
        let Some(&(dlabel, d)) = rows.iter().find(|(l, _)| l.ends_with("(default)")) else { continue };
        let alternatives: Vec<(&str, Option<&Run>)> =
            rows.iter().copied().filter(|(l, _)| !l.ends_with("(default)")).collect();
        let outcomes: Vec<Option<Outcome>> = alternatives.iter().map(|(_, a)| a.map(outcome)).collect();
        let decision = knob_decision(d.map(outcome).as_ref(), &outcomes);
        let finished = outcomes.iter().flatten().count();
        let (better, decision) = match &decision {
            Decision::Kept => ("none".to_string(), "kept".to_string()),
            Decision::Candidate(ix) => (
                ix.iter()
                    .filter_map(|&i| alternatives[i].1.map(|a| format!("{} ({})", alternatives[i].0, summary(a))))
                    .collect::<Vec<_>>()
                    .join("; "),
                "candidate to change: confirm on more seeds".to_string(),
            ),
            Decision::NotEnoughRuns => (
                if finished == 0 { "-".to_string() } else { format!("none of the {finished} finished") },
                format!(
                    "{NOT_ENOUGH}: {} of {} alternatives finished{}",
                    finished,
                    alternatives.len(),
                    if d.is_none() { ", the default not" } else { "" }
                ),
            ),
        };
        let _ = writeln!(
            w,
            "| {kind} | {} | {} | {better} | {decision} |",
            dlabel.trim_end_matches(" (default)"),
            d.map_or_else(|| "not finished".to_string(), summary),
        );
    }
    let _ = writeln!(w);
    // what the table means for the defaults: only with every HIPPO variant of the table finished
    let planned: Vec<(&str, Option<&Run>)> = abl
        .iter()
        .filter(|r| r.algo == "hippo" && r.ablation.as_ref().is_some_and(|a| a.0 != "controls" && a.0 != "precision"))
        .map(|r| (r.ablation.as_ref().map_or("", |a| a.1.as_str()), data.get(&r.name)))
        .collect();
    let hippo_rows: Vec<(&str, &Run)> = planned.iter().filter_map(|(l, d)| d.map(|d| (*l, d))).collect();
    let default = hippo_rows.iter().find(|(l, _)| l.ends_with("(default)")).map(|p| p.1);
    let bad: Vec<&str> = hippo_rows.iter().filter(|(_, d)| d.collapsed() || d.non_finite).map(|p| p.0).collect();
    let steps_all = abl.first().map_or(0, |r| r.steps);
    let Some(default) = default.filter(|_| complete(hippo_rows.len(), planned.len())) else {
        if !planned.is_empty() {
            let _ = writeln!(
                w,
                "On the defaults' stability: {NOT_ENOUGH} ({} of {} HIPPO variants finished{}).\n",
                hippo_rows.len(),
                planned.len(),
                if bad.is_empty() { String::new() } else { format!("; collapsed or non-finite: {}", bad.join(", ")) }
            );
        }
        return;
    };
    let firsts: Vec<Option<f64>> = hippo_rows.iter().map(|(_, d)| d.first_eval_0_9()).collect();
    let (kl_max, kl_label) =
        hippo_rows.iter().map(|(l, d)| (d.max_kl, *l)).fold((0.0, ""), |acc, x| if x.0 > acc.0 { x } else { acc });
    if bad.is_empty() {
        let sooner: Vec<&str> = hippo_rows
            .iter()
            .filter(|(l, d)| {
                !l.ends_with("(default)")
                    && match (d.first_eval_0_9(), default.first_eval_0_9()) {
                        (Some(x), Some(y)) => x < y,
                        (Some(_), None) => true,
                        _ => false,
                    }
            })
            .map(|p| p.0)
            .collect();
        let sooner =
            if sooner.is_empty() { "no variant sooner".to_string() } else { format!("sooner: {}", sooner.join(", ")) };
        let reached = firsts.iter().flatten().count();
        let between = match range(&firsts) {
            Some((lo, hi)) if reached == firsts.len() => format!("They reached 0.9 between {lo:.0} and {hi:.0} steps"),
            Some((lo, hi)) => {
                format!("{reached} of {} reached 0.9, between {lo:.0} and {hi:.0} steps", firsts.len())
            }
            None => format!("{reached} of {} reached 0.9 ({NOT_ENOUGH} for a range)", firsts.len()),
        };
        let _ = writeln!(
            w,
            "No HIPPO variant collapsed or went non-finite within {steps_all} steps. {between}; the default at {}, \
             {sooner}. On stability this evidence does \
             not separate the knobs on sparse FetchReach, so the stability guards stay as chosen on the longer \
             runs of [experiments.md](experiments.md): there the paper-faithful setting collapsed on PointReach \
             after about 356k steps, and the relabel guard (on by default) or `Terminal` segment ends prevented it. \
             The defaults' largest per-iteration approximate KL was {:.3}, against up to {kl_max:.3} ({kl_label}).\n",
            steps(default.first_eval_0_9()),
            default.max_kl
        );
    } else {
        let _ = writeln!(
            w,
            "Variants that collapsed or went non-finite within {steps_all} steps: {}. The defaults did neither \
             ({}, largest approximate KL {:.3}).\n",
            bad.join(", "),
            if default.collapsed() { "collapsed" } else { "no collapse" },
            default.max_kl
        );
    }
}

/// What the defaults table compares of a run.
fn outcome(d: &Run) -> Outcome {
    Outcome {
        first_0_9: d.first_eval_0_9(),
        final_eval: d.final_eval(),
        collapsed: d.collapsed(),
        non_finite: d.non_finite,
    }
}

type Curve<'a> = (&'a str, Vec<&'a Run>, plotters::style::RGBColor);

fn draw(path: &Path, curves: &[Curve<'_>], episodes: &str) -> std::result::Result<(), Box<dyn std::error::Error>> {
    use plotters::prelude::*;
    let root = SVGBackend::new(path, (900, 900)).into_drawing_area();
    root.fill(&WHITE)?;
    let (top, bottom) = root.split_vertically(450);
    let max_x = curves.iter().flat_map(|c| c.1.iter()).filter_map(|r| r.timesteps.last().copied()).fold(1.0, f64::max);
    let bands_r: Vec<Vec<(f64, f64, f64, f64)>> = curves.iter().map(|c| band(&c.1, returns)).collect();
    let bands_e: Vec<Vec<(f64, f64, f64, f64)>> = curves.iter().map(|c| band(&c.1, evals)).collect();
    let eval_title = format!("FetchReach: deterministic evaluation success ({episodes} episodes)");
    let min_y = bands_r.iter().flatten().map(|p| p.2).fold(0.0, f64::min).floor();
    for (area, bands, y0, y1, ylabel, title) in [
        (&top, &bands_r, min_y, 0.5, "mean episode reward", "FetchReach: mean episode reward of the training episodes"),
        (&bottom, &bands_e, 0.0, 1.02, "success rate", &eval_title),
    ] {
        let mut chart = ChartBuilder::on(area)
            .caption(title, ("sans-serif", 18))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..max_x, y0..y1)?;
        chart.configure_mesh().x_desc("env steps").y_desc(ylabel).x_label_formatter(&|x| format!("{x:.0}")).draw()?;
        for (c, b) in curves.iter().zip(bands.iter()) {
            if b.is_empty() {
                continue;
            }
            let color = c.2;
            let mut poly: Vec<(f64, f64)> = b.iter().map(|p| (p.0, p.3)).collect();
            poly.extend(b.iter().rev().map(|p| (p.0, p.2)));
            chart.draw_series(std::iter::once(Polygon::new(poly, color.mix(0.18).filled())))?;
            chart
                .draw_series(LineSeries::new(b.iter().map(|p| (p.0, p.1)), color.stroke_width(2)))?
                .label(format!("{} (mean, min-max of {} seeds)", c.0, c.1.len()))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::MiddleRight)
            .border_style(BLACK)
            .background_style(WHITE.mix(0.8))
            .draw()?;
    }
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run_with_evals(evals: &[f64]) -> Run {
        Run {
            eval: evals.iter().enumerate().map(|(i, &e)| ((i + 1) as f64 * 2048.0, e)).collect(),
            ..Default::default()
        }
    }

    #[test]
    fn a_run_without_evaluations_has_no_final_figures_rather_than_zeros() {
        let none = run_with_evals(&[]);
        assert!(none.final_eval().is_nan() && none.final_eval_return().is_nan() && none.final_return().is_nan());
        assert!(tail_mean(&[f64::NAN, f64::INFINITY]).is_nan());
        // a single evaluation is its own final figure; more average the last WINDOW
        assert_eq!(run_with_evals(&[0.4]).final_eval(), 0.4);
        let many = run_with_evals(&[0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0]);
        assert_eq!(many.final_eval(), 1.0);
        assert_eq!(tail_mean(&[5.0, 1.0, f64::NAN, 3.0]), 3.0);
    }

    #[test]
    fn a_collapse_is_a_window_below_0_8_after_reaching_0_9() {
        let dip = run_with_evals(&[0.2, 0.9, 1.0, 0.7, 1.0, 1.0, 1.0, 1.0]);
        assert_eq!(dip.first_eval_0_9(), Some(4096.0));
        assert!(!dip.collapsed(), "one low evaluation is noise");
        assert_eq!(dip.lows_after_0_9().unwrap().0, 0.7);
        let fall = run_with_evals(&[0.9, 1.0, 0.6, 0.6, 0.7, 0.6, 0.7, 1.0]);
        assert!(fall.collapsed());
        let never = run_with_evals(&[0.1, 0.5, 0.8]);
        assert!(!never.collapsed() && never.first_eval_0_9().is_none());
        assert!((never.final_eval() - (0.1 + 0.5 + 0.8) / 3.0).abs() < 1e-12);
    }

    #[test]
    fn first_reach_uses_a_three_point_moving_average() {
        let c = [(1.0, -10.0), (2.0, -2.0), (3.0, -9.0), (4.0, -3.0), (5.0, -2.0), (6.0, -2.0)];
        // a single spike to -2 does not count: the average first reaches -3 at x = 6
        assert_eq!(first_reach(&c, -3.0), Some(6.0));
        assert_eq!(first_reach(&c, 0.0), None);
    }

    #[test]
    fn bands_are_the_mean_min_and_max_over_runs() {
        let a = Run { timesteps: vec![1.0, 2.0, 3.0], mean_return: vec![-3.0, -2.0, -1.0], ..Default::default() };
        let b = Run { timesteps: vec![1.0, 2.0], mean_return: vec![-5.0, -4.0], ..Default::default() };
        let band = band(&[&a, &b], returns);
        assert_eq!(band, vec![(1.0, -4.0, -5.0, -3.0), (2.0, -3.0, -4.0, -2.0)]);
    }

    #[test]
    fn metrics_are_read_by_column_name() {
        let dir = std::env::temp_dir().join(format!("xtask-report-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("metrics.csv");
        let header = "iteration,timesteps,mean_return,success_rate,eval_success_rate,policy_loss,value_loss,entropy,approx_kl,clip_fraction,skipped_updates,dropped_log_ratio,dual_clipped,log_ratio_clamped,wall_s,eval_mean_return";
        let rows = [
            "1,2048,-40,0.1,0.5,0.1,0.2,1.0,0.01,0.1,0,3,1,0,1.5,-12",
            "2,4096,-30,0.2,,NaN,0.2,1.0,0.02,0.3,2,4,0,0,3.0,",
        ];
        std::fs::write(&p, format!("{header}\n{}\n{}\n", rows[0], rows[1])).unwrap();
        let r = Run::read(&p).unwrap();
        assert_eq!(r.timesteps, vec![2048.0, 4096.0]);
        assert_eq!(r.eval, vec![(2048.0, 0.5)]);
        assert_eq!((r.eval_return.clone(), r.entropy.clone()), (vec![(2048.0, -12.0)], vec![1.0, 1.0]));
        assert!(r.non_finite, "a NaN policy loss is non-finite");
        assert_eq!((r.skipped_updates, r.dropped_log_ratio, r.dual_clipped), (2, 7, 1));
        assert_eq!((r.max_kl, r.max_clip_fraction, r.wall_s), (0.02, 0.3, 3.0));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_run_shared_by_the_grid_and_its_ablations_is_one_record() {
        let rec = |ablation: Option<&str>| serde_json::json!({"grid": "reach", "name": "hippo-sparse-s1", "env": "FetchReach", "ablation": ablation});
        // as version 1 wrote them: once for the grid, once per ablation variant that shares it
        let v1 = vec![rec(None), rec(Some("h: h = 10 (default)")), rec(Some("n: n = 0 (default)"))];
        let other =
            serde_json::json!({"grid": "reach", "name": "ppo-sparse-s1", "env": "FetchReach", "ablation": null});
        let folded = fold_records([v1, vec![other]].concat());
        assert_eq!(folded.len(), 2);
        assert_eq!(folded[0]["grids"], serde_json::json!(["reach"]));
        assert_eq!(folded[0]["ablations"], serde_json::json!(["h: h = 10 (default)", "n: n = 0 (default)"]));
        assert_eq!(
            (&folded[0]["grid"], &folded[0]["ablation"]),
            (&serde_json::json!("reach"), &serde_json::json!("h: h = 10 (default)"))
        );
        assert_eq!(folded[1]["ablations"], serde_json::json!([]));
        // merging a version 1 file folds it too
        let dir = std::env::temp_dir().join(format!("hippo-xtask-fold-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let docs = dir.join("docs.json");
        let old = serde_json::json!({"version": 1, "generated_by": {}, "records": [rec(None), rec(Some("h: h = 10 (default)"))]});
        std::fs::write(&docs, old.to_string()).unwrap();
        let b = write_records(
            &dir,
            "cmd",
            "c",
            vec![serde_json::json!({"grid": "bit-flip", "name": "bits16-ppo-s1", "env": "BitFlip16"})],
        )
        .unwrap();
        merge_records(&b, &docs, "bit-flip").unwrap();
        let doc: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&docs).unwrap()).unwrap();
        assert_eq!(doc["version"], RESULTS_VERSION);
        let names: Vec<&str> = doc["records"].as_array().unwrap().iter().map(|r| r["name"].as_str().unwrap()).collect();
        assert_eq!(names, ["hippo-sparse-s1", "bits16-ppo-s1"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn settings_are_read_from_the_runs_records() {
        let rec = |s: serde_json::Value| Recorded { config: None, summary: s };
        let a = rec(
            serde_json::json!({"config": {"eval_episodes": 50, "eval_every": 8}, "metadata": {"hidden": "256,256"}}),
        );
        let b = rec(serde_json::json!({"config": {"eval_episodes": 50, "eval_every": 1}}));
        assert_eq!(eval_schedule(&[&a]), "on 50 fresh episodes every 8 iterations");
        assert_eq!(eval_schedule(&[&a, &b]), "on 50 fresh episodes varies (every 8 iterations, after every iteration)");
        assert_eq!(eval_schedule(&[]), "(not enough runs to tell how often)");
        assert_eq!(networks(&[&a]), "256 x 256");
        assert!(networks(&[&a, &b]).starts_with("varies (256 x 256, 64 x 64) (1 of 2 runs do not record"));
        assert_eq!(agreed(["x".to_string(), "x".to_string()]), "x");
    }

    #[test]
    fn merging_records_replaces_one_grid_and_keeps_the_others() {
        let dir = std::env::temp_dir().join(format!("hippo-xtask-merge-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let docs = dir.join("docs.json");
        let rec = |grid: &str, name: &str| serde_json::json!({"grid": grid, "name": name});
        let a = write_records(&dir, "cmd reach", "c1", vec![rec("reach", "ppo-dense-s1")]).unwrap();
        merge_records(&a, &docs, "reach").unwrap();
        let b = write_records(&dir, "cmd manip", "c2", vec![rec("manipulation", "push-hippo-sparse-s1")]).unwrap();
        merge_records(&b, &docs, "manipulation").unwrap();
        let c = write_records(&dir, "cmd manip 2", "c3", vec![rec("manipulation", "push-ppo-sparse-s1")]).unwrap();
        merge_records(&c, &docs, "manipulation").unwrap();
        let doc: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&docs).unwrap()).unwrap();
        let names: Vec<&str> = doc["records"].as_array().unwrap().iter().map(|r| r["name"].as_str().unwrap()).collect();
        assert_eq!(names, ["ppo-dense-s1", "push-ppo-sparse-s1"]);
        assert_eq!(doc["generated_by"]["manipulation"]["command"], "cmd manip 2");
        assert_eq!(doc["generated_by"]["reach"]["commit"], "c1");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
