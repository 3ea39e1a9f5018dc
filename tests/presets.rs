//! The examples' presets: which one a Fetch task gets, and that a run trains with the preset's
//! settings, widths, precision and initial log-std unless the command line replaces them, and
//! records its name and initial log-std.
#![cfg(feature = "plot")]

#[path = "../examples/common/mod.rs"]
mod common;

use clap::Parser;
use common::{PerDimension, Preset};
use hippo_rl::config::HippoConfig;
use hippo_rl::envs::PointReach;
use hippo_rl::nn::Precision;
use hippo_rl::observe::RunSummary;
use hippo_rl::relabel::GoalStrategy;
use std::path::Path;

#[test]
fn each_fetch_task_gets_the_preset_that_solved_it() {
    let uniform = |v| Some(PerDimension::uniform(v));
    let reach = Preset::for_fetch_task("FetchReach").unwrap();
    assert_eq!((reach.name, reach.config, reach.log_std_init), ("defaults", HippoConfig::default(), uniform(0.0)));
    assert_eq!((reach.hidden.as_slice(), reach.precision, reach.mean_init), (&[64, 64][..], Precision::F64, None));
    let fetch = ("fetch", HippoConfig::fetch(), vec![64, 64], Precision::F64, uniform(-0.5), None);
    let slide = ("fetch-slide", HippoConfig::fetch_slide(), vec![256, 256, 256], Precision::F32, uniform(-0.5), None);
    // FetchPickAndPlace's: the arm's noise as the others', the gripper's far less, closing
    let pick = (
        "fetch-pick-and-place",
        HippoConfig::fetch_pick_and_place(),
        vec![64, 64],
        Precision::F64,
        Some(PerDimension(vec![-0.5, -0.5, -0.5, -3.0])),
        Some(PerDimension(vec![0.0, 0.0, 0.0, -0.05])),
    );
    let expected = [("FetchPush", fetch), ("FetchSlide", slide), ("FetchPickAndPlace", pick)];
    for (task, (name, config, hidden, precision, log_std, mean)) in expected {
        let p = Preset::for_fetch_task(task).unwrap();
        assert_eq!((p.name, &p.config), (name, &config), "{task}");
        assert_eq!(p.config.hindsight.strategy, GoalStrategy::Future { k: 4 });
        assert_eq!((&p.hidden, p.precision), (&hidden, precision), "{task}");
        assert_eq!((p.log_std_init, p.mean_init), (log_std, mean), "{task}");
    }
    assert!(Preset::for_fetch_task("FetchReach-v4").is_none());
}

/// A short PointReach run with `preset` and the flags `extra`; its summary and first metrics row.
fn run(dir: &Path, preset: &Preset, extra: &[&str]) -> (RunSummary, f64) {
    let out = dir.to_str().unwrap();
    let flags = ["x", "--steps", "256", "--threads", "1", "--out", out];
    let args = common::Args::parse_from(flags.iter().chain(extra));
    common::train_from::<_, hippo_rl::nn::GaussianPolicy>(&args, "PointReach", preset, |r| Ok(PointReach::new(r)))
        .unwrap();
    let summary: RunSummary =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    let csv = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let row: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = header.iter().position(|h| *h == "entropy").unwrap();
    (summary, row[col].parse().unwrap())
}

/// The column `name` of a run's metrics.csv, row by row, as written.
fn column(dir: &Path, name: &str) -> Vec<String> {
    let csv = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    let mut lines = csv.lines();
    let col = lines.next().unwrap().split(',').position(|h| h == name).unwrap();
    lines.map(|l| l.split(',').nth(col).unwrap().to_string()).collect()
}

/// A fresh temporary folder named for `what`, and a small preset of short PointReach runs
/// (8-unit networks in `precision`, initial log-std -1).
fn small_preset(what: &str, precision: Precision) -> (std::path::PathBuf, Preset) {
    let dir = std::env::temp_dir().join(format!("hippo-rl-{what}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let preset = Preset {
        name: "test-preset",
        source: "a test",
        config: HippoConfig { n_steps: 128, n_epochs: 2, eval_episodes: 1, eval_every: 3, ..HippoConfig::default() },
        hidden: vec![8],
        precision,
        log_std_init: Some(PerDimension::uniform(-1.0)),
        mean_init: None,
    };
    (dir, preset)
}

#[test]
fn a_run_trains_with_its_preset_unless_the_command_line_says_otherwise() {
    let (dir, preset) = small_preset("presets", Precision::F32);
    let (s, entropy) = run(&dir.join("preset"), &preset, &[]);
    assert_eq!(s.metadata.get("preset").map(String::as_str), Some("test-preset"));
    assert_eq!(s.metadata.get("hidden").map(String::as_str), Some("8"));
    assert_eq!(s.metadata.get("log_std_init").map(String::as_str), Some("-1"));
    assert_eq!(s.metadata.get("precision").map(String::as_str), Some("f32"));
    assert_eq!(s.config["n_steps"], 128);
    assert_eq!(s.config["eval_every"], 3);

    // the flags replace the widths, the precision and the initial log-std; a config file replaces
    // the settings
    let cfg = dir.join("cfg.json");
    std::fs::write(&cfg, r#"{"n_steps": 64, "n_epochs": 1}"#).unwrap();
    let flags = ["--hidden", "4,4", "--precision", "f64", "--log-std-init", "0", "--config", cfg.to_str().unwrap()];
    let (t, entropy_std1) = run(&dir.join("flags"), &preset, &flags);
    assert_eq!(t.metadata.get("preset").map(String::as_str), Some("test-preset"));
    assert_eq!(t.metadata.get("hidden").map(String::as_str), Some("4,4"));
    assert_eq!(t.metadata.get("log_std_init").map(String::as_str), Some("0"));
    assert_eq!(t.metadata.get("precision").map(String::as_str), Some("f64"));
    assert_eq!(t.config["n_steps"], 64);
    assert_eq!(t.config["eval_every"], HippoConfig::default().eval_every);
    // a Gaussian's entropy grows by 1 per action dimension when its log-std does: PointReach has 3,
    // and one iteration of 1-2 small epochs moves the log-std by far less than 0.5
    let gap = entropy_std1 - entropy;
    assert!((gap - 3.0).abs() < 0.5, "entropy {entropy} with log-std -1, {entropy_std1} with 0");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_initial_log_std_may_differ_per_action_dimension() {
    let (dir, preset) = small_preset("log-stds", Precision::F64);
    let (_, uniform) = run(&dir.join("uniform"), &preset, &[]);
    // PointReach has 3 action dimensions: raising one of them by 1 raises the entropy by 1
    let (s, mixed) = run(&dir.join("mixed"), &preset, &["--log-std-init", "-1,-1,0"]);
    assert_eq!(s.metadata.get("log_std_init").map(String::as_str), Some("-1,-1,0"));
    assert!((mixed - uniform - 1.0).abs() < 0.2, "entropy {uniform} with -1 throughout, {mixed} with -1,-1,0");
    let line =
        preset.describe(&common::Args::parse_from(["x", "--out", "o", "--log-std-init=-1,-1,0"]), &preset.config);
    assert!(line.contains("initial log-std -1,-1,0 (--log-std-init)"), "{line}");
    // an initial mean (its maths: the policy's unit test) is kept in the metadata and named at the start
    let (m, _) = run(&dir.join("mean"), &preset, &["--mean-init", "0,0,-0.5"]);
    assert_eq!(m.metadata.get("mean_init").map(String::as_str), Some("0,0,-0.5"));
    let line = preset.describe(&common::Args::parse_from(["x", "--out", "o", "--mean-init", "0.2"]), &preset.config);
    assert!(line.ends_with("initial mean 0.2 (--mean-init)"), "{line}");
    // a preset's own initial mean starts the policy as the flag does, and is named and kept alike
    let with_mean = Preset { mean_init: Some(PerDimension(vec![0.0, 0.0, -0.5])), ..preset.clone() };
    let (p, _) = run(&dir.join("preset-mean"), &with_mean, &[]);
    assert_eq!(p.metadata.get("mean_init").map(String::as_str), Some("0,0,-0.5"));
    let loss = |run: &str| column(&dir.join(run), "policy_loss");
    assert_eq!(loss("preset-mean"), loss("mean"));
    assert_ne!(loss("preset-mean"), loss("uniform"));
    let line = with_mean.describe(&common::Args::parse_from(["x", "--out", "o"]), &with_mean.config);
    assert!(line.ends_with("initial mean 0,0,-0.5"), "{line}");
    // a count that fits neither one value nor one per dimension is refused, and so is a non-number
    let out = dir.join("wrong");
    let args =
        common::Args::parse_from(["x", "--steps", "256", "--out", out.to_str().unwrap(), "--log-std-init", "0,0"]);
    let err =
        common::train_from::<_, hippo_rl::nn::GaussianPolicy>(&args, "PointReach", &preset, |r| Ok(PointReach::new(r)))
            .unwrap_err();
    assert!(
        err.to_string().contains("--log-std-init has 2 values; give one, or one per action dimension (3)"),
        "{err}"
    );
    let args = common::Args::parse_from(["x", "--steps", "256", "--out", out.to_str().unwrap(), "--mean-init", "0,0"]);
    let err =
        common::train_from::<_, hippo_rl::nn::GaussianPolicy>(&args, "PointReach", &preset, |r| Ok(PointReach::new(r)))
            .unwrap_err();
    assert!(err.to_string().contains("--mean-init has 2 values"), "{err}");
    for bad in ["-1,x", "inf", "-1,,0"] {
        assert!(common::Args::try_parse_from(["x", "--out", "o", "--log-std-init", bad]).is_err(), "{bad}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_start_line_says_whether_a_config_file_holds_the_preset() {
    let dir = std::env::temp_dir().join(format!("hippo-rl-describe-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let preset = Preset::fetch();
    let file = dir.join("fetch.json");
    std::fs::write(&file, serde_json::to_string(&HippoConfig::fetch()).unwrap()).unwrap();
    let line = |flags: &[&str]| {
        let args =
            common::Args::parse_from(["x", "--out", "o", "--config", file.to_str().unwrap()].iter().chain(flags));
        let cfg = args.config(&preset.config).unwrap();
        preset.describe(&args, &cfg)
    };
    // the run's own flags (steps, seed, algorithm) are not settings of the file
    let same = line(&["--steps", "5000", "--seed", "3"]);
    assert!(same.contains("(the same as HippoConfig::fetch())"), "{same}");
    std::fs::write(&file, r#"{"n_epochs": 3}"#).unwrap();
    let other = line(&[]);
    assert!(other.contains("(not HippoConfig::fetch())"), "{other}");
    let none = preset.describe(&common::Args::parse_from(["x", "--out", "o"]), &HippoConfig::fetch());
    assert!(none.contains("settings HippoConfig::fetch()"), "{none}");
    assert!(none.contains("networks 64x64, precision f64,"), "{none}");
    // FetchSlide's preset names its widths and precision; the flags say when they replace them
    let slide = Preset::fetch_slide();
    let line = slide.describe(&common::Args::parse_from(["x", "--out", "o"]), &slide.config);
    assert!(line.contains("networks 256x256x256, precision f32, initial log-std -0.5"), "{line}");
    let flags = common::Args::parse_from(["x", "--out", "o", "--hidden", "64,64", "--precision", "f64"]);
    let line = slide.describe(&flags, &slide.config);
    assert!(line.contains("networks 64x64 (--hidden), precision f64 (--precision)"), "{line}");
    // the goal input the command line sets is named, as it changes the preset's settings
    assert!(!line.contains("goal input"), "{line}");
    let flags = common::Args::parse_from(["x", "--out", "o", "--goal-input", "relative"]);
    let line = preset.describe(&flags, &flags.config(&preset.config).unwrap());
    assert!(line.ends_with("goal input the goal's offset (--goal-input)"), "{line}");
    std::fs::remove_dir_all(&dir).unwrap();
}
