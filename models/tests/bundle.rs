//! Bundle round trip, refusal of broken bundles, plan shapes and determinism.

use std::fs;
use std::path::Path;

use offdyn_models::PlanJob;
use offdyn_models::bundle::{DENOISER_FILE, MANIFEST_FILE, read_manifest};
use offdyn_models::{
    ModelError, PlanRequest, Preset, TARGET_CONTEXT, load_planner, write_untrained_bundle,
};

const OBS: usize = 3;
const ACT: usize = 2;

fn request(seed: Option<u64>) -> PlanRequest {
    PlanRequest {
        state: vec![0.1, -0.2, 0.3],
        context: TARGET_CONTEXT,
        guidance: None,
        steps: None,
        seed,
        candidates: None,
    }
}

fn bundle(dir: &Path) -> std::path::PathBuf {
    let b = dir.join("tiny-bundle");
    write_untrained_bundle(&b, "hopper-foot-friction", OBS, ACT, Preset::Tiny, 7)
        .expect("write bundle");
    b
}

fn err_text(r: Result<Box<dyn offdyn_models::Planner>, ModelError>) -> String {
    match r {
        Ok(_) => panic!("a broken bundle was accepted"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn untrained_bundle_plans_with_right_shapes_and_is_deterministic() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let b = bundle(tmp.path());
    let mut planner = load_planner(&b, "m").expect("load");
    let info = planner.info().clone();
    assert_eq!(info.name, "m");
    assert_eq!((info.obs_dim, info.act_dim, info.horizon), (OBS, ACT, 8));
    assert_eq!(info.preset, "tiny");
    assert_eq!(info.default_guidance, 0.9);

    let reqs = vec![request(Some(1)), request(Some(2)), request(Some(1))];
    let plans = planner.plan(&PlanJob::cold(&reqs)).expect("plan");
    assert_eq!(plans.len(), 3);
    for p in &plans {
        assert_eq!(p.action.len(), ACT);
        assert_eq!(p.actions.len(), 8 * ACT);
        assert_eq!(p.states.len(), 8 * OBS);
        assert_eq!(
            &p.states[..OBS],
            &reqs[0].state[..],
            "first state is inpainted"
        );
        assert_eq!(&p.action[..], &p.actions[..ACT]);
        assert!(p.actions.iter().all(|v| v.is_finite()));
    }
    assert_eq!(
        plans[0], plans[2],
        "same seed, same plan (within one batch)"
    );
    assert_ne!(plans[0].actions, plans[1].actions, "different seeds differ");

    // Same seed alone in a batch gives the same plan as inside a batch.
    let alone = planner.plan(&PlanJob::cold(&reqs[..1])).expect("plan");
    assert_eq!(alone[0], plans[0]);

    // A batch large enough to be split across threads (three parts in a three-thread pool,
    // whatever this machine's core count) gives every request exactly its plan alone.
    let many: Vec<PlanRequest> = (0..9).map(|s| request(Some(10 + s))).collect();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(3)
        .build()
        .expect("pool");
    let split = pool
        .install(|| planner.plan(&PlanJob::cold(&many)))
        .expect("plan");
    for (i, r) in many.iter().enumerate() {
        let alone = planner
            .plan(&PlanJob::cold(std::slice::from_ref(r)))
            .expect("plan");
        assert_eq!(alone[0], split[i], "request {i} of a split batch");
    }

    // Reloading the bundle gives the same plans.
    let mut again = load_planner(&b, "m2").expect("reload");
    assert_eq!(
        again.plan(&PlanJob::cold(&reqs[..1])).expect("plan")[0],
        plans[0]
    );

    // Fewer (respaced) steps and several candidates also plan.
    let mut r = request(Some(3));
    r.steps = Some(2);
    r.candidates = Some(4);
    let p = planner.plan(&PlanJob::cold(&[r])).expect("respaced plan");
    assert_eq!(p[0].actions.len(), 8 * ACT);
}

#[test]
fn bad_requests_are_refused() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut planner = load_planner(&bundle(tmp.path()), "m").expect("load");
    let mut r = request(Some(1));
    r.state.push(1.0);
    let e = planner
        .plan(&PlanJob::cold(&[r]))
        .expect_err("wrong state length");
    assert!(e.to_string().contains("obs_dim 3"), "{e}");
    let mut r = request(Some(1));
    r.steps = Some(99);
    assert!(planner.plan(&PlanJob::cold(&[r])).is_err());
    let mut r = request(Some(1));
    r.state[0] = f32::NAN;
    assert!(planner.plan(&PlanJob::cold(&[r])).is_err());
    let mut r = request(Some(1));
    r.candidates = Some(0);
    assert!(planner.plan(&PlanJob::cold(&[r])).is_err());
}

#[test]
fn missing_and_corrupt_bundles_are_refused() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let b = bundle(tmp.path());

    // Missing directory.
    let e = err_text(load_planner(&tmp.path().join("nope"), "m"));
    assert!(e.contains("manifest"), "{e}");

    // Corrupt weights: one flipped byte.
    let w = b.join(DENOISER_FILE);
    let mut bytes = fs::read(&w).expect("read");
    let n = bytes.len();
    bytes[n / 2] ^= 0xff;
    fs::write(&w, &bytes).expect("write");
    let e = err_text(load_planner(&b, "m"));
    assert!(e.contains("corrupt") && e.contains(DENOISER_FILE), "{e}");

    // Missing weights.
    fs::remove_file(&w).expect("rm");
    let e = err_text(load_planner(&b, "m"));
    assert!(e.contains("missing") && e.contains(DENOISER_FILE), "{e}");
}

#[test]
fn manifest_that_disagrees_with_weights_is_refused() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let b = bundle(tmp.path());
    // Weights of a cpu-preset model under a tiny manifest: shapes differ.
    let other = tmp.path().join("cpu-bundle");
    write_untrained_bundle(&other, "hopper-foot-friction", OBS, ACT, Preset::Cpu, 7)
        .expect("write");
    let mut m = read_manifest(&b).expect("manifest");
    let cpu = read_manifest(&other).expect("manifest");
    fs::copy(other.join(DENOISER_FILE), b.join(DENOISER_FILE)).expect("copy");
    m.weights.denoiser.sha256 = cpu.weights.denoiser.sha256.clone();
    fs::write(
        b.join(MANIFEST_FILE),
        serde_json::to_string(&m).expect("json"),
    )
    .expect("write");
    let e = err_text(load_planner(&b, "m"));
    assert!(e.contains("shape") || e.contains("parameters"), "{e}");

    // Unknown fields in the manifest.
    let mut v: serde_json::Value = serde_json::to_value(&m).expect("value");
    v["surprise"] = serde_json::json!(1);
    fs::write(b.join(MANIFEST_FILE), v.to_string()).expect("write");
    let e = err_text(load_planner(&b, "m"));
    assert!(e.contains("surprise"), "{e}");

    // Manifest dims inconsistent with the U-Net.
    let mut m2 = m.clone();
    m2.obs_dim = 4;
    fs::write(
        b.join(MANIFEST_FILE),
        serde_json::to_string(&m2).expect("json"),
    )
    .expect("write");
    let e = err_text(load_planner(&b, "m"));
    assert!(e.contains("transition_dim"), "{e}");
}

#[test]
fn samplers_are_chosen_per_request_and_per_bundle() {
    use offdyn_models::{PlanOptions, Sampler};
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = bundle(tmp.path());
    let mut planner = load_planner(&dir, "tiny").expect("load");
    let req = [request(Some(3))];
    let ddim = [PlanOptions {
        sampler: Some(Sampler::ddim(0.0)),
        ..PlanOptions::default()
    }];
    let ddpm = planner.plan(&PlanJob::cold(&req)).expect("ddpm");
    let a = planner
        .plan(&PlanJob::cold_with_options(&req, &ddim).expect("one options per request"))
        .expect("ddim");
    let b = planner
        .plan(&PlanJob::cold_with_options(&req, &ddim).expect("one options per request"))
        .expect("ddim again");
    assert_eq!(a, b);
    assert_ne!(a, ddpm);
    // Mixed batch: each request gets its own sampler.
    let two = [request(Some(3)), request(Some(3))];
    let mixed = planner
        .plan(
            &PlanJob::cold_with_options(&two, &[PlanOptions::default(), ddim[0]])
                .expect("one options per request"),
        )
        .expect("mixed");
    assert_eq!(mixed[0], ddpm[0]);
    assert_eq!(mixed[1], a[0]);
    // Bad options are refused with the request named.
    let bad = [PlanOptions {
        sampler: Some(Sampler::ddim(2.0)),
        ..PlanOptions::default()
    }];
    let e = planner
        .plan(&PlanJob::cold_with_options(&req, &bad).expect("one options per request"))
        .expect_err("eta 2");
    assert!(e.to_string().contains("eta"), "{e}");
    // The noise scale per request: 0 is another plan than the bundle's 1, and a batch that
    // mixes the two plans each request as if it were alone.
    let zero = [PlanOptions {
        noise_scale: Some(0.0),
        ..PlanOptions::default()
    }];
    let quiet = planner
        .plan(&PlanJob::cold_with_options(&req, &zero).expect("one options per request"))
        .expect("noise 0");
    assert_ne!(quiet, ddpm);
    let mixed = planner
        .plan(
            &PlanJob::cold_with_options(&two, &[zero[0], PlanOptions::default()])
                .expect("one options per request"),
        )
        .expect("mixed noise");
    assert_eq!((&mixed[0], &mixed[1]), (&quiet[0], &ddpm[0]));
    let loud = [PlanOptions {
        noise_scale: Some(-1.0),
        ..PlanOptions::default()
    }];
    let e = planner
        .plan(&PlanJob::cold_with_options(&req, &loud).expect("one options per request"))
        .expect_err("noise -1");
    assert!(e.to_string().contains("noise scale -1"), "{e}");

    // A bundle whose manifest defaults to DDIM plans like the per-request choice; a manifest
    // without the field (every bundle written before) keeps DDPM.
    let path = dir.join(MANIFEST_FILE);
    let mut m: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(&path).expect("read")).expect("json");
    assert!(m["guidance"].get("sampler").is_some());
    m["guidance"]
        .as_object_mut()
        .expect("guidance")
        .remove("sampler");
    fs::write(&path, m.to_string()).expect("write");
    let mut old = load_planner(&dir, "old").expect("old manifest loads");
    assert_eq!(old.plan(&PlanJob::cold(&req)).expect("plan"), ddpm);
    m["guidance"]["sampler"] = serde_json::json!({ "kind": "ddim", "eta": 0.0 });
    fs::write(&path, m.to_string()).expect("write");
    let mut new = load_planner(&dir, "ddim").expect("ddim manifest loads");
    assert_eq!(new.plan(&PlanJob::cold(&req)).expect("plan"), a);
}

/// The committed default bundle plans what it planned when it was committed: a seeded plan
/// from a fixed state is pinned (`tests/fixtures/default_plan.json`, to 1e-3: the kernels
/// differ between CPUs only in float rounding), so an untrained or retrained bundle of the
/// same shape fails here; and its provenance carries the evaluation that measured it.
/// `OFFDYN_BLESS=1` rewrites the fixture after the bundle is retrained on purpose.
#[test]
fn committed_default_bundle_still_loads_and_plans() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = root.join("bundles/default");
    let mut planner = load_planner(&dir, "default").expect("default bundle loads");
    let info = planner.info().clone();
    // A state near the training data: the normalizer's mean (the middle of the accepted range).
    let bounds = info.state_bounds.clone().expect("state bounds");
    let state: Vec<f32> = bounds
        .low
        .iter()
        .zip(&bounds.high)
        .map(|(l, h)| (l + h) / 2.0)
        .collect();
    let req = PlanRequest {
        state: state.clone(),
        context: TARGET_CONTEXT,
        guidance: None,
        steps: None,
        seed: Some(1),
        candidates: None,
    };
    let plan = planner
        .plan(&PlanJob::cold(&[req]))
        .expect("plan")
        .remove(0);
    assert_eq!(plan.action.len(), info.act_dim);
    assert!(
        plan.actions
            .iter()
            .chain(&plan.states)
            .all(|v| v.is_finite())
    );

    let fixture = root.join("tests/fixtures/default_plan.json");
    if std::env::var("OFFDYN_BLESS").as_deref() == Ok("1") {
        let v = serde_json::json!({
            "about": "A seeded plan of models/bundles/default (seed 1, target context, the \
                      normalizer's mean as the state), written by OFFDYN_BLESS=1 cargo test -p \
                      offdyn-models --test bundle committed_default",
            "state": state,
            "states": plan.states,
            "actions": plan.actions,
        });
        fs::create_dir_all(fixture.parent().expect("parent")).expect("mkdir");
        fs::write(&fixture, serde_json::to_string_pretty(&v).expect("json")).expect("write");
    }
    let golden: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(&fixture).expect("fixture")).expect("json");
    let read = |k: &str| -> Vec<f32> {
        golden[k]
            .as_array()
            .expect(k)
            .iter()
            .map(|v| v.as_f64().expect("number") as f32)
            .collect()
    };
    assert_eq!(read("state"), state, "the fixture's state is this state");
    for (k, got) in [("states", &plan.states), ("actions", &plan.actions)] {
        let want = read(k);
        assert_eq!(want.len(), got.len(), "{k}");
        let diff = want
            .iter()
            .zip(got.iter())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(diff < 1e-3, "{k} differ from the committed plan by {diff}");
    }

    // The measured score that the README and the demo quote.
    let prov: serde_json::Value = serde_json::from_str(
        &fs::read_to_string(dir.join("provenance.json")).expect("provenance.json"),
    )
    .expect("json");
    let e = &prov["evaluation"];
    assert!(e["episodes"].as_u64().is_some_and(|n| n >= 30), "{e}");
    for k in ["normalized_mean", "normalized_std", "target_data"] {
        assert!(e[k].as_f64().is_some_and(f64::is_finite), "{k}: {e}");
    }
}

/// Bundles written at the same time from several threads with the same seed get the same
/// weights: the process-wide random generator is seeded and drawn from one bundle at a time.
#[test]
fn concurrent_untrained_bundles_with_one_seed_are_identical() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let start = std::sync::Barrier::new(4);
    let dirs: Vec<_> = (0..4).map(|i| tmp.path().join(format!("b{i}"))).collect();
    std::thread::scope(|s| {
        for dir in &dirs {
            let start = &start;
            s.spawn(move || {
                start.wait();
                write_untrained_bundle(dir, "hopper", OBS, ACT, Preset::Tiny, 11).expect("write");
            });
        }
    });
    // The weight files also hold parameter ids, unique per process; compare what they plan.
    let plan = |dir: &Path| {
        let mut planner = load_planner(dir, "x").expect("load");
        planner
            .plan(&PlanJob::cold(&[request(Some(5))]))
            .expect("plan")
            .remove(0)
    };
    let first = plan(&dirs[0]);
    for dir in &dirs[1..] {
        assert_eq!(plan(dir), first, "{} plans differently", dir.display());
    }
}

/// Conditioning moves plans the intended way: on the committed (trained) default bundle, plans
/// sampled at the target context `[1, 1, 0]` score higher on Eq. 4's dynamics score, as the
/// classifier judges their transitions, than plans sampled at the source context `[1, -1, 0]`
/// from the same states and noise.
#[test]
fn the_target_context_plans_target_like_transitions() {
    use offdyn_models::DiffusionPlanner;
    use rand::{Rng, SeedableRng};

    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("bundles/default");
    let device = Default::default();
    let parts = offdyn_models::bundle::load_parts(&dir, &device).expect("load");
    let planner = DiffusionPlanner::new("default", parts, device);
    let m = planner.manifest().clone();
    let n = 64;
    // Normalized first states near the data: small draws around the normalizer's mean.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let state0: Vec<f32> = (0..n * m.obs_dim)
        .map(|_| rng.random_range(-0.3f32..0.3))
        .collect();
    let seeds: Vec<u64> = (0..n as u64).collect();
    let mean_score = |ctx: [f32; 3]| {
        let s = planner
            .sample_normalized(
                &state0,
                &vec![ctx; n],
                &seeds,
                m.guidance.steps,
                m.guidance.weight,
            )
            .expect("sample");
        let scores = planner
            .trajectory_dynamics_scores(&s.trajectories, s.rows)
            .expect("scores");
        scores.iter().sum::<f32>() / scores.len() as f32
    };
    let (target, source) = (mean_score([1.0, 1.0, 0.0]), mean_score([1.0, -1.0, 0.0]));
    eprintln!("mean dynamics score: target context {target:.4}, source context {source:.4}");
    assert!(
        target > source,
        "target context {target} does not plan more target-like transitions than the source context {source}"
    );
}

/// A bundle's `target_dynamics_score`: recorded from a training summary, planned as the
/// requested positive score times the median (the same plan as sending the median to a bundle
/// without it), negative scores as sent, and refused outside (0, 1].
#[test]
fn the_target_dynamics_score_scales_positive_requested_scores() {
    use offdyn_models::train::record_target_dynamics_score;
    let tmp = tempfile::tempdir().expect("tempdir");
    let plain = bundle(tmp.path());
    let scaled = tmp.path().join("scaled");
    fs::create_dir_all(&scaled).expect("mkdir");
    for e in fs::read_dir(&plain).expect("read bundle") {
        let e = e.expect("entry");
        fs::copy(e.path(), scaled.join(e.file_name())).expect("copy");
    }
    let summary = tmp.path().join("summary.json");
    fs::write(&summary, r#"{"context_ranges": {}}"#).expect("write");
    let err = record_target_dynamics_score(&scaled, &summary).expect_err("no quantiles");
    assert!(
        err.to_string()
            .contains("context_ranges.target.dynamics_score"),
        "{err}"
    );
    // The median is the middle of the quantiles [min, 10%, 50%, 90%, max].
    let record_with = |quantiles: &str| {
        let text =
            format!(r#"{{"context_ranges": {{"target": {{"dynamics_score": {quantiles}}}}}}}"#);
        fs::write(&summary, text).expect("write");
        record_target_dynamics_score(&scaled, &summary).expect("record")
    };
    assert_eq!(record_with("[0.01, 0.1, 0.25, 0.3, 0.4]"), Some(0.25));
    let m = read_manifest(&scaled).expect("manifest");
    assert_eq!(m.context_models.stats.target_dynamics_score, Some(0.25));
    // Recorded once: a second summary does not replace it.
    assert_eq!(record_with("[0, 0, 0.5, 0, 0]"), Some(0.25));

    let plan = |dir: &Path, ds: f32| {
        let mut p = load_planner(dir, "b").expect("load");
        let mut r = request(Some(11));
        r.context = [1.0, ds, 0.0];
        p.plan(&PlanJob::cold(&[r])).expect("plan").remove(0)
    };
    let at_one = plan(&scaled, 1.0);
    assert_eq!(
        at_one.states,
        plan(&plain, 0.25).states,
        "1 is planned as the median"
    );
    assert_eq!(at_one.actions, plan(&plain, 0.25).actions);
    assert_ne!(
        at_one.states,
        plan(&plain, 1.0).states,
        "the score reaches the denoiser"
    );
    assert_eq!(
        plan(&scaled, -0.5).states,
        plan(&plain, -0.5).states,
        "negative scores pass unchanged"
    );

    let mut m = read_manifest(&scaled).expect("manifest");
    m.context_models.stats.target_dynamics_score = Some(1.5);
    fs::write(
        scaled.join(MANIFEST_FILE),
        serde_json::to_string(&m).expect("json"),
    )
    .expect("write");
    let err = load_planner(&scaled, "b").err().expect("refused");
    assert!(err.to_string().contains("target_dynamics_score"), "{err}");
}

#[test]
fn the_mean_rule_plans_the_mean_of_the_candidates_each_seed_would_plan_alone() {
    use offdyn_models::CandidateRule;
    let tmp = tempfile::tempdir().expect("tempdir");
    let b = bundle(tmp.path());
    let mut alone = load_planner(&b, "best").expect("load");
    let singles: Vec<Vec<f32>> = (0..3u64)
        .map(|k| {
            alone
                .plan(&PlanJob::cold(&[request(Some(11 + k))]))
                .expect("plan")[0]
                .actions
                .clone()
        })
        .collect();
    assert_ne!(singles[0], singles[1], "the seeds must plan differently");

    let mut m = read_manifest(&b).expect("manifest");
    assert_eq!(m.guidance.candidate_rule, CandidateRule::BestDynamicsScore);
    m.guidance.candidate_rule = CandidateRule::Mean;
    fs::write(
        b.join(MANIFEST_FILE),
        serde_json::to_string(&m).expect("json"),
    )
    .expect("write");
    let mut mean = load_planner(&b, "mean").expect("load");
    let mut r = request(Some(11));
    r.candidates = Some(3);
    let p = mean.plan(&PlanJob::cold(&[r])).expect("mean plan");
    assert_eq!(p[0].actions.len(), singles[0].len());
    for (j, got) in p[0].actions.iter().enumerate() {
        let want = singles.iter().map(|s| s[j]).sum::<f32>() / 3.0;
        assert!((got - want).abs() < 1e-3, "action {j}: {got} vs {want}");
    }
    assert_eq!(p[0].action, p[0].actions[..ACT].to_vec());
    // The same rule asked per request of the bundle whose default keeps the best.
    let mut r = request(Some(11));
    r.candidates = Some(3);
    let opts = [offdyn_models::PlanOptions {
        candidate_rule: Some(CandidateRule::Mean),
        ..Default::default()
    }];
    let asked = alone
        .plan(&PlanJob::cold_with_options(&[r], &opts).expect("jobs"))
        .expect("plan");
    assert_eq!(asked[0].actions, p[0].actions);
    // One candidate under the mean rule is the one-candidate plan.
    let one = mean
        .plan(&PlanJob::cold(&[request(Some(12))]))
        .expect("plan");
    for (x, y) in one[0].actions.iter().zip(&singles[1]) {
        assert!((x - y).abs() < 1e-5, "{x} vs {y}");
    }
}
