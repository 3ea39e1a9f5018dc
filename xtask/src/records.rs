//! What a run folder records of itself (`config.json`, `summary.json`, the checkpoint's
//! metadata), the settings the reports read from there, and `results.json`. Imports
//! [`crate::grid`], [`crate::metrics`] and [`crate::verdict`].

use crate::grid::{LEGACY_HIDDEN, PARAMETER_STD, RunSpec};
use crate::metrics::{Run, first_reach, returns, tail_mean};
use crate::verdict::NOT_ENOUGH;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

type Result<T> = std::result::Result<T, String>;

/// The hidden widths a run folder was started with: from its `summary.json` when finished, else
/// from its checkpoint's metadata; `None` when the folder says nothing (not started, or stopped
/// before its first checkpoint).
pub fn run_hidden(dir: &Path) -> Option<String> {
    run_metadata(dir, "hidden", LEGACY_HIDDEN)
}

/// The policy's log-std a run folder was started with, as [`run_hidden`]: `state-dependent`, or
/// `parameter` (the examples' default, which they do not record).
pub fn run_std(dir: &Path) -> Option<String> {
    run_metadata(dir, "std", PARAMETER_STD)
}

/// The precision a run folder was started with, as [`run_hidden`] (`f64` for runs and checkpoints
/// from before the examples recorded it).
pub fn run_precision(dir: &Path) -> Option<String> {
    let ck = dir.join("checkpoint.safetensors");
    run_metadata(dir, "precision", "f64").or_else(|| ck.is_file().then(|| "f64".to_string()))
}

/// One of the examples' metadata entries of a run folder: `summary.json`'s when finished (`legacy`
/// when it has none), else the checkpoint's `user.KEY`.
fn run_metadata(dir: &Path, key: &str, legacy: &str) -> Option<String> {
    if let Ok(text) = std::fs::read_to_string(dir.join("summary.json")) {
        let v: serde_json::Value = serde_json::from_str(&text).ok()?;
        return Some(v["metadata"][key].as_str().unwrap_or(legacy).to_string());
    }
    checkpoint_metadata(&dir.join("checkpoint.safetensors"), &format!("user.{key}"))
}

/// One entry of a safetensors file's `__metadata__` (an 8-byte little-endian header length, then
/// the JSON header), read without loading the tensors.
fn checkpoint_metadata(path: &Path, key: &str) -> Option<String> {
    use std::io::Read;
    let mut f = std::fs::File::open(path).ok()?;
    let mut len = [0u8; 8];
    f.read_exact(&mut len).ok()?;
    let len = usize::try_from(u64::from_le_bytes(len)).ok().filter(|&n| n <= 100 << 20)?;
    let mut header = vec![0u8; len];
    f.read_exact(&mut header).ok()?;
    let v: serde_json::Value = serde_json::from_slice(&header).ok()?;
    v["__metadata__"][key].as_str().map(str::to_string)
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
        "eval_reached_rate": num(d.final_eval_reached()),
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
/// Figures a run does not have (no evaluations) are null, never 0. `eval_reached_rate` (added
/// within version 2) is the mean of the last evaluations' share of episodes that reached the goal
/// at some step (HTRPO's measure), null for runs that did not record it.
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

#[cfg(test)]
mod tests {
    use super::*;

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
    fn a_record_carries_the_evaluations_of_both_measures() {
        let dir = std::env::temp_dir().join(format!("hippo-xtask-record-{}", std::process::id()));
        let run = dir.join("runs/pick-and-place-hippo-sparse-s1");
        std::fs::create_dir_all(&run).unwrap();
        let header = "iteration,timesteps,mean_return,success_rate,eval_success_rate,policy_loss,value_loss,entropy,approx_kl,clip_fraction,skipped_updates,dropped_log_ratio,dual_clipped,log_ratio_clamped,wall_s,eval_mean_return";
        let rows = [
            "1,4096,-40,0.1,0.25,0.1,0.2,1.0,0.01,0.1,0,0,0,0,10,-30",
            "2,8192,-30,0.2,0.5,0.1,0.2,0.9,0.01,0.1,0,0,0,0,20,-20",
        ];
        let metrics = run.join("metrics.csv");
        std::fs::write(&metrics, format!("{header}\n{}\n{}\n", rows[0], rows[1])).unwrap();
        let spec = RunSpec {
            name: "pick-and-place-hippo-sparse-s1".into(),
            task: "pick-and-place",
            extra: Vec::new(),
            algo: "hippo",
            reward: "sparse",
            seed: 1,
            steps: 8192,
            ablation: None,
            config: "{}".into(),
        };
        let rec = record(&dir, "manipulation", &spec, &Run::read(&metrics).unwrap(), None);
        assert_eq!(
            (&rec["eval_success_rate"], &rec["last_eval_success_rate"]),
            (&serde_json::json!(0.375), &serde_json::json!(0.5))
        );
        assert_eq!(rec["eval_reached_rate"], serde_json::Value::Null, "a run that did not record it");
        let with = format!("{header},eval_reached_rate");
        std::fs::write(&metrics, format!("{with}\n{},0.5\n{},1.0\n", rows[0], rows[1])).unwrap();
        let rec = record(&dir, "manipulation", &spec, &Run::read(&metrics).unwrap(), None);
        assert_eq!(rec["eval_reached_rate"], serde_json::json!(0.75));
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
