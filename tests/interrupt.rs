//! Ctrl-C in the examples: a training run that gets SIGINT finishes the iteration in progress,
//! writes a checkpoint, exits with status 130 and says how to resume; the resumed run ends with the
//! metrics of a run that was never interrupted. The examples' shared code is compiled into this
//! test, and each run is a child process (this test binary again, as in `tests/faults.rs`), so that
//! the signal handler is the examples' own.
#![cfg(all(unix, feature = "plot"))]

#[path = "../examples/common/mod.rs"]
mod common;
mod support;

use clap::Parser;
use hippo_rl::envs::PointReach;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use support::arithmetic_columns;

const CHILD_ARGS: &str = "HIPPO_RL_TEST_INTERRUPT_ARGS";

/// The child: runs the `point_reach` example's training with the arguments in [`CHILD_ARGS`]
/// (tab-separated) and exits as the example would. Does nothing unless the parent sets them.
#[test]
fn child_training_run() {
    let Ok(line) = std::env::var(CHILD_ARGS) else { return };
    let args = common::Args::parse_from(std::iter::once("point_reach").chain(line.split('\t')));
    let result = common::train(&args, "PointReach", |reward| Ok(PointReach::new(reward)));
    let code = match result {
        Ok(()) => 0,
        Err(e) if e.is::<common::Interrupted>() => {
            eprintln!("{e}");
            i32::from(common::INTERRUPTED_EXIT)
        }
        Err(e) => {
            eprintln!("error: {e}");
            1
        }
    };
    std::process::exit(code);
}

fn child<S: AsRef<str>>(args: &[S]) -> Command {
    let mut c = Command::new(std::env::current_exe().unwrap());
    c.args(["--exact", "child_training_run", "--test-threads", "1", "--nocapture"])
        .env(CHILD_ARGS, args.iter().map(AsRef::as_ref).collect::<Vec<_>>().join("\t"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    c
}

fn rows(path: &Path) -> usize {
    std::fs::read_to_string(path).map_or(0, |t| t.lines().count().saturating_sub(1))
}

#[test]
fn sigint_checkpoints_exits_130_and_the_resumed_run_matches_an_uninterrupted_one() {
    let dir = std::env::temp_dir().join(format!("hippo-rl-interrupt-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("config.json");
    std::fs::write(&cfg, r#"{"n_steps": 128, "eval_episodes": 2}"#).unwrap();
    let (a, b): (PathBuf, PathBuf) = (dir.join("a"), dir.join("b"));
    let run = |out: &Path| {
        vec![
            "--steps".to_string(),
            (128 * 60).to_string(),
            "--seed".into(),
            "3".into(),
            "--out".into(),
            out.display().to_string(),
            "--config".into(),
            cfg.display().to_string(),
            "--checkpoint-every".into(),
            "7".into(),
            "--threads".into(),
            "1".into(),
        ]
    };
    let straight = child(&run(&a)).output().unwrap();
    assert!(straight.status.success(), "{}", String::from_utf8_lossy(&straight.stderr));

    // the same run, interrupted after its second iteration (between two periodic checkpoints)
    let mut c = child(&run(&b)).spawn().unwrap();
    let csv = b.join("metrics.csv");
    let t0 = Instant::now();
    while rows(&csv) < 2 {
        assert!(t0.elapsed() < Duration::from_secs(120), "the child never wrote two iterations");
        std::thread::sleep(Duration::from_millis(2));
    }
    let kill = Command::new("kill").args(["-INT", &c.id().to_string()]).status().unwrap();
    assert!(kill.success());
    let status = c.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(c.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert_eq!(status.code(), Some(i32::from(common::INTERRUPTED_EXIT)), "{err}");
    let stopped_at = rows(&csv);
    assert!(stopped_at < 60, "the run stopped before its end ({stopped_at} iterations)");
    assert!(err.contains("stopped by a signal after iteration") && err.contains("resume with `--resume"), "{err}");
    assert!(b.join("checkpoint.safetensors").is_file(), "a checkpoint is written on the way out");
    assert!(!b.join("summary.json").exists(), "an interrupted run writes no summary of a finished run");

    let resumed = child(&["--resume", &b.display().to_string(), "--threads", "2"]).output().unwrap();
    let err = String::from_utf8_lossy(&resumed.stderr);
    assert!(resumed.status.success(), "{err}");
    assert!(err.contains(&format!("at iteration {stopped_at} of 60")), "{err}");
    assert_eq!(arithmetic_columns(&a.join("metrics.csv")), arithmetic_columns(&csv));
    println!("interrupted after {stopped_at} of 60 iterations; the resumed run matches the uninterrupted one");
    std::fs::remove_dir_all(&dir).unwrap();
}
