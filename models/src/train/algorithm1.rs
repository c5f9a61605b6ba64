//! Algorithm 1 end to end: the context models, the contexts, the denoiser and the bundle.

use std::path::PathBuf;

use offdyn_data::Dataset;

use super::checkpoint::read_state;
use super::config::TrainConfig;
use super::context::{compute_contexts, context_ranges, train_context_models};
use super::dataset::{Prepared, check_dataset, dataset_entry, fit_normalizers, read_dataset};
use super::denoiser::{DenoiserData, train_denoiser};
use super::eval::{context_model_report, generation_check};
use super::provenance::process_cpu_seconds;
use super::run_dir::{RunOptions, open_run};
use crate::ModelError;
use crate::bundle::PlannerParts;
use crate::bundle::default_manifest;
use crate::bundle::write_bundle;
use crate::bundle::write_json_atomic;
use crate::context::context_mlp_configs;
use crate::unet::TemporalUnet;

/// Run Algorithm 1 end to end for `cfg` from in-memory datasets; returns the bundle path
/// (`<run_dir>/bundle`). `dataset_info` goes into the provenance.
pub fn run_algorithm1_on(
    cfg: &TrainConfig,
    source: Dataset,
    target: Dataset,
    dataset_info: serde_json::Value,
    opts: RunOptions,
) -> Result<PathBuf, ModelError> {
    cfg.validate()?;
    let (o, a) = (target.obs_dim, target.act_dim);
    check_dataset(&cfg.source, &source, &cfg.env, o, a)?;
    check_dataset(&cfg.target, &target, &cfg.env, o, a)?;
    let (run, provenance, revision) = open_run(
        &cfg.run_dir,
        cfg,
        TrainConfig::from_json_file,
        opts,
        cfg.seed,
        dataset_info,
        serde_json::json!({
            "steps": {"classifier": cfg.classifier.steps, "inverse": cfg.inverse.steps, "denoiser": cfg.denoiser.steps},
            "measured_score": serde_json::Value::Null,
        }),
    )?;

    let plain = opts.backend.device()?;
    let (obs_n, act_n) = fit_normalizers(&source, &target)?;
    let horizon = cfg.horizon();
    let source = Prepared::new(source, horizon, &obs_n, &act_n);
    let target = Prepared::new(target, horizon, &obs_n, &act_n);

    let trained = train_context_models(&run, cfg, &source, &target, &plain)?;
    let models = trained.models;
    let mut report = context_model_report(&models, &source, &target, &plain)?;
    report["classifier_steps"] = trained.classifier_steps.into();
    report["inverse_steps"] = trained.inverse_steps.into();
    run.log(serde_json::json!({"stage": "eval", "context_models": report}))?;
    let contexts = compute_contexts(&models, cfg, &source, &target, &plain)?;

    let mut manifest = default_manifest(&cfg.env, o, a, cfg.preset, cfg.context_set);
    manifest.horizon = horizon;
    manifest.unet = cfg.unet(o + a);
    if let Some(k) = cfg.diffusion_steps {
        manifest.diffusion.n_steps = k;
        manifest.guidance.steps = k;
    }
    // The served sampler: DDIM over 3 of 20 steps from 20 trained steps on, DDPM below (the
    // closed-loop evidence is in docs/performance.md).
    (manifest.guidance.sampler, manifest.guidance.steps) =
        crate::diffusion::serving_default(manifest.diffusion.n_steps);
    manifest.diffusion.predict_epsilon = cfg.predict_epsilon;
    manifest.guidance.weight = cfg.guidance;
    manifest.obs_normalizer = obs_n;
    manifest.act_normalizer = act_n;
    let (ccfg, _) = context_mlp_configs(o, a, &cfg.classifier.hidden);
    let (_, icfg) = context_mlp_configs(o, a, &cfg.inverse.hidden);
    manifest.context_models.classifier = ccfg;
    manifest.context_models.inverse = icfg;
    manifest.context_models.stats = contexts.stats.clone();
    manifest.provenance = provenance;
    manifest.validate()?;

    let mut parts = PlannerParts {
        manifest: manifest.clone(),
        unet: manifest.unet.init(&plain),
        context: models,
    };
    let resumed_at = read_state(&run, "denoiser")?.map_or(0, |s| s.step);
    let mut write_snapshot = |step: usize, unet: TemporalUnet| -> Result<(), ModelError> {
        // CPU first: writing the snapshot is not training.
        let cpu_s = process_cpu_seconds();
        let dir = run.path.join("snapshots").join(step.to_string());
        parts.unet = unet;
        write_bundle(&dir.join("bundle"), &parts)?;
        write_json_atomic(
            &dir.join("snapshot.json"),
            &serde_json::json!({
                "stage": "denoiser",
                "updates": step,
                "process_cpu_s": cpu_s,
                "resumed_at": resumed_at,
                "git_revision": revision,
            }),
        )
    };
    let data = DenoiserData {
        source: &source,
        target: &target,
        contexts: &contexts,
    };
    let res = train_denoiser(&run, cfg, &manifest, data, &plain, &mut write_snapshot)?;
    let train_cpu_s = process_cpu_seconds();
    let bundle = run.path.join("bundle");
    parts.unet = res.ema;
    write_bundle(&bundle, &parts)?;
    let generation = generation_check(&bundle, &target, cfg.seed, &plain)?;
    run.log(serde_json::json!({"stage": "eval", "generation": generation}))?;
    let summary = serde_json::json!({
        "context_models": report,
        "generation": generation,
        "context_stats": contexts.stats,
        "context_ranges": context_ranges(&contexts),
        "denoiser_first_loss": res.first_loss,
        "denoiser_final_loss": res.final_loss,
        "process_cpu_s": train_cpu_s,
        "resumed_at": resumed_at,
        "bundle": bundle.display().to_string(),
        "git_revision": revision,
    });
    write_json_atomic(&run.path.join("summary.json"), &summary)?;
    Ok(bundle)
}

/// Run Algorithm 1 end to end: read and hash both datasets, fit the classifier and the inverse
/// model, compute the contexts, train the denoiser, write the bundle. Returns the bundle path.
pub fn run_algorithm1(cfg: &TrainConfig) -> Result<PathBuf, ModelError> {
    run_algorithm1_with(cfg, RunOptions::default())
}

/// [`run_algorithm1`] under `opts` (backend, step budget, progress bars).
pub fn run_algorithm1_with(cfg: &TrainConfig, opts: RunOptions) -> Result<PathBuf, ModelError> {
    cfg.validate()?;
    let source = read_dataset(&cfg.source)?;
    let target = read_dataset(&cfg.target)?;
    let info = serde_json::json!({
        "source": dataset_entry(&cfg.source, &source)?,
        "target": dataset_entry(&cfg.target, &target)?,
    });
    run_algorithm1_on(cfg, source, target, info, opts)
}

/// Record [`ContextStats::target_dynamics_score`](crate::context::ContextStats) in the
/// manifest of a bundle trained before the field existed, from its training summary
/// (`summary.json` of the run directory: `context_ranges.target.dynamics_score`, whose middle
/// quantile is the same median the trainer records now). A bundle that has the field, or whose
/// context set does not condition on the dynamics score, is left untouched; the manifest is
/// replaced atomically. Returns the value the manifest holds afterwards.
pub fn record_target_dynamics_score(
    bundle: &std::path::Path,
    train_summary: &std::path::Path,
) -> Result<Option<f32>, ModelError> {
    let mut manifest = crate::bundle::read_manifest(bundle)?;
    let stats = &manifest.context_models.stats;
    if stats.target_dynamics_score.is_some() || !manifest.context_set.needs_classifier() {
        return Ok(stats.target_dynamics_score);
    }
    let text = std::fs::read_to_string(train_summary).map_err(|e| {
        crate::bundle::bundle_err(train_summary, format!("cannot read training summary: {e}"))
    })?;
    let summary: serde_json::Value = serde_json::from_str(&text).map_err(|e| {
        crate::bundle::bundle_err(train_summary, format!("invalid training summary: {e}"))
    })?;
    // context_ranges: quantiles [min, 10%, 50%, 90%, max] per entry and dataset.
    let median = summary["context_ranges"]["target"]["dynamics_score"][2]
        .as_f64()
        .ok_or_else(|| {
            crate::bundle::bundle_err(
                train_summary,
                "no context_ranges.target.dynamics_score quantiles",
            )
        })? as f32;
    if median.is_nan() || median <= 0.0 {
        tracing::warn!(
            median,
            "the median target window's dynamics score is not positive; dynamics scores are \
             planned as requested"
        );
        return Ok(None);
    }
    manifest.context_models.stats.target_dynamics_score = Some(median);
    manifest.validate()?;
    write_json_atomic(&bundle.join(crate::bundle::MANIFEST_FILE), &manifest)?;
    tracing::info!(bundle = %bundle.display(), median, "recorded the target windows' median dynamics score");
    Ok(Some(median))
}
