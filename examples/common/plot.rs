//! The learning-curve plot: success rates against env steps, as SVG (no system fonts needed).

use hippo_rl::stats::IterationStats;
use plotters::prelude::*;
use std::path::Path;

/// Writes `path` with training and deterministic-evaluation success against env steps.
pub fn learning_curve(path: &Path, title: &str, stats: &[IterationStats]) -> Result<(), Box<dyn std::error::Error>> {
    let max_x = stats.last().map_or(1, |s| s.timesteps).max(1) as f64;
    let root = SVGBackend::new(path, (800, 480)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..max_x, 0.0..1.02)?;
    chart.configure_mesh().x_desc("env steps").y_desc("success rate").draw()?;
    let train: Vec<(f64, f64)> =
        stats.iter().filter(|s| s.success_rate.is_finite()).map(|s| (s.timesteps as f64, s.success_rate)).collect();
    let eval: Vec<(f64, f64)> =
        stats.iter().filter_map(|s| s.eval_success_rate.map(|e| (s.timesteps as f64, e))).collect();
    chart
        .draw_series(LineSeries::new(train, BLUE.stroke_width(2)))?
        .label("training success")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
    chart
        .draw_series(LineSeries::new(eval, RED.stroke_width(2)))?
        .label("deterministic eval success")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED.stroke_width(2)));
    chart.configure_series_labels().position(SeriesLabelPosition::LowerRight).border_style(BLACK).draw()?;
    root.present()?;
    Ok(())
}
