//! Helpers shared by the integration tests that compare runs (`mod support;` in each).

use hippo_rl::observe::{CSV_COLUMNS, CSV_WALL_CLOCK_COLUMNS};
use std::path::Path;

/// A `metrics.csv` without its wall-clock columns: what two runs of the same seed must share.
pub fn arithmetic_columns(path: &Path) -> Vec<Vec<String>> {
    let keep: Vec<bool> = CSV_COLUMNS.iter().map(|c| !CSV_WALL_CLOCK_COLUMNS.contains(c)).collect();
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| l.split(',').zip(&keep).filter(|(_, k)| **k).map(|(c, _)| c.to_string()).collect())
        .collect()
}
