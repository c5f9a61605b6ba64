//! The value-guided Diffuser baseline on small generated datasets: the value model learns,
//! value guidance raises the predicted value of the sampled plan, the bundle plans with kind
//! `ValueGuidedDiffuser`, and a fine-tuning run resumes from its checkpoints.

use std::path::{Path, PathBuf};

use burn::tensor::Device;
use offdyn_models::PlanJob;
use offdyn_models::diffuser::{
    DiffuserMode, DiffuserTrainConfig, ValueGuidedPlanner, manifest_kind, read_diffuser_manifest,
    run_diffuser_on,
};
use offdyn_models::nn::tensor3;
use offdyn_models::train::StageState;
use offdyn_models::value::{ValueBatch, ValueConfig, value_loss};
use offdyn_models::{ModelError, PlanRequest, Planner, PlannerKind, Preset};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

mod common;
use common::{ACT, OBS, dataset, opts};

/// burn's flex backend seeds one process-wide RNG, so tests that initialise networks in
/// parallel threads would interleave their draws; each test holds this lock to stay seeded.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

const ENV: &str = "hopper-foot-friction";

fn config(dir: &Path, mode: DiffuserMode) -> DiffuserTrainConfig {
    DiffuserTrainConfig::new(
        ENV,
        mode,
        Some(PathBuf::from("source.hdf5")),
        Some(PathBuf::from("target.hdf5")),
        dir.to_path_buf(),
        Preset::Tiny,
    )
}

fn train(dir: &Path, mode: DiffuserMode) -> PathBuf {
    run_diffuser_on(
        &config(dir, mode),
        Some(dataset(6, 20, 0.3, 1, "hopper")),
        Some(dataset(4, 20, 0.1, 2, "hopper")),
        serde_json::Value::Null,
        opts(None),
    )
    .expect("tiny diffuser run")
}

#[test]
fn value_loss_falls_on_tiny_data() {
    let _serial = serial();
    let device = Device::flex().autodiff();
    device.seed(5);
    let preset = Preset::Tiny;
    let h = preset.horizon(ENV);
    let c = OBS + ACT;
    let cfg = ValueConfig {
        unet: preset.unet(ENV, c),
        horizon: h,
        head_hidden: 16,
    };
    let mut net = cfg.init(&device);
    let mut optim = offdyn_models::train::adam(None);
    // A fixed batch whose value is a function of the clean windows (their mean first action).
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let b = 16;
    let x0: Vec<f32> = (0..b * h * c).map(|_| rng.sample(StandardNormal)).collect();
    let targets: Vec<f32> = (0..b)
        .map(|r| {
            (x0[r * h * c..(r + 1) * h * c]
                .iter()
                .step_by(c)
                .sum::<f32>()
                / h as f32)
                .tanh()
        })
        .collect();
    let steps: Vec<usize> = (0..b).map(|r| r % 2).collect();
    let noise: Vec<f32> = (0..b * h * c).map(|_| rng.sample(StandardNormal)).collect();
    let batch = || ValueBatch {
        x0: tensor3(x0.clone(), [b, h, c], &device),
        steps: steps.clone(),
        noise: tensor3(noise.clone(), [b, h, c], &device),
        targets: offdyn_models::nn::tensor2(targets.clone(), [b, 1], &device),
    };
    let n_steps = preset.diffusion().n_steps;
    let mut losses = Vec::new();
    for _ in 0..60 {
        let loss = value_loss(&net, n_steps, ACT, batch());
        losses.push(offdyn_models::nn::to_vec(loss.clone()).expect("f32")[0]);
        let grads = burn::optim::GradientsParams::from_grads(loss.backward(), &net);
        net = optim.step(1e-3, net, grads);
    }
    let first = losses[..5].iter().sum::<f32>() / 5.0;
    let last = losses[losses.len() - 5..].iter().sum::<f32>() / 5.0;
    assert!(
        last.is_finite() && last < 0.5 * first,
        "value loss {first} -> {last}"
    );
}

#[test]
fn guidance_raises_the_predicted_value_and_the_bundle_plans() {
    let _serial = serial();
    let tmp = tempfile::tempdir().expect("tempdir");
    let bundle = train(&tmp.path().join("run"), DiffuserMode::Target);
    assert_eq!(
        manifest_kind(&bundle).unwrap(),
        PlannerKind::ValueGuidedDiffuser
    );
    let m = read_diffuser_manifest(&bundle).unwrap();
    assert_eq!(m.mode, DiffuserMode::Target);
    let mut planner = ValueGuidedPlanner::load(&bundle, "diffuser").expect("load");
    assert_eq!(planner.info().kind, PlannerKind::ValueGuidedDiffuser);
    assert_eq!(planner.info().context_set, "none");

    // Same seeds, same first states: guided vs unguided (scale 0).
    let rows = 16;
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let state0: Vec<f32> = (0..rows * OBS)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let seeds: Vec<u64> = (0..rows as u64).collect();
    let steps = m.diffusion.n_steps;
    let plain = planner
        .sample_normalized(&state0, &seeds, steps, 0.0)
        .unwrap();
    let again = planner
        .sample_normalized(&state0, &seeds, steps, 0.0)
        .unwrap();
    assert_eq!(plain, again, "seeded sampling is deterministic");
    // The guidance scale is in raw-return units (`GuideSpec::value_range`): 50 in the value
    // model's scaled units, a strong pull on these tiny, barely trained networks.
    let range = (m.value_scale.max - m.value_scale.min).max(1e-8);
    let guided = planner
        .sample_normalized(&state0, &seeds, steps, 50.0 / range)
        .unwrap();
    let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
    assert!(
        mean(&guided.values) > mean(&plain.values),
        "guided mean value {} <= unguided {}",
        mean(&guided.values),
        mean(&plain.values)
    );
    // The first state stays inpainted.
    let (h, c) = (m.horizon, OBS + ACT);
    for r in 0..rows {
        let got = &guided.trajectories[r * h * c + ACT..r * h * c + c];
        for (g, s) in got.iter().zip(&state0[r * OBS..(r + 1) * OBS]) {
            assert!((g - s).abs() < 1e-5);
        }
    }

    // Through the Planner trait: kind, shapes, context ignored, bad input refused.
    let req = |context: [f32; 3]| PlanRequest {
        state: vec![0.1, -0.2, 0.3],
        context,
        guidance: None,
        steps: None,
        seed: Some(4),
        candidates: Some(2),
    };
    let a = planner
        .plan(&PlanJob::cold(&[req([1.0, 1.0, 0.0])]))
        .unwrap();
    let b = planner
        .plan(&PlanJob::cold(&[req([0.0, -1.0, 0.5])]))
        .unwrap();
    assert_eq!(a, b, "the context is ignored");
    assert_eq!(a[0].kind, PlannerKind::ValueGuidedDiffuser);
    assert_eq!(a[0].action.len(), ACT);
    assert_eq!(a[0].states.len(), m.horizon * OBS);
    assert_eq!(&a[0].states[..OBS], &[0.1, -0.2, 0.3]);
    let mut bad = req([1.0, 1.0, 0.0]);
    bad.state = vec![0.0; OBS + 1];
    match planner.plan(&PlanJob::cold(&[bad])) {
        Err(ModelError::Request(msg)) => assert!(msg.contains("obs_dim"), "{msg}"),
        other => panic!("expected a request error, got {other:?}"),
    }

    // A corrupt weight file is refused, naming it.
    std::fs::write(bundle.join("value.bpk"), b"junk").unwrap();
    let e = ValueGuidedPlanner::load(&bundle, "x")
        .unwrap_err()
        .to_string();
    assert!(e.contains("value.bpk") && e.contains("sha256"), "{e}");
}

#[test]
fn finetune_run_pauses_and_resumes() {
    let _serial = serial();
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("ft");
    let cfg = config(&dir, DiffuserMode::Finetune);
    let src = || Some(dataset(6, 20, 0.3, 1, "hopper"));
    let tgt = || Some(dataset(4, 20, 0.1, 2, "hopper"));
    // Pre-training is 30 + 30 updates; stop 4 updates into the denoiser's fine-tuning.
    let budget = cfg.denoiser.steps + cfg.value.steps + 4;
    match run_diffuser_on(
        &cfg,
        src(),
        tgt(),
        serde_json::Value::Null,
        opts(Some(budget)),
    ) {
        Err(ModelError::Paused { stage, step }) => {
            assert_eq!((stage.as_str(), step), ("denoiser-ft", 4));
        }
        other => panic!("expected a pause, got {other:?}"),
    }
    let state: StageState = serde_json::from_str(
        &std::fs::read_to_string(dir.join("checkpoints/denoiser-ft/state.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(
        state,
        StageState {
            step: 4,
            done: false
        }
    );
    // A different config in the same directory is refused.
    let mut other = cfg.clone();
    other.seed = 9;
    assert!(matches!(
        run_diffuser_on(&other, src(), tgt(), serde_json::Value::Null, opts(None)),
        Err(ModelError::Config(_))
    ));
    // Resume: only the remaining updates run (the budget would stop a fresh run again).
    let remaining = cfg.denoiser.finetune_steps - 4 + cfg.value.finetune_steps;
    let bundle = run_diffuser_on(
        &cfg,
        src(),
        tgt(),
        serde_json::Value::Null,
        opts(Some(remaining)),
    )
    .expect("resumed run finishes");
    let m = read_diffuser_manifest(&bundle).unwrap();
    assert_eq!(m.mode, DiffuserMode::Finetune);
    let metrics = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    let last_ft = metrics
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["stage"] == "value-ft")
        .filter_map(|v| v["step"].as_u64())
        .max();
    assert_eq!(last_ft, Some(cfg.value.finetune_steps as u64));
    ValueGuidedPlanner::load(&bundle, "ft").expect("the resumed bundle loads");
}

#[test]
fn bad_configs_are_refused() {
    let _serial = serial();
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut cfg = config(tmp.path(), DiffuserMode::Finetune);
    cfg.target = None;
    assert!(cfg.validate().unwrap_err().to_string().contains("target"));
    let mut cfg = config(tmp.path(), DiffuserMode::Source);
    cfg.guide.candidates = 0;
    assert!(
        cfg.validate()
            .unwrap_err()
            .to_string()
            .contains("candidates")
    );
    let mut cfg = config(tmp.path(), DiffuserMode::Source);
    cfg.discount = 1.5;
    assert!(cfg.validate().unwrap_err().to_string().contains("discount"));
}
