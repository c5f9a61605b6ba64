//! Every kind of run on tiny real data, and the server serving what the runs trained.

use super::*;
use crate::budget::BudgetName;
use crate::grid::{Block, RunKey};
use crate::method::Method;
use crate::status::{Status, status};
use offdyn_agents::offline::{Algo, Mode};
use offdyn_client::{ConnectOptions, Pool};
use offdyn_data::Dataset;
use offdyn_models::diffuser::DiffuserMode;
use offdyn_server::{ModelSource, RunningServer, ServerConfig};
use rand::{Rng, SeedableRng};

/// A small hopper-shaped dataset (random transitions, episodes of 20) written as HDF5.
fn write_dataset(path: &Path, n: usize, seed: u64) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut d = Dataset::new(11, 3);
    for i in 0..n {
        let s: Vec<f32> = (0..11).map(|_| rng.random_range(-1.0..1.0)).collect();
        let a: Vec<f32> = (0..3).map(|_| rng.random_range(-1.0..1.0)).collect();
        let s2: Vec<f32> = s.iter().map(|x| 0.9 * x + 0.05).collect();
        d.push(&s, &a, rng.random_range(0.0..3.0), &s2, false, i % 20 == 19)
            .expect("push");
    }
    d.metadata = serde_json::json!({"env": "hopper"});
    offdyn_data::write_hdf5(&d, path).expect("write dataset");
}

/// Every file under `dir` (relative path, bytes, modification time), sorted.
fn snapshot(dir: &Path) -> Vec<(PathBuf, Vec<u8>, std::time::SystemTime)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let m = std::fs::metadata(&p).unwrap().modified().unwrap();
                out.push((
                    p.strip_prefix(dir).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                    m,
                ));
            }
        }
    }
    out.sort();
    out
}

fn tiny_grid(root: &Path) -> Grid {
    let data = root.join("datasets");
    std::fs::create_dir_all(&data).unwrap();
    write_dataset(&data.join("hopper-medium-expert.hdf5"), 400, 1);
    write_dataset(&data.join("hopper-leg-size-target.hdf5"), 100, 2);
    Grid {
        name: "tiny".into(),
        about: String::new(),
        budget: BudgetName::Tiny,
        scale: None,
        datasets_dir: data,
        variants: None,
        blocks: vec![
            Block {
                settings: vec!["hopper-leg-size".into()],
                methods: vec![
                    Method::BcqFt,
                    Method::CqlDara,
                    Method::Ours,
                    Method::DiffuserFt,
                ],
                seeds: vec![0],
            },
            Block {
                settings: vec!["walker2d-foot-gear".into()],
                methods: vec![Method::Ours],
                seeds: vec![0],
            },
        ],
    }
}

/// A preset that adds a classifier budget by AUC leaves valid the runs whose fixed-budget
/// classifier had met its goal (the rule would have stopped at once), and only those.
#[test]
fn a_classifier_budget_by_auc_the_run_had_met_leaves_it_valid() {
    let root = tempfile::tempdir().unwrap();
    let grid = tiny_grid(root.path());
    let key = RunKey {
        setting: "hopper-leg-size".into(),
        method: Method::Ours,
        seed: 0,
    };
    let dir = root.path().join("run");
    let old = crate::spec::resolve(&grid, &key, &dir).unwrap();
    let with_rule = |edit: &dyn Fn(&mut offdyn_models::train::TrainConfig)| {
        let mut s = old.clone();
        if let TrainSpec::Diffusion(c) = &mut s.train {
            c.classifier.until_auc = Some(offdyn_models::train::CPU_CLASSIFIER_UNTIL_AUC);
            edit(c);
        }
        s
    };
    let new = with_rule(&|_| {});
    assert!(!old.same_training_as(&new));
    let write_auc = |auc: f64| {
        std::fs::create_dir_all(dir.join("train")).unwrap();
        let summary = serde_json::json!({"context_models": {"classifier_auc": auc}});
        std::fs::write(dir.join("train/summary.json"), summary.to_string()).unwrap();
    };
    assert!(!old.trains_as(&new, &dir), "no training summary: not known");
    write_auc(0.995);
    assert!(old.trains_as(&new, &dir));
    assert!(old.trains_as(&old, &dir));
    assert!(!old.trains_as(&with_rule(&|c| c.classifier.steps += 1), &dir));
    assert!(!old.trains_as(&with_rule(&|c| c.denoiser.steps += 1), &dir));
    write_auc(0.98);
    assert!(!old.trains_as(&new, &dir), "the rule would have trained on");
}

/// Which grid ran a cell does not change what it trained: the same key, budget, data and
/// training under another grid's name is the same training, and any other change is not.
#[test]
fn a_cell_run_by_another_grid_trains_the_same_and_a_changed_one_does_not() {
    let root = tempfile::tempdir().unwrap();
    let grid = tiny_grid(root.path());
    let key = RunKey {
        setting: "walker2d-foot-gear".into(),
        method: Method::Ours,
        seed: 0,
    };
    let dir = root.path().join("run");
    let here = crate::spec::resolve(&grid, &key, &dir).unwrap();
    let mut elsewhere = here.clone();
    elsewhere.grid = "another-grid".into();
    assert!(elsewhere.same_training_as(&here));
    assert!(elsewhere.trains_as(&here, &dir));
    if let TrainSpec::Diffusion(c) = &mut elsewhere.train {
        c.denoiser.steps += 1;
    }
    assert!(!elsewhere.same_training_as(&here));
    assert!(!elsewhere.trains_as(&here, &dir));
    let mut other_seed = here.clone();
    other_seed.key.seed = 1;
    assert!(!other_seed.same_training_as(&here));
}

#[test]
fn grid_order_is_seed_first_and_bad_settings_are_named() {
    let mut g = tiny_grid(tempfile::tempdir().unwrap().path());
    g.blocks[0].seeds = vec![1, 0];
    let runs = g.runs().unwrap();
    assert_eq!(runs.len(), 9);
    assert!(runs[..5].iter().all(|r| r.seed == 0));
    assert_eq!(runs[4].setting, "walker2d-foot-gear");
    g.blocks[1].settings = vec!["hopper-moon".into()];
    let e = g.runs().unwrap_err().chain();
    assert!(
        e.contains("hopper-moon") && e.contains("hopper-leg-size"),
        "{e}"
    );
    let bad: Result<Grid, _> =
        serde_json::from_str(r#"{"name":"x","budget":"cpu","blocks":[],"extra":1}"#);
    assert!(bad.is_err());
    let m: Method = serde_json::from_str("\"r+ds+id\"").unwrap();
    assert_eq!(m, Method::Ours);
}

/// A grid's `scale` multiplies every trained method's updates (not the context models'),
/// and a scale that is not a positive number is refused.
#[test]
fn a_scaled_grid_multiplies_the_training_updates() {
    let tmp = tempfile::tempdir().unwrap();
    let mut g = tiny_grid(tmp.path());
    g.budget = BudgetName::Cpu;
    g.blocks.truncate(1);
    let keys = g.runs().unwrap();
    let specs = |g: &Grid| -> Vec<RunSpec> {
        keys.iter()
            .map(|k| resolve(g, k, &tmp.path().join(k.dir_name())).unwrap())
            .collect()
    };
    let base = specs(&g);
    g.scale = Some(2.5);
    let scaled = specs(&g);
    for (b, s) in base.iter().zip(&scaled) {
        match (&b.train, &s.train) {
            (TrainSpec::Offline(b), TrainSpec::Offline(s)) => {
                assert_eq!(s.updates, b.updates * 5 / 2);
                assert_eq!(s.finetune_updates, b.finetune_updates * 5 / 2);
                assert_eq!(s.dara.steps, b.dara.steps);
            }
            (TrainSpec::Diffusion(b), TrainSpec::Diffusion(s)) => {
                assert_eq!(s.denoiser.steps, b.denoiser.steps * 5 / 2);
                assert_eq!(s.classifier.steps, b.classifier.steps);
            }
            (TrainSpec::Diffuser(b), TrainSpec::Diffuser(s)) => {
                assert_eq!(s.denoiser.steps, b.denoiser.steps * 5 / 2);
                assert_eq!(s.value.steps, b.value.steps * 5 / 2);
            }
            other => panic!("trainer changed: {other:?}"),
        }
    }
    for x in [0.0, -1.0, f64::NAN] {
        g.scale = Some(x);
        let e = g.runs().unwrap_err().chain();
        assert!(e.contains("scale"), "{e}");
    }
}

/// Copy directory `from` to `to`, recursively. In-process rather than `cp -r`: a child process
/// forked while another test holds a run directory's lock would hold that lock too until it
/// execs, and that test would see the directory still running after it let go.
fn copy_tree(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let dest = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_tree(&entry.path(), &dest);
        } else {
            std::fs::copy(entry.path(), &dest).unwrap();
        }
    }
}

/// A run directory held by another writer is `running`, and a second writer is refused
/// without a failure being recorded in the directory.
#[test]
fn a_locked_run_is_running_and_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let grid = tiny_grid(tmp.path());
    let runs_dir = tmp.path().join("runs");
    let keys = grid.runs().unwrap();
    let dir = runs_dir.join(keys[0].dir_name());
    let lock = crate::lock::lock_run_dir(&dir).unwrap();
    let st = status(&grid, &keys[0], &runs_dir).unwrap();
    assert!(st.label().starts_with("running (pid "), "{}", st.label());
    let Err(RunError::Failed(e)) = run_index(&grid, 0, &runs_dir) else {
        panic!("a second writer must be refused")
    };
    assert!(
        e.chain().contains("in use by another offdyn process"),
        "{}",
        e.chain()
    );
    assert!(!dir.join(ERROR_FILE).exists());
    drop(lock);
    assert!(
        crate::lock::freed_soon(&dir),
        "the lock is still held after its drop"
    );
    assert!(matches!(
        status(&grid, &keys[0], &runs_dir).unwrap(),
        Status::Pending
    ));
}

/// A failed run records its whole error chain (what was being done and why) in `error.json`,
/// and its status says so.
#[test]
fn a_failed_run_records_the_error_chain() {
    let tmp = tempfile::tempdir().unwrap();
    let grid = tiny_grid(tmp.path());
    let runs_dir = tmp.path().join("runs");
    let target = grid.datasets_dir.join("hopper-leg-size-target.hdf5");
    std::fs::write(&target, b"not hdf5").unwrap();
    let Err(RunError::Failed(e)) = run_index(&grid, 0, &runs_dir) else {
        panic!("a run on an unreadable dataset must fail")
    };
    let context = format!("target dataset {}", target.display());
    assert_eq!(e.to_string(), context);
    let chain = e.chain();
    assert!(chain.starts_with(&format!("{context}: ")) && chain.len() > context.len() + 2);
    let keys = grid.runs().unwrap();
    let recorded: RunErrorFile =
        read_json(&runs_dir.join(keys[0].dir_name()).join(ERROR_FILE)).unwrap();
    assert_eq!(recorded.error, chain);
    assert_eq!(
        status(&grid, &keys[0], &runs_dir).unwrap(),
        Status::Failed(chain)
    );
}

/// Every kind of run on tiny real data: trained, served by the real server on loopback,
/// evaluated in real MuJoCo by the real client; resumed, skipped, reported.
#[test]
fn tiny_grid_runs_every_kind_through_the_server() {
    let tmp = tempfile::tempdir().unwrap();
    let grid = tiny_grid(tmp.path());
    let runs_dir = tmp.path().join("runs");
    let keys = grid.runs().unwrap();
    let names: Vec<String> = keys.iter().map(RunKey::dir_name).collect();
    assert_eq!(names[0], "hopper-leg-size__bcq-ft__seed0");

    // Interrupt the BCQ run after 2 of its 7 updates; the runner must resume it.
    let dir0 = runs_dir.join(&names[0]);
    let spec0 = resolve(&grid, &keys[0], &dir0).unwrap();
    let TrainSpec::Offline(cfg0) = &spec0.train else {
        panic!("bcq-ft is an offline run")
    };
    let src = offdyn_data::read_hdf5(&spec0.source).unwrap();
    let tgt = offdyn_data::read_hdf5(&spec0.target).unwrap();
    let part = train_offline(&dir0.join("train"), cfg0, &src, &tgt, Some(2)).unwrap();
    assert!(!part.complete);
    assert!(matches!(
        status(&grid, &keys[0], &runs_dir).unwrap(),
        Status::Pending
    ));

    let bcq = run_index(&grid, 0, &runs_dir).expect("bcq-ft runs");
    assert_eq!(bcq.served_kind, "policy");
    assert_eq!(bcq.normalized_score.n, 1);
    assert_eq!(bcq.episodes_completed, 1);
    assert!(bcq.normalized_score.mean.is_finite());
    let trained: offdyn_agents::offline::OfflineSummary =
        read_json(&dir0.join("train/summary.json")).unwrap();
    assert_eq!(trained.updates, 7, "4 pre-training + 3 fine-tuning updates");
    assert!(dir0.join("eval/summary.json").is_file());
    assert!(bcq.compute.train.wall_s > 0.0 && bcq.compute.eval.wall_s > 0.0);

    let dara = run_index(&grid, 1, &runs_dir).expect("cql-dara runs");
    assert_eq!(dara.served_kind, "policy");
    assert!(runs_dir.join(&names[1]).join("train/dara").is_dir());

    let ours = run_index(&grid, 2, &runs_dir).expect("ours runs");
    assert_eq!(ours.served_kind, "diffusion_planner");
    assert_eq!(ours.bundle, PathBuf::from("train/bundle"));
    // The conditional planner is evaluated at its configured w and again at w = 0.
    assert_eq!(ours.eval.extra_guidance, vec![0.0]);
    assert!(
        ours.guidance.is_some_and(|w| w > 0.0),
        "{:?}",
        ours.guidance
    );
    let w0 = ours.at_guidance(0.0).expect("a w = 0 result");
    assert_eq!((w0.normalized_score.n, w0.episodes_completed), (1, 1));
    assert_eq!(w0.eval_dir, PathBuf::from("eval-w0"));
    let w0_eval: serde_json::Value =
        read_json(&runs_dir.join(&names[2]).join("eval-w0/summary.json")).unwrap();
    assert_eq!(w0_eval["config"]["overrides"]["guidance"], 0.0);
    assert!(bcq.at_extra_guidance.is_empty() && bcq.guidance.is_none());
    assert!(bcq.eval.extra_guidance.is_empty());

    let diffuser = run_index(&grid, 3, &runs_dir).expect("diffuser-ft runs");
    assert_eq!(diffuser.served_kind, "value_guided_diffuser");
    assert_eq!(diffuser.bundle, PathBuf::from("train/bundle"));
    let trained: serde_json::Value =
        read_json(&runs_dir.join(&names[3]).join("train/summary.json")).unwrap();
    assert_eq!(trained["mode"], "finetune");
    match run_index(&grid, 4, &runs_dir) {
        Err(RunError::NoData(m)) => assert!(m.contains("walker2d"), "{m}"),
        other => panic!("walker2d: expected no data, got {other:?}"),
    }
    assert!(matches!(
        run_index(&grid, 9, &runs_dir),
        Err(RunError::Failed(_))
    ));

    // A finished run is skipped: same summary, no new training call.
    let again = run_index(&grid, 0, &runs_dir).unwrap();
    assert_eq!(again, bcq);
    assert!(matches!(
        status(&grid, &keys[0], &runs_dir).unwrap(),
        Status::Done(_)
    ));
    assert!(matches!(
        status(&grid, &keys[3], &runs_dir).unwrap(),
        Status::Done(_)
    ));

    // A run evaluated under an earlier protocol (its files as written before w = 0 and the
    // bundle's target dynamics score existed) is evaluated again from its bundle: no
    // training, training cost kept, the bundle's statistic recorded from the training summary.
    let dir2 = runs_dir.join(&names[2]);
    let manifest_path = dir2.join("train/bundle/manifest.json");
    let mut manifest: serde_json::Value = read_json(&manifest_path).unwrap();
    let recorded = manifest["context_models"]["stats"]
        .as_object_mut()
        .unwrap()
        .remove("target_dynamics_score");
    write_json_atomic(&manifest_path, &manifest).unwrap();
    let trained: serde_json::Value = read_json(&dir2.join("train/summary.json")).unwrap();
    let median = trained["context_ranges"]["target"]["dynamics_score"][2]
        .as_f64()
        .unwrap();
    assert_eq!(
        recorded
            .as_ref()
            .and_then(serde_json::Value::as_f64)
            .map(|v| v as f32),
        (median > 0.0).then_some(median as f32),
        "training records the median target window's score"
    );
    assert!(
        recorded.is_some(),
        "the tiny run's median target score is positive"
    );
    let mut old: serde_json::Value = read_json(&dir2.join(SUMMARY_FILE)).unwrap();
    for field in ["extra_guidance", "dynamics_score_at_target"] {
        old["eval"].as_object_mut().unwrap().remove(field);
    }
    old.as_object_mut().unwrap().remove("at_extra_guidance");
    old.as_object_mut().unwrap().remove("guidance");
    write_json_atomic(&dir2.join(SUMMARY_FILE), &old).unwrap();
    let mut rf: serde_json::Value = read_json(&dir2.join(RUN_FILE)).unwrap();
    for field in ["extra_guidance", "dynamics_score_at_target"] {
        rf["spec"]["eval"].as_object_mut().unwrap().remove(field);
    }
    write_json_atomic(&dir2.join(RUN_FILE), &rf).unwrap();
    std::fs::remove_dir_all(dir2.join("eval-w0")).unwrap();
    let stale: RunSummary = read_json(&dir2.join(SUMMARY_FILE)).unwrap();
    assert!(stale.at_extra_guidance.is_empty() && stale.eval.extra_guidance.is_empty());
    assert!(!stale.eval.dynamics_score_at_target);
    assert!(matches!(
        status(&grid, &keys[2], &runs_dir).unwrap(),
        Status::NeedsEval(_)
    ));
    let but_manifest = |dir: &Path| {
        let mut s = snapshot(dir);
        s.retain(|(p, _, _)| !p.ends_with("bundle/manifest.json"));
        s
    };
    let train_before = but_manifest(&dir2.join("train"));
    let re = run_index(&grid, 2, &runs_dir).expect("re-evaluated");
    assert_eq!(
        but_manifest(&dir2.join("train")),
        train_before,
        "train/ untouched but for the manifest"
    );
    let manifest: serde_json::Value = read_json(&manifest_path).unwrap();
    assert_eq!(
        manifest["context_models"]["stats"].get("target_dynamics_score"),
        recorded.as_ref(),
        "recorded from the training summary"
    );
    assert!(re.eval.dynamics_score_at_target);
    assert_eq!(re.compute.train, stale.compute.train);
    assert_eq!(re.compute.superseded_eval, stale.compute.eval);
    assert_eq!(re.compute.eval.calls, 1);
    assert!(re.compute.eval.wall_s > 0.0);
    assert_eq!(re.eval, BudgetName::Tiny.eval_for(Method::Ours));
    assert!(re.at_guidance(0.0).is_some() && re.guidance.is_some());
    assert!(dir2.join("eval-w0/summary.json").is_file());
    assert_eq!(re.started_revision, stale.started_revision);
    let rf: RunFile = read_json(&dir2.join(RUN_FILE)).unwrap();
    assert_eq!(rf.spec.eval, re.eval);
    assert!(matches!(
        status(&grid, &keys[2], &runs_dir).unwrap(),
        Status::Done(_)
    ));
    // Done under the current protocol: a rerun leaves every file as it is.
    let summary_bytes = std::fs::read(dir2.join(SUMMARY_FILE)).unwrap();
    let all_before = snapshot(&dir2);
    assert_eq!(run_index(&grid, 2, &runs_dir).unwrap(), re);
    assert_eq!(
        std::fs::read(dir2.join(SUMMARY_FILE)).unwrap(),
        summary_bytes
    );
    assert_eq!(snapshot(&dir2), all_before);

    // Another protocol *and* another training config: left as it is, with an error.
    let dir1 = runs_dir.join(&names[1]);
    let mut old: serde_json::Value = read_json(&dir1.join(SUMMARY_FILE)).unwrap();
    old["eval"]["episodes_per_seed"] = 2.into();
    write_json_atomic(&dir1.join(SUMMARY_FILE), &old).unwrap();
    let mut rf: serde_json::Value = read_json(&dir1.join(RUN_FILE)).unwrap();
    rf["spec"]["train"]["config"]["updates"] = 999.into();
    write_json_atomic(&dir1.join(RUN_FILE), &rf).unwrap();
    assert!(matches!(
        status(&grid, &keys[1], &runs_dir).unwrap(),
        Status::Outdated(_)
    ));
    let before = snapshot(&dir1);
    match run_index(&grid, 1, &runs_dir) {
        Err(RunError::Failed(e)) => assert!(format!("{e}").contains("earlier config")),
        other => panic!("expected an error, got {other:?}"),
    }
    assert_eq!(snapshot(&dir1), before);

    // The current protocol but another training config (a changed preset): outdated too,
    // and left as it is; restoring the config makes it done again.
    let dir0 = runs_dir.join(&names[0]);
    let rf_bytes = std::fs::read(dir0.join(RUN_FILE)).unwrap();
    let mut rf: serde_json::Value = serde_json::from_slice(&rf_bytes).unwrap();
    rf["spec"]["train"]["config"]["updates"] = 999.into();
    write_json_atomic(&dir0.join(RUN_FILE), &rf).unwrap();
    assert!(matches!(
        status(&grid, &keys[0], &runs_dir).unwrap(),
        Status::Outdated(_)
    ));
    let before = snapshot(&dir0);
    match run_index(&grid, 0, &runs_dir) {
        Err(RunError::Failed(e)) => assert!(format!("{e}").contains("earlier config")),
        other => panic!("expected an error, got {other:?}"),
    }
    assert_eq!(snapshot(&dir0), before);
    std::fs::write(dir0.join(RUN_FILE), &rf_bytes).unwrap();
    assert!(matches!(
        status(&grid, &keys[0], &runs_dir).unwrap(),
        Status::Done(_)
    ));
    // An archived copy of a finished run (another runs directory) is still that run.
    let archive = tmp.path().join("archive");
    std::fs::create_dir_all(&archive).unwrap();
    for n in [&names[0], &names[2]] {
        copy_tree(&runs_dir.join(n), &archive.join(n));
    }
    for i in [0, 2] {
        assert!(matches!(
            status(&grid, &keys[i], &archive).unwrap(),
            Status::Done(_)
        ));
    }

    // The report renders what exists and marks the rest.
    let out = tmp.path().join("docs/results.md");
    std::fs::create_dir_all(out.parent().unwrap()).unwrap();
    let page = crate::report::build(
        &[runs_dir.as_path()],
        &out,
        &[grid],
        &tmp.path().join("datasets"),
        Some(&archive),
    )
    .unwrap();
    let row = page
        .lines()
        .find(|l| l.starts_with("| hopper-leg-size |"))
        .unwrap();
    assert!(row.contains("not run") && !row.contains("n/a"), "{row}");
    assert!(page.contains("4 run(s) finished"), "{page}");
    assert!(
        page.contains("| 4 | walker2d-foot-gear__ours__seed0 | no data"),
        "{page}"
    );
    // The archived copies, read as the cells trained again: their training CPU against the
    // page's own, the same runs, so a ratio of 1 in each of the two cells.
    let again: Vec<&str> = page
        .lines()
        .filter(|l| l.starts_with("| tiny |") && l.ends_with("| 1.00 |"))
        .collect();
    assert_eq!(again.len(), 2, "{page}");
}

/// The real server, serving a tiny trained policy, answers Plan with a valid one-step plan
/// and reports the kind `policy`.
#[test]
fn served_policy_answers_plan_with_a_valid_action() {
    let tmp = tempfile::tempdir().unwrap();
    let grid = tiny_grid(tmp.path());
    let src = offdyn_data::read_hdf5(grid.datasets_dir.join("hopper-medium-expert.hdf5")).unwrap();
    let tgt =
        offdyn_data::read_hdf5(grid.datasets_dir.join("hopper-leg-size-target.hdf5")).unwrap();
    let cfg = BudgetName::Tiny.offline_config(Algo::Cql, Mode::Finetune, "hopper-leg-size", 3);
    let run = tmp.path().join("cql");
    let s = train_offline(&run, &cfg, &src, &tgt, None).unwrap();
    let policy = s.policy.expect("policy dir");
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let mut c = ServerConfig::new(vec![ModelSource {
            name: "cql".into(),
            dir: policy.clone(),
        }]);
        c.metrics_listen = None;
        let server = RunningServer::start(c).await.expect("server starts");
        let pool = Pool::connect(&ConnectOptions::new(vec![format!(
            "http://{}",
            server.grpc_addr()
        )]))
        .await
        .unwrap();
        let model = pool.get_model("cql").await.unwrap();
        assert_eq!((model.kind.as_str(), model.horizon), ("policy", 1));
        assert_eq!((model.obs_dim, model.act_dim), (11, 3));
        let input = offdyn_client::grpc::PlanInput {
            model: "cql".into(),
            state: vec![0.1; 11],
            context: None,
            overrides: Default::default(),
        };
        let plan = pool.plan(0, &input).await.expect("plan");
        assert_eq!(plan.action.len(), 3);
        assert_eq!(plan.horizon, 1);
        assert!(plan.action.iter().all(|a| a.is_finite() && a.abs() <= 1.0));
        // CQL acts deterministically: the in-process policy gives the same action.
        let local = offdyn_agents::offline::OfflinePolicy::load(&policy)
            .unwrap()
            .act(&[0.1; 11], None, 0)
            .unwrap();
        assert_eq!(plan.action, local);
        server.shutdown().await.unwrap();
    });
}

/// The real server, serving a tiny trained value-guided Diffuser bundle, answers a
/// loopback Plan with kind VALUE_GUIDED_DIFFUSER, ignoring the request's context.
#[test]
fn served_diffuser_answers_plan_with_its_kind() {
    use offdyn_proto::planner::v1 as pb;
    let tmp = tempfile::tempdir().unwrap();
    let grid = tiny_grid(tmp.path());
    let (source, target) = grid.datasets("hopper-leg-size").unwrap();
    let cfg = BudgetName::Tiny.diffuser_config(
        "hopper-leg-size",
        DiffuserMode::Target,
        1,
        &source,
        &target,
        &tmp.path().join("diffuser"),
    );
    let bundle = run_diffuser(
        &cfg,
        RunOptions {
            quiet: true,
            ..RunOptions::default()
        },
    )
    .expect("tiny diffuser trains");
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let mut c = ServerConfig::new(vec![ModelSource {
            name: "diffuser".into(),
            dir: bundle.clone(),
        }]);
        c.metrics_listen = None;
        let server = RunningServer::start(c).await.expect("server starts");
        let mut client =
            pb::planner_client::PlannerClient::connect(format!("http://{}", server.grpc_addr()))
                .await
                .expect("client connects");
        let request = |ctx: (f32, f32, f32)| pb::PlanRequest {
            model: "diffuser".into(),
            state: vec![0.1; 11],
            context: Some(pb::Context {
                r#return: ctx.0,
                dynamics_score: ctx.1,
                inverse_context: ctx.2,
            }),
            overrides: Some(pb::Overrides {
                seed: Some(3),
                ..Default::default()
            }),
            request_id: "d".into(),
        };
        let a = client
            .plan(request((1.0, 1.0, 0.0)))
            .await
            .expect("plan")
            .into_inner();
        assert_eq!(a.kind(), pb::ModelKind::ValueGuidedDiffuser);
        assert_eq!((a.obs_dim, a.act_dim), (11, 3));
        assert_eq!(a.action.len(), 3);
        assert!(a.horizon > 1);
        assert!(a.action.iter().all(|v| v.is_finite()));
        let b = client
            .plan(request((0.0, -1.0, 0.7)))
            .await
            .expect("plan")
            .into_inner();
        assert_eq!(a.planned_actions, b.planned_actions, "context ignored");
        server.shutdown().await.unwrap();
    });
}
