//! A run's curves and figures, read from its `metrics.csv` ([`Run`]), and the statistics the
//! reports take of them. A leaf: it imports no other module of xtask.

use std::path::Path;

type Result<T> = std::result::Result<T, String>;

/// One run's curves, from its metrics.csv.
#[derive(Default, Clone)]
pub struct Run {
    pub timesteps: Vec<f64>,
    pub mean_return: Vec<f64>,
    pub success: Vec<f64>,
    /// Evaluations: (timesteps, success).
    pub eval: Vec<(f64, f64)>,
    /// The run's wall-clock seconds (`wall_s`) at each evaluation of `eval`.
    pub eval_wall_s: Vec<f64>,
    /// Evaluations: (timesteps, mean return of the deterministic episodes).
    pub eval_return: Vec<(f64, f64)>,
    /// Evaluations: the mean distance from the goal at the episodes' ends, and how far the achieved
    /// goal moved (`eval_final_distance`, `eval_goal_travel`; empty for runs made before them).
    pub eval_distance: Vec<(f64, f64)>,
    /// Evaluations: (timesteps, share of the episodes that reached the goal at some step), HTRPO's
    /// measure (`eval_reached_rate`; empty for runs made before it).
    pub eval_reached: Vec<(f64, f64)>,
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
pub const WINDOW: usize = 5;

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
        // absent from runs of before `drop_achieved_goals`, and of before the distance columns
        let achieved_col = header.iter().position(|&c| c == "dropped_achieved");
        let distance_cols = header
            .iter()
            .position(|&c| c == "eval_final_distance")
            .zip(header.iter().position(|&c| c == "eval_goal_travel"));
        let reached_col = header.iter().position(|&c| c == "eval_reached_rate");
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
                r.eval_wall_s.push(f(12));
            }
            if let Some(e) = cells.get(c[14]).and_then(|v| v.parse::<f64>().ok()) {
                r.eval_return.push((t, e));
            }
            let cell = |k: usize| cells.get(k).and_then(|v| v.parse::<f64>().ok());
            if let Some((d, g)) = distance_cols.and_then(|(d, g)| cell(d).zip(cell(g))) {
                r.eval_distance.push((d, g));
            }
            if let Some(e) = reached_col.and_then(cell) {
                r.eval_reached.push((t, e));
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
        self.first_eval_at(0.9)
    }

    /// Wall-clock seconds into the run at its first evaluation at or above 0.9 (`None` if none, or
    /// if the run's metrics have no wall time there).
    pub fn wall_s_to_0_9(&self) -> Option<f64> {
        let i = self.eval.iter().position(|e| e.1 >= 0.9)?;
        self.eval_wall_s.get(i).copied().filter(|s| s.is_finite())
    }

    /// Env steps of the first evaluation at or above `level`.
    pub fn first_eval_at(&self, level: f64) -> Option<f64> {
        self.eval.iter().find(|e| e.1 >= level).map(|e| e.0)
    }

    /// Lowest single evaluation, and lowest mean of `WINDOW` consecutive evaluations, after the
    /// first one at or above 0.9.
    pub fn lows_after_0_9(&self) -> Option<(f64, f64)> {
        self.lows_after(0.9)
    }

    /// Collapsed after reaching `level`: the mean of `WINDOW` consecutive evaluations fell more
    /// than 0.1 below it ([`Run::collapsed`] for 0.9).
    pub fn collapsed_after(&self, level: f64) -> bool {
        self.lows_after(level).is_some_and(|(_, w)| w < level - 0.1 - 1e-12)
    }

    /// [`Run::lows_after_0_9`] after the first evaluation at or above `level`.
    pub fn lows_after(&self, level: f64) -> Option<(f64, f64)> {
        let i = self.eval.iter().position(|e| e.1 >= level)?;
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

    /// Mean of the last `WINDOW` evaluations' share of episodes that reached the goal at some step
    /// (NaN for runs made before it was recorded).
    pub fn final_eval_reached(&self) -> f64 {
        tail_mean(&self.eval_reached.iter().map(|e| e.1).collect::<Vec<_>>())
    }

    /// The evaluations' distance from the goal and the achieved goal's travel, each the mean of
    /// the last `WINDOW` (NaN for a run without them).
    pub fn final_eval_distance(&self) -> (f64, f64) {
        let (d, g): (Vec<f64>, Vec<f64>) = self.eval_distance.iter().copied().unzip();
        (tail_mean(&d), tail_mean(&g))
    }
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

/// Mean ± std over runs; `-` without runs or where a run has no figure; one run's figure as
/// itself, "(1 run)", since it has no spread to show.
pub fn pm(v: &[f64], digits: usize) -> String {
    if v.is_empty() || !v.iter().all(|x| x.is_finite()) {
        return "-".into();
    }
    let (m, s) = mean_std(v);
    if v.len() == 1 {
        return format!("{m:.digits$} (1 run)");
    }
    format!("{m:.digits$} ± {s:.digits$}")
}

/// Two-sided exact permutation test of the difference of two groups' means: the share of the
/// `C(n_a + n_b, n_a)` ways of splitting the pooled values into groups of the same sizes whose
/// difference of means is at least as far from zero as the observed one (the observed split
/// counts, so the least value is `1 / C`). `None` where a group is empty or a value is not finite,
/// or where there are more than 24 values in all (the splits are enumerated).
pub fn permutation_p(a: &[f64], b: &[f64]) -> Option<f64> {
    let n = a.len() + b.len();
    if a.is_empty() || b.is_empty() || n > 24 || !a.iter().chain(b).all(|x| x.is_finite()) {
        return None;
    }
    let pooled: Vec<f64> = a.iter().chain(b).copied().collect();
    let total: f64 = pooled.iter().sum();
    let (na, nb) = (a.len() as f64, b.len() as f64);
    let gap = |sum_a: f64| (sum_a / na - (total - sum_a) / nb).abs();
    // a split no farther out than the observed one by more than rounding does not count
    let observed = gap(a.iter().sum()) * (1.0 - 1e-12) - 1e-15;
    let (mut hits, mut splits) = (0u64, 0u64);
    for mask in 0u32..(1u32 << n) {
        if mask.count_ones() as usize != a.len() {
            continue;
        }
        let sum_a: f64 = (0..n).filter(|i| mask & (1 << i) != 0).map(|i| pooled[i]).sum();
        splits += 1;
        hits += u64::from(gap(sum_a) >= observed);
    }
    Some(hits as f64 / splits as f64)
}

/// The mean of all evaluations of a run (they are evenly spaced in env steps, so this is the area
/// under the evaluation curve over its length); NaN without any.
pub fn mean_eval(r: &Run) -> f64 {
    if r.eval.is_empty() {
        return f64::NAN;
    }
    r.eval.iter().map(|e| e.1).sum::<f64>() / r.eval.len() as f64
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_permutation_test_counts_the_splits_as_far_out_as_the_observed_one() {
        // 3 against 3, fully apart: of the 20 splits only the observed one and its mirror are as
        // far out
        let p = permutation_p(&[1.0, 2.0, 3.0], &[10.0, 11.0, 12.0]).unwrap();
        assert!((p - 2.0 / 20.0).abs() < 1e-12, "{p}");
        // the same values in both groups: every split is at least as far out as a gap of 0
        assert_eq!(permutation_p(&[1.0, 2.0], &[2.0, 1.0]), Some(1.0));
        // a, b = [0, 1], [2]: splits {0,1}|{2} gap 1.5, {0,2}|{1} gap 0, {1,2}|{0} gap 1.5
        let p = permutation_p(&[0.0, 1.0], &[2.0]).unwrap();
        assert!((p - 2.0 / 3.0).abs() < 1e-12, "{p}");
        assert_eq!(permutation_p(&[], &[1.0]), None);
        assert_eq!(permutation_p(&[f64::NAN], &[1.0]), None);
        assert_eq!(permutation_p(&[0.0; 13], &[0.0; 12]), None);
        let r = run_with_evals(&[0.0, 0.5, 1.0]);
        assert_eq!(mean_eval(&r), 0.5);
        assert!(mean_eval(&run_with_evals(&[])).is_nan());
    }

    #[test]
    fn one_run_has_no_spread_to_show() {
        assert_eq!(pm(&[0.414], 2), "0.41 (1 run)");
        assert_eq!(pm(&[0.4, 0.6], 2), "0.50 ± 0.14");
        assert_eq!(pm(&[], 2), "-");
        assert_eq!(pm(&[f64::NAN, 1.0], 2), "-");
    }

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
        // the wall time at the first 0.9, where the metrics give one
        assert_eq!(dip.wall_s_to_0_9(), None);
        let timed = Run { eval_wall_s: vec![10.0, 25.0, 40.0], ..run_with_evals(&[0.5, 0.95, 1.0]) };
        assert_eq!(timed.wall_s_to_0_9(), Some(25.0));
        assert_eq!(Run { eval_wall_s: vec![1.0, 2.0, 3.0], ..never.clone() }.wall_s_to_0_9(), None);
        assert!((never.final_eval() - (0.1 + 0.5 + 0.8) / 3.0).abs() < 1e-12);
    }

    #[test]
    fn a_lower_level_has_its_own_first_reach_and_collapse() {
        let r = run_with_evals(&[0.2, 0.7, 0.8, 0.6, 0.6, 0.7, 0.6, 0.75]);
        assert_eq!(r.first_eval_at(0.7), Some(4096.0));
        assert_eq!(r.first_eval_at(0.8), Some(6144.0));
        assert!(!r.collapsed_after(0.7), "windows of 0.65-0.68 stay within 0.1 of 0.7");
        assert!(r.collapsed_after(0.8), "windows of 0.65-0.66 are more than 0.1 below 0.8");
        assert_eq!(r.collapsed_after(0.9), r.collapsed());
        assert!(r.first_eval_at(0.9).is_none() && !r.collapsed_after(0.9));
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
        assert!(r.eval_distance.is_empty() && r.final_eval_distance().0.is_nan(), "no distance columns");
        assert!(r.eval_reached.is_empty(), "no reached column");
        // the distance and reached columns, where a run has them, in any order
        let with = format!("{header},eval_goal_travel,eval_reached_rate,eval_final_distance");
        std::fs::write(&p, format!("{with}\n{},0.6,0.75,0.25\n{},,,\n", rows[0], rows[1])).unwrap();
        let r = Run::read(&p).unwrap();
        assert_eq!((r.eval_distance.clone(), r.final_eval_distance()), (vec![(0.25, 0.6)], (0.25, 0.6)));
        assert_eq!((r.eval_reached.clone(), r.final_eval_reached()), (vec![(2048.0, 0.75)], 0.75));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
