//! The verdicts of the reports, as small pure functions of the runs' figures: a verdict is "held"
//! or "did not hold" only when the runs it compares are there, and "not enough runs" otherwise.
//! Nothing here reads files or writes text but the words of a verdict.

/// What a report prints in place of a verdict or figure whose runs are missing.
pub const NOT_ENOUGH: &str = "not enough runs";

/// A claim or target, as the runs decide it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    Held,
    DidNotHold,
    /// The runs that would decide it have not all finished.
    NotEnoughRuns,
}

impl Verdict {
    /// The verdict's words: `held`, `did not hold`, `not enough runs`.
    pub fn words(self) -> &'static str {
        match self {
            Verdict::Held => "held",
            Verdict::DidNotHold => "did not hold",
            Verdict::NotEnoughRuns => NOT_ENOUGH,
        }
    }
}

/// Whether every one of `planned` runs (at least one) has finished.
pub fn complete(finished: usize, planned: usize) -> bool {
    planned > 0 && finished >= planned
}

/// A target that `needed` seeds must pass, of `planned`, of which `finished` have finished and
/// `passed` passed: held once `needed` passed; did not hold once the misses leave fewer than
/// `needed` seeds that could pass; else not enough runs. "On every seed" is `needed = planned`
/// (a single miss decides).
pub fn on_seeds(passed: usize, finished: usize, planned: usize, needed: usize) -> Verdict {
    let misses = finished.saturating_sub(passed);
    if misses > 0 && planned.saturating_sub(misses) < needed {
        Verdict::DidNotHold
    } else if needed > 0 && passed >= needed {
        Verdict::Held
    } else {
        Verdict::NotEnoughRuns
    }
}

/// One run against a target "evaluation at least a level within a budget of env steps, with no
/// collapse or non-finite value afterwards".
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reach {
    Passed,
    /// Ran to the budget without reaching the level, or reached it and then collapsed or went
    /// non-finite.
    Missed,
    /// Stopped short of the budget without reaching the level (a run of a smaller grid, or one
    /// still going): it decides nothing.
    Undecided,
}

/// How a run that first reached the level at `first` (if ever), ran `steps_run` env steps and
/// `failed` (collapsed after the level, or went non-finite) stands against a budget of `budget`.
pub fn reach(first: Option<f64>, steps_run: f64, budget: f64, failed: bool) -> Reach {
    match first {
        Some(t) if t <= budget => {
            if failed {
                Reach::Missed
            } else {
                Reach::Passed
            }
        }
        _ if failed || steps_run >= budget => Reach::Missed,
        _ => Reach::Undecided,
    }
}

/// The verdict of `needed` seeds of `planned` on a target, from the runs' [`reach`]es.
pub fn on_reaches(reaches: &[Reach], planned: usize, needed: usize) -> Verdict {
    let passed = reaches.iter().filter(|&&r| r == Reach::Passed).count();
    let decided = reaches.iter().filter(|&&r| r != Reach::Undecided).count();
    on_seeds(passed, decided, planned, needed)
}

/// A target on the mean of one figure over seeds: decided only when all `planned` runs gave a
/// finite figure (`values` holds the finished runs' figures).
pub fn on_mean(values: &[f64], planned: usize, pass: impl Fn(f64) -> bool) -> Verdict {
    if !complete(values.len(), planned) || !values.iter().all(|x| x.is_finite()) {
        return Verdict::NotEnoughRuns;
    }
    if pass(values.iter().sum::<f64>() / values.len() as f64) { Verdict::Held } else { Verdict::DidNotHold }
}

/// HIPPO's figure against PPO's over seeds (one figure per finished run): held when HIPPO's mean
/// is at least PPO's; decided only with every planned run of both and a finite figure for each.
pub fn at_least_as_high(hippo: &[f64], ppo: &[f64], planned_hippo: usize, planned_ppo: usize) -> Verdict {
    let whole = |v: &[f64], planned| complete(v.len(), planned) && v.iter().all(|x| x.is_finite());
    if !whole(hippo, planned_hippo) || !whole(ppo, planned_ppo) {
        return Verdict::NotEnoughRuns;
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    if mean(hippo) >= mean(ppo) { Verdict::Held } else { Verdict::DidNotHold }
}

/// A speed-up target on every planned seed: `ratios` holds each finished seed's PPO steps over
/// HIPPO's steps to the same level (`None` where a curve never reached it, which counts as a miss).
pub fn speedup_on_every_seed(ratios: &[Option<f64>], planned: usize, goal: f64) -> Verdict {
    let passed = ratios.iter().filter(|r| r.is_some_and(|x| x >= goal)).count();
    on_seeds(passed, ratios.len(), planned, planned)
}

/// A setting applied to both algorithms alike (the state-dependent log-std), against the default:
/// each pair is (the setting's figures, the default's figures, runs planned of each), one pair per
/// algorithm and measure, higher being better. Held when the setting's mean is at least the
/// default's on every pair; decided only when every planned run of every pair gave a figure.
pub fn better_on_every_pair(pairs: &[(&[f64], &[f64], usize)]) -> Verdict {
    if pairs.is_empty() {
        return Verdict::NotEnoughRuns;
    }
    let mut all = Verdict::Held;
    for &(alt, default, planned) in pairs {
        match at_least_as_high(alt, default, planned, planned) {
            Verdict::NotEnoughRuns => return Verdict::NotEnoughRuns,
            Verdict::DidNotHold => all = Verdict::DidNotHold,
            Verdict::Held => {}
        }
    }
    all
}

/// What the defaults table compares of one run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Outcome {
    /// Env steps to the first evaluation at or above 0.9.
    pub first_0_9: Option<f64>,
    /// Mean of the last evaluations (NaN without any).
    pub final_eval: f64,
    pub collapsed: bool,
    pub non_finite: bool,
}

/// Steps by which an alternative must reach 0.9 sooner to count as faster with one seed (2
/// iterations of 2048 steps).
pub const FASTER_BY: f64 = 4096.0;

/// Whether an alternative did better than the default: reached 0.9 sooner (by more than
/// [`FASTER_BY`], or at all where the default never did) without collapsing, going non-finite or
/// ending more than 0.05 lower; or reached 0.9 without collapsing where the default collapsed.
pub fn better_than_default(a: &Outcome, d: &Outcome) -> bool {
    let faster = match (a.first_0_9, d.first_0_9) {
        (Some(x), Some(y)) => x + FASTER_BY < y,
        (Some(_), None) => true,
        _ => false,
    };
    faster && !a.collapsed && !a.non_finite && a.final_eval >= d.final_eval - 0.05
        || (d.collapsed && !a.collapsed && a.first_0_9.is_some())
}

/// The decision on one knob of the defaults table.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Decision {
    /// Every alternative finished and none did better.
    Kept,
    /// These alternatives (indices into the list given) did better.
    Candidate(Vec<usize>),
    /// The default or an alternative has not finished (or there is no alternative), and no
    /// finished one did better.
    NotEnoughRuns,
}

/// The decision on a knob from its default's outcome and its alternatives' (`None`: not finished).
pub fn knob_decision(default: Option<&Outcome>, alternatives: &[Option<Outcome>]) -> Decision {
    let Some(d) = default else { return Decision::NotEnoughRuns };
    let better: Vec<usize> = alternatives
        .iter()
        .enumerate()
        .filter(|(_, a)| a.is_some_and(|a| better_than_default(&a, d)))
        .map(|p| p.0)
        .collect();
    if !better.is_empty() {
        Decision::Candidate(better)
    } else if alternatives.is_empty() || alternatives.iter().any(Option::is_none) {
        Decision::NotEnoughRuns
    } else {
        Decision::Kept
    }
}

/// The lowest and highest of the values present, when at least two runs have one (a range of one
/// run is no range).
pub fn range(values: &[Option<f64>]) -> Option<(f64, f64)> {
    let v: Vec<f64> = values.iter().flatten().copied().collect();
    if v.len() < 2 {
        return None;
    }
    Some(v.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x))))
}

/// A figure with `digits` decimals, or `-` where there is none (NaN: no runs or no evaluations).
pub fn fig(x: f64, digits: usize) -> String {
    if x.is_finite() { format!("{x:.digits$}") } else { "-".into() }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn out(first: Option<f64>, fin: f64) -> Outcome {
        Outcome { first_0_9: first, final_eval: fin, collapsed: false, non_finite: false }
    }

    #[test]
    fn a_seed_target_holds_on_enough_passes_and_fails_once_out_of_reach() {
        // "on 3 seeds" of 3
        assert_eq!(on_seeds(3, 3, 3, 3), Verdict::Held);
        assert_eq!(on_seeds(2, 2, 3, 3), Verdict::NotEnoughRuns, "two of three finished, both passed");
        assert_eq!(on_seeds(1, 2, 3, 3), Verdict::DidNotHold, "a miss of three needed");
        assert_eq!(on_seeds(0, 0, 3, 3), Verdict::NotEnoughRuns);
        // 3 of 5 planned: one miss leaves room, three misses do not
        assert_eq!(on_seeds(1, 2, 5, 3), Verdict::NotEnoughRuns);
        assert_eq!(on_seeds(3, 4, 5, 3), Verdict::Held);
        assert_eq!(on_seeds(2, 5, 5, 3), Verdict::DidNotHold);
        // a grid of one seed cannot show 3, but a miss on it decides
        assert_eq!(on_seeds(1, 1, 1, 3), Verdict::NotEnoughRuns);
        assert_eq!(on_seeds(0, 1, 1, 3), Verdict::DidNotHold);
        assert_eq!(on_seeds(0, 0, 0, 0), Verdict::NotEnoughRuns, "nothing planned decides nothing");
    }

    #[test]
    fn a_run_short_of_the_budget_decides_a_target_only_by_passing_or_failing() {
        let m = 1_000_000.0;
        assert_eq!(reach(Some(0.9 * m), 2.0 * m, m, false), Reach::Passed);
        assert_eq!(reach(Some(0.9 * m), 2.0 * m, m, true), Reach::Missed, "collapsed after");
        assert_eq!(reach(Some(1.1 * m), 2.0 * m, m, false), Reach::Missed, "too late");
        assert_eq!(reach(None, m, m, false), Reach::Missed, "ran the whole budget");
        assert_eq!(reach(None, 0.7 * m, 3.0 * m, false), Reach::Undecided, "a 2M run against a 3M mark");
        assert_eq!(reach(None, 0.7 * m, 3.0 * m, true), Reach::Missed, "non-finite");
        assert_eq!(reach(Some(0.5 * m), 0.7 * m, 3.0 * m, false), Reach::Passed, "passed early");
        use Reach::*;
        assert_eq!(on_reaches(&[Passed, Passed, Passed], 3, 3), Verdict::Held);
        assert_eq!(on_reaches(&[Passed, Missed, Undecided], 3, 3), Verdict::DidNotHold);
        assert_eq!(on_reaches(&[Undecided, Undecided, Undecided], 3, 3), Verdict::NotEnoughRuns);
        assert_eq!(on_reaches(&[Passed, Passed], 3, 3), Verdict::NotEnoughRuns, "a seed missing");
    }

    #[test]
    fn a_mean_target_needs_every_planned_run_with_a_figure() {
        let low = |m: f64| m <= 0.1;
        assert_eq!(on_mean(&[0.0, 0.1, 0.05], 3, low), Verdict::Held);
        assert_eq!(on_mean(&[0.0, 0.5, 0.05], 3, low), Verdict::DidNotHold);
        assert_eq!(on_mean(&[0.0, 0.05], 3, low), Verdict::NotEnoughRuns);
        assert_eq!(on_mean(&[0.0, f64::NAN, 0.0], 3, low), Verdict::NotEnoughRuns, "a run without evaluations");
        assert_eq!(on_mean(&[], 0, low), Verdict::NotEnoughRuns);
        assert!(complete(3, 3) && !complete(2, 3) && !complete(0, 0));
    }

    #[test]
    fn hippo_against_ppo_on_a_mean_needs_both_groups_whole() {
        assert_eq!(at_least_as_high(&[-0.35, -0.37], &[-0.36, -0.36], 2, 2), Verdict::Held, "equal means hold");
        assert_eq!(at_least_as_high(&[-0.40, -0.37], &[-0.36, -0.36], 2, 2), Verdict::DidNotHold);
        assert_eq!(at_least_as_high(&[-0.30], &[-0.36, -0.36], 2, 2), Verdict::NotEnoughRuns, "a HIPPO seed missing");
        assert_eq!(at_least_as_high(&[-0.30, -0.3], &[-0.36, f64::NAN], 2, 2), Verdict::NotEnoughRuns);
        assert_eq!(at_least_as_high(&[], &[], 0, 0), Verdict::NotEnoughRuns);
        // 3x sooner on every seed: one seed short decides, a missing one does not
        assert_eq!(speedup_on_every_seed(&[Some(3.2), Some(4.0), Some(3.0)], 3, 3.0), Verdict::Held);
        assert_eq!(speedup_on_every_seed(&[Some(3.2), Some(2.0)], 3, 3.0), Verdict::DidNotHold);
        assert_eq!(speedup_on_every_seed(&[Some(3.2), None, Some(5.0)], 3, 3.0), Verdict::DidNotHold, "never reached");
        assert_eq!(speedup_on_every_seed(&[Some(3.2), Some(5.0)], 3, 3.0), Verdict::NotEnoughRuns);
        // a setting for both algorithms: better (or equal) on every pair, or not
        let (a, b) = ([-0.30, -0.32], [-0.35, -0.36]);
        assert_eq!(better_on_every_pair(&[(&a, &b, 2), (&a, &a, 2)]), Verdict::Held);
        assert_eq!(better_on_every_pair(&[(&a, &b, 2), (&b, &a, 2)]), Verdict::DidNotHold);
        assert_eq!(better_on_every_pair(&[(&b, &a, 2), (&a[..1], &b, 2)]), Verdict::NotEnoughRuns);
        assert_eq!(better_on_every_pair(&[]), Verdict::NotEnoughRuns);
    }

    #[test]
    fn better_means_sooner_by_two_iterations_without_ending_lower_or_collapsing() {
        let d = out(Some(20_000.0), 0.95);
        assert!(better_than_default(&out(Some(10_000.0), 0.93), &d));
        assert!(!better_than_default(&out(Some(17_000.0), 1.0), &d), "within 4096 steps");
        assert!(!better_than_default(&out(Some(10_000.0), 0.8), &d), "ends lower");
        assert!(!better_than_default(&out(Some(10_000.0), f64::NAN), &d), "no final figure is no evidence");
        let collapsed = Outcome { collapsed: true, ..out(Some(10_000.0), 0.95) };
        assert!(!better_than_default(&collapsed, &d));
        assert!(better_than_default(&out(Some(90_000.0), 0.5), &Outcome { collapsed: true, ..d }));
        assert!(
            better_than_default(&out(Some(90_000.0), 0.95), &out(None, 0.2)),
            "reached 0.9 where the default did not"
        );
        assert!(!better_than_default(&out(None, 1.0), &d));
    }

    #[test]
    fn a_default_is_kept_only_against_every_alternative() {
        let d = out(Some(20_000.0), 0.95);
        let slow = Some(out(Some(30_000.0), 0.95));
        let fast = Some(out(Some(8_000.0), 0.95));
        assert_eq!(knob_decision(Some(&d), &[slow, slow]), Decision::Kept);
        assert_eq!(knob_decision(Some(&d), &[slow, None]), Decision::NotEnoughRuns, "an alternative missing");
        assert_eq!(knob_decision(Some(&d), &[None, None]), Decision::NotEnoughRuns);
        assert_eq!(knob_decision(Some(&d), &[]), Decision::NotEnoughRuns, "nothing to compare with");
        assert_eq!(knob_decision(None, &[slow, fast]), Decision::NotEnoughRuns, "no default run");
        // a finished alternative that did better is evidence, whatever else is missing
        assert_eq!(knob_decision(Some(&d), &[None, fast, slow]), Decision::Candidate(vec![1]));
    }

    #[test]
    fn a_range_needs_two_runs_and_missing_figures_print_as_a_dash() {
        assert_eq!(range(&[Some(2048.0), None]), None, "one run is no range");
        assert_eq!(range(&[Some(4096.0), None, Some(2048.0), Some(8192.0)]), Some((2048.0, 8192.0)));
        assert_eq!(range(&[]), None);
        assert_eq!((fig(0.456, 2), fig(f64::NAN, 2), fig(f64::INFINITY, 0)), ("0.46".into(), "-".into(), "-".into()));
        assert_eq!(Verdict::NotEnoughRuns.words(), NOT_ENOUGH);
    }
}
