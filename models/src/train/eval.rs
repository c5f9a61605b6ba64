//! Checks of the trained models: the classifier's AUC and the inverse model's error, and a trained
//! bundle's generation check.

use std::path::Path;

use burn::tensor::Device;

use super::context::{TransitionOutputs, transition_outputs};
use super::dataset::Prepared;
use crate::ModelError;
use crate::context::ContextModels;

/// Classifier accuracy on source and target transitions and inverse-model error on both:
/// the sanity numbers of the context models.
pub fn context_model_report(
    models: &ContextModels,
    source: &Prepared,
    target: &Prepared,
    device: &Device,
) -> Result<serde_json::Value, ModelError> {
    let so = transition_outputs(models, source, device)?;
    let to = transition_outputs(models, target, device)?;
    let acc_s = so.p.iter().filter(|&&p| p < 0.5).count() as f64 / so.p.len().max(1) as f64;
    let acc_t = to.p.iter().filter(|&&p| p >= 0.5).count() as f64 / to.p.len().max(1) as f64;
    // From the logits: in f32 the sigmoid ties the surest transitions at 0 or 1. The same
    // number as the classifier's AUC budget checks (`classifier_auc`).
    let auc = auc(&to.logit, &so.logit);
    let mse = |out: &TransitionOutputs, d: &Prepared| -> f64 {
        let n = out.inv.len().max(1);
        out.inv
            .iter()
            .zip(&d.act)
            .map(|(p, a)| f64::from((p - a) * (p - a)))
            .sum::<f64>()
            / n as f64
    };
    Ok(serde_json::json!({
        "classifier_accuracy_source": acc_s,
        "classifier_accuracy_target": acc_t,
        "classifier_balanced_accuracy": (acc_s + acc_t) / 2.0,
        "classifier_auc": auc,
        "inverse_mse_target": mse(&to, target),
        "inverse_mse_source": mse(&so, source),
    }))
}

/// Area under the ROC curve of scores `pos` (label 1) against `neg` (label 0), ties counted
/// half (Mann-Whitney U).
pub fn auc(pos: &[f32], neg: &[f32]) -> f64 {
    if pos.is_empty() || neg.is_empty() {
        return f64::NAN;
    }
    let mut all: Vec<(f32, bool)> = pos
        .iter()
        .map(|&p| (p, true))
        .chain(neg.iter().map(|&n| (n, false)))
        .collect();
    all.sort_by(|x, y| x.0.total_cmp(&y.0));
    let mut rank_sum = 0.0f64;
    let mut i = 0;
    while i < all.len() {
        let mut j = i;
        while j + 1 < all.len() && all[j + 1].0 == all[i].0 {
            j += 1;
        }
        let avg = (i + j) as f64 / 2.0 + 1.0;
        rank_sum += avg * all[i..=j].iter().filter(|x| x.1).count() as f64;
        i = j + 1;
    }
    let np = pos.len() as f64;
    let nn = neg.len() as f64;
    (rank_sum - np * (np + 1.0) / 2.0) / (np * nn)
}

/// Sanity check of a trained bundle: sample plans from target start states under the target
/// context `[1, 1, 0]` and under `[1, -1, 0]`, and report their mean dynamics score (Eq. 4)
/// under the classifier, planning on `device`. A working planner scores the first higher.
pub fn generation_check(
    bundle: &Path,
    target: &Prepared,
    seed: u64,
    device: &Device,
) -> Result<serde_json::Value, ModelError> {
    let parts = crate::bundle::load_parts(bundle, device)?;
    let planner = crate::sampler::DiffusionPlanner::new("sanity", parts, device.clone());
    let m = planner.manifest();
    let o = m.obs_dim;
    let n = 16.min(target.windows.len()).max(1);
    let stride = (target.windows.len() / n).max(1);
    let mut state0 = Vec::with_capacity(n * o);
    for k in 0..n {
        let start = target.windows.windows[(k * stride).min(target.windows.len() - 1)].start;
        state0.extend_from_slice(&target.obs[start * o..(start + 1) * o]);
    }
    let seeds: Vec<u64> = (0..n as u64).map(|k| seed.wrapping_add(1000 + k)).collect();
    let mut out = serde_json::Map::new();
    for (name, ctx) in [
        ("target_context", [1.0f32, 1.0, 0.0]),
        ("source_context", [1.0, -1.0, 0.0]),
    ] {
        let contexts = vec![ctx; n];
        let s = planner.sample_normalized(
            &state0,
            &contexts,
            &seeds,
            m.guidance.steps,
            m.guidance.weight,
        )?;
        let scores = planner.trajectory_dynamics_scores(&s.trajectories, s.rows)?;
        let mean = scores.iter().sum::<f32>() / scores.len().max(1) as f32;
        out.insert(format!("{name}_mean_dynamics_score"), mean.into());
    }
    out.insert("plans".into(), n.into());
    Ok(serde_json::Value::Object(out))
}
