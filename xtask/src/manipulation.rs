//! The report of `cargo xtask reproduce --grid manipulation`: `results-manipulation.md`,
//! `figure-manipulation.svg` and `results.json` from the runs' `metrics.csv` and the counted
//! solved starts. Everything in them is computed here; nothing is written by hand, except the
//! published figures of other methods, which are quoted with their sources.

use crate::grid::{MANIPULATION_ARGS, RunSpec, env_name, manipulation_config, resolve};
use crate::metrics::{Run, pm, steps, tail_mean};
use crate::records::{self, Recorded};
use crate::render::{self, Report};
use crate::verdict::{NOT_ENOUGH, Reach, Verdict, fig, on_mean, on_reaches, reach};
use hippo_rl::config::HippoConfig;
use std::fmt::Write as _;
use std::path::Path;

type Result<T> = std::result::Result<T, String>;

/// Published results of other methods, quoted (not measured here): (method, task, figure, source).
const PUBLISHED: [(&str, &str, &str, &str); 8] = [
    (
        "HTRPO (on-policy, hindsight TRPO)",
        "FetchPush-v1",
        "success about 0.95 by 0.8M steps (0.9 near 0.7M); episodes end at the first success",
        "Zhang et al., Hindsight Trust Region Policy Optimization, arXiv:1907.12439 (IJCAI 2021), and its public code",
    ),
    ("HTRPO", "FetchSlide-v1", "about 0.85 at 1.5M steps; episodes end at the first success", "the same"),
    ("HTRPO", "FetchPickAndPlace-v1", "about 0.78 by 3-5M steps; episodes end at the first success", "the same"),
    (
        "HPG (hindsight policy gradients)",
        "FetchPush-v1",
        "about 0.75 at 2M steps; episodes end at the first success",
        "Rauber et al., Hindsight Policy Gradients, ICLR 2019, as run in the HTRPO paper",
    ),
    (
        "TRPO without hindsight",
        "FetchPush-v1",
        "flat at about 0.07 (the share of starts already solved); episodes end at the first success",
        "the HTRPO paper",
    ),
    (
        "DDPG + HER (off-policy)",
        "FetchPush, FetchPickAndPlace",
        "success near 1.0",
        "Andrychowicz et al., Hindsight Experience Replay, NeurIPS 2017; Plappert et al., arXiv:1802.09464 (2018)",
    ),
    (
        "DDPG + HER (off-policy)",
        "FetchSlide",
        "partly solved (well below 1.0)",
        "Plappert et al., arXiv:1802.09464 (2018)",
    ),
    ("SAC/TQC + HER (off-policy)", "FetchPush", "solved", "e.g. the rl-baselines3-zoo benchmarks"),
];

/// A target of the report: HIPPO's evaluation at least `level` within `budget` env steps on
/// `needed` seeds of the task.
struct Target {
    task: &'static str,
    level: f64,
    budget: u64,
    needed: usize,
    /// Whose mark it is, when not the issue's own.
    mark: Option<&'static str>,
}

/// The targets the report decides: the issue's (Push 0.9 within 1M, Slide 0.8 within 3M,
/// PickAndPlace 0.7 within 5M) and, beyond them, HTRPO's published marks.
const TARGETS: [Target; 6] = [
    Target { task: "push", level: 0.9, budget: 1_000_000, needed: 3, mark: None },
    Target { task: "slide", level: 0.8, budget: 3_000_000, needed: 3, mark: None },
    Target { task: "pick-and-place", level: 0.7, budget: 5_000_000, needed: 3, mark: None },
    Target { task: "push", level: 0.9, budget: 700_000, needed: 3, mark: Some("HTRPO's mark") },
    Target { task: "slide", level: 0.85, budget: 1_500_000, needed: 3, mark: Some("HTRPO's mark") },
    Target { task: "pick-and-place", level: 0.8, budget: 3_000_000, needed: 3, mark: Some("HTRPO's mark") },
];

impl Target {
    fn words(&self) -> String {
        format!(
            "{}HIPPO, sparse {}: eval >= {} within {} steps on {} seeds",
            self.mark.map_or(String::new(), |m| format!("{m}: ")),
            env_name(self.task),
            self.level,
            steps(Some(self.budget as f64)),
            self.needed
        )
    }

    /// The verdict and its figures, from the task's finished HIPPO runs.
    fn here(&self, plan: &[RunSpec], runs: &[&Run]) -> String {
        let planned = plan.iter().filter(|r| r.task == self.task && r.algo == "hippo").count();
        let budget = self.budget as f64;
        let ran: Vec<f64> = runs.iter().map(|r| r.timesteps.last().copied().unwrap_or(0.0)).collect();
        let reaches: Vec<Reach> = runs
            .iter()
            .zip(&ran)
            .map(|(r, &n)| reach(r.first_eval_at(self.level), n, budget, r.collapsed_after(self.level) || r.non_finite))
            .collect();
        let count = |x: Reach| reaches.iter().filter(|&&r| r == x).count();
        let (passed, missed, short) = (count(Reach::Passed), count(Reach::Missed), count(Reach::Undecided));
        let firsts: Vec<String> = runs.iter().map(|r| steps(r.first_eval_at(self.level))).collect();
        let best: Vec<f64> = runs.iter().map(|r| r.best_eval()).collect();
        let mut ran: Vec<u64> = ran.iter().map(|&n| n as u64).collect();
        ran.sort_unstable();
        ran.dedup();
        let ran: Vec<String> = ran.iter().map(u64::to_string).collect();
        format!(
            "{}: {passed} passed, {missed} missed, {short} short, of {planned} planned (runs of {} steps); first at the level (per seed) {}; best eval {}",
            on_reaches(&reaches, planned, self.needed).words(),
            if ran.is_empty() { "-".into() } else { ran.join(", ") },
            if firsts.is_empty() { "-".into() } else { firsts.join(", ") },
            pm(&best, 2)
        )
    }
}

/// `start_solved-TASK.json` as the example writes it.
fn start_share(out: &Path, task: &str) -> Option<(f64, u64)> {
    let text = std::fs::read_to_string(out.join(format!("start_solved-{task}.json"))).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    Some((v["share"].as_f64()?, v["episodes"].as_u64()?))
}

/// The env steps of a run's first evaluation at or above 0.9, with the wall-clock seconds into the
/// run at that point: `802816 (651 s)`, or `never`.
fn first_with_wall(r: &Run) -> String {
    match (r.first_eval_0_9(), r.wall_s_to_0_9()) {
        (Some(t), Some(s)) => format!("{} ({s:.0} s)", t as u64),
        (t, _) => steps(t),
    }
}

/// Which config each task's runs started with, in words: one sentence when every run shares one,
/// else one clause per config naming the algorithm and task groups that ran it (from the runs'
/// records, the planned config where a group has none yet).
fn configs_used(plan: &[RunSpec], recorded: &std::collections::BTreeMap<String, Recorded>, tasks: &[&str]) -> String {
    // a group is the runs that share a config and the example's flags
    let mut groups: Vec<((String, String), Vec<String>)> = Vec::new();
    for &task in tasks {
        for algo in ["ppo", "hippo"] {
            let runs: Vec<&RunSpec> = plan.iter().filter(|r| r.task == task && r.algo == algo).collect();
            let Some(first) = runs.first() else { continue };
            let recs: Vec<&Recorded> = runs.iter().filter_map(|r| recorded.get(&r.name)).collect();
            let key = (records::started_with(&recs, &first.config), first.extra.join(" "));
            let who = format!("{} on {}", if algo == "ppo" { "PPO" } else { "HIPPO" }, env_name(task));
            match groups.iter_mut().find(|g| g.0 == key) {
                Some(g) => g.1.push(who),
                None => groups.push((key, vec![who])),
            }
        }
    }
    // the crate's presets by name, where a config is one of them
    let named = |config: &str| match resolve(config) {
        Some(c) if c == HippoConfig::fetch_manipulation() => {
            "the manipulation preset, `HippoConfig::fetch_manipulation()`, "
        }
        Some(c) if c == HippoConfig::fetch() => "the Fetch preset, `HippoConfig::fetch()`, ",
        Some(c) if c == HippoConfig::fetch_slide() => "the FetchSlide preset, `HippoConfig::fetch_slide()`, ",
        Some(c) if c == HippoConfig::fetch_pick_and_place() => {
            "the FetchPickAndPlace preset, `HippoConfig::fetch_pick_and_place()`, "
        }
        _ => "",
    };
    let settings = |(config, flags): &(String, String)| {
        if flags.is_empty() { format!("`--config` `{config}`") } else { format!("`--config` `{config}` and `{flags}`") }
    };
    match groups.as_slice() {
        [] => format!(
            "The runs use the manipulation preset: {}",
            settings(&(manipulation_config(), MANIPULATION_ARGS.join(" ")))
        ),
        [(key, _)] => format!(
            "{} run {}{}",
            if plan.iter().any(|r| r.algo == "ppo") { "Both algorithms" } else { "HIPPO's runs" },
            match named(&key.0) {
                "" => "the settings ",
                name => name,
            },
            settings(key)
        ),
        many => {
            let parts: Vec<String> = many
                .iter()
                .map(|(key, who)| format!("{}: {}{}", who.join(", "), named(&key.0), settings(key)))
                .collect();
            format!("The runs' settings: {}", parts.join("; "))
        }
    }
}

pub fn write(out: &Path, plan: &[RunSpec], command: &str, commit: &str, rewritten: bool) -> Result<Report> {
    let (data, missing) = render::read_runs(out, plan)?;
    let mut tasks: Vec<&str> = plan.iter().map(|r| r.task).collect();
    tasks.dedup();
    let group = |task: &str, algo: &str| -> Vec<&Run> {
        plan.iter().filter(|r| r.task == task && r.algo == algo).filter_map(|r| data.get(&r.name)).collect()
    };

    let recorded = records::read_recorded(out, &plan.iter().collect::<Vec<_>>());
    let recs: Vec<&Recorded> = recorded.values().collect();
    let mut md = String::new();
    let w = &mut md;
    let _ = writeln!(w, "# Results: PPO and HIPPO on sparse Fetch manipulation\n");
    let _ = writeln!(
        w,
        "Generated by `{command}`{} at commit `{commit}`; do not edit by hand: rerun the command. Envs: \
         FetchPush, FetchSlide and FetchPickAndPlace (MuJoCo 3.17, faithful to gymnasium-robotics \
         `Fetch*-v4`), sparse reward, {} actor, {}; seeds and env steps per task in the first table. {} \
         (the flags of the `fetch` example; PPO ignores the hindsight fields), otherwise the crate's defaults. \
         Evaluation: the deterministic policy {}.\n",
        if rewritten { " (this report rewritten from its runs with `--report-only`)" } else { "" },
        records::actors(&recs),
        match records::networks(&recs) {
            n if n.starts_with("varies") => format!("networks of the widths in the runs' flags below ({n})"),
            n => format!("{n} networks"),
        },
        configs_used(plan, &recorded, &tasks),
        records::eval_schedule(&recs),
    );
    let _ = writeln!(w, "![PPO and HIPPO on sparse Fetch manipulation](figure-manipulation.svg)\n");
    render::write_missing(w, missing, plan.len());

    let _ = writeln!(w, "## Summary per task\n");
    let _ = writeln!(
        w,
        "\"final\" is the mean of the last 5 evaluations (\"-\": no evaluations, or, for reaching the goal at \
         some step, runs made before it was recorded). The share of starts already solved is counted over \
         fresh resets drawn by the env (object within 5 cm of the goal before any step): a policy that never \
         touches the object succeeds about that often. The wall time beside a first 0.9 is the run's own clock \
         at that evaluation (evaluations included), with the grid's other runs sharing the machine.\n"
    );
    let _ = writeln!(
        w,
        "| task | starts already solved | algo | seeds x env steps | runs finished | final eval success | first eval >= 0.9 at, steps (wall s), per seed | collapsed after 0.9 | non-finite | wall s per run |"
    );
    let _ = writeln!(w, "|---|---|---|---|---|---|---|---|---|---|");
    for &task in &tasks {
        let share = start_share(out, task).map_or("not counted".to_string(), |(s, n)| format!("{s:.3} ({n} starts)"));
        for algo in ["ppo", "hippo"] {
            let g = group(task, algo);
            let planned_runs = plan.iter().filter(|r| r.task == task && r.algo == algo).count();
            if planned_runs == 0 {
                continue; // left out with --algos
            }
            let budget = format!("{planned_runs} x {}", plan.iter().find(|r| r.task == task).map_or(0, |r| r.steps));
            if g.is_empty() {
                let _ = writeln!(
                    w,
                    "| {} | {share} | {algo} | {budget} | 0 of {planned_runs} | not run | | | | |",
                    env_name(task)
                );
                continue;
            }
            let fe: Vec<f64> = g.iter().map(|r| r.final_eval()).collect();
            let firsts: Vec<String> = g.iter().map(|r| first_with_wall(r)).collect();
            let collapsed = g.iter().filter(|r| r.collapsed()).count();
            let nf = g.iter().filter(|r| r.non_finite).count();
            let wall: Vec<f64> = g.iter().map(|r| r.wall_s).collect();
            let _ = writeln!(
                w,
                "| {} | {share} | {algo} | {budget} | {} of {planned_runs} | {} | {} | {collapsed} | {nf} | {} |",
                env_name(task),
                g.len(),
                pm(&fe, 2),
                firsts.join(", "),
                pm(&wall, 0)
            );
        }
    }

    let _ = writeln!(w, "\n## Every run\n");
    let _ = writeln!(
        w,
        "| run | env steps | final eval success | best eval | first eval >= 0.9 at, steps (wall s) | lowest eval after (single / 5-mean) | final eval reaching the goal at some step (HTRPO's measure) | final training success | final entropy | relabelled steps dropped (goal already achieved) | collapsed | non-finite | wall s |"
    );
    let _ = writeln!(w, "|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for r in plan {
        let Some(d) = data.get(&r.name) else {
            let _ = writeln!(w, "| {} | not run | | | | | | | | | | | |", r.name);
            continue;
        };
        let best = fig(d.best_eval(), 2);
        let lows = d.lows_after_0_9().map_or("-".into(), |(a, b)| format!("{a:.2} / {b:.2}"));
        let _ = writeln!(
            w,
            "| {} | {} | {} | {best} | {} | {lows} | {} | {} | {} | {} | {} | {} | {:.0} |",
            r.name,
            d.timesteps.last().map_or(0, |&t| t as u64),
            fig(d.final_eval(), 2),
            first_with_wall(d),
            fig(d.final_eval_reached(), 2),
            fig(tail_mean(&d.success), 2),
            fig(tail_mean(&d.entropy), 2),
            d.dropped_achieved,
            if d.collapsed() { "**yes**" } else { "no" },
            if d.non_finite { "**yes**" } else { "no" },
            d.wall_s
        );
    }

    let _ = writeln!(w, "\n## The targets, here\n");
    let _ = writeln!(
        w,
        "Each target needs 3 of 3 seeds: the deterministic evaluation at or above the level within the \
         budget, with no collapse afterwards (a mean of 5 consecutive evaluations more than 0.1 below the \
         level) and no non-finite value. A run that stopped short of the budget without reaching the level \
         decides nothing (\"short\"). The second set are HTRPO's published marks, measured there on episodes \
         that end at the first success (below); here they are held to the `Fetch*-v4` measure of the runs \
         above, a harder test.\n"
    );
    let _ = writeln!(w, "| target | here |");
    let _ = writeln!(w, "|---|---|");
    let pp = group("push", "ppo");
    for t in TARGETS {
        if !tasks.contains(&t.task) {
            continue;
        }
        let _ = writeln!(w, "| {} | {} |", t.words(), t.here(plan, &group(t.task, "hippo")));
    }
    let planned_runs = |algo: &str| plan.iter().filter(|r| r.task == "push" && r.algo == algo).count();
    let share = start_share(out, "push").map(|s| s.0);
    let _ = writeln!(
        w,
        "| PPO stays near the share of starts already solved{} | {} |",
        share.map_or(String::new(), |s| format!(" ({s:.3})")),
        {
            let fe: Vec<f64> = pp.iter().map(|r| r.final_eval()).collect();
            match share.map(|s| on_mean(&fe, planned_runs("ppo"), |m| m <= s + 0.1)) {
                None => format!("{NOT_ENOUGH}: the share of solved starts was not counted"),
                Some(Verdict::NotEnoughRuns) => {
                    format!("{NOT_ENOUGH}: {} of {} finished", pp.len(), planned_runs("ppo"))
                }
                Some(v) => format!("{}: final eval success {}", v.words(), pm(&fe, 2)),
            }
        }
    );

    render::write_published(
        w,
        "These are other papers' figures on the older `-v1` envs (mujoco-py), with their own step counting and \
         evaluation; they place the numbers above, they are not a same-machine comparison. HTRPO's figures (and those \
         of the HPG and TRPO runs in its paper) are moreover measured on another task: its code wraps each env in a monitor that ends the episode at the \
         first step within the threshold and counts that episode a success (in training and evaluation), \
         where the runs above count a success only if the object is at the target at the 50th step. The \
         `fetch` example's `--end-at-success` makes HTRPO's task (docs/fetch_manipulation.md); its runs are \
         recorded under their own env name (`FetchSlideEndAtSuccess`). HIPPO's runs of the manipulation preset on that task, \
         3 seeds per task, are in [runs/issue33-eas/](runs/issue33-eas/screens.md) (table and figure written by \
         `cargo xtask screens docs/runs/issue33-eas`; docs/experiments.md, sixth manipulation screens).",
        &PUBLISHED,
    );
    let _ = writeln!(
        w,
        "\nEvery run's `metrics.csv`, `summary.json`, `config.json` and `log.txt` are in `{}/runs/` after the command; \
         with `--docs` the first three are kept in `docs/runs/manipulation/` (`--reuse-docs` takes them back).",
        out.file_name().map_or("runs/reproduce-manipulation".into(), |n| format!("runs/{}", n.to_string_lossy()))
    );

    std::fs::create_dir_all(out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
    let results = out.join("results-manipulation.md");
    std::fs::write(&results, md).map_err(|e| format!("cannot write {}: {e}", results.display()))?;
    let figure = out.join("figure-manipulation.svg");
    let panels: Vec<render::Panel<'_>> = tasks
        .iter()
        .map(|&t| {
            let title = format!(
                "sparse {}: deterministic evaluation success ({} episodes)",
                env_name(t),
                records::eval_episodes(&recs)
            );
            (title, vec![("PPO", group(t, "ppo")), ("HIPPO", group(t, "hippo"))])
        })
        .collect();
    render::draw_eval_panels(&figure, &panels, 1, true)
        .map_err(|e| format!("cannot draw {}: {e}", figure.display()))?;
    let records: Vec<serde_json::Value> = plan
        .iter()
        .filter_map(|r| data.get(&r.name).map(|d| records::record(out, "manipulation", r, d, None)))
        .collect();
    let json = records::write_records(out, command, commit, records)?;
    Ok(Report { results, figure, json, missing })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::{config_json, manipulation_args_for};
    use std::collections::BTreeMap;

    fn spec(task: &'static str, algo: &'static str, config: String) -> RunSpec {
        let name = format!("{task}-{algo}-sparse-s1");
        RunSpec { name, task, extra: Vec::new(), algo, reward: "sparse", seed: 1, steps: 1000, ablation: None, config }
    }

    #[test]
    fn the_report_names_the_config_of_each_group_of_runs() {
        let none = BTreeMap::new();
        let push = config_json(&HippoConfig::fetch());
        let mut plan = vec![
            spec("push", "ppo", manipulation_config()),
            spec("push", "hippo", push.clone()),
            spec("slide", "hippo", manipulation_config()),
        ];
        let text = configs_used(&plan, &none, &["push", "slide"]);
        let shared = format!(
            "PPO on FetchPush, HIPPO on FetchSlide: the manipulation preset, `HippoConfig::fetch_manipulation()`, \
             `--config` `{}`",
            manipulation_config()
        );
        assert!(text.contains(&shared), "{text}");
        let own = format!("HIPPO on FetchPush: the Fetch preset, `HippoConfig::fetch()`, `--config` `{push}`");
        assert!(text.contains(&own), "{text}");
        // one config for every run is one sentence, with the preset's name where it is one
        let one = configs_used(&plan[2..], &none, &["slide"]);
        assert!(one.starts_with("HIPPO's runs run the manipulation preset, "), "{one}");
        let other = [spec("slide", "hippo", r#"{"n_steps": 512}"#.to_string())];
        let text = configs_used(&other, &none, &["slide"]);
        assert_eq!(text, r#"HIPPO's runs run the settings `--config` `{"n_steps": 512}`"#);
        // the example's flags belong to a group's settings: the same config with other flags is
        // another group
        plan[0].extra = vec!["--log-std-init".into(), "-0.5".into()];
        let text = configs_used(&plan, &none, &["push", "slide"]);
        let ppo = format!(
            "PPO on FetchPush: the manipulation preset, `HippoConfig::fetch_manipulation()`, `--config` `{}` and `--log-std-init -0.5`",
            manipulation_config()
        );
        assert!(text.contains(&ppo), "{text}");
        let hippo = format!(
            "HIPPO on FetchSlide: the manipulation preset, `HippoConfig::fetch_manipulation()`, `--config` `{}`",
            manipulation_config()
        );
        assert!(text.contains(&hippo), "{text}");
        let slide = [RunSpec {
            extra: manipulation_args_for("slide", "hippo"),
            ..spec("slide", "hippo", config_json(&HippoConfig::fetch_slide()))
        }];
        let text = configs_used(&slide, &none, &["slide"]);
        assert!(text.starts_with("HIPPO's runs run the FetchSlide preset, `HippoConfig::fetch_slide()`, "), "{text}");
        assert!(text.ends_with(" and `--log-std-init -0.5 --hidden 256,256,256 --precision f32`"), "{text}");
        // FetchPickAndPlace's preset is named, with its start
        let pick = [RunSpec {
            extra: manipulation_args_for("pick-and-place", "hippo"),
            ..spec("pick-and-place", "hippo", config_json(&HippoConfig::fetch_pick_and_place()))
        }];
        let text = configs_used(&pick, &none, &["pick-and-place"]);
        assert!(
            text.starts_with("HIPPO's runs run the FetchPickAndPlace preset, `HippoConfig::fetch_pick_and_place()`, "),
            "{text}"
        );
        assert!(text.ends_with(" and `--log-std-init -0.5,-0.5,-0.5,-3 --mean-init 0,0,0,-0.05`"), "{text}");
    }
}
