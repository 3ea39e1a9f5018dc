//! The grids as data: a run ([`RunSpec`]), the presets the grids run (taken from the crate's
//! `HippoConfig` presets), the ablation variants, the tasks, sizes and budgets. A leaf of xtask:
//! it imports no other module of it.

use hippo_rl::config::{GoalInput, HippoConfig};

/// One run of the grid or of an ablation.
#[derive(Clone, Debug)]
pub struct RunSpec {
    /// Folder name under `OUT/runs/`.
    pub name: String,
    /// The `fetch` example's `--task` (`reach`, `push`, `slide`, `pick-and-place`), or
    /// `bit-flip` for the `bit_flip` example (whose `--bits` is in `extra`).
    pub task: &'static str,
    /// Extra flags of the example (network and policy settings that are not config fields).
    pub extra: Vec<String>,
    pub algo: &'static str,
    pub reward: &'static str,
    pub seed: u64,
    pub steps: u64,
    /// `None` for the main grid, else `(kind, variant label)`.
    pub ablation: Option<(&'static str, String)>,
    /// JSON config overrides (a `HippoConfig` subset).
    pub config: String,
}

impl RunSpec {
    /// The example that makes the run.
    pub fn example(&self) -> &'static str {
        if self.task == BIT_FLIP_TASK { "bit_flip" } else { "fetch" }
    }

    /// The env's name as the example and `results.json` spell it: `FetchPush`, `BitFlip32`,
    /// `BitFlip32FixedStart`, ...
    pub fn env(&self) -> String {
        if self.task != BIT_FLIP_TASK {
            return env_name(self.task).to_string();
        }
        format!("BitFlip{}{}", self.bits().unwrap_or(0), if self.fixed_start() { "FixedStart" } else { "" })
    }

    /// The `--bits` of a bit-flip run.
    pub fn bits(&self) -> Option<usize> {
        let i = self.extra.iter().position(|a| a == "--bits")?;
        self.extra.get(i + 1)?.parse().ok()
    }

    /// Whether a bit-flip run starts every episode from all zeros.
    pub fn fixed_start(&self) -> bool {
        self.extra.iter().any(|a| a == "--fixed-start")
    }

    /// The networks' hidden widths the run is planned with (`--hidden`, else the examples'
    /// `64,64`).
    pub fn hidden(&self) -> &str {
        let i = self.extra.iter().position(|a| a == "--hidden");
        i.and_then(|i| self.extra.get(i + 1)).map_or(LEGACY_HIDDEN, String::as_str)
    }

    /// Whether the run's policy has a state-dependent log-std (`--state-dependent-std`).
    pub fn state_dependent_std(&self) -> bool {
        self.extra.iter().any(|a| a == STATE_STD_ARG)
    }

    /// The policy's log-std the run asks for, as the examples record it ([`STATE_DEPENDENT_STD`]
    /// or [`PARAMETER_STD`]).
    pub fn std(&self) -> &'static str {
        if self.state_dependent_std() { STATE_DEPENDENT_STD } else { PARAMETER_STD }
    }

    /// The networks' precision the run asks for (`f64`, the examples' default, unless `--precision`).
    pub fn precision(&self) -> &str {
        let i = self.extra.iter().position(|a| a == "--precision");
        i.and_then(|i| self.extra.get(i + 1)).map_or("f64", String::as_str)
    }
}

/// The examples' flag that makes the policy's log-std a function of the state and goal.
pub const STATE_STD_ARG: &str = "--state-dependent-std";

/// The examples' metadata value of `std` for a state-dependent log-std, and the name of the
/// default (a parameter vector, which the examples do not record).
pub const STATE_DEPENDENT_STD: &str = "state-dependent";
pub const PARAMETER_STD: &str = "parameter";

/// Evaluation episodes of every dense FetchReach run (the grid's and the `precision` kind's): the
/// final deterministic evaluation return is the mean of 5 evaluations of this many episodes.
pub const DENSE_EVAL_EPISODES: usize = 50;

/// A dense run's `--config` JSON: `config` with `eval_episodes` set to [`DENSE_EVAL_EPISODES`]
/// (evaluated after every iteration, the default schedule).
pub fn dense_eval(config: &str) -> String {
    // the grids' configs are constants of this crate: one that is not JSON is a bug here
    let mut v: serde_json::Value = serde_json::from_str(config).expect("a grid's config is JSON");
    if let Some(m) = v.as_object_mut() {
        m.insert("eval_episodes".into(), serde_json::json!(DENSE_EVAL_EPISODES));
    }
    v.to_string()
}

/// The hidden widths of a run that does not record them: every grid ran 64 x 64 networks before
/// runs named their widths (in `summary.json`'s `metadata`, and the checkpoint's `user.hidden`).
pub const LEGACY_HIDDEN: &str = "64,64";

/// The ablation variants of `kind`: (label, algo, config JSON). The crate's default is always
/// labelled with "(default)" and shares the baseline run.
pub fn ablation_variants(kind: &str) -> Vec<(String, &'static str, String)> {
    let hippo = |label: &str, cfg: &str| (label.to_string(), "hippo", cfg.to_string());
    match kind {
        "h" => [5, 10, 25, 50]
            .iter()
            .map(|&h| {
                let label = if h == 10 { "h = 10 (default)".to_string() } else { format!("h = {h}") };
                (label, "hippo", format!(r#"{{"hindsight": {{"strategy": {{"Segment": {{"horizon": {h}}}}}}}}}"#))
            })
            .collect(),
        "n" => [0, 1, 2, 4]
            .iter()
            .map(|&n| {
                let label = if n == 0 { "n = 0 (default)".to_string() } else { format!("n = {n}") };
                (label, "hippo", format!(r#"{{"hindsight": {{"replay_iterations": {n}}}}}"#))
            })
            .collect(),
        "correction" => vec![
            hippo("None", r#"{"hindsight": {"importance": "None"}}"#),
            hippo("Truncated { max: 1 } (default)", r#"{"hindsight": {"importance": {"Truncated": {"max": 1.0}}}}"#),
            hippo("PerDecisionWeighted", r#"{"hindsight": {"importance": "PerDecisionWeighted"}}"#),
        ],
        "segment-end" => vec![
            hippo("Terminal", r#"{"hindsight": {"segment_end": "Terminal"}}"#),
            hippo("Bootstrap (default)", r#"{"hindsight": {"segment_end": "Bootstrap"}}"#),
        ],
        "minibatch" => vec![
            hippo("Count(32) (default)", r#"{"minibatch": {"Count": 32}}"#),
            hippo("Size(32)", r#"{"minibatch": {"Size": 32}}"#),
        ],
        "guards" => vec![
            hippo("all on (default)", "{}"),
            hippo("relabel guard off", r#"{"hindsight": {"max_goal_log_ratio": null}}"#),
            hippo("dual-clip off", r#"{"guards": {"dual_clip": null}}"#),
            hippo("log-ratio clamp off", r#"{"guards": {"max_log_ratio": 700.0}}"#),
            hippo("log-std bounds off", r#"{"guards": {"log_std_min": -1e9, "log_std_max": 1e9}}"#),
            hippo("KL early stop on (0.05)", r#"{"guards": {"target_kl": 0.05}}"#),
            hippo(
                "paper-faithful (Bootstrap, no correction, no relabel guard, no dual-clip)",
                r#"{"hindsight": {"segment_end": "Bootstrap", "importance": "None", "max_goal_log_ratio": null}, "guards": {"dual_clip": null}}"#,
            ),
        ],
        // the default (Truncated + Bootstrap) against the paper's hindsight, each part alone, and the
        // controls that found the cause (run on the paper's hindsight, where they were first run)
        "precision" => vec![
            hippo("Truncated + Bootstrap (default)", "{}"),
            hippo("paper's hindsight (Terminal, no correction)", &config_json(&HippoConfig::paper())),
            hippo("Truncated alone (Terminal ends)", r#"{"hindsight": {"segment_end": "Terminal"}}"#),
            hippo("Bootstrap alone (no correction)", r#"{"hindsight": {"importance": "None"}}"#),
            hippo(
                "paper's + advantages normalised apart",
                r#"{"hindsight": {"segment_end": "Terminal", "importance": "None", "normalize_relabelled_apart": true}}"#,
            ),
            hippo(
                "paper's + failed pieces only",
                r#"{"hindsight": {"segment_end": "Terminal", "importance": "None", "relabel_failed_only": true}}"#,
            ),
            hippo(
                "paper's + relabel until 150k steps",
                r#"{"hindsight": {"segment_end": "Terminal", "importance": "None", "relabel_until": 150000}}"#,
            ),
            hippo("default + failed pieces only", r#"{"hindsight": {"relabel_failed_only": true}}"#),
            hippo("default + advantages normalised apart", r#"{"hindsight": {"normalize_relabelled_apart": true}}"#),
            ("PPO (default)".to_string(), "ppo", "{}".to_string()),
        ],
        "controls" => vec![
            hippo("HIPPO (default)", "{}"),
            ("PPO (default)".to_string(), "ppo", "{}".to_string()),
            ("PPO, 2x epochs".to_string(), "ppo", r#"{"n_epochs": 20}"#.to_string()),
            hippo("HIPPO with g' = g", r#"{"hindsight": {"strategy": "Original"}}"#),
        ],
        _ => Vec::new(),
    }
}

pub const ABLATION_KINDS: [&str; 8] =
    ["h", "n", "correction", "segment-end", "minibatch", "guards", "controls", "precision"];

/// The reward of an ablation kind's runs: `precision` (how precise HIPPO ends on a dense reward)
/// runs on dense FetchReach, every other kind on sparse.
pub fn ablation_reward(kind: &str) -> &'static str {
    if kind == "precision" { "dense" } else { "sparse" }
}

/// A short, file-safe name for a variant label.
pub fn slug(label: &str) -> String {
    let mut s: String =
        label.chars().map(|c| if c.is_ascii_alphanumeric() { c.to_ascii_lowercase() } else { '-' }).collect();
    while s.contains("--") {
        s = s.replace("--", "-");
    }
    s.trim_matches('-').to_string()
}

/// The `--config` JSON of a preset: the fields of `preset` that differ from
/// `HippoConfig::default()` (whole where an enum's variant is involved), which the examples read
/// over the defaults back into `preset`.
pub fn config_json(preset: &HippoConfig) -> String {
    fn diff(a: &serde_json::Value, base: &serde_json::Value) -> serde_json::Value {
        let mut m = serde_json::Map::new();
        let (Some(a), Some(base)) = (a.as_object(), base.as_object()) else { return a.clone() };
        for (k, v) in a {
            match base.get(k) {
                Some(b) if b == v => {}
                // a struct (lower-case keys) goes field by field; an enum's `{"Variant": ...}` whole
                Some(b)
                    if b.is_object()
                        && v.as_object().is_some_and(|o| o.keys().all(|k| k.starts_with(char::is_lowercase))) =>
                {
                    m.insert(k.clone(), diff(v, b));
                }
                _ => {
                    m.insert(k.clone(), v.clone());
                }
            }
        }
        serde_json::Value::Object(m)
    }
    let value = |c: &HippoConfig| serde_json::to_value(c).expect("a HippoConfig serialises");
    diff(&value(preset), &value(&HippoConfig::default())).to_string()
}

/// The config a `--config` JSON gives a run: the JSON read over `HippoConfig::default()`, as the
/// examples read it; `None` where it is not one.
pub fn resolve(config: &str) -> Option<HippoConfig> {
    serde_json::from_str(config).ok()
}

/// Whether two `--config` JSONs give a run the same settings (however they are spelled: a kept
/// run's `config.json` from before the presets were taken from the crate is the same run as the
/// preset's now, while the crate's defaults stay what they were); two texts that are not configs
/// are compared as text.
pub fn same_config(a: &str, b: &str) -> bool {
    match (resolve(a), resolve(b)) {
        (Some(x), Some(y)) => x == y,
        _ => a.trim() == b.trim(),
    }
}

/// The settings of the manipulation grid's PPO runs: `HippoConfig::fetch_manipulation()` (PPO
/// ignores the hindsight fields).
pub fn manipulation_config() -> String {
    config_json(&HippoConfig::fetch_manipulation())
}

/// The config of the manipulation grid's run of `algo` on `task`: HIPPO runs the Fetch preset,
/// `HippoConfig::fetch()`, on push, the FetchSlide preset, `HippoConfig::fetch_slide()`, on slide
/// and the FetchPickAndPlace preset, `HippoConfig::fetch_pick_and_place()`, on pick-and-place (the
/// `fetch` example's presets for them); PPO runs [`manipulation_config`].
pub fn manipulation_config_for(task: &str, algo: &str) -> String {
    match (algo, task) {
        ("hippo", "slide") => config_json(&HippoConfig::fetch_slide()),
        ("hippo", "pick-and-place") => config_json(&HippoConfig::fetch_pick_and_place()),
        ("hippo", _) => config_json(&HippoConfig::fetch()),
        _ => manipulation_config(),
    }
}

/// The example flags of the manipulation grid's run of `algo` on `task`: [`MANIPULATION_ARGS`],
/// for HIPPO on slide its preset's networks, 3 x 256 in `f32`, and for HIPPO on pick-and-place its
/// preset's start, [`PICK_AND_PLACE_START_ARGS`] (given after, so they replace the log-std).
pub fn manipulation_args_for(task: &str, algo: &str) -> Vec<String> {
    let mut args: Vec<String> = MANIPULATION_ARGS.iter().map(|s| s.to_string()).collect();
    match (algo, task) {
        ("hippo", "slide") => args.extend(SLIDE_NETWORK_ARGS.iter().map(|s| s.to_string())),
        ("hippo", "pick-and-place") => args = PICK_AND_PLACE_START_ARGS.iter().map(|s| s.to_string()).collect(),
        _ => {}
    }
    args
}

/// The FetchPickAndPlace preset's start, as the `fetch` example's flags: the arm's commands with
/// the log-std of [`MANIPULATION_ARGS`], the gripper's far less, and a mean that closes the fingers.
pub const PICK_AND_PLACE_START_ARGS: [&str; 4] = ["--log-std-init", "-0.5,-0.5,-0.5,-3", "--mean-init", "0,0,0,-0.05"];

/// The networks of the FetchSlide preset, as the `fetch` example's flags.
pub const SLIDE_NETWORK_ARGS: [&str; 4] = ["--hidden", "256,256,256", "--precision", "f32"];

/// The settings of the bit-flip grid: `HippoConfig::bit_flip()` (PPO runs the same config, whose
/// hindsight fields it ignores).
pub fn bit_flip_config() -> String {
    config_json(&HippoConfig::bit_flip())
}

/// The example flags of the manipulation grid: the policy's initial log-std.
pub const MANIPULATION_ARGS: [&str; 2] = ["--log-std-init", "-0.5"];
/// The bit-flip preset with the goal as given (`goal_input: Desired`), the input of HER's and
/// HTRPO's bit flipping: the config of the grid's "goal as given" HIPPO runs, beside the preset's
/// offset (`g XOR s`).
pub fn bit_flip_goal_config() -> String {
    config_json(&HippoConfig { goal_input: GoalInput::Desired, ..HippoConfig::bit_flip() })
}

/// One line of the bit-flip grid: the algorithm and what its networks get in the goal slot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum BitFlipSeries {
    /// PPO on the preset (the offset input; no hindsight).
    Ppo,
    /// HIPPO on the preset: the goal's offset from the state (`g XOR s`).
    HippoOffset,
    /// HIPPO with the goal as given, as HER and HTRPO feed it.
    HippoGoal,
}

impl BitFlipSeries {
    /// The series of a planned run, from its algorithm and its config's `goal_input`.
    pub fn of(r: &RunSpec) -> BitFlipSeries {
        let given = resolve(&r.config).is_some_and(|c| c.goal_input == GoalInput::Desired);
        match (r.algo, given) {
            ("ppo", _) => BitFlipSeries::Ppo,
            (_, true) => BitFlipSeries::HippoGoal,
            _ => BitFlipSeries::HippoOffset,
        }
    }

    /// How the report names it.
    pub fn label(self) -> &'static str {
        match self {
            BitFlipSeries::Ppo => "PPO",
            BitFlipSeries::HippoOffset => "HIPPO, offset",
            BitFlipSeries::HippoGoal => "HIPPO, goal as given",
        }
    }
}

/// The task name of the bit-flip grid's runs (the `bit_flip` example).
pub const BIT_FLIP_TASK: &str = "bit-flip";
/// The networks of the bit-flip grid (the `bit_flip` example's default, given explicitly).
pub const BIT_FLIP_HIDDEN: &str = "256,256";
/// The bit-flip sizes the issue names, each with its step budget; other sizes get 10k steps a bit.
pub const BIT_FLIP_SIZES: [(usize, u64); 3] = [(16, 100_000), (32, 300_000), (50, 500_000)];
/// The bit-flip starts: random states (HER's task) and all zeros (HTRPO's).
pub const BIT_FLIP_STARTS: [&str; 2] = ["random", "fixed"];

/// The step budget of `bits` bits.
pub fn bit_flip_budget(bits: usize) -> u64 {
    BIT_FLIP_SIZES.iter().find(|s| s.0 == bits).map_or(10_000 * bits as u64, |s| s.1)
}

/// The manipulation tasks, as the example's `--task` spells them.
pub const MANIPULATION_TASKS: [&str; 3] = ["push", "slide", "pick-and-place"];

/// The algorithms of every grid.
pub const ALGOS: [&str; 2] = ["ppo", "hippo"];

/// gymnasium's env name of a task (`push` -> `FetchPush`).
pub fn env_name(task: &str) -> &'static str {
    match task {
        "push" => "FetchPush",
        "slide" => "FetchSlide",
        "pick-and-place" => "FetchPickAndPlace",
        _ => "FetchReach",
    }
}
