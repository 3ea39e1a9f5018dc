//! Observers: what happens to each iteration's stats (progress bar, CSV, JSON summary). They are
//! handed to [`crate::trainer::Trainer::run_to_end`] (or [`crate::trainer::Trainer::run`]); the
//! training loop knows nothing about files.

use crate::error::TrainError;
use crate::stats::IterationStats;
use std::io::{IsTerminal, Write};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

/// Receives every iteration's stats.
pub trait Observer {
    /// Called after each iteration.
    fn observe(&mut self, stats: &IterationStats) -> Result<(), TrainError>;
    /// Called after each iteration by [`crate::trainer::Trainer::run_to_end`], in place of
    /// [`Observer::observe`]: `ControlFlow::Break` asks the run to stop (after checkpointing, if
    /// it checkpoints). The default observes and goes on.
    fn control(&mut self, stats: &IterationStats) -> Result<ControlFlow<()>, TrainError> {
        self.observe(stats)?;
        Ok(ControlFlow::Continue(()))
    }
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

/// Observers that borrow (`Box<dyn Observer + 'a>`) as well as owned ones.
impl Observer for Vec<Box<dyn Observer + '_>> {
    fn observe(&mut self, stats: &IterationStats) -> Result<(), TrainError> {
        self.iter_mut().try_for_each(|o| o.observe(stats))
    }
    /// Every observer sees the stats; the run stops if any of them asks.
    fn control(&mut self, stats: &IterationStats) -> Result<ControlFlow<()>, TrainError> {
        let mut flow = ControlFlow::Continue(());
        for o in self.iter_mut() {
            if o.control(stats)?.is_break() {
                flow = ControlFlow::Break(());
            }
        }
        Ok(flow)
    }
    fn finish(&mut self, last: Option<&IterationStats>) -> Result<(), TrainError> {
        self.iter_mut().try_for_each(|o| o.finish(last))
    }
}

/// A borrowed observer: keep it, lend it to a run, and read it afterwards.
impl<O: Observer + ?Sized> Observer for &mut O {
    fn observe(&mut self, stats: &IterationStats) -> Result<(), TrainError> {
        (**self).observe(stats)
    }
    fn control(&mut self, stats: &IterationStats) -> Result<ControlFlow<()>, TrainError> {
        (**self).control(stats)
    }
    fn finish(&mut self, last: Option<&IterationStats>) -> Result<(), TrainError> {
        (**self).finish(last)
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

/// How one kind of statistic is written to and read from a CSV cell.
trait Cell<T> {
    fn write(v: &T) -> String;
    fn read(cell: &str) -> Result<T, String>;
}

/// A number as Rust prints it (`f64` round-trips exactly).
struct Plain;
impl<T: std::fmt::Display + std::str::FromStr> Cell<T> for Plain
where
    T::Err: std::fmt::Display,
{
    fn write(v: &T) -> String {
        v.to_string()
    }
    fn read(cell: &str) -> Result<T, String> {
        cell.parse().map_err(|e: T::Err| e.to_string())
    }
}

/// An optional number: an empty cell when absent.
struct Optional;
impl Cell<Option<f64>> for Optional {
    fn write(v: &Option<f64>) -> String {
        v.map(|x| x.to_string()).unwrap_or_default()
    }
    fn read(cell: &str) -> Result<Option<f64>, String> {
        if cell.is_empty() { Ok(None) } else { Plain::read(cell).map(Some) }
    }
}

/// Seconds, to the millisecond.
struct Secs;
impl Cell<f64> for Secs {
    fn write(v: &f64) -> String {
        format!("{v:.3}")
    }
    fn read(cell: &str) -> Result<f64, String> {
        Plain::read(cell)
    }
}

/// A rate or a size, to one decimal; empty when absent.
struct Tenths;
impl Cell<f64> for Tenths {
    fn write(v: &f64) -> String {
        format!("{v:.1}")
    }
    fn read(cell: &str) -> Result<f64, String> {
        Plain::read(cell)
    }
}
impl Cell<Option<f64>> for Tenths {
    fn write(v: &Option<f64>) -> String {
        v.map(|m| format!("{m:.1}")).unwrap_or_default()
    }
    fn read(cell: &str) -> Result<Option<f64>, String> {
        Optional::read(cell)
    }
}

/// One CSV column: its name, and how it is written from and read into the stats.
struct Column {
    name: &'static str,
    write: fn(&IterationStats) -> String,
    read: fn(&mut IterationStats, &str) -> Result<(), String>,
}

/// The one list of the CSV columns: each a name, the stats field it holds and how its cell is
/// written. [`CSV_COLUMNS`], [`csv_row`] and [`parse_csv_row_with`] all come from it.
macro_rules! columns {
    ($($name:literal => $($field:ident).+ as $cell:ident),* $(,)?) => {
        /// The CSV columns, in order.
        pub const CSV_COLUMNS: &[&str] = &[$($name),*];
        const COLUMNS: &[Column] = &[$(Column {
            name: $name,
            write: |s| $cell::write(&s.$($field).+),
            read: |s, cell| {
                s.$($field).+ = $cell::read(cell)?;
                Ok(())
            },
        }),*];
    };
}

columns! {
    "iteration" => iteration as Plain,
    "timesteps" => timesteps as Plain,
    "episodes" => episodes as Plain,
    "mean_return" => mean_return as Plain,
    "success_rate" => success_rate as Plain,
    "eval_success_rate" => eval_success_rate as Optional,
    "eval_mean_return" => eval_mean_return as Optional,
    "policy_loss" => policy_loss as Plain,
    "value_loss" => value_loss as Plain,
    "entropy" => entropy as Plain,
    "approx_kl" => approx_kl as Plain,
    "clip_fraction" => clip_fraction as Plain,
    "explained_variance" => explained_variance as Plain,
    "samples_original" => samples_original as Plain,
    "samples_relabelled" => samples_relabelled as Plain,
    "mean_relabelled_weight" => mean_relabelled_weight as Plain,
    "relabelled_weight_ess" => relabelled_weight_ess as Plain,
    "log_std_push_original" => log_std_push_original as Plain,
    "log_std_push_relabelled" => log_std_push_relabelled as Plain,
    "epochs" => epochs as Plain,
    "learning_rate" => learning_rate as Plain,
    "ent_coef" => ent_coef as Plain,
    "dropped_non_finite" => guards.dropped_non_finite as Plain,
    "dropped_log_ratio" => guards.dropped_log_ratio as Plain,
    "dropped_achieved" => guards.dropped_achieved as Plain,
    "dropped_after_goal" => guards.dropped_after_goal as Plain,
    "skipped_succeeded" => guards.skipped_succeeded as Plain,
    "spared_log_ratio" => guards.spared_log_ratio as Plain,
    "log_ratio_clamped" => guards.log_ratio_clamped as Plain,
    "dual_clipped" => guards.dual_clipped as Plain,
    "log_std_clamped" => guards.log_std_clamped as Plain,
    "skipped_updates" => guards.skipped_updates as Plain,
    "kl_early_stop" => guards.kl_early_stop as Plain,
    "env_resets" => guards.env_resets as Plain,
    "wall_s" => wall_s as Secs,
    "iteration_s" => iteration_s as Secs,
    "collect_s" => collect_s as Secs,
    "learn_s" => learn_s as Secs,
    "eval_s" => eval_s as Secs,
    "env_steps_per_s" => env_steps_per_s as Tenths,
    "rss_mib" => rss_mib as Tenths,
    "final_distance" => final_distance as Plain,
    "goal_travel" => goal_travel as Plain,
    "eval_final_distance" => eval_final_distance as Optional,
    "eval_goal_travel" => eval_goal_travel as Optional,
    "eval_reached_rate" => eval_reached_rate as Optional,
}

/// Columns renamed since an earlier version, `(old, new)`: a header with the old name reads as
/// the new column.
pub const CSV_RENAMED_COLUMNS: &[(&str, &str)] = &[
    ("samples_vicarious", "samples_relabelled"),
    ("mean_vicarious_weight", "mean_relabelled_weight"),
    ("log_std_push_vicarious", "log_std_push_relabelled"),
];

/// Today's name of the column `name` (itself unless it was renamed, see [`CSV_RENAMED_COLUMNS`]).
pub fn csv_column_name(name: &str) -> &str {
    CSV_RENAMED_COLUMNS.iter().find(|(old, _)| *old == name).map_or(name, |&(_, new)| new)
}

/// One CSV row of `s`, in [`CSV_COLUMNS`] order.
pub fn csv_row(s: &IterationStats) -> String {
    COLUMNS.iter().map(|c| (c.write)(s)).collect::<Vec<_>>().join(",")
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
/// for the `log_std_push_*` and `ent_coef` columns, and a renamed column's old name
/// ([`CSV_RENAMED_COLUMNS`]) reads as the new one.
pub fn parse_csv_row_with(header: &[&str], line: &str) -> Result<IterationStats, String> {
    let cells: Vec<&str> = line.trim_end_matches(['\r', '\n']).split(',').collect();
    if cells.len() != header.len() {
        return Err(format!("{} cells where the header has {}", cells.len(), header.len()));
    }
    let mut s = IterationStats {
        log_std_push_original: f64::NAN,
        log_std_push_relabelled: f64::NAN,
        ent_coef: f64::NAN,
        final_distance: f64::NAN,
        goal_travel: f64::NAN,
        ..Default::default()
    };
    for (&name, &cell) in header.iter().zip(&cells) {
        let current = csv_column_name(name);
        let column = COLUMNS.iter().find(|c| c.name == current).ok_or_else(|| format!("unknown column `{name}`"))?;
        (column.read)(&mut s, cell).map_err(|e| format!("column `{name}`: `{cell}`: {e}"))?;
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
        let known = old.iter().all(|c| CSV_COLUMNS.contains(&csv_column_name(c))) && old.contains(&"iteration");
        let mut unique: Vec<&str> = old.iter().map(|c| csv_column_name(c)).collect();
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
#[non_exhaustive]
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

impl RunSummary {
    /// The summary of a run of `algo` (`ppo`, `hippo`) on `env`, everything else empty: set the
    /// fields you know (`reward`, `seed`, `config`, `metadata`) and hand it to
    /// [`SummaryObserver::new`], which fills in the results.
    pub fn new(algo: impl Into<String>, env: impl Into<String>) -> Self {
        RunSummary { algo: algo.into(), env: env.into(), ..Default::default() }
    }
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
        m.guards.add(&s.guards);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stats::GuardCounts;
    use serde_json::{Map, Value};

    /// Every statistic's name as serde sees it, the guard counters' without their prefix.
    fn serde_names(s: &IterationStats) -> Vec<String> {
        let Value::Object(m) = serde_json::to_value(s).unwrap() else { panic!("stats are an object") };
        let mut names = Vec::new();
        for (k, v) in m {
            match v {
                Value::Object(g) => names.extend(g.keys().cloned()),
                _ => names.push(k),
            }
        }
        names
    }

    /// Stats whose every field holds a value of its own (halves, so that the rounded wall-clock
    /// columns still read back exactly).
    fn distinct_stats() -> IterationStats {
        let Value::Object(m) = serde_json::to_value(IterationStats::default()).unwrap() else { unreachable!() };
        let mut next = 0.0;
        let mut fill = |m: Map<String, Value>, ints: bool| -> Map<String, Value> {
            m.into_iter()
                .map(|(k, v)| {
                    next += 1.0;
                    let v = match v {
                        Value::Array(_) => v,
                        _ if ints
                            || k == "iteration"
                            || k == "timesteps"
                            || k == "episodes"
                            || k.starts_with("samples")
                            || k == "epochs" =>
                        {
                            Value::from(next as u64)
                        }
                        _ => Value::from(next + 0.5),
                    };
                    (k, v)
                })
                .collect()
        };
        let mut out = Map::new();
        for (k, v) in m {
            match v {
                Value::Object(g) => {
                    let g = fill(g, true);
                    out.insert(k, Value::Object(g));
                }
                v => {
                    let one = fill(Map::from_iter([(k.clone(), v)]), false);
                    out.extend(one);
                }
            }
        }
        serde_json::from_value(Value::Object(out)).unwrap()
    }

    #[test]
    fn the_csv_holds_every_statistic_and_reads_it_back() {
        let s = distinct_stats();
        let mut names = serde_names(&s);
        names.retain(|n| n != "env_faults"); // not in the CSV, as documented
        let mut cols: Vec<String> = CSV_COLUMNS.iter().map(|c| c.to_string()).collect();
        names.sort();
        cols.sort();
        assert_eq!(cols, names, "a statistic without its CSV column, or a column without its statistic");
        let back = parse_csv_row(&csv_row(&s)).unwrap();
        assert_eq!(back, s, "each column reads back into its own field");
        // absent optional values are empty cells and read back as absent
        let none = IterationStats { eval_success_rate: None, eval_mean_return: None, rss_mib: None, ..s };
        assert_eq!(parse_csv_row(&csv_row(&none)).unwrap(), none);
    }

    #[test]
    fn older_headers_and_bad_cells_are_read_or_named() {
        let s = distinct_stats();
        let row = csv_row(&s);
        // a subset of the columns in another order
        let header = ["timesteps", "iteration", "dropped_achieved"];
        let cells = format!("{},{},{}", s.timesteps, s.iteration, s.guards.dropped_achieved);
        let old = parse_csv_row_with(&header, &cells).unwrap();
        assert_eq!(
            (old.timesteps, old.iteration, old.guards.dropped_achieved),
            (s.timesteps, s.iteration, s.guards.dropped_achieved)
        );
        assert!(old.ent_coef.is_nan() && old.log_std_push_original.is_nan() && old.policy_loss == 0.0);
        let e = parse_csv_row_with(&["iteration", "nonsense"], "1,2").unwrap_err();
        assert!(e.contains("unknown column `nonsense`"), "{e}");
        let e = parse_csv_row_with(&["epochs"], "1.5").unwrap_err();
        assert!(e.starts_with("column `epochs`: `1.5`:"), "{e}");
        assert!(parse_csv_row(&row[..row.rfind(',').unwrap()]).is_err(), "a short row");
    }

    #[test]
    fn the_totals_sum_every_counter() {
        let s = distinct_stats();
        let mut total = GuardCounts::default();
        total.add(&s.guards);
        total.add(&s.guards);
        let (t, g) = (serde_json::to_value(total).unwrap(), serde_json::to_value(s.guards).unwrap());
        for (k, v) in g.as_object().unwrap() {
            assert_eq!(t[k].as_u64(), Some(2 * v.as_u64().unwrap()), "{k}");
            assert_ne!(v.as_u64(), Some(0), "{k} has a value of its own");
        }
    }
}
