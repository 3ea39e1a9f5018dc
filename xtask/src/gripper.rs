//! Where a Fetch policy's gripper went, from the gripper columns of the `evaluate` example's
//! `--episodes-csv` files (FetchPush, FetchSlide, FetchPickAndPlace): whether it came to the object
//! and when, and where it ended against the object, the table and the goal. `cargo xtask aim`
//! prints it below the aim's table. It reads the files with [`crate::episodes_csv`] only.

use crate::episodes_csv::EpisodesCsv;
use std::fmt::Write;
use std::path::Path;

type Result<T> = std::result::Result<T, String>;

/// A gripper this near the object (m) is at it (the `evaluate` example's `gripper_first_near`).
pub const NEAR: f64 = 0.05;

/// One episode's gripper, against its object and goal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Episode {
    pub success: bool,
    /// The gripper's closest distance to the object at any step (m).
    pub closest: f64,
    /// The first step that ended with the gripper within [`NEAR`] of the object.
    pub first_near: Option<usize>,
    /// The gripper's height at the end above the object's start (m).
    pub final_above_start: f64,
    /// The gripper's distance from the object at the end (m).
    pub final_to_object: f64,
    /// The gripper's distance from the goal at the end (m).
    pub final_to_goal: f64,
}

/// The episodes of one `--episodes-csv` file, or `None` when it has no gripper columns (a file of
/// FetchReach or PointReach, or one written before `evaluate` had them).
pub fn read(path: &Path) -> Result<Option<Vec<Episode>>> {
    let csv = EpisodesCsv::read(path)?;
    let Some(closest) = csv.column("gripper_closest") else { return Ok(None) };
    let (success, first_near, to_object) =
        (csv.need("success")?, csv.need("gripper_first_near")?, csv.need("gripper_final_to_object")?);
    let gripper = [csv.need("gripper_final_0")?, csv.need("gripper_final_1")?, csv.need("gripper_final_2")?];
    let goal = [csv.need("desired_0")?, csv.need("desired_1")?, csv.need("desired_2")?];
    let start_z = csv.need("start_achieved_2")?;
    (0..csv.rows())
        .map(|i| {
            let f = |k: usize| csv.number(i, k);
            let mut to_goal = 0.0;
            for k in 0..3 {
                to_goal += (f(gripper[k])? - f(goal[k])?).powi(2);
            }
            Ok(Episode {
                success: f(success)? != 0.0,
                closest: f(closest)?,
                first_near: csv.step(i, first_near)?,
                final_above_start: f(gripper[2])? - f(start_z)?,
                final_to_object: f(to_object)?,
                final_to_goal: to_goal.sqrt(),
            })
        })
        .collect::<Result<Vec<_>>>()
        .map(Some)
}

/// What [`summarise`] reports of a file's grippers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reach {
    pub episodes: usize,
    /// Episodes whose gripper came within [`NEAR`] of the object at some step.
    pub came_near: usize,
    /// Of those, the median first step near it.
    pub median_first_near: f64,
    /// Over all episodes, the median closest distance to the object (m).
    pub median_closest: f64,
    /// Over all episodes, the median distance from the object at the end (m).
    pub median_final_to_object: f64,
    /// Over all episodes, the median height at the end above the object's start (m).
    pub median_final_above_start: f64,
    /// Over the failures, the median distance from the goal at the end (m).
    pub median_failure_to_goal: f64,
    /// Failures whose gripper ended within [`NEAR`] of the goal, the object elsewhere: the gripper
    /// went to the goal without the object.
    pub failures_gripper_at_goal: usize,
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
}

pub fn summarise(episodes: &[Episode]) -> Reach {
    let failures: Vec<&Episode> = episodes.iter().filter(|e| !e.success).collect();
    Reach {
        episodes: episodes.len(),
        came_near: episodes.iter().filter(|e| e.first_near.is_some()).count(),
        median_first_near: median(episodes.iter().filter_map(|e| e.first_near.map(|t| t as f64)).collect()),
        median_closest: median(episodes.iter().map(|e| e.closest).collect()),
        median_final_to_object: median(episodes.iter().map(|e| e.final_to_object).collect()),
        median_final_above_start: median(episodes.iter().map(|e| e.final_above_start).collect()),
        median_failure_to_goal: median(failures.iter().map(|e| e.final_to_goal).collect()),
        failures_gripper_at_goal: failures.iter().filter(|e| e.final_to_goal < NEAR).count(),
    }
}

/// The markdown table of the files' [`Reach`]es, one row each.
pub fn table(rows: &[(String, Reach)]) -> String {
    let mut w = String::from(
        "| run | episodes | gripper within 5 cm of the object at some step | median first step there | \
         median closest to the object (cm) | at the end: median gripper-object distance (cm) | \
         median gripper height above the object's start (cm) | failures: median gripper-goal distance (cm) | \
         failures with the gripper within 5 cm of the goal |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for (name, r) in rows {
        let _ = writeln!(
            w,
            "| {name} | {} | {} | {:.0} | {:.1} | {:.1} | {:+.1} | {:.1} | {} |",
            r.episodes,
            r.came_near,
            r.median_first_near,
            100.0 * r.median_closest,
            100.0 * r.median_final_to_object,
            100.0 * r.median_final_above_start,
            100.0 * r.median_failure_to_goal,
            r.failures_gripper_at_goal
        );
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_gripper_summary_counts_the_approaches_and_the_ends() {
        let ep = |success, closest, first_near, to_goal| Episode {
            success,
            closest,
            first_near,
            final_above_start: 0.1,
            final_to_object: closest + 0.01,
            final_to_goal: to_goal,
        };
        // a success at the object, a failure that came near late, one that went to the goal alone
        let r = summarise(&[ep(true, 0.02, Some(4), 0.3), ep(false, 0.04, Some(20), 0.2), ep(false, 0.3, None, 0.01)]);
        assert_eq!((r.episodes, r.came_near, r.failures_gripper_at_goal), (3, 2, 1));
        assert!((r.median_first_near - 12.0).abs() < 1e-12, "{r:?}");
        assert!((r.median_closest - 0.04).abs() < 1e-12, "{r:?}");
        assert!((r.median_failure_to_goal - 0.105).abs() < 1e-12, "{r:?}");
        assert!(table(&[("r".into(), r)]).trim_end().ends_with("| r | 3 | 2 | 12 | 4.0 | 5.0 | +10.0 | 10.5 | 1 |"));
    }

    #[test]
    fn a_file_without_gripper_columns_has_none_and_one_with_them_is_read() {
        let dir = std::env::temp_dir().join(format!("hippo-gripper-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let plain = dir.join("plain.csv");
        std::fs::write(&plain, "episode,success,desired_0\n0,1,0.5\n").unwrap();
        assert_eq!(read(&plain).unwrap(), None);
        let with = dir.join("with.csv");
        std::fs::write(
            &with,
            "success,desired_0,desired_1,desired_2,start_achieved_2,gripper_closest,gripper_first_near,\
             gripper_final_0,gripper_final_1,gripper_final_2,gripper_final_to_object\n\
             0,1.0,0.5,0.6,0.42,0.03,7,1.0,0.5,0.52,0.2\n1,1.0,0.5,0.6,0.42,0.2,,1.3,0.9,0.6,0.25\n",
        )
        .unwrap();
        let e = read(&with).unwrap().unwrap();
        assert_eq!((e[0].first_near, e[1].first_near), (Some(7), None));
        assert!((e[0].final_above_start - 0.1).abs() < 1e-12 && (e[0].final_to_goal - 0.08).abs() < 1e-12, "{e:?}");
        let broken = dir.join("broken.csv");
        std::fs::write(&broken, "success,gripper_closest\n0,0.1\n").unwrap();
        assert!(read(&broken).unwrap_err().contains("gripper_first_near"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
