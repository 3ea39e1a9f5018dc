//! `cargo xtask screens DIR`: the table and the figure of a folder of screening runs, from each
//! run's own `metrics.csv` (and `config.json`, the `--config` it was started with). A run that was
//! stopped before its end (no `summary.json`) is shown as far as it got, marked "stopped".
//! Writes `DIR/screens.md` and `DIR/figure.svg`; the table is also printed.
//!
//! `--compare A B` (repeatable) adds a comparison of two groups of finished runs, the folders
//! named `A-sN` and `B-sN` (`N` the seed): per seed, and over the seeds with an exact permutation
//! test of the difference of the means.

use crate::Result;
use crate::metrics::{Run, mean_eval, permutation_p, pm, tail_mean};
use crate::verdict::fig;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// One screening run: its folder name, its config overrides and its curves.
struct Screen {
    name: String,
    config: String,
    finished: bool,
    run: Run,
}

fn read(dir: &Path) -> Result<Vec<Screen>> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| format!("cannot read {}: {e}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("metrics.csv").is_file())
        .collect();
    dirs.sort();
    if dirs.is_empty() {
        return Err(format!("{} has no run folders (sub-folders with a metrics.csv)", dir.display()));
    }
    dirs.iter()
        .map(|d| {
            let config = std::fs::read_to_string(d.join("config.json")).unwrap_or_default().trim().to_string();
            Ok(Screen {
                name: d.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
                config: if config.is_empty() { "-".into() } else { config },
                finished: d.join("summary.json").is_file(),
                run: Run::read(&d.join("metrics.csv"))?,
            })
        })
        .collect()
}

/// The median of the finite values, if any.
fn median(v: &[f64]) -> Option<f64> {
    let mut f: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    f.sort_by(f64::total_cmp);
    (!f.is_empty()).then(|| if f.len() % 2 == 1 { f[f.len() / 2] } else { 0.5 * (f[f.len() / 2 - 1] + f[f.len() / 2]) })
}

/// `x` with two decimals, or "-" where there is no value.
fn f2(x: f64) -> String {
    if x.is_finite() { format!("{x:.2}") } else { "-".into() }
}

fn table(screens: &[Screen]) -> String {
    let mut w = String::new();
    let _ = writeln!(
        w,
        "| run | env steps | best eval | first eval >= 0.9 | final eval (last 5) | goal reached at some step, best and last 5 (HTRPO's measure) | final training success (last 5) | final eval return (last 5) | final training reward (last 5) | entropy: start, end | median KL of an update | final eval distance to the goal, goal travel (last 5) | `--config` |"
    );
    let _ = writeln!(w, "|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for s in screens {
        let r = &s.run;
        let steps = r.timesteps.last().copied().unwrap_or(0.0);
        let best = r.eval.iter().map(|e| e.1).fold(f64::NAN, f64::max);
        let ent = |x: Option<&f64>| x.copied().map_or("-".to_string(), f2);
        let _ = writeln!(
            w,
            "| {}{} | {:.0} | {} | {} | {} | {} | {} | {} | {} | {}, {} | {} | {} | `{}` |",
            s.name,
            if s.finished { "" } else { " (stopped)" },
            steps,
            f2(best),
            r.first_eval_0_9().map_or_else(|| "not reached".to_string(), |x| format!("{x:.0}")),
            f2(r.final_eval()),
            if r.eval_reached.is_empty() {
                "-".to_string()
            } else {
                let best = r.eval_reached.iter().map(|e| e.1).fold(f64::NAN, f64::max);
                format!("{}, {}", f2(best), f2(r.final_eval_reached()))
            },
            f2(tail_mean(&r.success)),
            fig(r.final_eval_return(), 3),
            fig(r.final_return(), 3),
            ent(r.entropy.first()),
            ent(r.entropy.last()),
            median(&r.kl).map_or("-".to_string(), |m| format!("{m:.3}")),
            match r.final_eval_distance() {
                (d, g) if d.is_finite() && g.is_finite() => format!("{d:.3}, {g:.3}"),
                _ => "-".to_string(),
            },
            s.config
        );
    }
    w
}

fn draw(path: &Path, title: &str, screens: &[Screen]) -> std::result::Result<(), Box<dyn std::error::Error>> {
    use plotters::prelude::*;
    let root = SVGBackend::new(path, (1000, 480)).into_drawing_area();
    root.fill(&WHITE)?;
    let max_x = screens.iter().filter_map(|s| s.run.timesteps.last().copied()).fold(1.0, f64::max);
    // twice the highest evaluation, so that the legend (upper right) sits above the curves
    let max_y = (screens.iter().flat_map(|s| s.run.eval.iter().map(|e| e.1)).fold(0.05, f64::max) * 2.0).min(1.02);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..max_x, 0.0..max_y)?;
    chart
        .configure_mesh()
        .x_desc("env steps")
        .y_desc("deterministic evaluation success")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .draw()?;
    for (i, s) in screens.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        chart
            .draw_series(LineSeries::new(s.run.eval.iter().copied(), color.stroke_width(2)))?
            .label(s.name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .border_style(BLACK)
        .background_style(WHITE.mix(0.8))
        .draw()?;
    root.present()?;
    Ok(())
}

/// The seed of a run named `{prefix}-s{seed}`.
fn seed_of(name: &str, prefix: &str) -> Option<u64> {
    name.strip_prefix(prefix)?.strip_prefix("-s")?.parse().ok()
}

/// The comparison of the finished runs `a-sN` against `b-sN`.
fn compare(screens: &[Screen], a: &str, b: &str) -> String {
    let finished = |prefix: &str| -> Vec<(u64, &Run)> {
        let mut v: Vec<(u64, &Run)> = screens
            .iter()
            .filter(|s| s.finished)
            .filter_map(|s| seed_of(&s.name, prefix).map(|seed| (seed, &s.run)))
            .collect();
        v.sort_by_key(|p| p.0);
        v
    };
    let (ga, gb) = (finished(a), finished(b));
    let mut seeds: Vec<u64> = ga.iter().chain(&gb).map(|p| p.0).collect();
    seeds.sort_unstable();
    seeds.dedup();
    let cell = |g: &[(u64, &Run)], seed: u64| {
        g.iter().find(|p| p.0 == seed).map_or("not run".to_string(), |(_, r)| {
            format!(
                "{}, {}, {}, {}",
                f2(r.best_eval()),
                f2(r.final_eval()),
                f2(mean_eval(r)),
                r.first_eval_0_9().map_or_else(|| "not reached".to_string(), |x| format!("{x:.0}"))
            )
        })
    };
    let mut w = String::new();
    let _ = writeln!(w, "## `{a}` against `{b}`\n");
    let _ = writeln!(
        w,
        "Finished runs only. Each cell: best evaluation, final (mean of the last 5), mean of all \
         evaluations (the area under the curve over its length), first evaluation >= 0.9.\n"
    );
    let _ = writeln!(w, "| seed | `{a}` | `{b}` |\n|---|---|---|");
    for &seed in &seeds {
        let _ = writeln!(w, "| {seed} | {} | {} |", cell(&ga, seed), cell(&gb, seed));
    }
    let figures = |g: &[(u64, &Run)], f: fn(&Run) -> f64| -> Vec<f64> { g.iter().map(|p| f(p.1)).collect() };
    let p = |f: fn(&Run) -> f64| {
        permutation_p(&figures(&ga, f), &figures(&gb, f)).map_or("-".to_string(), |p| format!("{p:.3}"))
    };
    let reached = |g: &[(u64, &Run)]| g.iter().filter(|p| p.1.first_eval_0_9().is_some()).count();
    let _ = writeln!(
        w,
        "\n| over the seeds | `{a}` ({} runs) | `{b}` ({} runs) | exact permutation test, two-sided p |\n|---|---|---|---|",
        ga.len(),
        gb.len()
    );
    let best: fn(&Run) -> f64 = Run::best_eval;
    let fin: fn(&Run) -> f64 = Run::final_eval;
    let whole: fn(&Run) -> f64 = mean_eval;
    for (what, f) in [("best evaluation", best), ("final evaluation", fin), ("mean of all evaluations", whole)] {
        let _ = writeln!(w, "| {what} | {} | {} | {} |", pm(&figures(&ga, f), 2), pm(&figures(&gb, f), 2), p(f));
    }
    let _ =
        writeln!(w, "| runs reaching 0.9 | {} of {} | {} of {} | |", reached(&ga), ga.len(), reached(&gb), gb.len());
    w
}

pub fn run(args: &[String]) -> Result<()> {
    const USAGE: &str = "usage: cargo xtask screens DIR [--compare A B]... (DIR a folder of run folders, each with \
                         metrics.csv; A and B name groups of runs A-sN and B-sN)";
    let Some((dir, mut rest)) = args.split_first() else {
        return Err(USAGE.into());
    };
    let mut pairs = Vec::new();
    while let Some((flag, tail)) = rest.split_first() {
        match (flag.as_str(), tail) {
            ("--compare", [a, b, more @ ..]) => {
                pairs.push((a.clone(), b.clone()));
                rest = more;
            }
            _ => return Err(USAGE.into()),
        }
    }
    let dir = Path::new(dir);
    let screens = read(dir)?;
    let mut t = table(&screens);
    for (a, b) in &pairs {
        if !screens.iter().any(|s| seed_of(&s.name, a).is_some())
            || !screens.iter().any(|s| seed_of(&s.name, b).is_some())
        {
            return Err(format!("--compare {a} {b}: {} has no runs named {a}-sN or none named {b}-sN", dir.display()));
        }
        t.push('\n');
        t.push_str(&compare(&screens, a, b));
    }
    print!("{t}");
    let title =
        format!("Screening runs in {}", dir.file_name().map_or_else(String::new, |n| n.to_string_lossy().into()));
    let figure = dir.join("figure.svg");
    draw(&figure, &title, &screens).map_err(|e| format!("cannot draw {}: {e}", figure.display()))?;
    let written_by = if pairs.is_empty() {
        "`cargo xtask screens`".to_string()
    } else {
        let flags: Vec<String> = pairs.iter().map(|(a, b)| format!("--compare {a} {b}")).collect();
        format!("`cargo xtask screens DIR {}`", flags.join(" "))
    };
    let md = format!(
        "# {title}\n\nWritten by {written_by} from each run's `metrics.csv` and `config.json`; do not edit by hand. \
         \"final\" figures are the mean of the last 5 evaluations (or iterations); a stopped run is shown as far as it got.\n\n\
         ![evaluation success of each run](figure.svg)\n\n{t}"
    );
    let out = dir.join("screens.md");
    std::fs::write(&out, md).map_err(|e| format!("cannot write {}: {e}", out.display()))?;
    println!("wrote {} and {}", out.display(), figure.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_takes_its_figures_from_the_runs_and_marks_missing_ones() {
        let run = Run {
            timesteps: vec![2048.0, 4096.0],
            success: vec![0.0, 0.5],
            entropy: vec![3.0, 2.5],
            eval: vec![(2048.0, 0.2), (4096.0, 0.1)],
            eval_return: vec![(2048.0, -0.5), (4096.0, -0.3)],
            mean_return: vec![-2.0, -1.0],
            kl: vec![0.01, 0.5, f64::NAN, 0.02],
            eval_distance: vec![(0.4, 0.1), (0.2, 0.3)],
            eval_reached: vec![(2048.0, 0.6), (4096.0, 0.2)],
            ..Default::default()
        };
        let screens = vec![
            Screen { name: "a".into(), config: "{}".into(), finished: true, run },
            Screen { name: "b".into(), config: "-".into(), finished: false, run: Run::default() },
        ];
        let t = table(&screens);
        assert!(
            t.contains(
                "| a | 4096 | 0.20 | not reached | 0.15 | 0.60, 0.40 | 0.25 | -0.400 | -1.500 | 3.00, 2.50 | 0.020 | 0.300, 0.200 | `{}` |"
            ),
            "{t}"
        );
        assert!(t.contains("| b (stopped) | 0 | - | not reached | - | - | - | - | - | -, - | - | - | `-` |"), "{t}");
        let solved =
            Run { timesteps: vec![2048.0, 4096.0], eval: vec![(2048.0, 0.5), (4096.0, 0.9)], ..Default::default() };
        let t = table(&[Screen { name: "c".into(), config: "-".into(), finished: true, run: solved }]);
        assert!(t.contains("| c | 4096 | 0.90 | 4096 | 0.70 |"), "{t}");
    }

    #[test]
    fn a_comparison_pairs_finished_runs_by_seed_and_tests_the_means() {
        let with = |evals: &[f64]| Run {
            eval: evals.iter().enumerate().map(|(i, &e)| ((i + 1) as f64 * 1000.0, e)).collect(),
            ..Default::default()
        };
        let screen = |name: &str, finished: bool, evals: &[f64]| Screen {
            name: name.into(),
            config: "-".into(),
            finished,
            run: with(evals),
        };
        let screens = vec![
            screen("job-s1", true, &[0.0, 0.2]),
            screen("job-s2", true, &[0.1, 0.4]),
            screen("job-s3", false, &[0.9, 0.9]),
            screen("proc-s1", true, &[0.5, 0.9]),
            screen("proc-s2", true, &[0.0, 1.0]),
            screen("proc-other", true, &[1.0]),
        ];
        let c = compare(&screens, "job", "proc");
        assert!(c.contains("| 1 | 0.20, 0.10, 0.10, not reached | 0.90, 0.70, 0.70, 2000 |"), "{c}");
        assert!(c.contains("| 2 | 0.40, 0.25, 0.25, not reached | 1.00, 0.50, 0.50, 2000 |"), "{c}");
        assert!(!c.contains("| 3 |"), "a stopped run is left out: {c}");
        // finals 0.10, 0.25 against 0.70, 0.50: of the 6 splits, the observed one and its mirror
        assert!(c.contains("| final evaluation | 0.17 ± 0.11 | 0.60 ± 0.14 | 0.333 |"), "{c}");
        assert!(c.contains("| runs reaching 0.9 | 0 of 2 | 2 of 2 | |"), "{c}");
        assert_eq!(seed_of("proc-other", "proc"), None);
        assert_eq!(seed_of("proc-s12", "proc"), Some(12));
        assert_eq!(seed_of("proc-s1", "pro"), None);
    }
}
