//! MPI for the `mpi` feature: installing it where it is missing (`cargo xtask setup --mpi`, and
//! `cargo xtask test` before it builds with every feature), and running the MPI test binary under
//! `mpirun` (`cargo xtask mpi -np K -- test`).

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

type Result<T> = std::result::Result<T, String>;

/// The Debian packages that the `mpi` feature builds and runs with: OpenMPI's headers and
/// library, its `mpirun`, and libclang for the bindings that rsmpi generates.
pub const DEBIAN_PACKAGES: [&str; 3] = ["libopenmpi-dev", "openmpi-bin", "libclang-dev"];

/// How long one `mpirun` of the test binary may take before it is taken for hung and killed.
const MPIRUN_LIMIT: Duration = Duration::from_secs(900);

pub const HELP: &str = "\
cargo xtask mpi -np K -- test
  Builds the MPI test binary (tests/mpi.rs, feature mpi) and runs it as a job of K processes.
cargo xtask mpi -np K -- fetch ARGS
  Builds the `fetch` example with features mujoco and mpi, and trains as a job of K processes:
  `mpirun -np K target/release/examples/fetch ARGS` (each process with the same ARGS: its own
  --n-envs actors and --threads threads; rank 0 evaluates and writes --out).
cargo xtask mpi -np 2 -- kill-resume
  A job of 2 (the point_reach example, checkpointing every 2 iterations) loses a rank to SIGKILL
  and resumes with --resume; its metrics must equal those of an uninterrupted job.
cargo xtask mpi -np K -- bench [--steps N]
  Env steps per second of sparse FetchPush (the manipulation preset, no evaluation, 1 actor and
  1 thread per process, N env steps, default 32768) for one process and for a job of K, in one
  run, and their ratio.
Each runs `mpirun -np K` (with --allow-run-as-root and --oversubscribe for OpenMPI, which refuses
root and more processes than cores without them), after installing MPI where it is missing.";

fn runs(cmd: &str, args: &[&str]) -> bool {
    Command::new(cmd).args(args).stdout(Stdio::null()).stderr(Stdio::null()).status().is_ok_and(|s| s.success())
}

/// The Debian packages of [`DEBIAN_PACKAGES`] that are not installed (empty where `dpkg-query`
/// is not there: not a Debian system).
fn missing_debian_packages() -> Vec<&'static str> {
    if !runs("dpkg-query", &["--version"]) {
        return Vec::new();
    }
    DEBIAN_PACKAGES
        .into_iter()
        .filter(|p| {
            let out = Command::new("dpkg-query").args(["-W", "-f=${Status}", p]).output();
            !out.is_ok_and(|o| String::from_utf8_lossy(&o.stdout).contains("install ok installed"))
        })
        .collect()
}

/// Makes sure MPI and libclang are there: on Debian installs the missing packages with
/// `apt-get` (as root; `sudo` otherwise); elsewhere checks for `mpicc` and `mpirun` and says what
/// to install.
pub fn ensure() -> Result<()> {
    let missing = missing_debian_packages();
    if !missing.is_empty() {
        println!("xtask: setup: installing {} (for the mpi feature) with apt-get", missing.join(", "));
        let root =
            Command::new("id").arg("-u").output().is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "0");
        let apt = |args: &[&str]| -> bool {
            let mut c = if root { Command::new("apt-get") } else { Command::new("sudo") };
            if !root {
                c.arg("apt-get");
            }
            c.env("DEBIAN_FRONTEND", "noninteractive").args(args).status().is_ok_and(|s| s.success())
        };
        let mut install = vec!["install", "-y", "--no-install-recommends"];
        install.extend(&missing);
        // a fresh machine's package lists may be stale or empty: update once and try again
        let installed = apt(&install) || (apt(&["update"]) && apt(&install));
        if !installed {
            return Err(format!(
                "apt-get could not install {}; install them yourself (the mpi feature needs an MPI \
                 library, its mpirun and libclang)",
                missing.join(" ")
            ));
        }
    }
    for tool in ["mpicc", "mpirun"] {
        if !runs(tool, &["--version"]) {
            return Err(format!(
                "`{tool}` not found: the mpi feature needs an MPI implementation (OpenMPI or MPICH) \
                 with its compiler wrapper and launcher on PATH, and libclang (on Debian: apt-get \
                 install {})",
                DEBIAN_PACKAGES.join(" ")
            ));
        }
    }
    Ok(())
}

/// `mpirun` and the flags it needs here: OpenMPI refuses to run as root without
/// `--allow-run-as-root`, and more processes than cores without `--oversubscribe`.
pub fn mpirun(np: usize) -> Command {
    let mut c = Command::new("mpirun");
    let version = Command::new("mpirun").arg("--version").output().map(|o| o.stdout).unwrap_or_default();
    if String::from_utf8_lossy(&version).contains("Open MPI") {
        c.args(["--allow-run-as-root", "--oversubscribe"]);
    }
    c.args(["-np", &np.to_string()]);
    c
}

/// Builds the MPI test binary with `cargo_args` (which must turn the `mpi` feature on) and
/// returns its path.
pub fn build_test_binary(root: &Path, cargo: impl Fn() -> Command, cargo_args: &[&str]) -> Result<PathBuf> {
    let out = cargo()
        .current_dir(root)
        .args(["test", "--test", "mpi", "--no-run", "--message-format=json"])
        .args(cargo_args)
        .stderr(Stdio::inherit())
        .output()
        .map_err(|e| format!("cannot run cargo: {e}"))?;
    if !out.status.success() {
        return Err("building the MPI test binary failed".into());
    }
    executable_of(&String::from_utf8_lossy(&out.stdout), "mpi")
        .ok_or_else(|| "cargo built no test binary named `mpi`".to_string())
}

/// The `"executable"` of the artifact of test target `name` in cargo's JSON messages.
fn executable_of(messages: &str, name: &str) -> Option<PathBuf> {
    let target = format!("\"name\":\"{name}\"");
    messages.lines().filter(|l| l.contains("\"reason\":\"compiler-artifact\"") && l.contains(&target)).find_map(|l| {
        let start = l.find("\"executable\":\"")? + "\"executable\":\"".len();
        let end = start + l[start..].find('"')?;
        Some(PathBuf::from(&l[start..end]))
    })
}

/// Runs the MPI test binary as a job of `np` processes; fails if any rank fails, or if the job
/// runs past [`MPIRUN_LIMIT`] (taken as hung, and killed).
pub fn run_test(binary: &Path, np: usize) -> Result<()> {
    println!("xtask: mpirun -np {np} {}", binary.display());
    let mut child = mpirun(np).arg(binary).spawn().map_err(|e| format!("cannot run mpirun: {e}"))?;
    let start = Instant::now();
    loop {
        match child.try_wait().map_err(|e| format!("waiting for mpirun: {e}"))? {
            Some(status) if status.success() => return Ok(()),
            Some(status) => return Err(format!("the MPI test failed under mpirun -np {np} ({status})")),
            None if start.elapsed() > MPIRUN_LIMIT => {
                let _ = child.kill();
                let _ = child.wait();
                return Err(format!(
                    "the MPI test under mpirun -np {np} ran past {} s and was killed (a rank hung?)",
                    MPIRUN_LIMIT.as_secs()
                ));
            }
            None => std::thread::sleep(Duration::from_millis(200)),
        }
    }
}

/// `cargo xtask mpi -np K -- test | fetch ARGS | bench [--steps N]`.
pub fn run(root: &Path, cargo: impl Fn() -> Command, args: &[OsString]) -> Result<ExitCode> {
    let args: Vec<String> = args.iter().map(|a| a.to_string_lossy().into_owned()).collect();
    let (np, what, rest) = parse(&args)?;
    match what.as_str() {
        "test" if rest.is_empty() => {
            ensure()?;
            let binary = build_test_binary(root, cargo, &["--release", "--features", "mpi"])?;
            run_test(&binary, np)?;
            Ok(ExitCode::SUCCESS)
        }
        "fetch" => {
            let fetch = build_fetch(root, &cargo)?;
            println!("xtask: mpirun -np {np} {} {}", fetch.display(), rest.join(" "));
            let status = mpirun(np).arg(&fetch).args(&rest).status().map_err(|e| format!("cannot run mpirun: {e}"))?;
            Ok(if status.success() { ExitCode::SUCCESS } else { ExitCode::FAILURE })
        }
        "help" => {
            println!("{HELP}");
            Ok(ExitCode::SUCCESS)
        }
        "kill-resume" if rest.is_empty() && np == 2 => {
            ensure()?;
            let example = build_example(root, &cargo, "mpi", "point_reach")?;
            kill_and_resume(&example, &root.join("target/mpi-kill-resume"))?;
            Ok(ExitCode::SUCCESS)
        }
        "bench" => {
            let steps = match rest.as_slice() {
                [] => 32_768,
                [flag, n] if flag == "--steps" => {
                    n.parse().map_err(|_| format!("--steps takes a number, not `{n}`"))?
                }
                _ => return Err(format!("usage:\n{HELP}")),
            };
            bench(root, &cargo, np, steps)?;
            Ok(ExitCode::SUCCESS)
        }
        _ => Err(format!("usage:\n{HELP}")),
    }
}

/// Setup (MuJoCo, MPI) when needed, then the `fetch` example built with features mujoco and mpi.
fn build_fetch(root: &Path, cargo: &impl Fn() -> Command) -> Result<PathBuf> {
    crate::setup(root, false)?;
    ensure()?;
    build_example(root, cargo, "mujoco,mpi", "fetch")
}

/// `cargo build --release --features FEATURES --example EXAMPLE`; returns the binary's path.
fn build_example(root: &Path, cargo: &impl Fn() -> Command, features: &str, example: &str) -> Result<PathBuf> {
    let status = cargo()
        .current_dir(root)
        .args(["build", "--release", "--features", features, "--example", example])
        .status()
        .map_err(|e| format!("cannot run cargo: {e}"))?;
    if !status.success() {
        return Err(format!("building the {example} example with features {features} failed"));
    }
    Ok(root.join("target/release/examples").join(example))
}

/// One process, then a job of `np`, on sparse FetchPush; prints each one's env steps per second
/// (from its summary.json) and the ratio.
fn bench(root: &Path, cargo: &impl Fn() -> Command, np: usize, steps: u64) -> Result<()> {
    let fetch = build_fetch(root, cargo)?;
    let dir = root.join("runs/mpi-bench");
    std::fs::create_dir_all(&dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    // the manipulation preset with no evaluation: the figure is training speed alone
    let mut cfg = hippo_rl::config::HippoConfig::fetch_manipulation();
    cfg.eval_episodes = 0;
    let config = dir.join("config.json");
    std::fs::write(&config, serde_json::to_string(&cfg).map_err(|e| e.to_string())?)
        .map_err(|e| format!("cannot write {}: {e}", config.display()))?;
    let run = |k: usize| -> Result<f64> {
        let out = dir.join(format!("np{k}"));
        let _ = std::fs::remove_dir_all(&out);
        let mut args: Vec<OsString> =
            ["--task", "push", "--algo", "hippo", "--reward", "sparse", "--seed", "1"].map(OsString::from).to_vec();
        args.extend(["--steps".into(), steps.to_string().into(), "--threads".into(), "1".into()]);
        args.extend(["--n-envs".into(), "1".into(), "--log-std-init".into(), "-0.5".into()]);
        args.extend(["--config".into(), config.clone().into_os_string(), "--out".into(), out.clone().into_os_string()]);
        let mut c = if k == 1 {
            Command::new(&fetch)
        } else {
            let mut c = mpirun(k);
            c.arg(&fetch);
            c
        };
        let status = c.args(&args).stdout(Stdio::null()).status().map_err(|e| format!("cannot run the bench: {e}"))?;
        if !status.success() {
            return Err(format!("the bench run of {k} process(es) failed ({status})"));
        }
        let text = std::fs::read_to_string(out.join("summary.json")).map_err(|e| e.to_string())?;
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| e.to_string())?;
        v["env_steps_per_s"].as_f64().ok_or_else(|| "summary.json has no env_steps_per_s".to_string())
    };
    println!(
        "xtask: mpi bench: sparse FetchPush, manipulation preset, no evaluation, {steps} env steps, 1 actor and 1 thread per process"
    );
    let one = run(1)?;
    println!("  1 process:    {one:8.0} env steps/s");
    let job = run(np)?;
    println!("  {np} processes: {job:8.0} env steps/s");
    println!("  ratio: {:.2}x (runs in {})", job / one, dir.display());
    Ok(())
}

fn parse(args: &[String]) -> Result<(usize, String, Vec<String>)> {
    match args {
        [flag, k, dashdash, what, rest @ ..] if flag == "-np" && dashdash == "--" => {
            let np: usize = k.parse().map_err(|_| format!("-np takes a number of processes, not `{k}`"))?;
            if np == 0 {
                return Err("-np must be at least 1".into());
            }
            Ok((np, what.clone(), rest.to_vec()))
        }
        _ => Err(format!("usage:\n{HELP}")),
    }
}

/// A job that loses a rank to SIGKILL and resumes: `mpirun -np 2` of the `point_reach` example at
/// `example` (built with the mpi feature) checkpointing every 2 iterations, once uninterrupted and
/// once with one rank killed after a few checkpoints and the job resumed with `--resume`; the two
/// `metrics.csv` must agree in every column but the wall-clock ones.
pub fn kill_and_resume(example: &Path, dir: &Path) -> Result<()> {
    let _ = std::fs::remove_dir_all(dir);
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let (whole, cut) = (dir.join("whole"), dir.join("killed"));
    let args = |out: &Path| -> Vec<OsString> {
        let mut a: Vec<OsString> =
            ["--algo", "hippo", "--reward", "sparse", "--steps", "163840", "--seed", "3"].map(OsString::from).to_vec();
        a.extend(["--threads", "1", "--checkpoint-every", "2", "--out"].map(OsString::from));
        a.push(out.as_os_str().to_owned());
        a
    };
    let quiet = |c: &mut Command| {
        c.stdout(Stdio::null()).stderr(Stdio::null());
    };
    println!("xtask: mpi: a job of 2 that loses a rank to SIGKILL resumes exactly (point_reach)");
    let mut c = mpirun(2);
    c.arg(example).args(args(&whole));
    quiet(&mut c);
    if !c.status().is_ok_and(|s| s.success()) {
        return Err("the uninterrupted job failed".into());
    }
    let mut c = mpirun(2);
    c.arg(example).args(args(&cut));
    quiet(&mut c);
    let mut job = c.spawn().map_err(|e| format!("cannot run mpirun: {e}"))?;
    // wait for rank 1's second checkpoint (iteration 4) and a few more iterations
    let start = Instant::now();
    let rows = |p: &Path| std::fs::read_to_string(p).map_or(0, |t| t.lines().count());
    while !(cut.join("checkpoint.rank-1.prev.safetensors").is_file() && rows(&cut.join("metrics.csv")) > 6) {
        if job.try_wait().map_err(|e| e.to_string())?.is_some() {
            return Err("the job to be killed ended before it was killed".into());
        }
        if start.elapsed() > MPIRUN_LIMIT {
            let _ = job.kill();
            return Err("the job to be killed made no checkpoints in time".into());
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let children = Command::new("pgrep").args(["-P", &job.id().to_string()]).output().map_err(|e| e.to_string())?;
    let victim = String::from_utf8_lossy(&children.stdout).lines().filter_map(|l| l.trim().parse::<u32>().ok()).max();
    let Some(victim) = victim else {
        let _ = job.kill();
        return Err("no rank process found under mpirun".into());
    };
    let killed_at = rows(&cut.join("metrics.csv")).saturating_sub(1);
    if !Command::new("kill").args(["-KILL", &victim.to_string()]).status().is_ok_and(|s| s.success()) {
        let _ = job.kill();
        return Err(format!("cannot kill process {victim}"));
    }
    let status = job.wait().map_err(|e| e.to_string())?;
    if status.success() {
        return Err("the job went on after one of its ranks was killed".into());
    }
    let mut c = mpirun(2);
    c.arg(example).args(["--resume".as_ref(), cut.as_os_str(), "--threads".as_ref(), "1".as_ref()]);
    quiet(&mut c);
    if !c.status().is_ok_and(|s| s.success()) {
        return Err("the resumed job failed".into());
    }
    let (a, b) = (arithmetic(&whole.join("metrics.csv"))?, arithmetic(&cut.join("metrics.csv"))?);
    if a != b {
        let at = a.iter().zip(&b).position(|(x, y)| x != y).unwrap_or(a.len().min(b.len()));
        return Err(format!("the resumed job's metrics differ from the uninterrupted one's at row {at}"));
    }
    println!(
        "xtask: mpi: killed process {victim} after {killed_at} iterations; resumed, {} iterations identical to the uninterrupted job",
        a.len().saturating_sub(1)
    );
    Ok(())
}

/// A `metrics.csv` without its wall-clock columns (`*_s`, `*_mib`, `env_steps_per_s`).
fn arithmetic(path: &Path) -> Result<Vec<Vec<String>>> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let keep: Vec<bool> =
        head.iter().map(|c| !(c.ends_with("_s") || c.ends_with("_mib") || *c == "env_steps_per_s")).collect();
    let row =
        |l: &str| -> Vec<String> { l.split(',').zip(&keep).filter(|(_, k)| **k).map(|(c, _)| c.to_string()).collect() };
    Ok(std::iter::once(row(&head.join(","))).chain(lines.map(row)).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_command_line_takes_a_count_and_a_task() {
        let a = |s: &[&str]| s.iter().map(|x| x.to_string()).collect::<Vec<_>>();
        assert_eq!(parse(&a(&["-np", "2", "--", "test"])).unwrap(), (2, "test".to_string(), vec![]));
        let (np, what, rest) = parse(&a(&["-np", "3", "--", "fetch", "--task", "push"])).unwrap();
        assert_eq!((np, what.as_str(), rest), (3, "fetch", a(&["--task", "push"])));
        assert!(parse(&a(&["-np", "0", "--", "test"])).is_err());
        assert!(parse(&a(&["-np", "two", "--", "test"])).is_err());
        assert!(parse(&a(&["-np", "2", "test"])).is_err());
    }

    #[test]
    fn the_test_binary_is_found_in_cargos_messages() {
        let msgs = concat!(
            r#"{"reason":"compiler-artifact","target":{"kind":["lib"],"name":"hippo_rl"},"executable":null}"#,
            "\n",
            r#"{"reason":"compiler-artifact","target":{"kind":["test"],"name":"mpi"},"executable":"/x/target/release/deps/mpi-0abc"}"#,
            "\n",
            r#"{"reason":"build-finished","success":true}"#,
        );
        assert_eq!(executable_of(msgs, "mpi"), Some(PathBuf::from("/x/target/release/deps/mpi-0abc")));
        assert_eq!(executable_of(msgs, "other"), None);
    }
}
