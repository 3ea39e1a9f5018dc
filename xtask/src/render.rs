//! What every grid's report shares: the finished runs of a plan ([`read_runs`]), the
//! [`Report`] it writes, the lines and sections every report has, and the evaluation panels.
//! Imports [`crate::grid`] and [`crate::metrics`].

use crate::grid::RunSpec;
use crate::metrics::{Run, band, evals};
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

/// One panel of [`draw_eval_panels`]: its title, and its lines as (label, runs).
pub type Panel<'a> = (String, Vec<(&'a str, Vec<&'a Run>)>);

/// The lines' colours, in order: PPO's green, HIPPO's orange, then blue.
const PALETTE: [plotters::style::RGBColor; 3] = [
    plotters::style::RGBColor(44, 160, 44),
    plotters::style::RGBColor(255, 127, 14),
    plotters::style::RGBColor(31, 119, 180),
];

/// Panels of evaluation success (seed mean and min-max band of each line), `cols` to a row; each
/// panel is `(title, [(label, runs)])`, its lines coloured in order from PPO's green. The legend
/// goes in the upper left corner, or the lower right one (for curves that climb to 1).
pub fn draw_eval_panels(
    path: &Path,
    panels: &[Panel<'_>],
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
    for (area, (title, lines)) in areas.iter().zip(panels) {
        let max_x =
            lines.iter().flat_map(|l| l.1.iter()).filter_map(|r| r.timesteps.last().copied()).fold(1.0, f64::max);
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
        for ((label, runs), &color) in lines.iter().zip(PALETTE.iter().cycle()) {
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
