//! Algorithm 1 on small generated datasets: bad configs refused before training, a tiny run
//! reduces the loss, writes a loadable bundle, and resumes from its checkpoints.

use std::path::PathBuf;

use offdyn_models::PlanJob;
use offdyn_models::train::{AucStop, TrainConfig, run_algorithm1_on};
use offdyn_models::{ModelError, PlanRequest, Preset, TARGET_CONTEXT, load_planner};

mod common;
use common::{ACT, dataset, opts};

/// burn's flex backend seeds one generator per process (`Device::seed`), so two trainings
/// running at once in one process draw from each other's stream: the tests that compare
/// trained weights take this lock, and every test here trains, so all do.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn config(dir: &std::path::Path) -> TrainConfig {
    TrainConfig::new(
        "hopper-foot-friction",
        PathBuf::from("source.hdf5"),
        PathBuf::from("target.hdf5"),
        dir.to_path_buf(),
        Preset::Tiny,
    )
}

fn config_error(cfg: &TrainConfig) -> String {
    let src = dataset(2, 10, 0.3, 1, "hopper");
    let tgt = dataset(2, 10, 0.1, 2, "hopper");
    match run_algorithm1_on(cfg, src, tgt, serde_json::Value::Null, opts(None)) {
        Err(ModelError::Config(m)) => m,
        other => panic!("expected a config error, got {other:?}"),
    }
}

#[test]
fn bad_configs_are_refused_before_training() {
    let _serial = serial();
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut c = config(tmp.path());
    c.horizon = Some(0);
    assert!(config_error(&c).contains("horizon"));
    let mut c = config(tmp.path());
    c.denoiser.context_dropout = 1.5;
    assert!(config_error(&c).contains("context_dropout"));
    let mut c = config(tmp.path());
    c.horizon = Some(7); // tiny U-Net halves the horizon once
    assert!(config_error(&c).contains("multiple of 2"));
    let mut c = config(tmp.path());
    c.denoiser.batch_size = 3;
    assert!(config_error(&c).contains("even"));
    for share in [0.0, 1.0, f32::NAN] {
        let mut c = config(tmp.path());
        c.denoiser.target_share = share;
        assert!(config_error(&c).contains("target_share"), "{share}");
    }
    let stop = |auc, check_every, max_steps| {
        Some(AucStop {
            auc,
            check_every,
            max_steps,
        })
    };
    let mut c = config(tmp.path());
    c.classifier.until_auc = stop(0.4, 10, 100);
    assert!(config_error(&c).contains("until_auc.auc"));
    c.classifier.until_auc = stop(0.9, 0, 100);
    assert!(config_error(&c).contains("check_every"));
    c.classifier.until_auc = stop(0.9, 10, c.classifier.steps - 1);
    assert!(config_error(&c).contains("max_steps"));
    let mut c = config(tmp.path());
    c.inverse.until_auc = stop(0.9, 10, 100);
    assert!(config_error(&c).contains("only the classifier"));

    // Unknown fields in a config file.
    let path = tmp.path().join("cfg.json");
    let mut v = serde_json::to_value(config(tmp.path())).expect("json");
    v["learning_rate"] = serde_json::json!(1.0);
    std::fs::write(&path, v.to_string()).expect("write");
    let e = TrainConfig::from_json_file(&path).expect_err("unknown field");
    assert!(e.to_string().contains("learning_rate"), "{e}");

    // A dataset of the wrong env, or wrong dims.
    let c = config(&tmp.path().join("run-env"));
    let src = dataset(2, 10, 0.3, 1, "halfcheetah");
    let tgt = dataset(2, 10, 0.1, 2, "hopper");
    let e = run_algorithm1_on(&c, src, tgt, serde_json::Value::Null, opts(None))
        .expect_err("wrong env");
    assert!(e.to_string().contains("halfcheetah"), "{e}");
    assert!(
        !tmp.path().join("run-env").exists(),
        "nothing written before the checks pass"
    );
}

#[test]
fn tiny_run_reduces_loss_writes_a_bundle_and_resumes() {
    let _serial = serial();
    let tmp = tempfile::tempdir().expect("tempdir");
    let run = tmp.path().join("run");
    let mut c = config(&run);
    c.denoiser.steps = 60;
    c.log_every = 10;
    c.checkpoint_every = 20;
    let src = dataset(6, 20, 0.3, 1, "hopper");
    let tgt = dataset(3, 20, 0.1, 2, "hopper");
    let bundle = run_algorithm1_on(
        &c,
        src.clone(),
        tgt.clone(),
        serde_json::Value::Null,
        opts(None),
    )
    .expect("train");

    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).expect("summary"))
            .expect("json");
    let first = summary["denoiser_first_loss"].as_f64().expect("first");
    let last = summary["denoiser_final_loss"].as_f64().expect("last");
    assert!(last < first, "loss went from {first} to {last}");
    let metrics = std::fs::read_to_string(run.join("metrics.jsonl")).expect("metrics");
    assert!(metrics.lines().any(|l| l.contains("\"classifier\"")));
    assert!(metrics.lines().any(|l| l.contains("\"denoiser\"")));
    assert!(run.join("config.json").exists() && run.join("provenance.json").exists());
    let provenance: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(run.join("provenance.json")).expect("provenance"),
    )
    .expect("json");
    assert_eq!(provenance["backend"], "flex", "the backend is recorded");

    let mut planner = load_planner(&bundle, "tiny").expect("load trained bundle");
    let plan = planner
        .plan(&PlanJob::cold(&[PlanRequest {
            state: tgt.obs(0).to_vec(),
            context: TARGET_CONTEXT,
            guidance: None,
            steps: None,
            seed: Some(5),
            candidates: Some(2),
        }]))
        .expect("plan");
    assert_eq!(plan[0].action.len(), ACT);

    // Rerun on the finished run directory: every stage loads from its checkpoint, and the
    // bundle it writes again holds the same weights.
    let device = Default::default();
    let weights = |d: &std::path::Path| {
        offdyn_models::params::collect_params(
            &offdyn_models::bundle::load_parts(d, &device)
                .expect("load")
                .unet,
        )
    };
    let before = weights(&bundle);
    let again = run_algorithm1_on(
        &c,
        src.clone(),
        tgt.clone(),
        serde_json::Value::Null,
        opts(None),
    )
    .expect("resume");
    assert_eq!(again, bundle);
    assert_eq!(
        weights(&again),
        before,
        "the finished run's weights, not retrained ones"
    );

    // A different config in the same run directory is refused.
    let mut c2 = c.clone();
    c2.seed = 99;
    let e = run_algorithm1_on(&c2, src, tgt, serde_json::Value::Null, opts(None))
        .expect_err("different config");
    assert!(e.to_string().contains("different config"), "{e}");
}

#[test]
fn paused_run_resumes_from_its_checkpoints() {
    let _serial = serial();
    let tmp = tempfile::tempdir().expect("tempdir");
    let run = tmp.path().join("run");
    let mut c = config(&run);
    c.classifier.steps = 10;
    c.inverse.steps = 10;
    c.denoiser.steps = 20;
    let src = dataset(4, 12, 0.3, 1, "hopper");
    let tgt = dataset(2, 12, 0.1, 2, "hopper");
    // 10 classifier + 10 inverse + 5 denoiser steps, then pause.
    let budget = opts(Some(25));
    match run_algorithm1_on(
        &c,
        src.clone(),
        tgt.clone(),
        serde_json::Value::Null,
        budget,
    ) {
        Err(ModelError::Paused { stage, step }) => {
            assert_eq!((stage.as_str(), step), ("denoiser", 5))
        }
        other => panic!("expected a pause, got {other:?}"),
    }
    let ck = run.join("checkpoints").join("denoiser");
    assert!(ck.join("optim.bpk").exists() && ck.join("ema.bpk").exists());
    // Resume: 15 more denoiser steps, the context models are loaded, not retrained.
    let budget = opts(Some(15));
    let bundle = run_algorithm1_on(
        &c,
        src.clone(),
        tgt.clone(),
        serde_json::Value::Null,
        budget,
    )
    .expect("resume to the end");
    assert!(bundle.join("manifest.json").exists());
    // The paused and resumed run ships the weights of the uninterrupted one.
    let mut whole = c.clone();
    whole.run_dir = tmp.path().join("whole");
    let whole_bundle = run_algorithm1_on(&whole, src, tgt, serde_json::Value::Null, opts(None))
        .expect("uninterrupted");
    let device = Default::default();
    let parts = |d: &std::path::Path| offdyn_models::bundle::load_parts(d, &device).expect("load");
    let (a, b) = (parts(&bundle), parts(&whole_bundle));
    use offdyn_models::params::collect_params;
    assert_eq!(collect_params(&a.unet), collect_params(&b.unet), "denoiser");
    assert_eq!(
        collect_params(&a.context.classifier),
        collect_params(&b.context.classifier),
        "classifier"
    );
    let metrics = std::fs::read_to_string(run.join("metrics.jsonl")).expect("metrics");
    let last_step = metrics
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["stage"] == "denoiser")
        .filter_map(|v| v["step"].as_u64())
        .max();
    assert_eq!(last_step, Some(20));
}

/// Trains a two-update run on `src` and `tgt` with `edit` applied to the config; returns the
/// bundle's context statistics and the run summary's context ranges.
fn context_stats_of(
    src: &offdyn_data::Dataset,
    tgt: &offdyn_data::Dataset,
    edit: impl FnOnce(&mut TrainConfig),
) -> (serde_json::Value, serde_json::Value) {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut c = config(&tmp.path().join("run"));
    c.denoiser.steps = 2;
    c.classifier.steps = 2;
    c.inverse.steps = 2;
    edit(&mut c);
    let bundle = run_algorithm1_on(
        &c,
        src.clone(),
        tgt.clone(),
        serde_json::Value::Null,
        opts(None),
    )
    .expect("train");
    let read = |p: std::path::PathBuf| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(&p).expect("read")).expect("json")
    };
    let manifest = read(bundle.join("manifest.json"));
    let summary = read(tmp.path().join("run").join("summary.json"));
    (
        manifest["context_models"]["stats"].clone(),
        summary["context_ranges"].clone(),
    )
}

/// The return context's scale: `joint` puts 1 at the best window over source ∪ target, `target`
/// at the best target window (source windows above it are clamped to 1), so that `[1, 1, 0]`
/// asks for a return the target data has.
#[test]
fn the_return_reference_sets_where_return_one_lies() {
    let _serial = serial();
    let src = dataset(4, 12, 0.3, 1, "hopper");
    let mut tgt = dataset(2, 12, 0.1, 2, "hopper");
    // Target rewards well below every source reward: no target window reaches the source's best.
    for r in &mut tgt.rewards {
        *r -= 10.0;
    }
    let run = |reference: &str| {
        context_stats_of(&src, &tgt, |c| {
            c.denoiser.return_reference =
                serde_json::from_value(serde_json::json!(reference)).expect("reference");
        })
    };
    let (joint, joint_ranges) = run("joint");
    let (target, target_ranges) = run("target");
    assert_eq!(joint["return_reference"], "joint");
    assert_eq!(target["return_reference"], "target");
    assert_eq!(joint["return_min"], target["return_min"]);
    let (jmax, tmax) = (
        joint["return_max"].as_f64().expect("max"),
        target["return_max"].as_f64().expect("max"),
    );
    assert!(
        tmax < jmax,
        "target reference {tmax} must lie below the joint one {jmax}"
    );
    // Quantiles [min, 10%, 50%, 90%, max] of the return context per dataset.
    let top = |r: &serde_json::Value, set: &str| r[set]["return"][4].as_f64().expect("q");
    assert!(top(&joint_ranges, "target") < 0.99, "{joint_ranges}");
    assert_eq!(top(&joint_ranges, "source"), 1.0);
    assert_eq!(top(&target_ranges, "target"), 1.0, "{target_ranges}");
    assert_eq!(top(&target_ranges, "source"), 1.0);
    // Source windows above the best target window are clamped, not extrapolated.
    let median = |r: &serde_json::Value| r["source"]["return"][2].as_f64().expect("q");
    assert_eq!(median(&target_ranges), 1.0, "{target_ranges}");
}

/// The return floor under a termination penalty: `penalized` puts 0 at the smallest penalized
/// window return (below every unpenalized one), `unpenalized` keeps the floor a run without the
/// penalty has, so the penalty only lowers the windows that lead into a fall.
#[test]
fn the_return_floor_sets_where_return_zero_lies_under_a_penalty() {
    let _serial = serial();
    let mut src = dataset(4, 12, 0.3, 1, "hopper");
    let tgt = dataset(2, 12, 0.1, 2, "hopper");
    // The first source episode ends in a fall.
    src.terminals[11] = true;
    src.timeouts[11] = false;
    let run = |penalty: f32, floor: &str| {
        context_stats_of(&src, &tgt, |c| {
            c.denoiser.termination_penalty = penalty;
            c.denoiser.return_floor =
                serde_json::from_value(serde_json::json!(floor)).expect("floor");
        })
        .0
    };
    let min = |v: &serde_json::Value| v["return_min"].as_f64().expect("return_min");
    let (none, penalized, unpenalized) = (
        run(0.0, "penalized"),
        run(-100.0, "penalized"),
        run(-100.0, "unpenalized"),
    );
    assert!(
        min(&penalized) < min(&none) - 50.0,
        "penalized floor {} against {}",
        min(&penalized),
        min(&none)
    );
    assert_eq!(min(&unpenalized), min(&none));
    assert_eq!(unpenalized["return_max"], none["return_max"]);
    assert_eq!(unpenalized["termination_penalty"], -100.0);
}

/// The dynamics reference: `joint` scales Eq. 4 by the largest |mean log-ratio| of any window,
/// `target` by the target windows' median one, so the median target window scores 1.
#[test]
fn the_dynamics_reference_sets_where_the_score_one_lies() {
    let _serial = serial();
    let src = dataset(4, 12, 0.3, 1, "hopper");
    let tgt = dataset(4, 12, 0.1, 2, "hopper");
    let run = |reference: &str| {
        context_stats_of(&src, &tgt, |c| {
            c.classifier.steps = 50;
            c.denoiser.dynamics_reference =
                serde_json::from_value(serde_json::json!(reference)).expect("reference");
        })
    };
    let ((joint, joint_ranges), (target, target_ranges)) = (run("joint"), run("target"));
    let kappa = |v: &serde_json::Value| v["kappa"].as_f64().expect("kappa");
    assert!(
        kappa(&target) < kappa(&joint),
        "target kappa {} against joint {}",
        kappa(&target),
        kappa(&joint)
    );
    // Quantiles [min, 10%, 50%, 90%, max] of the dynamics score per dataset.
    let median = |r: &serde_json::Value| r["target"]["dynamics_score"][2].as_f64().expect("q");
    assert!(median(&joint_ranges) < 1.0, "{joint_ranges}");
    assert_eq!(median(&target_ranges), 1.0, "{target_ranges}");
    // The bundle records that median: the score the target context's 1 is planned as.
    let recorded = |s: &serde_json::Value| s["target_dynamics_score"].as_f64().expect("recorded");
    assert!(median(&joint_ranges) > 0.0, "{joint_ranges}");
    assert_eq!(recorded(&joint) as f32, median(&joint_ranges) as f32);
    assert_eq!(recorded(&target), 1.0);
    assert!(joint.get("dynamics_ranks").is_none(), "{joint}");
    // `rank`: the bundle records the knots, and the two datasets' scores are ranks of the
    // balanced mixture: target windows above source windows, the median target window in (0, 1).
    let (rank, rank_ranges) = run("rank");
    let knots = rank["dynamics_ranks"].as_array().expect("knots");
    assert_eq!(knots.len(), offdyn_models::train::DYNAMICS_RANK_KNOTS);
    let m = median(&rank_ranges);
    assert!(m > 0.0 && m < 1.0, "{rank_ranges}");
    let source_median = rank_ranges["source"]["dynamics_score"][2]
        .as_f64()
        .expect("q");
    assert!(source_median < m, "{rank_ranges}");
    assert_eq!(recorded(&rank) as f32, m as f32);
}

/// A snapshot after `k` updates of a longer run holds the weights a run of `k` updates ships:
/// the points of a learning curve read from one run are the runs of those lengths.
#[test]
fn a_snapshot_holds_the_bundle_of_a_run_that_long() {
    let _serial = serial();
    use offdyn_models::bundle::load_parts;
    use offdyn_models::params::collect_params;

    let tmp = tempfile::tempdir().expect("tempdir");
    let src = dataset(4, 16, 0.3, 1, "hopper");
    let tgt = dataset(2, 16, 0.1, 2, "hopper");
    let mut long = config(&tmp.path().join("long"));
    long.classifier.steps = 10;
    long.inverse.steps = 10;
    long.denoiser.steps = 12;
    long.denoiser.ema_start = 2;
    long.denoiser.ema_every = 1;
    long.denoiser.snapshots = vec![1, 6];
    long.checkpoint_every = 4;
    let mut short = long.clone();
    short.run_dir = tmp.path().join("short");
    short.denoiser.steps = 6;
    short.denoiser.snapshots.clear();
    let train = |c: &TrainConfig| {
        run_algorithm1_on(
            c,
            src.clone(),
            tgt.clone(),
            serde_json::Value::Null,
            opts(None),
        )
        .expect("train")
    };
    let long_bundle = train(&long);
    let short_bundle = train(&short);
    let device = Default::default();
    let weights =
        |dir: &std::path::Path| collect_params(&load_parts(dir, &device).expect("load").unet);
    let snap = long.run_dir.join("snapshots").join("6");
    assert_eq!(weights(&snap.join("bundle")), weights(&short_bundle));
    assert_ne!(
        weights(&snap.join("bundle")),
        weights(&long_bundle),
        "training went on after the snapshot"
    );
    let meta: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(snap.join("snapshot.json")).expect("snapshot.json"),
    )
    .expect("json");
    assert_eq!(meta["updates"], 6);
    assert_eq!(meta["resumed_at"], 0);
    assert!(meta["process_cpu_s"].as_f64().is_some_and(|s| s > 0.0));
    // Before the EMA starts a snapshot holds the weights, as a run that short ships them.
    assert!(
        long.run_dir
            .join("snapshots/1/bundle/manifest.json")
            .exists()
    );

    // Snapshots out of order or past the run are refused before training.
    let mut bad = long.clone();
    bad.run_dir = tmp.path().join("bad");
    bad.denoiser.snapshots = vec![6, 6];
    assert!(config_error(&bad).contains("strictly increasing"));
    bad.denoiser.snapshots = vec![12];
    assert!(config_error(&bad).contains("below denoiser.steps"));
}

/// The classifier's budget by AUC (`until_auc`): a goal met at `steps` trains the fixed-budget
/// classifier, update for update; a goal never met runs to `max_steps`, and a run paused in
/// those extra updates resumes to the uninterrupted run's weights.
#[test]
fn classifier_budget_by_auc_stops_at_the_goal_or_the_cap_and_resumes() {
    let _serial = serial();
    let tmp = tempfile::tempdir().expect("tempdir");
    let src = dataset(4, 12, 0.3, 1, "hopper");
    let tgt = dataset(2, 12, 0.1, 2, "hopper");
    let cfg = |name: &str, until_auc: Option<AucStop>| {
        let mut c = config(&tmp.path().join(name));
        c.classifier.steps = 40;
        c.inverse.steps = 2;
        c.denoiser.steps = 2;
        c.classifier.until_auc = until_auc;
        c
    };
    let train = |c: &TrainConfig, s: &offdyn_data::Dataset, t: &offdyn_data::Dataset, budget| {
        run_algorithm1_on(
            c,
            s.clone(),
            t.clone(),
            serde_json::Value::Null,
            opts(budget),
        )
    };
    let report = |c: &TrainConfig| -> serde_json::Value {
        let text = std::fs::read_to_string(c.run_dir.join("summary.json")).expect("summary");
        serde_json::from_str::<serde_json::Value>(&text).expect("json")["context_models"].clone()
    };
    let device = Default::default();
    let classifier = |bundle: &std::path::Path| {
        let parts = offdyn_models::bundle::load_parts(bundle, &device).expect("load");
        offdyn_models::params::collect_params(&parts.context.classifier)
    };

    let fixed = cfg("fixed", None);
    let fixed_bundle = train(&fixed, &src, &tgt, None).expect("fixed budget");
    let fixed_auc = report(&fixed)["classifier_auc"].as_f64().expect("auc");
    assert_eq!(report(&fixed)["classifier_steps"], 40);

    // Met at the first check (the goal is the fixed run's own AUC): the same classifier.
    assert!(
        fixed_auc > 0.5,
        "40 updates separate the two datasets: {fixed_auc}"
    );
    let met = cfg(
        "met",
        Some(AucStop {
            auc: fixed_auc,
            check_every: 20,
            max_steps: 100,
        }),
    );
    let bundle = train(&met, &src, &tgt, None).expect("goal met");
    assert_eq!(report(&met)["classifier_steps"], 40);
    assert_eq!(classifier(&bundle), classifier(&fixed_bundle));

    // Never met: one dataset as both domains ties every logit, AUC 0.5 < 1, so the checks at
    // 40, 60 and 80 fail and the cap stops it at 100.
    let never = Some(AucStop {
        auc: 1.0,
        check_every: 20,
        max_steps: 100,
    });
    let whole = cfg("whole", never.clone());
    let whole_bundle = train(&whole, &src, &src, None).expect("to the cap");
    assert_eq!(report(&whole)["classifier_steps"], 100);
    assert!((report(&whole)["classifier_auc"].as_f64().expect("auc") - 0.5).abs() < 1e-9);

    // Paused at update 50, past `steps` and between two checks, then resumed.
    let paused = cfg("paused", never);
    match train(&paused, &src, &src, Some(50)) {
        Err(ModelError::Paused { stage, step }) => {
            assert_eq!((stage.as_str(), step), ("classifier", 50))
        }
        other => panic!("expected a pause, got {other:?}"),
    }
    let resumed = train(&paused, &src, &src, None).expect("resume");
    assert_eq!(report(&paused)["classifier_steps"], 100);
    assert_eq!(classifier(&resumed), classifier(&whole_bundle));
}
