//! Observers: what happens to each iteration's stats (progress bar, CSV, JSON summary). They are
//! handed to [`crate::trainer::Trainer::run`]; the training loop knows nothing about files.

use crate::error::TrainError;
use crate::stats::IterationStats;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};

/// Receives every iteration's stats.
pub trait Observer {
    /// Called after each iteration.
    fn observe(&mut self, stats: &IterationStats) -> Result<(), TrainError>;
    /// Called once when the run ends, with the last iteration's stats.
    fn finish(&mut self, last: Option<&IterationStats>) -> Result<(), TrainError> {
        let _ = last;
        Ok(())
    }
}

impl Observer for () {
    fn observe(&mut self, _: &IterationStats) -> Result<(), TrainError> {
        Ok(())
    }
}

impl Observer for Vec<Box<dyn Observer>> {
    fn observe(&mut self, stats: &IterationStats) -> Result<(), TrainError> {
        self.iter_mut().try_for_each(|o| o.observe(stats))
    }
    fn finish(&mut self, last: Option<&IterationStats>) -> Result<(), TrainError> {
        self.iter_mut().try_for_each(|o| o.finish(last))
    }
}

/// An observer from a closure.
pub struct FnObserver<F: FnMut(&IterationStats)>(pub F);

impl<F: FnMut(&IterationStats)> Observer for FnObserver<F> {
    fn observe(&mut self, stats: &IterationStats) -> Result<(), TrainError> {
        (self.0)(stats);
        Ok(())
    }
}

fn io_err(path: &Path, source: std::io::Error) -> TrainError {
    TrainError::Io { path: path.display().to_string(), source }
}

/// The CSV columns, in order.
pub const CSV_COLUMNS: &[&str] = &[
    "iteration",
    "timesteps",
    "episodes",
    "mean_return",
    "success_rate",
    "eval_success_rate",
    "eval_mean_return",
    "policy_loss",
    "value_loss",
    "entropy",
    "approx_kl",
    "clip_fraction",
    "explained_variance",
    "samples_original",
    "samples_vicarious",
    "mean_vicarious_weight",
    "log_std_push_original",
    "log_std_push_vicarious",
    "epochs",
    "learning_rate",
    "ent_coef",
    "dropped_non_finite",
    "dropped_log_ratio",
    "dropped_achieved",
    "skipped_succeeded",
    "spared_log_ratio",
    "log_ratio_clamped",
    "dual_clipped",
    "log_std_clamped",
    "skipped_updates",
    "kl_early_stop",
    "env_resets",
    "wall_s",
    "iteration_s",
    "collect_s",
    "learn_s",
    "eval_s",
    "env_steps_per_s",
    "rss_mib",
];

fn opt(v: Option<f64>) -> String {
    v.map(|x| x.to_string()).unwrap_or_default()
}

/// One CSV row of `s`, in [`CSV_COLUMNS`] order.
pub fn csv_row(s: &IterationStats) -> String {
    let g = &s.guards;
    [
        s.iteration.to_string(),
        s.timesteps.to_string(),
        s.episodes.to_string(),
        s.mean_return.to_string(),
        s.success_rate.to_string(),
        opt(s.eval_success_rate),
        opt(s.eval_mean_return),
        s.policy_loss.to_string(),
        s.value_loss.to_string(),
        s.entropy.to_string(),
        s.approx_kl.to_string(),
        s.clip_fraction.to_string(),
        s.explained_variance.to_string(),
        s.samples_original.to_string(),
        s.samples_vicarious.to_string(),
        s.mean_vicarious_weight.to_string(),
        s.log_std_push_original.to_string(),
        s.log_std_push_vicarious.to_string(),
        s.epochs.to_string(),
        s.learning_rate.to_string(),
        s.ent_coef.to_string(),
        g.dropped_non_finite.to_string(),
        g.dropped_log_ratio.to_string(),
        g.dropped_achieved.to_string(),
        g.skipped_succeeded.to_string(),
        g.spared_log_ratio.to_string(),
        g.log_ratio_clamped.to_string(),
        g.dual_clipped.to_string(),
        g.log_std_clamped.to_string(),
        g.skipped_updates.to_string(),
        g.kl_early_stop.to_string(),
        g.env_resets.to_string(),
        format!("{:.3}", s.wall_s),
        format!("{:.3}", s.iteration_s),
        format!("{:.3}", s.collect_s),
        format!("{:.3}", s.learn_s),
        format!("{:.3}", s.eval_s),
        format!("{:.1}", s.env_steps_per_s),
        s.rss_mib.map(|m| format!("{m:.1}")).unwrap_or_default(),
    ]
    .join(",")
}

/// The CSV columns that depend on the machine and the moment rather than on the run's
/// arithmetic: everything else in `metrics.csv` is bit-identical between two runs of the same seed
/// and config, interrupted and resumed or not.
pub const CSV_WALL_CLOCK_COLUMNS: &[&str] =
    &["wall_s", "iteration_s", "collect_s", "learn_s", "eval_s", "env_steps_per_s", "rss_mib"];

/// Parses a row written by [`csv_row`] back into stats. Every field reads back exactly except the
/// wall-clock ones (rounded as written) and `env_faults` (not in the CSV).
pub fn parse_csv_row(line: &str) -> Result<IterationStats, String> {
    parse_csv_row_with(CSV_COLUMNS, line)
}

/// Like [`parse_csv_row`] for a row under `header`, a subset of [`CSV_COLUMNS`] in any order (the
/// metrics of an older version of the crate, say): a column the header lacks reads as 0, or NaN
/// for the `log_std_push_*` and `ent_coef` columns.
pub fn parse_csv_row_with(header: &[&str], line: &str) -> Result<IterationStats, String> {
    let cells: Vec<&str> = line.trim_end_matches(['\r', '\n']).split(',').collect();
    if cells.len() != header.len() {
        return Err(format!("{} cells where the header has {}", cells.len(), header.len()));
    }
    let mut s = IterationStats {
        log_std_push_original: f64::NAN,
        log_std_push_vicarious: f64::NAN,
        ent_coef: f64::NAN,
        ..Default::default()
    };
    for (&name, &cell) in header.iter().zip(&cells) {
        let bad = |e: &dyn std::fmt::Display| format!("column `{name}`: `{cell}`: {e}");
        let f = || cell.parse::<f64>().map_err(|e| bad(&e));
        let u = || cell.parse::<usize>().map_err(|e| bad(&e));
        let of = || if cell.is_empty() { Ok(None) } else { f().map(Some) };
        let g = &mut s.guards;
        match name {
            "iteration" => s.iteration = u()?,
            "timesteps" => s.timesteps = cell.parse().map_err(|e| bad(&e))?,
            "episodes" => s.episodes = cell.parse().map_err(|e| bad(&e))?,
            "mean_return" => s.mean_return = f()?,
            "success_rate" => s.success_rate = f()?,
            "eval_success_rate" => s.eval_success_rate = of()?,
            "eval_mean_return" => s.eval_mean_return = of()?,
            "policy_loss" => s.policy_loss = f()?,
            "value_loss" => s.value_loss = f()?,
            "entropy" => s.entropy = f()?,
            "approx_kl" => s.approx_kl = f()?,
            "clip_fraction" => s.clip_fraction = f()?,
            "explained_variance" => s.explained_variance = f()?,
            "samples_original" => s.samples_original = u()?,
            "samples_vicarious" => s.samples_vicarious = u()?,
            "mean_vicarious_weight" => s.mean_vicarious_weight = f()?,
            "log_std_push_original" => s.log_std_push_original = f()?,
            "log_std_push_vicarious" => s.log_std_push_vicarious = f()?,
            "epochs" => s.epochs = u()?,
            "learning_rate" => s.learning_rate = f()?,
            "ent_coef" => s.ent_coef = f()?,
            "dropped_non_finite" => g.dropped_non_finite = u()?,
            "dropped_log_ratio" => g.dropped_log_ratio = u()?,
            "dropped_achieved" => g.dropped_achieved = u()?,
            "skipped_succeeded" => g.skipped_succeeded = u()?,
            "spared_log_ratio" => g.spared_log_ratio = u()?,
            "log_ratio_clamped" => g.log_ratio_clamped = u()?,
            "dual_clipped" => g.dual_clipped = u()?,
            "log_std_clamped" => g.log_std_clamped = u()?,
            "skipped_updates" => g.skipped_updates = u()?,
            "kl_early_stop" => g.kl_early_stop = u()?,
            "env_resets" => g.env_resets = u()?,
            "wall_s" => s.wall_s = f()?,
            "iteration_s" => s.iteration_s = f()?,
            "collect_s" => s.collect_s = f()?,
            "learn_s" => s.learn_s = f()?,
            "eval_s" => s.eval_s = f()?,
            "env_steps_per_s" => s.env_steps_per_s = f()?,
            "rss_mib" => s.rss_mib = of()?,
            other => return Err(format!("unknown column `{other}`")),
        }
    }
    Ok(s)
}

/// Writes one row per iteration to a CSV file (flushed every row, so a crash loses nothing).
pub struct CsvObserver {
    path: PathBuf,
    file: std::io::BufWriter<std::fs::File>,
}

impl CsvObserver {
    /// Continues the metrics of a run resumed from a checkpoint taken after `iteration`: keeps the
    /// header and the rows of iterations `1..=iteration`, drops the rows written after the
    /// checkpoint (they will be computed again), and appends from there. Returns the kept rows,
    /// parsed (see [`parse_csv_row`]), for the other observers to catch up on.
    ///
    /// A file written by an older version of the crate (a header of fewer known columns) is
    /// rewritten with today's header, the columns it lacks filled as [`parse_csv_row_with`] reads
    /// them. Errors if the file is missing rows, has a header with a column this version does not
    /// know, or a row does not parse.
    pub fn resume(path: impl AsRef<Path>, iteration: usize) -> Result<(Self, Vec<IterationStats>), TrainError> {
        let path = path.as_ref().to_path_buf();
        let bad = |msg: String| {
            io_err(
                &path,
                std::io::Error::new(
                    std::io::ErrorKind::InvalidData,
                    format!("{msg}; it must be the metrics of the run the checkpoint came from"),
                ),
            )
        };
        let text = std::fs::read_to_string(&path).map_err(|e| io_err(&path, e))?;
        let mut lines = text.lines();
        let header = CSV_COLUMNS.join(",");
        let old: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
        let known = old.iter().all(|c| CSV_COLUMNS.contains(c)) && old.contains(&"iteration");
        let mut unique = old.clone();
        unique.sort_unstable();
        unique.dedup();
        if !known || unique.len() != old.len() {
            return Err(bad("its header is not hippo-rl's metrics header".into()));
        }
        let same = old.as_slice() == CSV_COLUMNS;
        let mut kept = Vec::with_capacity(iteration);
        let mut out = header.clone() + "\n";
        for (k, line) in lines.take(iteration).enumerate() {
            let s = parse_csv_row_with(&old, line).map_err(|e| bad(format!("row {}: {e}", k + 1)))?;
            if s.iteration != k + 1 {
                return Err(bad(format!("row {} is iteration {}", k + 1, s.iteration)));
            }
            if same {
                out.push_str(line);
            } else {
                out.push_str(&csv_row(&s));
            }
            out.push('\n');
            kept.push(s);
        }
        if kept.len() < iteration {
            return Err(bad(format!("it has {} rows but the checkpoint is at iteration {iteration}", kept.len())));
        }
        crate::checkpoint::write_atomic(&path, out.as_bytes())?;
        let f = std::fs::OpenOptions::new().append(true).open(&path).map_err(|e| io_err(&path, e))?;
        Ok((CsvObserver { path, file: std::io::BufWriter::new(f) }, kept))
    }

    /// Creates (truncates) `path` and writes the header.
    pub fn create(path: impl AsRef<Path>) -> Result<Self, TrainError> {
        let path = path.as_ref().to_path_buf();
        let f = std::fs::File::create(&path).map_err(|e| io_err(&path, e))?;
        let mut file = std::io::BufWriter::new(f);
        writeln!(file, "{}", CSV_COLUMNS.join(",")).map_err(|e| io_err(&path, e))?;
        Ok(CsvObserver { path, file })
    }
}

impl Observer for CsvObserver {
    fn observe(&mut self, s: &IterationStats) -> Result<(), TrainError> {
        writeln!(self.file, "{}", csv_row(s)).and_then(|_| self.file.flush()).map_err(|e| io_err(&self.path, e))
    }
}

/// The end-of-run summary written by [`SummaryObserver`].
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunSummary {
    /// `ppo` or `hippo`.
    pub algo: String,
    /// Env name.
    pub env: String,
    /// `sparse` or `dense`.
    pub reward: String,
    /// Seed.
    pub seed: u64,
    /// Env steps trained.
    pub timesteps: u64,
    /// Iterations run.
    pub iterations: usize,
    /// Wall seconds.
    pub wall_s: f64,
    /// Training env steps per second.
    pub env_steps_per_s: f64,
    /// Seconds spent collecting experience, summed over iterations.
    #[serde(default)]
    pub collect_s: f64,
    /// Seconds spent learning (relabelling, recomputation, GAE, update), summed over iterations.
    #[serde(default)]
    pub learn_s: f64,
    /// Seconds spent in deterministic evaluation, summed over iterations.
    #[serde(default)]
    pub eval_s: f64,
    /// Peak resident set size of the process at the end of the run, MiB (Linux).
    #[serde(default)]
    pub peak_rss_mib: Option<f64>,
    /// Training success rate of the last iteration.
    pub final_success_rate: f64,
    /// Deterministic-evaluation success rate of the last evaluation.
    pub eval_success_rate: Option<f64>,
    /// Mean return of the last iteration's episodes.
    pub final_mean_return: f64,
    /// Env steps at which evaluation success first reached 0.9 (`null` if never).
    pub steps_to_eval_success_0_9: Option<u64>,
    /// Lowest evaluation success after first reaching 0.9 (`null` if never reached): a collapse
    /// shows here.
    pub min_eval_success_after_0_9: Option<f64>,
    /// Whether any reported loss or rate was NaN or infinite.
    pub any_non_finite: bool,
    /// Guard counters summed over the run.
    pub guards: crate::stats::GuardCounts,
    /// The config of the run, as JSON.
    pub config: serde_json::Value,
    /// What the caller says about the run beyond its config, e.g. the network widths
    /// (`"hidden": "128,128"`): the examples put their checkpoint's user metadata here. Empty
    /// (and left out of the JSON) when nothing was said.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub metadata: std::collections::BTreeMap<String, String>,
}

/// Tracks the run and writes `summary.json` when it finishes.
pub struct SummaryObserver {
    path: PathBuf,
    /// The summary so far (fill in `algo`, `env`, `reward`, `seed`, `config` at creation).
    pub summary: RunSummary,
}

impl SummaryObserver {
    /// Writes to `path` on finish; `summary` carries the run's description.
    pub fn new(path: impl AsRef<Path>, summary: RunSummary) -> Self {
        SummaryObserver { path: path.as_ref().to_path_buf(), summary }
    }
}

impl Observer for SummaryObserver {
    fn observe(&mut self, s: &IterationStats) -> Result<(), TrainError> {
        let m = &mut self.summary;
        m.timesteps = s.timesteps;
        m.iterations = s.iteration;
        m.wall_s = s.wall_s;
        m.env_steps_per_s = s.env_steps_per_s;
        m.collect_s += s.collect_s;
        m.learn_s += s.learn_s;
        m.eval_s += s.eval_s;
        m.final_success_rate = s.success_rate;
        m.final_mean_return = s.mean_return;
        if let Some(e) = s.eval_success_rate {
            m.eval_success_rate = Some(e);
            if m.steps_to_eval_success_0_9.is_none() && e >= 0.9 {
                m.steps_to_eval_success_0_9 = Some(s.timesteps);
            }
            if m.steps_to_eval_success_0_9.is_some() {
                m.min_eval_success_after_0_9 = Some(m.min_eval_success_after_0_9.map_or(e, |x| x.min(e)));
            }
        }
        let finite = [s.policy_loss, s.value_loss, s.entropy, s.approx_kl].iter().all(|x| x.is_finite());
        m.any_non_finite |= !finite;
        let (a, g) = (&mut m.guards, &s.guards);
        a.dropped_non_finite += g.dropped_non_finite;
        a.dropped_log_ratio += g.dropped_log_ratio;
        a.dropped_achieved += g.dropped_achieved;
        a.skipped_succeeded += g.skipped_succeeded;
        a.spared_log_ratio += g.spared_log_ratio;
        a.log_ratio_clamped += g.log_ratio_clamped;
        a.dual_clipped += g.dual_clipped;
        a.log_std_clamped += g.log_std_clamped;
        a.skipped_updates += g.skipped_updates;
        a.kl_early_stop += g.kl_early_stop;
        a.env_resets += g.env_resets;
        Ok(())
    }

    fn finish(&mut self, _: Option<&IterationStats>) -> Result<(), TrainError> {
        self.summary.peak_rss_mib = crate::memory::peak_resident_mib();
        let text = serde_json::to_string_pretty(&self.summary).map_err(|e| io_err(&self.path, e.into()))?;
        std::fs::write(&self.path, text + "\n").map_err(|e| io_err(&self.path, e))
    }
}

/// A progress bar on stderr (only when stderr is a terminal; otherwise a line every `every`
/// iterations).
pub struct ProgressObserver {
    bar: Option<indicatif::ProgressBar>,
    total: u64,
    every: usize,
}

impl ProgressObserver {
    /// A bar over `total_timesteps`.
    pub fn new(total_timesteps: u64) -> Self {
        let bar = std::io::stderr().is_terminal().then(|| {
            let b = indicatif::ProgressBar::new(total_timesteps);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{elapsed_precise} [{bar:30}] {pos}/{len} steps ({per_sec}, eta {eta}) {msg}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
            b
        });
        ProgressObserver { bar, total: total_timesteps, every: 10 }
    }
}

impl Observer for ProgressObserver {
    fn observe(&mut self, s: &IterationStats) -> Result<(), TrainError> {
        let eval = s.eval_success_rate.map(|e| format!("{e:.2}")).unwrap_or_else(|| "-".into());
        let msg = format!("return {:.2} success {:.2} eval {eval}", s.mean_return, s.success_rate);
        match &self.bar {
            Some(b) => {
                b.set_position(s.timesteps.min(self.total));
                b.set_message(msg);
            }
            None if s.iteration.is_multiple_of(self.every) || s.iteration == 1 => {
                eprintln!("[{:>8}/{} steps, {:.0}s] {msg}", s.timesteps, self.total, s.wall_s);
            }
            None => {}
        }
        Ok(())
    }

    fn finish(&mut self, _: Option<&IterationStats>) -> Result<(), TrainError> {
        if let Some(b) = &self.bar {
            b.finish();
        }
        Ok(())
    }
}

/// Draws the learning curve (training and deterministic-evaluation success against env steps) as an
/// SVG file when the run finishes (feature `plot`; plotters' SVG backend, no system fonts needed).
#[cfg(feature = "plot")]
pub struct CurveObserver {
    path: PathBuf,
    title: String,
    stats: Vec<IterationStats>,
}

#[cfg(feature = "plot")]
impl CurveObserver {
    /// Writes to `path` on finish, with `title` above the plot.
    pub fn new(path: impl AsRef<Path>, title: impl Into<String>) -> Self {
        CurveObserver { path: path.as_ref().to_path_buf(), title: title.into(), stats: Vec::new() }
    }
}

#[cfg(feature = "plot")]
impl Observer for CurveObserver {
    fn observe(&mut self, stats: &IterationStats) -> Result<(), TrainError> {
        self.stats.push(stats.clone());
        Ok(())
    }

    fn finish(&mut self, _: Option<&IterationStats>) -> Result<(), TrainError> {
        write_learning_curve(&self.path, &self.title, &self.stats)
    }
}

/// Writes `path`: success rates of `stats` against env steps, as SVG (feature `plot`).
#[cfg(feature = "plot")]
pub fn write_learning_curve(path: &Path, title: &str, stats: &[IterationStats]) -> Result<(), TrainError> {
    use plotters::prelude::*;
    let draw = || -> Result<(), Box<dyn std::error::Error>> {
        let max_x = stats.last().map_or(1, |s| s.timesteps).max(1) as f64;
        let root = SVGBackend::new(path, (800, 480)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 20))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..max_x, 0.0..1.02)?;
        chart
            .configure_mesh()
            .x_desc("env steps")
            .y_desc("success rate")
            .x_label_formatter(&|x| format!("{x:.0}"))
            .draw()?;
        let train: Vec<(f64, f64)> =
            stats.iter().filter(|s| s.success_rate.is_finite()).map(|s| (s.timesteps as f64, s.success_rate)).collect();
        let eval: Vec<(f64, f64)> =
            stats.iter().filter_map(|s| s.eval_success_rate.map(|e| (s.timesteps as f64, e))).collect();
        let key =
            |c: RGBColor| move |(x, y): (i32, i32)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2));
        chart.draw_series(LineSeries::new(train, BLUE.stroke_width(2)))?.label("training success").legend(key(BLUE));
        chart
            .draw_series(LineSeries::new(eval, RED.stroke_width(2)))?
            .label("deterministic eval success")
            .legend(key(RED));
        chart.configure_series_labels().position(SeriesLabelPosition::LowerRight).border_style(BLACK).draw()?;
        root.present()?;
        Ok(())
    };
    draw().map_err(|e| io_err(path, std::io::Error::other(e.to_string())))
}
