//! The config: serde round trip, unknown fields rejected, errors that name the field.

use hippo_rl::config::{
    AdaptiveLr, Algo, CorrelatedNoise, FutureReturn, GoalInput, HippoConfig, ImportanceCorrection, Minibatch,
    NoiseForm, RareGoals, TravelBonus,
};
use hippo_rl::relabel::{GoalStrategy, SegmentEnd};

#[test]
fn serde_round_trip_keeps_every_field() {
    let mut cfg = HippoConfig { algo: Algo::Ppo, seed: 42, minibatch: Minibatch::Size(64), ..HippoConfig::default() };
    cfg.hindsight.strategy = GoalStrategy::Future { k: 4 };
    cfg.hindsight.segment_end = SegmentEnd::Bootstrap;
    cfg.hindsight.importance = ImportanceCorrection::Truncated { max: 1.5 };
    cfg.hindsight.replay_iterations = 3;
    cfg.hindsight.future_return = FutureReturn::ToArrival;
    cfg.hindsight.end_at_goal = true;
    cfg.hindsight.end_at_rest = Some(0.002);
    cfg.guards.target_kl = Some(0.05);
    cfg.hindsight.rare_goals = Some(RareGoals { cell: 0.1, max_weight: 4.0 });
    cfg.travel_bonus = Some(TravelBonus { scale: 20.0, max_step: 0.02, anneal_from: Some(0.25) });
    cfg.correlated_noise = Some(CorrelatedNoise::new(0.75).on_dims(&[3, 1]).with_form(NoiseForm::Conditional));
    let json = serde_json::to_string_pretty(&cfg).unwrap();
    let back: HippoConfig = serde_json::from_str(&json).unwrap();
    assert_eq!(back, cfg);
    assert_eq!(HippoConfig::from_json(&json).unwrap().get(), &cfg);
}

#[test]
fn defaults_are_the_papers_settings() {
    let c = HippoConfig::default();
    assert_eq!((c.n_steps, c.n_epochs, c.minibatch), (2048, 10, Minibatch::Count(32)));
    assert_eq!((c.gamma, c.gae_lambda, c.clip_range, c.ent_coef, c.learning_rate), (0.99, 0.95, 0.2, 0.0, 3e-4));
    assert_eq!(c.hindsight.strategy, GoalStrategy::Segment { horizon: 10 });
    assert_eq!(c.minibatch.size_for(2048), 64);
    assert_eq!(Minibatch::Size(64).size_for(4096), 64);
}

#[test]
fn partial_json_fills_defaults_and_unknown_fields_are_errors() {
    let c = HippoConfig::from_json(r#"{"algo": "hippo", "hindsight": {"replay_iterations": 2}}"#).unwrap();
    assert_eq!(c.hindsight.replay_iterations, 2);
    assert_eq!(c.n_steps, 2048);
    let c = HippoConfig::from_json(r#"{"travel_bonus": {"scale": 5.0}}"#).unwrap();
    assert_eq!(c.travel_bonus, Some(TravelBonus { scale: 5.0, max_step: 0.01, anneal_from: Some(0.5) }));
    let c = HippoConfig::from_json(r#"{"hindsight": {"rare_goals": {"max_weight": 3.0}}}"#).unwrap();
    assert_eq!(c.hindsight.rare_goals, Some(RareGoals { cell: 0.05, max_weight: 3.0 }));
    assert_eq!(HippoConfig::default().hindsight.rare_goals, None);
    let c = HippoConfig::from_json(r#"{"correlated_noise": {"dims": [3]}}"#).unwrap();
    assert_eq!(c.correlated_noise, Some(CorrelatedNoise::new(0.9).on_dims(&[3])));
    let c = HippoConfig::from_json(r#"{"correlated_noise": {"form": "Conditional"}}"#).unwrap();
    assert_eq!(c.correlated_noise, Some(CorrelatedNoise::new(0.9).with_form(NoiseForm::Conditional)));
    let c = HippoConfig::from_json(r#"{"correlated_noise": {}}"#).unwrap();
    assert_eq!(c.correlated_noise, Some(CorrelatedNoise::new(0.9)));
    assert_eq!(HippoConfig::default().correlated_noise, None);
    let e = HippoConfig::from_json(r#"{"n_step": 10}"#).unwrap_err();
    assert!(e.to_string().contains("unknown field `n_step`"), "{e}");
    let e = HippoConfig::from_json(r#"{"guards": {"dual": 3.0}}"#).unwrap_err();
    assert!(e.to_string().contains("unknown field `dual`"), "{e}");
}

/// Configs and stats written before 0.2 name the relabelled samples `vicarious`: they still read.
#[test]
fn the_old_vicarious_names_still_read() {
    let c = HippoConfig::from_json(r#"{"hindsight": {"normalize_vicarious_apart": true}}"#).unwrap();
    assert!(c.hindsight.normalize_relabelled_apart);
    assert!(serde_json::to_string(&*c).unwrap().contains("\"normalize_relabelled_apart\":true"));
    let mut v = serde_json::to_value(hippo_rl::stats::IterationStats::default()).unwrap();
    let row = v.as_object_mut().unwrap();
    for (old, new, value) in [
        ("samples_vicarious", "samples_relabelled", serde_json::json!(7)),
        ("mean_vicarious_weight", "mean_relabelled_weight", serde_json::json!(0.25)),
        ("log_std_push_vicarious", "log_std_push_relabelled", serde_json::json!(-0.5)),
    ] {
        assert!(row.remove(new).is_some(), "{new} is written");
        row.insert(old.to_string(), value);
    }
    let s: hippo_rl::stats::IterationStats = serde_json::from_value(v).unwrap();
    assert_eq!((s.samples_relabelled, s.mean_relabelled_weight, s.log_std_push_relabelled), (7, 0.25, -0.5));
}

#[test]
fn errors_name_the_field() {
    let cases: Vec<(HippoConfig, &str)> = vec![
        (HippoConfig { n_epochs: 0, ..Default::default() }, "invalid config `n_epochs`: 0 must be at least 1"),
        (
            HippoConfig { minibatch: Minibatch::Size(0), ..Default::default() },
            "invalid config `minibatch.Size`: 0 must be at least 1",
        ),
        (HippoConfig { gamma: 1.5, ..Default::default() }, "invalid config `gamma`: 1.5 must be in [0, 1]"),
        (
            HippoConfig { learning_rate: f64::NAN, ..Default::default() },
            "invalid config `learning_rate`: NaN must be a positive finite number",
        ),
        (HippoConfig { clip_range: 1.0, ..Default::default() }, "invalid config `clip_range`: 1 must be below 1"),
        (
            HippoConfig { anneal_ent_from: 1.0, ..Default::default() },
            "invalid config `anneal_ent_from`: 1 must be in [0, 1)",
        ),
        (
            HippoConfig { anneal_ent_from: -0.1, ..Default::default() },
            "invalid config `anneal_ent_from`: -0.1 must be in [0, 1)",
        ),
        (
            HippoConfig {
                travel_bonus: Some(TravelBonus { scale: -1.0, max_step: 0.01, anneal_from: None }),
                ..Default::default()
            },
            "invalid config `travel_bonus.scale`: -1 must be a positive finite number",
        ),
        (
            HippoConfig {
                travel_bonus: Some(TravelBonus { scale: 1.0, max_step: 0.01, anneal_from: Some(1.0) }),
                ..Default::default()
            },
            "invalid config `travel_bonus.anneal_from`: 1 must be in [0, 1)",
        ),
        (
            HippoConfig {
                travel_bonus: Some(TravelBonus { scale: 1.0, max_step: 0.0, anneal_from: None }),
                ..Default::default()
            },
            "invalid config `travel_bonus.max_step`: 0 must be a positive finite number",
        ),
    ];
    for (cfg, msg) in cases {
        assert_eq!(cfg.check().unwrap_err().to_string(), msg);
    }
    for (rare, msg) in [
        (
            RareGoals { cell: 0.0, max_weight: 2.0 },
            "invalid config `hindsight.rare_goals.cell`: 0 must be a positive finite number",
        ),
        (
            RareGoals { cell: 0.05, max_weight: 0.5 },
            "invalid config `hindsight.rare_goals.max_weight`: 0.5 must be finite and at least 1",
        ),
        (
            RareGoals { cell: 0.05, max_weight: f64::INFINITY },
            "invalid config `hindsight.rare_goals.max_weight`: inf must be finite and at least 1",
        ),
    ] {
        let mut c = HippoConfig::default();
        c.hindsight.rare_goals = Some(rare);
        assert_eq!(c.check().unwrap_err().to_string(), msg);
    }
    for rho in [1.0, -0.1, f64::NAN] {
        let c = HippoConfig { correlated_noise: Some(CorrelatedNoise::new(rho)), ..Default::default() };
        assert_eq!(
            c.check().unwrap_err().to_string(),
            format!("invalid config `correlated_noise.rho`: {rho} must be in [0, 1)")
        );
    }
    for dims in [vec![], vec![1, 3, 1]] {
        let c = HippoConfig { correlated_noise: Some(CorrelatedNoise::new(0.5).on_dims(&dims)), ..Default::default() };
        assert_eq!(c.check().unwrap_err().field, "correlated_noise.dims");
    }
    let mut c = HippoConfig::default();
    c.hindsight.strategy = GoalStrategy::Segment { horizon: 0 };
    assert_eq!(c.check().unwrap_err().field, "hindsight.strategy.Segment.horizon");
    // the return to arrival is for Future's one-step segments only
    let mut c = HippoConfig::default();
    c.hindsight.future_return = FutureReturn::ToArrival;
    assert_eq!(c.check().unwrap_err().field, "hindsight.future_return");
    c.hindsight.strategy = GoalStrategy::Future { k: 4 };
    assert!(c.check().is_ok());
    let read: HippoConfig = serde_json::from_str(r#"{"hindsight": {"future_return": "ToArrival"}}"#).unwrap();
    assert_eq!(read.hindsight.future_return, FutureReturn::ToArrival);
    // the return to the end likewise, and neither with end_at_goal (which ends the way at the
    // goal) nor with a reward form of its own
    let mut c = HippoConfig::fetch_slide();
    c.hindsight.future_return = FutureReturn::ToEnd;
    assert!(c.check().is_ok());
    let mut bad = c.clone();
    bad.hindsight.strategy = GoalStrategy::Final;
    assert!(bad.check().unwrap_err().message.contains("ToEnd is the return of a one-step segment"));
    let mut bad = c.clone();
    bad.hindsight.end_at_goal = true;
    let e = bad.check().unwrap_err();
    assert!(e.field == "hindsight.future_return" && e.message.contains("end_at_goal"), "{e}");
    let mut bad = c.clone();
    bad.hindsight.reward_form = hippo_rl::config::RewardForm::StepsLeft;
    assert!(bad.check().unwrap_err().message.contains("StepsLeft"));
    let read: HippoConfig = serde_json::from_str(r#"{"hindsight": {"future_return": "ToEnd"}}"#).unwrap();
    assert_eq!(read.hindsight.future_return, FutureReturn::ToEnd);
    // the arrivals at rest qualify end_at_goal, and are a distance
    let mut c = HippoConfig::default();
    c.hindsight.end_at_rest = Some(0.002);
    let e = c.check().unwrap_err();
    assert!(e.field == "hindsight.end_at_rest" && e.message.contains("end_at_goal"), "{e}");
    c.hindsight.end_at_goal = true;
    assert!(c.check().is_ok());
    for bad in [0.0, -1.0, f64::NAN] {
        c.hindsight.end_at_rest = Some(bad);
        assert_eq!(c.check().unwrap_err().field, "hindsight.end_at_rest", "{bad}");
    }
    let read: HippoConfig = serde_json::from_str(r#"{"hindsight": {"end_at_rest": 0.002}}"#).unwrap();
    assert_eq!(read.hindsight.end_at_rest, Some(0.002));
    let mut c = HippoConfig::default();
    c.guards.dual_clip = Some(0.5);
    assert_eq!(c.check().unwrap_err().field, "guards.dual_clip");
    let mut c = HippoConfig::default();
    c.guards.log_std_min = 3.0;
    assert_eq!(c.check().unwrap_err().field, "guards.log_std_min");
    // the adaptive learning rate: each bound is checked, and the start must lie within them
    let adaptive = |a: AdaptiveLr| HippoConfig { adaptive_lr: Some(a), ..Default::default() };
    assert!(adaptive(AdaptiveLr::default()).check().is_ok());
    for (a, field) in [
        (AdaptiveLr { target_kl: 0.0, ..Default::default() }, "adaptive_lr.target_kl"),
        (AdaptiveLr { factor: 1.0, ..Default::default() }, "adaptive_lr.factor"),
        (AdaptiveLr { factor: f64::INFINITY, ..Default::default() }, "adaptive_lr.factor"),
        (AdaptiveLr { min_lr: -1.0, ..Default::default() }, "adaptive_lr.min_lr"),
        (AdaptiveLr { max_lr: Some(f64::NAN), ..Default::default() }, "adaptive_lr.max_lr"),
    ] {
        assert_eq!(adaptive(a).check().unwrap_err().field, field, "{a:?}");
    }
    assert_eq!(
        adaptive(AdaptiveLr { max_lr: Some(1e-4), ..Default::default() }).check().unwrap_err().to_string(),
        "invalid config `adaptive_lr`: learning_rate 0.0003 must lie within [min_lr, max_lr] = [0.000001, 0.0001]"
    );
    let partial: HippoConfig = serde_json::from_str(r#"{"adaptive_lr": {"target_kl": 0.05}}"#).unwrap();
    assert_eq!(partial.adaptive_lr, Some(AdaptiveLr { target_kl: 0.05, ..Default::default() }));
    assert!(serde_json::from_str::<HippoConfig>(r#"{"adaptive_lr": {"target": 0.05}}"#).is_err());
}

#[test]
fn the_named_presets_are_what_their_docs_say() {
    // the paper's preset differs from the defaults in the two fields its docs name, and its JSON is that
    let paper: HippoConfig =
        serde_json::from_str(r#"{"hindsight": {"segment_end": "Terminal", "importance": "None"}}"#).unwrap();
    assert_eq!(HippoConfig::paper(), paper);
    assert_ne!(HippoConfig::paper(), HippoConfig::default());
    let mut back = HippoConfig::paper();
    back.hindsight.segment_end = HippoConfig::default().hindsight.segment_end;
    back.hindsight.importance = HippoConfig::default().hindsight.importance;
    assert_eq!(back, HippoConfig::default());
    assert_eq!(HippoConfig::default().hindsight.importance, ImportanceCorrection::Truncated { max: 1.0 });
    assert_eq!(HippoConfig::default().hindsight.segment_end, SegmentEnd::Bootstrap);
    // the manipulation preset is the JSON that `cargo xtask reproduce --grid manipulation` runs
    let json = r#"{"eval_episodes": 50, "eval_every": 8, "hindsight": {"strategy": {"Future": {"k": 4}}, "segment_end": "Terminal", "importance": "None", "drop_achieved_goals": true}}"#;
    let from_json: HippoConfig = serde_json::from_str(json).unwrap();
    assert_eq!(HippoConfig::fetch_manipulation(), from_json);
    assert!(HippoConfig::fetch_manipulation().check().is_ok());
    // the Fetch preset is the same with bootstrapped segment ends cut at the goal
    let json = r#"{"eval_episodes": 50, "eval_every": 8, "hindsight": {"strategy": {"Future": {"k": 4}}, "segment_end": "Bootstrap", "importance": "None", "drop_achieved_goals": true, "end_at_goal": true}}"#;
    let from_json: HippoConfig = serde_json::from_str(json).unwrap();
    assert_eq!(HippoConfig::fetch(), from_json);
    assert!(HippoConfig::fetch().check().is_ok());
    assert_ne!(HippoConfig::fetch(), HippoConfig::fetch_manipulation());
    // the FetchSlide preset is the Fetch preset without end_at_goal, with the step bounded and
    // twice the batch
    let json = r#"{"n_steps": 4096, "eval_episodes": 50, "eval_every": 8, "adaptive_lr": {"target_kl": 0.03}, "hindsight": {"strategy": {"Future": {"k": 4}}, "segment_end": "Bootstrap", "importance": "None", "drop_achieved_goals": true}}"#;
    let from_json: HippoConfig = serde_json::from_str(json).unwrap();
    assert_eq!(HippoConfig::fetch_slide(), from_json);
    assert!(HippoConfig::fetch_slide().check().is_ok());
    // and it is what the runs it was chosen from were given (their config.json)
    let kept = r#"{"eval_episodes":50,"eval_every":8,"hindsight":{"drop_achieved_goals":true,"end_at_goal":false,"importance":"None","strategy":{"Future":{"k":4}}},"adaptive_lr":{"target_kl":0.03},"n_steps":4096}"#;
    assert_eq!(HippoConfig::fetch_slide(), serde_json::from_str::<HippoConfig>(kept).unwrap());
    assert!(!HippoConfig::default().hindsight.drop_achieved_goals);
    // the FetchPickAndPlace preset is the Fetch preset with twice the batch and the goal's offset
    let json = r#"{"n_steps": 4096, "eval_episodes": 50, "eval_every": 8, "goal_input": "Relative", "hindsight": {"strategy": {"Future": {"k": 4}}, "segment_end": "Bootstrap", "importance": "None", "drop_achieved_goals": true, "end_at_goal": true}}"#;
    let from_json: HippoConfig = serde_json::from_str(json).unwrap();
    assert_eq!(HippoConfig::fetch_pick_and_place(), from_json);
    assert!(HippoConfig::fetch_pick_and_place().check().is_ok());
    // the bit-flip preset is the JSON that `cargo xtask reproduce --grid bit-flip` runs
    let json = r#"{"n_steps": 512, "learning_rate": 0.001, "gamma": 0.98, "adaptive_lr": {"target_kl": 0.02}, "normalize_inputs": false, "eval_episodes": 50, "eval_every": 4, "hindsight": {"strategy": {"Future": {"k": 4}}, "importance": "None"}, "ent_coef": 0.05, "goal_input": "Relative"}"#;
    let from_json: HippoConfig = serde_json::from_str(json).unwrap();
    assert_eq!(HippoConfig::bit_flip(), from_json);
    assert!(HippoConfig::bit_flip().check().is_ok());
    assert!(HippoConfig::default().normalize_inputs);
    // the goal input: desired unless asked, "Relative" by name, nothing else
    assert_eq!(HippoConfig::default().goal_input, GoalInput::Desired);
    let rel: HippoConfig = serde_json::from_str(r#"{"goal_input": "Relative"}"#).unwrap();
    assert_eq!(rel.goal_input, GoalInput::Relative);
    let e = serde_json::from_str::<HippoConfig>(r#"{"goal_input": "Offset"}"#).unwrap_err().to_string();
    assert!(e.contains("Desired") && e.contains("Relative"), "{e}");
}
