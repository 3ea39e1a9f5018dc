//! `cargo xtask package-check` (also the last step of `cargo xtask test`): the crate as a user gets
//! it from the registry. It packages hippo-rl (`cargo package`), unpacks the `.crate` outside the
//! repository, builds a throwaway crate there that depends on the unpacked package with feature
//! `mujoco`, and runs it: FetchReach from the default model and one training iteration. The build and
//! the run see no `HIPPO_RL_FETCH_ASSETS` (the assets must come from the package itself) and no
//! `LD_LIBRARY_PATH` (the throwaway crate's build script bakes `MUJOCO_DYNAMIC_LINK_DIR` into its
//! rpath, as docs/fetch_reach.md tells users to do).

use crate::Result;
use std::path::Path;
use std::process::Command;

/// The throwaway crate's manifest; `{dep}` is the unpacked package.
const MANIFEST: &str = r#"[package]
name = "hippo-rl-package-check"
version = "0.0.0"
edition = "2024"
publish = false

[dependencies]
hippo-rl = { path = "{dep}", features = ["mujoco"] }
rand = { version = "0.10", default-features = false, features = ["std"] }
rand_chacha = "0.10"

# not a member of any workspace around it
[workspace]
"#;

/// The documented build script of a downstream binary: MuJoCo's folder into the rpath.
const BUILD_RS: &str = r#"fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Some(dir) = std::env::var_os("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{}", dir.to_string_lossy());
    }
}
"#;

const MAIN_RS: &str = r#"use hippo_rl::config::HippoConfig;
use hippo_rl::env::GoalEnv;
use hippo_rl::envs::{FetchReach, RewardType};
use hippo_rl::nn::{GaussianPolicy, ValueNet};
use hippo_rl::trainer::Trainer;
use rand::SeedableRng;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    if std::env::var_os("HIPPO_RL_FETCH_ASSETS").is_some() {
        return Err("HIPPO_RL_FETCH_ASSETS is set: this check is about the packaged assets".into());
    }
    let assets = FetchReach::default_assets_dir().ok_or("no default assets folder")?;
    let env = FetchReach::with_default_model(RewardType::Sparse)?;
    let spec = env.spec().clone();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let policy = GaussianPolicy::new(spec.obs_dim, spec.goal_dim, spec.action_dim(), &[64, 64], &mut rng);
    let value = ValueNet::new(spec.obs_dim, spec.goal_dim, &[64, 64], &mut rng);
    let cfg = HippoConfig { n_steps: 256, total_timesteps: 256, eval_episodes: 1, ..HippoConfig::default() };
    let mut trainer = Trainer::new(cfg.check()?, vec![env.clone()], Some(env), policy, value)?;
    let st = trainer.train_iteration()?;
    println!(
        "package check: FetchReach from the packaged crate (assets {}), one iteration: {} env steps, \
         {} relabelled samples, eval success {:?}",
        assets.display(),
        st.timesteps,
        st.samples_relabelled,
        st.eval_success_rate
    );
    Ok(())
}
"#;

pub fn run(root: &Path) -> Result<()> {
    crate::setup(root, false)?;
    let crate_version = package_version(root)?;
    println!("xtask: package-check: cargo package -p hippo-rl");
    let status = crate::cargo()
        .current_dir(root)
        .args(["package", "-p", "hippo-rl", "--allow-dirty", "--no-verify", "--quiet"])
        .status()
        .map_err(|e| format!("cannot run cargo: {e}"))?;
    if !status.success() {
        return Err("`cargo package` failed".into());
    }
    let packaged = root.join("target/package").join(format!("hippo-rl-{crate_version}.crate"));
    let work = std::env::temp_dir().join("hippo-rl-package-check");
    let _ = std::fs::remove_dir_all(work.join("unpacked"));
    std::fs::create_dir_all(work.join("unpacked")).map_err(|e| format!("cannot create {}: {e}", work.display()))?;
    let status = Command::new("tar")
        .arg("-xzf")
        .arg(&packaged)
        .arg("-C")
        .arg(work.join("unpacked"))
        .status()
        .map_err(|e| format!("cannot run tar: {e}"))?;
    if !status.success() {
        return Err(format!("cannot unpack {}", packaged.display()));
    }
    let dep = work.join("unpacked").join(format!("hippo-rl-{crate_version}"));
    // `cargo package` stamps every file with one fixed date, so cargo would take a build of an
    // earlier package of the same version (kept in target/package-check) as up to date
    touch_all(&dep, std::time::SystemTime::now())?;
    let user = work.join("user");
    std::fs::create_dir_all(user.join("src")).map_err(|e| format!("cannot create {}: {e}", user.display()))?;
    let write = |rel: &str, text: &str| {
        std::fs::write(user.join(rel), text).map_err(|e| format!("cannot write {}: {e}", user.join(rel).display()))
    };
    write("Cargo.toml", &MANIFEST.replace("{dep}", &dep.display().to_string().replace('\\', "/")))?;
    write("build.rs", BUILD_RS)?;
    write("src/main.rs", MAIN_RS)?;
    // the same dependency versions as the workspace, so nothing new is resolved
    std::fs::copy(root.join("Cargo.lock"), user.join("Cargo.lock"))
        .map_err(|e| format!("cannot copy Cargo.lock: {e}"))?;

    let mujoco = std::env::var_os("MUJOCO_DYNAMIC_LINK_DIR")
        .map(std::path::PathBuf::from)
        .ok_or("MUJOCO_DYNAMIC_LINK_DIR is not set (run through `cargo xtask`, which sets it)")?;
    let mujoco = if mujoco.is_absolute() { mujoco } else { root.join(mujoco) };
    println!("xtask: package-check: building a crate outside the repository against the unpacked package");
    let status = crate::cargo()
        .current_dir(&user)
        .args(["run", "--quiet"])
        .env("CARGO_TARGET_DIR", root.join("target/package-check"))
        .env("MUJOCO_DYNAMIC_LINK_DIR", &mujoco)
        .env_remove("HIPPO_RL_FETCH_ASSETS")
        .env_remove("LD_LIBRARY_PATH")
        .status()
        .map_err(|e| format!("cannot run cargo: {e}"))?;
    if !status.success() {
        return Err("the crate built against the packaged hippo-rl failed (see above)".into());
    }
    Ok(())
}

/// Sets the modification time of every file under `dir` to `when`.
fn touch_all(dir: &Path, when: std::time::SystemTime) -> Result<()> {
    let entries = std::fs::read_dir(dir).map_err(|e| format!("cannot read {}: {e}", dir.display()))?;
    for entry in entries {
        let path = entry.map_err(|e| format!("cannot read {}: {e}", dir.display()))?.path();
        if path.is_dir() {
            touch_all(&path, when)?;
        } else {
            std::fs::File::options()
                .append(true)
                .open(&path)
                .and_then(|f| f.set_modified(when))
                .map_err(|e| format!("cannot touch {}: {e}", path.display()))?;
        }
    }
    Ok(())
}

/// hippo-rl's version from its manifest.
fn package_version(root: &Path) -> Result<String> {
    let text = std::fs::read_to_string(root.join("Cargo.toml")).map_err(|e| format!("cannot read Cargo.toml: {e}"))?;
    text.lines()
        .find_map(|l| l.strip_prefix("version = \"").and_then(|v| v.strip_suffix('"')))
        .map(str::to_string)
        .ok_or_else(|| "no version line in Cargo.toml".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn touch_all_reaches_nested_files() {
        let dir = std::env::temp_dir().join(format!("xtask-touch-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("a/b")).unwrap();
        std::fs::write(dir.join("top.rs"), "x").unwrap();
        std::fs::write(dir.join("a/b/deep.rs"), "y").unwrap();
        let when = std::time::UNIX_EPOCH + std::time::Duration::from_secs(1_000_000_000);
        touch_all(&dir, when).unwrap();
        for f in ["top.rs", "a/b/deep.rs"] {
            assert_eq!(std::fs::metadata(dir.join(f)).unwrap().modified().unwrap(), when, "{f}");
        }
        assert_eq!(std::fs::read_to_string(dir.join("a/b/deep.rs")).unwrap(), "y", "contents untouched");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
