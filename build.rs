//! Build script of hippo-rl.
//!
//! Without the `mujoco` feature it does nothing. With it, it checks that MuJoCo's shared
//! library is where `MUJOCO_DYNAMIC_LINK_DIR` says (the variable mujoco-rs links against) and
//! bakes that folder into the rpath of this package's tests, examples and benches, so they run
//! without LD_LIBRARY_PATH. The folder is only known at build time: nothing here is a path of
//! any particular machine. See docs/fetch_reach.md, "Setup".

use std::env;
use std::path::Path;

const DYN_VAR: &str = "MUJOCO_DYNAMIC_LINK_DIR";
const STATIC_VAR: &str = "MUJOCO_STATIC_LINK_DIR";
const FIX: &str = "fix: run `cargo xtask setup` in the hippo-rl repository, or set MUJOCO_DYNAMIC_LINK_DIR \
                   to the lib/ folder of a MuJoCo 3.17.0 install (an absolute path)";

fn main() {
    println!("cargo::rerun-if-changed=build.rs");
    if env::var_os("CARGO_FEATURE_MUJOCO").is_none() {
        return;
    }
    println!("cargo::rerun-if-env-changed={DYN_VAR}");
    println!("cargo::rerun-if-env-changed={STATIC_VAR}");
    println!("cargo::rerun-if-env-changed=DOCS_RS");
    // docs.rs builds without MuJoCo (mujoco-rs skips linking there too).
    if env::var_os("DOCS_RS").is_some() {
        return;
    }
    // mujoco-rs prefers a static MuJoCo when this is set: nothing to load at run time.
    if env::var_os(STATIC_VAR).is_some() {
        return;
    }

    let target_os = env::var("CARGO_CFG_TARGET_OS").unwrap_or_default();
    let lib_name = match target_os.as_str() {
        "windows" => "mujoco.lib",
        "macos" | "ios" => "libmujoco.dylib",
        _ => "libmujoco.so",
    };

    let Some(dir) = env::var_os(DYN_VAR) else {
        fail(&[&format!("feature `mujoco` needs MuJoCo 3.17.0's {lib_name}, but {DYN_VAR} is not set"), FIX]);
    };
    let dir = Path::new(&dir);
    if !dir.is_absolute() {
        fail(&[&format!("{DYN_VAR} must be an absolute path, not `{}`", dir.display()), FIX]);
    }
    let lib = dir.join(lib_name);
    if !lib.is_file() {
        fail(&[
            &format!(
                "feature `mujoco` needs MuJoCo 3.17.0's shared library, but `{}` does not exist \
                 ({DYN_VAR} = `{}`)",
                lib.display(),
                dir.display()
            ),
            FIX,
        ]);
    }
    // Re-run (and speak, instead of the linker) if the library disappears after a good build.
    println!("cargo::rerun-if-changed={}", lib.display());

    if target_os == "windows" {
        println!(
            "cargo::warning=hippo-rl: no rpath on Windows; put mujoco.dll's folder on PATH to run \
             the MuJoCo tests and examples"
        );
        return;
    }
    let dir_str = dir.to_string_lossy();
    if dir_str.contains(',') {
        // `-Wl,` splits its argument at commas.
        fail(&[
            &format!("{DYN_VAR} = `{dir_str}` contains a comma, which cannot go into an rpath"),
            "fix: put MuJoCo's lib/ folder (or a symlink to it) at a path without commas",
        ]);
    }
    println!("cargo::rustc-link-arg=-Wl,-rpath,{dir_str}");
}

/// Reports `lines` as cargo errors and stops. Exiting with status 0 lets cargo fail the build
/// with just these lines ("build script logged errors"), without dumping the script's stdout.
fn fail(lines: &[&str]) -> ! {
    for line in lines {
        println!("cargo::error={line}");
    }
    std::process::exit(0);
}
