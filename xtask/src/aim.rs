//! Where a policy sends the object, from the `evaluate` example's `--episodes-csv` files: for each
//! file, how far off the goal's direction the object went (in the table's plane, the first two
//! goal coordinates), how far it went against how far the goal was, and how much the object's
//! displacement follows the goal's, coordinate by coordinate, and how the failures miss: short of
//! the goal or beyond it along the goal's line, or to its side; then, for files with the gripper's
//! columns, where the gripper went ([`crate::gripper`]). Reads the files with [`crate::episodes_csv`].

use crate::episodes_csv::EpisodesCsv;
use std::fmt::Write;
use std::path::Path;

type Result<T> = std::result::Result<T, String>;

/// An episode's goal and the object's displacement, both from the object's place at the reset.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Episode {
    pub success: bool,
    /// The desired goal minus the achieved goal at the reset (x, y).
    pub to_goal: [f64; 2],
    /// The achieved goal at the end minus the one at the reset (x, y).
    pub moved: [f64; 2],
    /// Whether the goal was reached at some step (the `first_success` column is not empty);
    /// `None` for a file without that column (written before `evaluate` had it).
    pub reached: Option<bool>,
    /// Whether the goal is more than [`IN_THE_AIR`] above the object's start (FetchPickAndPlace
    /// lifts half of its goals); `None` for goals of two coordinates.
    pub in_the_air: Option<bool>,
    /// How far the object rose above its start at its highest (the `highest_achieved_2` column
    /// less `start_achieved_2`); `None` for a file without it.
    pub lifted: Option<f64>,
}

/// An object risen this much (m) above its start was lifted: beyond what tipping the block can do
/// (its half-size is 2.5 cm).
pub const LIFTED: f64 = 0.05;

/// An object risen this much (m) moved up at all (tipped, pinched or lifted).
pub const RAISED: f64 = 0.01;

/// A goal this much (m) or more above the object's start is in the air.
pub const IN_THE_AIR: f64 = 0.01;

/// An object that moved less than this (m) has no direction to speak of.
pub const MOVED_AT_LEAST: f64 = 0.05;

/// A failure counts as short, beyond or to the side when it ends more than this (m) from the goal
/// in that direction (the tasks' distance threshold).
pub const MISSED_BY: f64 = 0.05;

/// The episodes of one `--episodes-csv` file (columns `success`, `desired_0..`,
/// `start_achieved_0..`, `final_achieved_0..`; goals of at least two coordinates; and
/// `first_success`, where the file has it).
pub fn read(path: &Path) -> Result<Vec<Episode>> {
    let csv = EpisodesCsv::read(path)?;
    let success = csv.need("success")?;
    let first_success = csv.column("first_success");
    let heights = csv.column("desired_2").zip(csv.column("start_achieved_2"));
    let highest = csv.column("highest_achieved_2").zip(csv.column("start_achieved_2"));
    let mut at = Vec::new();
    for what in ["desired", "start_achieved", "final_achieved"] {
        at.push([csv.need(&format!("{what}_0"))?, csv.need(&format!("{what}_1"))?]);
    }
    (0..csv.rows())
        .map(|i| {
            let f = |k: usize| csv.number(i, k);
            let xy = |cols: [usize; 2]| -> Result<[f64; 2]> { Ok([f(cols[0])?, f(cols[1])?]) };
            let (goal, start, end) = (xy(at[0])?, xy(at[1])?, xy(at[2])?);
            Ok(Episode {
                success: f(success)? != 0.0,
                to_goal: [goal[0] - start[0], goal[1] - start[1]],
                moved: [end[0] - start[0], end[1] - start[1]],
                reached: first_success.map(|k| !csv.cell(i, k).is_empty()),
                in_the_air: match heights {
                    Some((g, a)) => Some(f(g)? - f(a)? >= IN_THE_AIR),
                    None => None,
                },
                lifted: match highest {
                    Some((h, a)) => Some(f(h)? - f(a)?),
                    None => None,
                },
            })
        })
        .collect()
}

/// What [`summarise`] reports of a file's episodes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aim {
    pub episodes: usize,
    pub success_rate: f64,
    /// Episodes whose object moved at least [`MOVED_AT_LEAST`].
    pub moved: usize,
    /// Of those, the median angle between the displacement and the goal's direction, degrees.
    pub median_angle_error: f64,
    /// Of those, the median of |displacement| / |goal - start|.
    pub median_range_ratio: f64,
    /// Over all episodes, the correlation of the displacement with the goal's offset, per coordinate.
    pub correlation: [f64; 2],
    /// Failed episodes whose object ended more than [`MISSED_BY`] short of the goal, along the line
    /// from its start to the goal.
    pub short: usize,
    /// Failed episodes whose object ended more than [`MISSED_BY`] beyond the goal, along that line.
    pub beyond: usize,
    /// Failed episodes whose object ended more than [`MISSED_BY`] to the side of that line (a miss
    /// can be short or beyond and to the side at once).
    pub aside: usize,
    /// The success rate of the nearest, middle and farthest third of the episodes, by the distance
    /// from the object's start to the goal (the first `n % 3` leftovers go to the nearer thirds).
    pub success_by_distance: [f64; 3],
    /// For the same thirds, the median, first and third quartile of where the object ended along
    /// the line from its start to the goal, relative to the goal (m; negative: short of it).
    pub along_by_distance: [[f64; 3]; 3],
    /// The share of the episodes that reached the goal at some step (HTRPO's measure, where an
    /// episode ends at its first success); `None` unless every episode says.
    pub reached_rate: Option<f64>,
    /// Successes and episodes among the goals on the table, then among those in the air
    /// ([`Episode::in_the_air`]); `None` unless every episode says and some goal is in the air.
    pub on_table_in_air: Option<[(usize, usize); 2]>,
    /// Episodes whose object rose at least [`RAISED`], then at least [`LIFTED`], above its start at
    /// some step; `None` unless every episode says.
    pub raised_lifted: Option<[usize; 2]>,
}

/// The nearest, middle and farthest third of `episodes` by their goal's distance from the
/// object's start (the first `n % 3` leftovers go to the nearer thirds).
fn thirds(episodes: &[Episode]) -> [Vec<&Episode>; 3] {
    let mut by: Vec<&Episode> = episodes.iter().collect();
    by.sort_by(|a, b| a.to_goal[0].hypot(a.to_goal[1]).total_cmp(&b.to_goal[0].hypot(b.to_goal[1])));
    let n = by.len();
    let bounds = [0, n.div_ceil(3), n - n / 3, n];
    std::array::from_fn(|k| by[bounds[k]..bounds[k + 1]].to_vec())
}

/// The success rates of the nearest, middle and farthest third of `episodes` by their goal's
/// distance (NaN for an empty third).
fn success_by_distance(episodes: &[Episode]) -> [f64; 3] {
    thirds(episodes).map(|third| third.iter().filter(|e| e.success).count() as f64 / third.len() as f64)
}

/// For each third by the goal's distance, the median and the interquartile range of where the
/// object ended along the line from its start to the goal, relative to the goal (negative: short),
/// over all its episodes, successes included: how exactly the range follows the goal's distance.
fn along_by_distance(episodes: &[Episode]) -> [[f64; 3]; 3] {
    thirds(episodes).map(|third| {
        let along: Vec<f64> = third.iter().map(|e| miss(e).0).collect();
        [quantile(along.clone(), 0.5), quantile(along.clone(), 0.25), quantile(along, 0.75)]
    })
}

/// Where an episode's object ended against its goal: (along the line from the start to the goal,
/// relative to the goal: negative is short; across that line, unsigned).
fn miss(e: &Episode) -> (f64, f64) {
    let len = e.to_goal[0].hypot(e.to_goal[1]);
    if len == 0.0 {
        return (e.moved[0].hypot(e.moved[1]), 0.0);
    }
    let u = [e.to_goal[0] / len, e.to_goal[1] / len];
    let along = e.moved[0] * u[0] + e.moved[1] * u[1] - len;
    let across = (e.moved[1] * u[0] - e.moved[0] * u[1]).abs();
    (along, across)
}

/// The `q` quantile of `v` with linear interpolation between order statistics; NaN when empty.
fn quantile(mut v: Vec<f64>, q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let at = q * (v.len() - 1) as f64;
    let (lo, hi) = (at.floor() as usize, at.ceil() as usize);
    v[lo] + (v[hi] - v[lo]) * (at - lo as f64)
}

fn median(v: Vec<f64>) -> f64 {
    quantile(v, 0.5)
}

/// Pearson's correlation; NaN when either side does not vary.
fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma) * (x - ma);
        sbb += (y - mb) * (y - mb);
    }
    sab / (saa * sbb).sqrt()
}

pub fn summarise(episodes: &[Episode]) -> Aim {
    let moved: Vec<&Episode> = episodes.iter().filter(|e| e.moved[0].hypot(e.moved[1]) >= MOVED_AT_LEAST).collect();
    let angle = |e: &Episode| {
        let d = (e.moved[1].atan2(e.moved[0]) - e.to_goal[1].atan2(e.to_goal[0])).to_degrees();
        ((d + 180.0).rem_euclid(360.0) - 180.0).abs()
    };
    let ratio = |e: &Episode| e.moved[0].hypot(e.moved[1]) / e.to_goal[0].hypot(e.to_goal[1]);
    let coord = |k: usize| {
        let goal: Vec<f64> = episodes.iter().map(|e| e.to_goal[k]).collect();
        let went: Vec<f64> = episodes.iter().map(|e| e.moved[k]).collect();
        correlation(&goal, &went)
    };
    let failures: Vec<(f64, f64)> = episodes.iter().filter(|e| !e.success).map(miss).collect();
    Aim {
        episodes: episodes.len(),
        success_rate: episodes.iter().filter(|e| e.success).count() as f64 / episodes.len() as f64,
        moved: moved.len(),
        median_angle_error: median(moved.iter().map(|e| angle(e)).collect()),
        median_range_ratio: median(moved.iter().map(|e| ratio(e)).collect()),
        correlation: [coord(0), coord(1)],
        short: failures.iter().filter(|m| m.0 < -MISSED_BY).count(),
        beyond: failures.iter().filter(|m| m.0 > MISSED_BY).count(),
        aside: failures.iter().filter(|m| m.1 > MISSED_BY).count(),
        success_by_distance: success_by_distance(episodes),
        along_by_distance: along_by_distance(episodes),
        reached_rate: episodes
            .iter()
            .map(|e| e.reached)
            .collect::<Option<Vec<bool>>>()
            .map(|r| r.iter().filter(|&&x| x).count() as f64 / r.len() as f64),
        on_table_in_air: on_table_in_air(episodes),
        raised_lifted: episodes
            .iter()
            .map(|e| e.lifted)
            .collect::<Option<Vec<f64>>>()
            .map(|up| [RAISED, LIFTED].map(|by| up.iter().filter(|&&h| h >= by).count())),
    }
}

/// [`Aim::on_table_in_air`].
fn on_table_in_air(episodes: &[Episode]) -> Option<[(usize, usize); 2]> {
    let air: Vec<bool> = episodes.iter().map(|e| e.in_the_air).collect::<Option<_>>()?;
    if !air.contains(&true) {
        return None;
    }
    let count = |up: bool| {
        let of: Vec<&Episode> = episodes.iter().zip(&air).filter(|&(_, &a)| a == up).map(|(e, _)| e).collect();
        (of.iter().filter(|e| e.success).count(), of.len())
    };
    Some([count(false), count(true)])
}

/// The markdown table of the files' [`Aim`]s, one row each, named by the file's folder.
pub fn table(rows: &[(String, Aim)]) -> String {
    let mut w = String::from(
        "| run | episodes | success | object moved >= 5 cm | median angle off the goal's direction (deg) | \
         median distance moved / distance to the goal | correlation of the displacement with the goal's offset: x, y | \
         failures > 5 cm short, beyond, aside | success by the goal's distance: nearest, middle, farthest third | \
         reached the goal at some step | end along the goal's line, from the goal (cm): median [quartiles], nearest, middle, farthest third | \
         successes: goals on the table, in the air | object risen >= 1 cm, >= 5 cm at some step |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for (name, a) in rows {
        let _ = writeln!(
            w,
            "| {name} | {} | {:.3} | {} | {:.0} | {:.2} | {:.2}, {:.2} | {}, {}, {} | {:.2}, {:.2}, {:.2} | {} | {} | {} | {} |",
            a.episodes,
            a.success_rate,
            a.moved,
            a.median_angle_error,
            a.median_range_ratio,
            a.correlation[0],
            a.correlation[1],
            a.short,
            a.beyond,
            a.aside,
            a.success_by_distance[0],
            a.success_by_distance[1],
            a.success_by_distance[2],
            a.reached_rate.map_or_else(|| "-".to_string(), |r| format!("{r:.3}")),
            a.along_by_distance
                .iter()
                .map(|[m, lo, hi]| format!("{:+.1} [{:+.1}, {:+.1}]", 100.0 * m, 100.0 * lo, 100.0 * hi))
                .collect::<Vec<_>>()
                .join("; "),
            a.on_table_in_air
                .map_or_else(|| "-".to_string(), |[(ts, tn), (as_, an)]| format!("{ts} of {tn}, {as_} of {an}")),
            a.raised_lifted.map_or_else(|| "-".to_string(), |[r, l]| format!("{r}, {l}"))
        );
    }
    w
}

pub fn run(args: &[String]) -> Result<()> {
    if args.is_empty() {
        return Err("usage: cargo xtask aim FILE... (the evaluate example's --episodes-csv files)".into());
    }
    let (mut rows, mut grippers) = (Vec::new(), Vec::new());
    for a in args {
        let path = Path::new(a);
        let episodes = read(path)?;
        if episodes.is_empty() {
            return Err(format!("{}: no episodes", path.display()));
        }
        let name = path.parent().and_then(|p| p.file_name()).map_or_else(|| a.clone(), |n| n.to_string_lossy().into());
        if let Some(g) = crate::gripper::read(path)? {
            grippers.push((name.clone(), crate::gripper::summarise(&g)));
        }
        rows.push((name, summarise(&episodes)));
    }
    let mut out = table(&rows);
    if !grippers.is_empty() {
        let _ = write!(
            out,
            "\nWhere the gripper went (the files with the gripper's columns):\n\n{}",
            crate::gripper::table(&grippers)
        );
    }
    print_to_stdout(&out)
}

/// Writes `text` to stdout; a reader that closed the pipe early (`| head`) ends the output quietly
/// instead of panicking, and any other write error is returned.
pub(crate) fn print_to_stdout(text: &str) -> Result<()> {
    use std::io::Write as _;
    let mut stdout = std::io::stdout().lock();
    match stdout.write_all(text.as_bytes()).and_then(|()| stdout.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(format!("cannot write to stdout: {e}").into()),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_aim_of_episodes_is_their_angle_range_and_correlation() {
        let ep = |to_goal: [f64; 2], moved: [f64; 2]| Episode {
            success: false,
            to_goal,
            moved,
            reached: None,
            in_the_air: None,
            lifted: None,
        };
        // on target and twice as far; 90 degrees off and half as far; one that did not move
        let eps = [ep([0.4, 0.0], [0.8, 0.0]), ep([0.0, 0.4], [-0.2, 0.0]), ep([0.2, 0.2], [0.01, 0.0])];
        let a = summarise(&eps);
        assert_eq!((a.episodes, a.moved, a.success_rate), (3, 2, 0.0));
        assert!((a.median_angle_error - 45.0).abs() < 1e-9, "{a:?}");
        assert!((a.median_range_ratio - 1.25).abs() < 1e-12, "{a:?}");
        // the angle wraps: 350 degrees off is 10 off
        let wrap = summarise(&[ep([1.0, 0.0], [(-10f64).to_radians().cos(), (-10f64).to_radians().sin()])]);
        assert!((wrap.median_angle_error - 10.0).abs() < 1e-9, "{wrap:?}");
        // a displacement that follows the goal coordinate by coordinate correlates at 1
        let follows = [ep([0.1, 0.3], [0.2, 0.6]), ep([0.3, -0.1], [0.6, -0.2]), ep([0.2, 0.1], [0.4, 0.2])];
        let c = summarise(&follows).correlation;
        assert!((c[0] - 1.0).abs() < 1e-12 && (c[1] - 1.0).abs() < 1e-12, "{c:?}");
        // the misses: twice as far is 0.4 beyond; 90 degrees off and half as far is 0.4 short and
        // 0.2 aside; the one that barely moved is 0.28 short
        assert_eq!((a.short, a.beyond, a.aside), (2, 1, 1), "{a:?}");
        assert!(table(&[("r".into(), a)]).contains("| r | 3 | 0.000 | 2 | 45 | 1.25 |"));
        assert!(table(&[("r".into(), a)]).contains("| 2, 1, 1 |"));
        // a success is no miss, and a failure within 5 cm on both axes is none of the three
        let near = [Episode { success: true, ..ep([0.4, 0.0], [0.8, 0.0]) }, ep([0.4, 0.0], [0.43, 0.04])];
        let n = summarise(&near);
        assert_eq!((n.short, n.beyond, n.aside), (0, 0, 0), "{n:?}");
        // thirds by the goal's distance: 7 episodes split 3, 2, 2, nearest first
        let at = |d: f64, success: bool| Episode { success, ..ep([d, 0.0], [d, 0.0]) };
        let seven = [
            at(0.7, false),
            at(0.1, true),
            at(0.5, true),
            at(0.2, true),
            at(0.6, false),
            at(0.3, false),
            at(0.4, true),
        ];
        let s = summarise(&seven).success_by_distance;
        assert_eq!(s, [2.0 / 3.0, 1.0, 0.0], "{s:?}");
        assert!(table(&[("r".into(), summarise(&seven))]).contains("| 0.67, 1.00, 0.00 | - |"));
        // where the object ends along the goal's line, by third: 2 cm short of the nearest goal,
        // 5 cm beyond the middle one, on the farthest (and 10 cm aside: that does not count here)
        let went = |d: f64, end: [f64; 2]| Episode { success: false, ..ep([d, 0.0], end) };
        let along =
            summarise(&[went(0.3, [0.3, 0.1]), went(0.1, [0.08, 0.0]), went(0.2, [0.25, 0.0])]).along_by_distance;
        for (got, want) in along.iter().flatten().zip([-0.02, -0.02, -0.02, 0.05, 0.05, 0.05, 0.0, 0.0, 0.0]) {
            assert!((got - want).abs() < 1e-12, "{along:?}");
        }
        // the median and quartiles of a third's episodes: 1, 2, 3, 4 cm short of the four nearest
        // goals of twelve (the other eight reached exactly)
        let mut twelve: Vec<Episode> = [0.19, 0.18, 0.17, 0.16].iter().map(|&x| went(0.2, [x, 0.0])).collect();
        twelve.extend((0..8).map(|_| went(0.5, [0.5, 0.0])));
        let a = summarise(&twelve).along_by_distance;
        let [m, lo, hi] = a[0];
        assert!((m + 0.025).abs() < 1e-12 && (lo + 0.0325).abs() < 1e-12 && (hi + 0.0175).abs() < 1e-12, "{a:?}");
        assert_eq!(a[1..], [[0.0; 3]; 2]);
        assert!(
            table(&[("r".into(), summarise(&twelve))])
                .trim_end()
                .ends_with("; +0.0 [+0.0, +0.0]; +0.0 [+0.0, +0.0] | - | - |")
        );
        // reached at some step: a share only when every episode says
        let said = |reached| Episode { reached: Some(reached), ..at(0.3, false) };
        let r = summarise(&[said(true), said(false), said(false), said(true)]);
        assert_eq!(r.reached_rate, Some(0.5));
        assert!(table(&[("r".into(), r)]).contains("| 0.500 |"));
        assert_eq!(summarise(&[said(true), at(0.3, false)]).reached_rate, None);
        // goals on the table and in the air: counted apart only where some goal is in the air
        let up = |air, success| Episode { in_the_air: Some(air), ..at(0.3, success) };
        let split = summarise(&[up(false, true), up(false, false), up(true, false), up(false, true), up(true, true)]);
        assert_eq!(split.on_table_in_air, Some([(2, 3), (1, 2)]));
        assert!(table(&[("r".into(), split)]).trim_end().ends_with("| 2 of 3, 1 of 2 | - |"));
        // how high the object rose: 0.5 cm (neither), 2 cm (risen), 5 cm and 20 cm (lifted)
        let rose = |h| Episode { lifted: Some(h), ..at(0.3, false) };
        let lift = summarise(&[rose(0.005), rose(0.02), rose(0.05), rose(0.2)]);
        assert_eq!(lift.raised_lifted, Some([3, 2]));
        assert!(table(&[("r".into(), lift)]).trim_end().ends_with("| - | 3, 2 |"));
        assert_eq!(summarise(&[rose(0.2), at(0.3, false)]).raised_lifted, None);
        assert_eq!(summarise(&[up(false, true), up(false, false)]).on_table_in_air, None);
        assert_eq!(summarise(&[up(true, true), at(0.3, false)]).on_table_in_air, None);
    }

    #[test]
    fn episodes_are_read_from_the_evaluate_examples_csv() {
        let dir = std::env::temp_dir().join(format!("xtask-aim-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("eval-episodes.csv");
        let header = "episode,success,return,desired_0,desired_1,desired_2,start_achieved_0,start_achieved_1,\
                      start_achieved_2,final_achieved_0,final_achieved_1,final_achieved_2";
        std::fs::write(&p, format!("{header}\n0,1,-3,1.5,0.5,0.4,1.0,0.5,0.4,1.45,0.52,0.4\n")).unwrap();
        let e = read(&p).unwrap();
        assert_eq!(e.len(), 1);
        assert!(e[0].success);
        assert_eq!(e[0].reached, None);
        // goal and start both at 0.4 high: on the table
        assert_eq!(e[0].in_the_air, Some(false));
        assert!((e[0].to_goal[0] - 0.5).abs() < 1e-12 && e[0].to_goal[1].abs() < 1e-12);
        assert!((e[0].moved[0] - 0.45).abs() < 1e-12 && (e[0].moved[1] - 0.02).abs() < 1e-12);
        // the first success's step, empty for an episode that never reached its goal
        let row = "1.5,0.5,0.4,1.0,0.5,0.4,1.45,0.52,0.4";
        std::fs::write(&p, format!("{header},first_success\n0,1,-3,{row},7\n1,0,-50,{row},\n")).unwrap();
        let e = read(&p).unwrap();
        assert_eq!((e[0].reached, e[1].reached), (Some(true), Some(false)));
        assert_eq!(e[0].lifted, None);
        // the highest point of each coordinate, where the file has it: z 0.43 against 0.4 at the start
        let high = "highest_achieved_0,highest_achieved_1,highest_achieved_2";
        std::fs::write(&p, format!("{header},first_success,{high}\n0,1,-3,{row},7,1.5,0.6,0.43\n")).unwrap();
        let lifted = read(&p).unwrap()[0].lifted.unwrap();
        assert!((lifted - 0.03).abs() < 1e-12, "{lifted}");
        std::fs::write(&p, "episode,success\n0,1\n").unwrap();
        assert!(read(&p).unwrap_err().contains("no column desired_0"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
