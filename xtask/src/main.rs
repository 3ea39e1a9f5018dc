//! Project tasks for hippo-rl, run as `cargo xtask <task>` (an alias in .cargo/config.toml).
//!
//! - `setup`: fetch MuJoCo 3.17.0's shared library and the Fetch robot assets into
//!   `third_party/` (see docs/fetch_reach.md, "Setup");
//! - `test`: setup when needed (MPI too), then the full test suite, `cargo test --all-features`,
//!   and the MPI test under `mpirun`;
//! - `mpi`: the MPI test as a job of `K` processes ([`mpi`]);
//! - `fetch-reach`: setup when needed, then train HIPPO on FetchReach;
//! - `fetch`: the same for any Fetch task (`--task reach|push|slide|pick-and-place`).
//!
//! The report generator of `cargo xtask reproduce` imports in one direction only, from the leaves
//! up: [`grid`] (runs, presets, ablations) and [`metrics`] (a run's curves) and [`verdict`] (pure
//! verdict functions) import no other module; [`records`] (what a run folder records,
//! `results.json`) imports those three; [`render`] (what every report shares) imports `grid` and
//! `metrics`; the grids' reports [`report`] (FetchReach), [`manipulation`] and [`bit_flip`] import
//! the modules below them and never each other; [`reproduce`] (the command line and the
//! scheduling) imports them all, and nothing imports it. [`screens`] uses `metrics` only;
//! [`aim`] uses [`gripper`] and [`episodes_csv`], and `gripper` `episodes_csv`.
//!
//! Only std: the downloads go through `python3 -m pip download`, the unpacking through
//! python3's zipfile module.

use std::collections::BTreeSet;
use std::ffi::OsString;
use std::fs;
use std::io::ErrorKind;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};

const MUJOCO_VERSION: &str = "3.17.0";
const GYM_ROBOTICS_VERSION: &str = "1.4.2";
/// Relative to the repository root; .cargo/config.toml points the two variables below here.
const THIRD_PARTY: &str = "third_party";
const MUJOCO_LIB_DIR: &str = "mujoco-3.17.0/lib";
const ASSETS_DIR: &str = "fetch-assets";
const MARKER: &str = ".setup-complete";
const MUJOCO_VAR: &str = "MUJOCO_DYNAMIC_LINK_DIR";
const ASSETS_VAR: &str = "HIPPO_RL_FETCH_ASSETS";
const PYTHON_VAR: &str = "HIPPO_RL_PYTHON";

const FETCH_REACH_DEFAULTS: [(&str, &str); 5] = [
    ("--algo", "hippo"),
    ("--reward", "sparse"),
    ("--steps", "100000"),
    ("--seed", "1"),
    ("--out", "runs/fetch_reach"),
];

const FETCH_DEFAULTS: [(&str, &str); 4] =
    [("--algo", "hippo"), ("--reward", "sparse"), ("--steps", "100000"), ("--seed", "1")];

const HELP: &str = "\
Project tasks for hippo-rl.

Usage: cargo xtask <TASK> [ARGS]

Tasks:
  setup [--force | --mpi]    Fetch MuJoCo 3.17.0 (Python wheel `mujoco==3.17.0`) and the Fetch robot
                             assets (`gymnasium-robotics==1.4.2`) into third_party/ with
                             `python3 -m pip download`. A no-op once done; --force redoes it.
                             Uses your own copies instead when MUJOCO_DYNAMIC_LINK_DIR /
                             HIPPO_RL_FETCH_ASSETS are set in the environment. --mpi also
                             installs MPI and libclang for the mpi feature where they are missing
                             (on Debian with apt-get: libopenmpi-dev openmpi-bin libclang-dev).
  test [-- CARGO_TEST_ARGS]  Setup (MPI included) when needed, then `cargo test --all-features
                             [CARGO_TEST_ARGS]`; without CARGO_TEST_ARGS also the MPI test under
                             `mpirun -np 1` and `-np 2`, a two-process job killed and resumed, the
                             API check and the package check.
  mpi -np K -- test|fetch|bench|kill-resume
                             Under mpirun: the MPI test (tests/mpi.rs), the fetch example, its
                             speed-up over one process, or a job that loses a rank and resumes
                             (`cargo xtask mpi -np 2 -- help` for each).
  api [--bless]              The public API of hippo-rl (rustdoc JSON, every feature: MPI is
                             installed first where missing, as for `test`) against the committed
                             docs/api/hippo-rl.txt; a difference fails. `--bless` rewrites it.
  package-check              Package the crate, build a crate outside the repository against the
                             unpacked package (feature mujoco) and train one FetchReach iteration
                             with no HIPPO_RL_FETCH_ASSETS and no LD_LIBRARY_PATH.
  fetch-reach [-- ARGS]      Setup when needed, then train on FetchReach:
                             `cargo run --release --features mujoco --example fetch_reach --
                             --algo hippo --reward sparse --steps 100000 --seed 1
                             --out runs/fetch_reach [ARGS]` (ARGS override these defaults;
                             with `--resume DIR` none are added: the run keeps its settings).
  fetch [-- ARGS]            Setup when needed, then train on any Fetch task: the `fetch` example
                             with `--task reach|push|slide|pick-and-place` (default reach) and
                             the same defaults, output in runs/fetch_TASK unless --out is given,
                             e.g. `cargo xtask fetch -- --task push --steps 2000000`.
  reproduce [ARGS]           PPO vs HIPPO on dense and sparse FetchReach over several seeds, and
                             the ablations: runs/reproduce/{results.md,figure.svg}
                             (`cargo xtask reproduce --help` for the presets and flags).
  screens DIR [--compare A B]...
                             The table and figure of a folder of screening runs (each sub-folder a
                             run with metrics.csv and config.json): DIR/screens.md, DIR/figure.svg;
                             --compare adds runs A-sN against B-sN, seed by seed, with an exact
                             permutation test of the means.
  aim FILE...                Where a policy sends the object: from the evaluate example's
                             --episodes-csv files, the angle off the goal's direction, the
                             distance moved against the distance to the goal, and how the
                             displacement follows the goal, as a table; for Fetch object tasks
                             also where the gripper went (a second table).
  help                       Print this help.

Environment:
  MUJOCO_DYNAMIC_LINK_DIR    absolute path of the lib/ folder of your own MuJoCo 3.17.0
  HIPPO_RL_FETCH_ASSETS      absolute path of your own copy of gymnasium-robotics' assets/
                             (with fetch/, stls/fetch/ and textures/)
  HIPPO_RL_PYTHON            the Python 3 (with pip) that setup runs; default `python3`

See docs/fetch_reach.md for details.
";

type Result<T> = std::result::Result<T, String>;

mod aim;
mod api;
mod bit_flip;
mod episodes_csv;
mod grid;
mod gripper;
mod manipulation;
mod metrics;
mod mpi;
mod package_check;
mod records;
mod render;
mod report;
mod reproduce;
mod screens;
mod verdict;

fn main() -> ExitCode {
    let mut args = std::env::args_os().skip(1);
    let task = args.next().map(|a| a.to_string_lossy().into_owned());
    let rest: Vec<OsString> = args.collect();
    let root = repo_root();
    let result = match task.as_deref() {
        None | Some("help" | "--help" | "-h") => {
            print!("{HELP}");
            return ExitCode::SUCCESS;
        }
        Some("setup") => match rest.iter().map(|a| a.to_str()).collect::<Vec<_>>().as_slice() {
            [] => setup(&root, false).map(|_| ExitCode::SUCCESS),
            [Some("--force")] => setup(&root, true).map(|_| ExitCode::SUCCESS),
            [Some("--mpi")] => setup(&root, false).and_then(|_| mpi::ensure()).map(|_| ExitCode::SUCCESS),
            _ => return usage_error("`setup` takes no arguments but --force or --mpi"),
        },
        Some("mpi") => mpi::run(&root, cargo, &rest),
        Some("test") => test(&root, strip_dashdash(rest)),
        Some("package-check") => package_check::run(&root).map(|()| ExitCode::SUCCESS),
        Some("api") => match rest.iter().map(|a| a.to_str()).collect::<Vec<_>>().as_slice() {
            // the listing builds every feature, mpi's too: on a bare machine it needs MPI first
            [] => mpi::ensure().and_then(|()| api::run(&root, false)).map(|()| ExitCode::SUCCESS),
            [Some("--bless")] => mpi::ensure().and_then(|()| api::run(&root, true)).map(|()| ExitCode::SUCCESS),
            _ => return usage_error("`api` takes no arguments but --bless"),
        },
        Some("fetch-reach") => fetch_reach(&root, strip_dashdash(rest)),
        Some("fetch") => fetch(&root, strip_dashdash(rest)),
        Some("reproduce") => reproduce::run(&root, strip_dashdash(rest)),
        Some("aim") => {
            let args: Vec<String> = rest.iter().map(|a| a.to_string_lossy().into_owned()).collect();
            aim::run(&args).map(|()| ExitCode::SUCCESS)
        }
        Some("screens") => {
            let args: Vec<String> = rest.iter().map(|a| a.to_string_lossy().into_owned()).collect();
            screens::run(&args).map(|()| ExitCode::SUCCESS)
        }
        Some(other) => return usage_error(&format!("unknown task `{other}`")),
    };
    match result {
        Ok(code) => code,
        Err(msg) => {
            eprintln!("xtask: error: {msg}");
            ExitCode::FAILURE
        }
    }
}

fn usage_error(msg: &str) -> ExitCode {
    eprintln!(
        "xtask: error: {msg} (tasks: setup, test, mpi, api, fetch-reach, fetch, reproduce, screens; see `cargo xtask --help`)"
    );
    ExitCode::from(2)
}

/// `cargo xtask test -- --lib` and `cargo xtask test --lib` mean the same.
fn strip_dashdash(mut args: Vec<OsString>) -> Vec<OsString> {
    if args.first().is_some_and(|a| a == "--") {
        args.remove(0);
    }
    args
}

/// The workspace root: the parent of this crate's folder.
fn repo_root() -> PathBuf {
    let xtask_dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    xtask_dir.parent().unwrap_or(xtask_dir).to_path_buf()
}

fn cargo() -> Command {
    Command::new(std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into()))
}

// ---------------------------------------------------------------------------------------------
// setup

/// One thing setup fetches.
struct Component {
    /// The pip requirement, also its line prefix in the marker.
    spec: String,
    /// What it is, for messages.
    what: &'static str,
    /// The variable that points cargo at it.
    var: &'static str,
    /// Where setup puts it, relative to third_party/.
    dir: &'static str,
    /// The folder (relative to third_party/) that setup replaces as a whole.
    top: &'static str,
    /// The wheel's file name prefix in pip's download folder.
    wheel_prefix: String,
    /// (member or member-folder prefix in the wheel, destination relative to third_party/).
    members: Vec<(String, String)>,
    /// Files (relative to `dir`) that must be there for the copy to be usable.
    required: &'static [&'static str],
}

fn components() -> [Component; 2] {
    let assets = "gymnasium_robotics/envs/assets";
    [
        Component {
            spec: format!("mujoco=={MUJOCO_VERSION}"),
            what: "MuJoCo",
            var: MUJOCO_VAR,
            dir: MUJOCO_LIB_DIR,
            top: "mujoco-3.17.0",
            wheel_prefix: format!("mujoco-{MUJOCO_VERSION}-"),
            members: vec![(
                format!("mujoco/libmujoco.so.{MUJOCO_VERSION}"),
                format!("{MUJOCO_LIB_DIR}/libmujoco.so.{MUJOCO_VERSION}"),
            )],
            required: &["libmujoco.so"],
        },
        Component {
            spec: format!("gymnasium-robotics=={GYM_ROBOTICS_VERSION}"),
            what: "Fetch assets",
            var: ASSETS_VAR,
            dir: ASSETS_DIR,
            top: ASSETS_DIR,
            wheel_prefix: format!("gymnasium_robotics-{GYM_ROBOTICS_VERSION}-"),
            members: vec![
                (format!("{assets}/fetch/"), format!("{ASSETS_DIR}/fetch/")),
                (format!("{assets}/stls/fetch/"), format!("{ASSETS_DIR}/stls/fetch/")),
                (format!("{assets}/textures/"), format!("{ASSETS_DIR}/textures/")),
            ],
            required: &[
                "fetch/reach.xml",
                "fetch/push.xml",
                "fetch/slide.xml",
                "fetch/pick_and_place.xml",
                "fetch/robot.xml",
                "fetch/shared.xml",
            ],
        },
    ]
}

/// Makes sure MuJoCo and the Fetch assets are there, fetching what is missing.
pub(crate) fn setup(root: &Path, force: bool) -> Result<()> {
    let tp = root.join(THIRD_PARTY);
    let comps = components();

    // A variable that differs from the default of .cargo/config.toml was set by the user.
    let mut ours = Vec::new();
    for c in &comps {
        let default = tp.join(c.dir);
        match std::env::var_os(c.var).map(PathBuf::from) {
            Some(dir) if !same_path(&dir, &default) => {
                check_user_dir(c, &dir)?;
                println!("xtask: setup: using your own {} from {} = {}", c.what, c.var, dir.display());
            }
            _ => ours.push(c),
        }
    }
    if ours.is_empty() {
        println!("xtask: setup: nothing to fetch (both come from your environment)");
        return Ok(());
    }

    let marker = tp.join(MARKER);
    let old_lines = fs::read_to_string(&marker).unwrap_or_default();
    let done = |c: &Component| !force && component_done(&tp, &old_lines, c);
    let todo: Vec<&Component> = ours.iter().copied().filter(|c| !done(c)).collect();
    if todo.is_empty() {
        let have: Vec<String> = ours.iter().map(|c| format!("{THIRD_PARTY}/{}", c.dir)).collect();
        println!("xtask: setup already done ({}); `cargo xtask setup --force` redoes it", have.join(", "));
        return Ok(());
    }

    if todo.iter().any(|c| c.var == MUJOCO_VAR) && std::env::consts::OS != "linux" {
        return Err(format!(
            "`cargo xtask setup` fetches MuJoCo only on Linux (this is {}). Install MuJoCo \
             {MUJOCO_VERSION} from its GitHub releases and set {MUJOCO_VAR} to the absolute path \
             of its lib/ folder, then rerun.",
            std::env::consts::OS
        ));
    }
    let python = python()?;

    // From here on, an interrupted setup must be redone: the marker goes first, comes back last.
    match fs::remove_file(&marker) {
        Err(e) if e.kind() != ErrorKind::NotFound => {
            return Err(format!("cannot remove {}: {e}", marker.display()));
        }
        _ => {}
    }

    let tmp = TempDir::new(&tp)?;
    let specs: Vec<&str> = todo.iter().map(|c| c.spec.as_str()).collect();
    println!("xtask: setup: downloading {} with pip", specs.join(" and "));
    let status = Command::new(&python)
        .args(["-m", "pip", "download", "--no-deps", "--only-binary=:all:"])
        .args(["--disable-pip-version-check", "--progress-bar", "off", "-d"])
        .arg(&tmp.0)
        .args(&specs)
        .stdin(Stdio::null())
        .status()
        .map_err(|e| format!("cannot run {}: {e}", python.to_string_lossy()))?;
    if !status.success() {
        return Err(format!(
            "pip could not download {} (see pip's messages above).\n  \
             - check the network and pip's index settings (PIP_INDEX_URL, pip.conf, proxies);\n  \
             - the mujoco {MUJOCO_VERSION} wheel exists only for some CPython versions and \
             platforms, and pip picks the one for this interpreter: {PYTHON_VAR}=/path/to/python3 \
             picks another;\n{}",
            specs.join(" and "),
            skip_download()
        ));
    }

    // Unpack into a staging folder, then swap each component's folder in as a whole.
    let staging = tp.join(".staging");
    remove_path(&staging)?;
    fs::create_dir_all(&staging).map_err(|e| format!("cannot create {}: {e}", staging.display()))?;
    let mut new_lines = String::new();
    for c in &todo {
        let wheel = find_wheel(&tmp.0, &c.wheel_prefix)?;
        let mut files = unzip(&python, &wheel, &staging, &c.members)?;
        if c.var == MUJOCO_VAR {
            let link = staging.join(c.dir).join("libmujoco.so");
            symlink(&format!("libmujoco.so.{MUJOCO_VERSION}"), &link)
                .map_err(|e| format!("cannot create the symlink {}: {e}", link.display()))?;
            files.push(format!("{}/libmujoco.so", c.dir));
        }
        for req in c.required {
            let f = staging.join(c.dir).join(req);
            if !f.is_file() {
                return Err(format!(
                    "{} does not hold what setup expected: no {}/{req} after unpacking",
                    wheel.display(),
                    c.dir
                ));
            }
        }
        let (from, to) = (staging.join(c.top), tp.join(c.top));
        remove_path(&to)?;
        fs::rename(&from, &to).map_err(|e| format!("cannot move {} to {}: {e}", from.display(), to.display()))?;
        files.sort();
        for f in files {
            new_lines.push_str(&format!("{}\t{f}\n", c.spec));
        }
        println!("xtask: setup: unpacked {} into {}", c.spec, tp.join(c.dir).display());
    }
    remove_path(&staging)?;

    // The marker, last: the lines of what was already there, then the new ones.
    let redone: BTreeSet<&str> = todo.iter().map(|c| c.spec.as_str()).collect();
    let mut text = String::from(
        "# Written last by `cargo xtask setup`: each line is a fetched package and a file it put \
         here.\n# Delete this file (or run `cargo xtask setup --force`) to redo the setup.\n",
    );
    for line in old_lines.lines().filter(|l| !l.starts_with('#')) {
        let spec = line.split('\t').next().unwrap_or("");
        if ours.iter().any(|c| c.spec == spec) && !redone.contains(spec) {
            text.push_str(line);
            text.push('\n');
        }
    }
    text.push_str(&new_lines);
    fs::write(&marker, text).map_err(|e| format!("cannot write {}: {e}", marker.display()))?;
    println!("xtask: setup complete");
    Ok(())
}

/// The marker names this component (at its version) and every file it listed is there.
fn component_done(tp: &Path, marker: &str, c: &Component) -> bool {
    let files: Vec<&str> =
        marker.lines().filter_map(|l| l.split_once('\t')).filter(|(spec, _)| *spec == c.spec).map(|(_, f)| f).collect();
    !files.is_empty()
        && files.iter().all(|f| tp.join(f).is_file())
        && c.required.iter().all(|f| tp.join(c.dir).join(f).is_file())
}

fn check_user_dir(c: &Component, dir: &Path) -> Result<()> {
    let unset = format!("fix it, or unset {} to let `cargo xtask setup` fetch {} into {THIRD_PARTY}/", c.var, c.what);
    if !dir.is_absolute() {
        return Err(format!("{} = {} must be an absolute path; {unset}", c.var, dir.display()));
    }
    if !dir.is_dir() {
        return Err(format!("{} = {} is not a folder; {unset}", c.var, dir.display()));
    }
    for req in c.required {
        if !dir.join(req).is_file() {
            return Err(format!("{} = {} has no {req}; {unset}", c.var, dir.display()));
        }
    }
    if c.var == MUJOCO_VAR && !dir.join(format!("libmujoco.so.{MUJOCO_VERSION}")).exists() {
        println!(
            "xtask: warning: {} has no libmujoco.so.{MUJOCO_VERSION}; mujoco-rs needs MuJoCo \
             {MUJOCO_VERSION} exactly",
            dir.display()
        );
    }
    Ok(())
}

fn same_path(a: &Path, b: &Path) -> bool {
    a == b || matches!((a.canonicalize(), b.canonicalize()), (Ok(x), Ok(y)) if x == y)
}

/// The Python that runs pip: $HIPPO_RL_PYTHON or python3, checked to have pip.
fn python() -> Result<OsString> {
    let python = std::env::var_os(PYTHON_VAR).filter(|p| !p.is_empty()).unwrap_or_else(|| "python3".into());
    let shown = python.to_string_lossy().into_owned();
    let why = "`cargo xtask setup` downloads MuJoCo and the Fetch assets with `python3 -m pip download`";
    match Command::new(&python).arg("--version").stdout(Stdio::null()).stderr(Stdio::null()).status() {
        Ok(s) if s.success() => {}
        Ok(s) => {
            return Err(format!(
                "`{shown} --version` failed ({s}); {why}.\n  - set {PYTHON_VAR} to a working Python 3 with pip;\n{}",
                skip_download()
            ));
        }
        Err(e) if e.kind() == ErrorKind::NotFound => {
            return Err(format!(
                "`{shown}` not found; {why}.\n  - install Python 3 and pip (e.g. `apt-get install python3 \
                 python3-pip`), or set {PYTHON_VAR} to one;\n{}",
                skip_download()
            ));
        }
        Err(e) => return Err(format!("cannot run `{shown}` ({e}); {why}.\n{}", skip_download())),
    }
    let pip_ok = Command::new(&python)
        .args(["-m", "pip", "--version"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !pip_ok {
        return Err(format!(
            "`{shown}` has no pip (`{shown} -m pip` fails); {why}.\n  - install pip for it (e.g. \
             `apt-get install python3-pip`, or `{shown} -m ensurepip --user`), or set {PYTHON_VAR} to a \
             Python 3 with pip;\n{}",
            skip_download()
        ));
    }
    Ok(python)
}

/// The last bullet of every download error: how to do without the download.
fn skip_download() -> String {
    format!(
        "  - or skip the download: set {MUJOCO_VAR} to the lib/ folder of a MuJoCo {MUJOCO_VERSION} install \
         and {ASSETS_VAR} to gymnasium-robotics {GYM_ROBOTICS_VERSION}'s gymnasium_robotics/envs/assets \
         folder (absolute paths; see docs/fetch_reach.md)"
    )
}

fn find_wheel(dir: &Path, prefix: &str) -> Result<PathBuf> {
    let entries = fs::read_dir(dir).map_err(|e| format!("cannot read {}: {e}", dir.display()))?;
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with(prefix) && name.ends_with(".whl") {
            return Ok(entry.path());
        }
    }
    Err(format!("pip reported success but left no {prefix}*.whl in {}", dir.display()))
}

/// Unpacks the wheel's `members` (a member, or a folder when it ends in `/`) under `dest`
/// with python3's zipfile; returns the files written, relative to `dest`.
fn unzip(python: &OsString, wheel: &Path, dest: &Path, members: &[(String, String)]) -> Result<Vec<String>> {
    const SCRIPT: &str = r#"
import os, shutil, sys, zipfile
wheel, dest, pairs = sys.argv[1], sys.argv[2], sys.argv[3:]
pairs = list(zip(pairs[0::2], pairs[1::2]))
found = set()
with zipfile.ZipFile(wheel) as z:
    for info in z.infolist():
        name = info.filename
        if name.endswith("/"):
            continue
        for src, dst in pairs:
            if name == src or (src.endswith("/") and name.startswith(src)):
                rel = dst + name[len(src):] if src.endswith("/") else dst
                parts = rel.split("/")
                if rel.startswith("/") or ".." in parts or "" in parts:
                    sys.exit("unsafe member name in the wheel: " + name)
                out = os.path.join(dest, *parts)
                os.makedirs(os.path.dirname(out), exist_ok=True)
                with z.open(info) as f, open(out, "wb") as g:
                    shutil.copyfileobj(f, g)
                found.add(src)
                print(rel)
                break
missing = [src for src, _ in pairs if src not in found]
if missing:
    sys.exit("not in the wheel: " + ", ".join(missing))
"#;
    let out = Command::new(python)
        .arg("-c")
        .arg(SCRIPT)
        .arg(wheel)
        .arg(dest)
        .args(members.iter().flat_map(|(s, d)| [s, d]))
        .stdin(Stdio::null())
        .stderr(Stdio::inherit())
        .output()
        .map_err(|e| format!("cannot run python: {e}"))?;
    if !out.status.success() {
        return Err(format!("unpacking {} failed (see above)", wheel.display()));
    }
    Ok(String::from_utf8_lossy(&out.stdout).lines().map(str::to_owned).collect())
}

#[cfg(unix)]
fn symlink(target: &str, link: &Path) -> std::io::Result<()> {
    std::os::unix::fs::symlink(target, link)
}

#[cfg(not(unix))]
fn symlink(_target: &str, _link: &Path) -> std::io::Result<()> {
    Err(std::io::Error::new(ErrorKind::Unsupported, "symlinks need a unix"))
}

fn remove_path(p: &Path) -> Result<()> {
    let r = match fs::symlink_metadata(p) {
        Err(e) if e.kind() == ErrorKind::NotFound => return Ok(()),
        Err(e) => Err(e),
        Ok(m) if m.is_dir() => fs::remove_dir_all(p),
        Ok(_) => fs::remove_file(p),
    };
    r.map_err(|e| format!("cannot remove {}: {e}", p.display()))
}

/// pip's download folder, third_party/.download: emptied first (an interrupted setup may have
/// left one), removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(tp: &Path) -> Result<Self> {
        let p = tp.join(".download");
        remove_path(&p)?;
        fs::create_dir_all(&p).map_err(|e| format!("cannot create {}: {e}", p.display()))?;
        Ok(Self(p))
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.0);
    }
}

// ---------------------------------------------------------------------------------------------
// test, fetch-reach

fn test(root: &Path, extra: Vec<OsString>) -> Result<ExitCode> {
    setup(root, false)?;
    mpi::ensure()?; // every feature is built, mpi's too
    println!(
        "xtask: cargo test --workspace --all-features{}",
        extra.iter().map(|a| format!(" {}", a.to_string_lossy())).collect::<String>()
    );
    let status = cargo()
        .current_dir(root)
        .args(["test", "--workspace", "--all-features"])
        .args(&extra)
        .status()
        .map_err(|e| format!("cannot run cargo: {e}"))?;
    if !status.success() || !extra.is_empty() {
        return Ok(exit_code(status)); // a filtered run is a subset: no package check
    }
    // the MPI test as jobs of one and of two processes (the binary cargo test just built)
    let binary = mpi::build_test_binary(root, cargo, &["--workspace", "--all-features"])?;
    for np in [1, 2] {
        mpi::run_test(&binary, np)?;
    }
    // and a job that loses a rank resumes exactly (the example cargo test built)
    mpi::kill_and_resume(&root.join("target/debug/examples/point_reach"), &root.join("target/mpi-kill-resume"))?;
    api::run(root, false)?;
    package_check::run(root)?;
    Ok(ExitCode::SUCCESS)
}

fn fetch_reach(root: &Path, extra: Vec<OsString>) -> Result<ExitCode> {
    train_example(root, "fetch_reach", &FETCH_REACH_DEFAULTS, extra)
}

/// `cargo xtask fetch -- --task TASK ...`: the general Fetch example, its output folder named for
/// the task unless `--out` is given.
fn fetch(root: &Path, extra: Vec<OsString>) -> Result<ExitCode> {
    let mut task = "reach".to_string();
    let mut it = extra.iter().map(|a| a.to_string_lossy().into_owned());
    while let Some(a) = it.next() {
        if a == "--task" {
            task = it.next().unwrap_or_default();
        } else if let Some(v) = a.strip_prefix("--task=") {
            task = v.to_string();
        }
    }
    let out = format!("runs/fetch_{}", task.replace('-', "_"));
    let defaults: Vec<(&str, &str)> = FETCH_DEFAULTS.iter().copied().chain([("--out", out.as_str())]).collect();
    train_example(root, "fetch", &defaults, extra)
}

/// Setup when needed, then `cargo run --release --features mujoco --example EXAMPLE -- ARGS` with
/// `defaults` for the flags the user did not give (none when resuming).
fn train_example(root: &Path, example: &str, defaults: &[(&str, &str)], extra: Vec<OsString>) -> Result<ExitCode> {
    let source = [format!("examples/{example}.rs"), format!("examples/{example}/main.rs")];
    if !source.iter().any(|p| root.join(p).is_file()) {
        return Err(format!("the `{example}` example does not exist (expected examples/{example}.rs)"));
    }
    setup(root, false)?;

    // The user's flags (`--steps 5` or `--steps=5`) replace the defaults.
    let given = |flag: &str| {
        extra.iter().any(|a| {
            let a = a.to_string_lossy();
            a == flag || a.strip_prefix(flag).is_some_and(|r| r.starts_with('='))
        })
    };
    let mut args: Vec<OsString> = Vec::new();
    // a resumed run takes its settings from the checkpoint, and its folder is the output
    let resuming = given("--resume");
    for &(flag, value) in defaults {
        if !given(flag) && !resuming {
            args.push(flag.into());
            args.push(value.into());
        }
    }
    args.extend(extra.iter().cloned());
    let out_dir = out_dir(&args);

    println!("xtask: cargo run --release --features mujoco --example {example} -- {}", show(&args));
    let status = cargo()
        .current_dir(root)
        .args(["run", "--release", "--features", "mujoco", "--example", example, "--"])
        .args(&args)
        .status()
        .map_err(|e| format!("cannot run cargo: {e}"))?;
    if !status.success() {
        eprintln!("xtask: the {example} example failed ({status})");
        return Ok(exit_code(status));
    }
    if extra.iter().any(|a| a == "--help" || a == "-h") {
        return Ok(ExitCode::SUCCESS);
    }
    let out_dir = root.join(out_dir);
    let files = ["metrics.csv", "curve.svg", "summary.json"].map(|f| out_dir.join(f));
    if files.iter().all(|f| f.is_file()) {
        println!("xtask: metrics: {}", files[0].display());
        println!("xtask: curve:   {}", files[1].display());
        println!("xtask: summary: {}", files[2].display());
    } else {
        for f in files.iter().filter(|f| !f.is_file()) {
            println!("xtask: note: the example finished but wrote no {}", f.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// The value of the last `--out` in `args`.
fn out_dir(args: &[OsString]) -> PathBuf {
    let mut out = PathBuf::from("runs/fetch_reach");
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let s = a.to_string_lossy();
        if s == "--out" || s == "--resume" {
            if let Some(v) = it.next() {
                out = PathBuf::from(v);
                if s == "--out" {
                    return out;
                }
            }
        } else if let Some(v) = s.strip_prefix("--out=") {
            return PathBuf::from(v);
        } else if let Some(v) = s.strip_prefix("--resume=") {
            out = PathBuf::from(v);
        }
    }
    out
}

fn show(args: &[OsString]) -> String {
    args.iter().map(|a| a.to_string_lossy()).collect::<Vec<_>>().join(" ")
}

fn exit_code(status: std::process::ExitStatus) -> ExitCode {
    match status.code() {
        Some(0) => ExitCode::SUCCESS,
        Some(c) => ExitCode::from(u8::try_from(c).unwrap_or(1)),
        None => ExitCode::FAILURE,
    }
}
