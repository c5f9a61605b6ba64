//! Fitting the context models (the dynamics classifier, Eq. 6, and the target inverse model, Eq. 7)
//! and computing every training window's context once.

use burn::optim::GradientsParams;
use burn::tensor::Device;
use burn::tensor::Tensor;
use offdyn_data::Normalizer;
use offdyn_data::{episode_returns, window_returns};
use rand::Rng;

use super::checkpoint::{
    StageState, adam, load_into, read_state, record_to_bytes, resume_progress, save_checkpoint,
    save_progress, step_rng, with_params,
};
use super::config::{MlpStageConfig, TrainConfig};
use super::dataset::Prepared;
use super::plot::plot_stage;
use super::run_dir::RunDir;
use crate::ModelError;
use crate::context::ContextModels;
use crate::context::ContextSet;
use crate::context::ContextStats;
use crate::context::DEFAULT_EPS;
use crate::context::classifier_input;
use crate::context::context_mlp_configs;
use crate::context::dynamics_log_ratio;
use crate::context::dynamics_rank_knots;
use crate::context::inverse_context;
use crate::context::inverse_input;
use crate::context::sigmoid_f32;
use crate::diffusion::join_trajectory;
use crate::nn::Mlp;
use crate::nn::MlpConfig;
use crate::nn::tensor2;
use crate::nn::to_vec;
use crate::params::collect_params;
use crate::unet::N_CONTEXTS;

/// Copy a trained (autodiff) MLP into a fresh MLP on `device`.
fn plain_mlp(trained: &Mlp, cfg: &MlpConfig, device: &Device) -> Result<Mlp, ModelError> {
    with_params(cfg.init(device), &collect_params(trained), "MLP")
}

/// Numerically stable binary cross-entropy on logits: `softplus(z) - y z`.
fn bce_with_logits(z: Tensor<2>, y: Tensor<2>) -> Tensor<1> {
    let softplus = z.clone().clamp_min(0.0) + (z.clone().abs().neg().exp()).log1p();
    (softplus - z * y).mean()
}

/// What fitting one MLP stage needs to draw batches.
enum MlpTask<'a> {
    Classifier {
        source: &'a Prepared,
        target: &'a Prepared,
    },
    Inverse {
        target: &'a Prepared,
    },
}

fn gather_rows(src: &[f32], dim: usize, idx: &[usize], out: &mut Vec<f32>) {
    for &i in idx {
        out.extend_from_slice(&src[i * dim..(i + 1) * dim]);
    }
}

/// Fit one MLP stage; returns the model and the updates it took (`scfg.steps`, or more under
/// the classifier's `until_auc`).
fn fit_mlp(
    run: &RunDir,
    stage: &str,
    task: MlpTask<'_>,
    mcfg: &MlpConfig,
    scfg: &MlpStageConfig,
    cfg: &TrainConfig,
    plain: &Device,
) -> Result<(Mlp, usize), ModelError> {
    let device = plain.clone().autodiff();
    let state = read_state(run, stage)?;
    let dir = run.stage_dir(stage);
    if let Some(StageState { done: true, step }) = state {
        tracing::info!(stage, "loading finished stage from its checkpoint");
        return Ok((load_into(&dir.join("model.bpk"), mcfg.init(plain))?, step));
    }
    device.seed(cfg.seed ^ hash_str(stage));
    let mut model = mcfg.init(&device);
    let mut optim = adam(Some(1.0));
    let mut start = 0;
    if let Some(s) = state {
        (model, optim) = resume_progress(run, stage, s.step, model, optim)?;
        start = s.step;
    }
    let base = cfg.seed ^ hash_str(stage);
    let bar = run.progress(stage, scfg.steps, start);
    let (o, a) = match &task {
        MlpTask::Classifier { target, .. } | MlpTask::Inverse { target } => {
            (target.data.obs_dim, target.data.act_dim)
        }
    };
    let b = scfg.batch_size;
    let mut step = start;
    loop {
        if step >= scfg.steps && !keep_fitting(&task, scfg, step, &model, mcfg, plain, &bar)? {
            break;
        }
        if !run.take_step() {
            save_progress(run, stage, step, &model, &optim, Vec::new())?;
            bar.finish_and_clear();
            return Err(ModelError::Paused {
                stage: stage.to_string(),
                step,
            });
        }
        // The draws of a step depend on (seed, stage, step) only, so a resumed run repeats
        // the uninterrupted one exactly.
        let mut rng = step_rng(base, step);
        let loss = match &task {
            MlpTask::Classifier { source, target } => {
                // Balanced: half source (label 0), half target (label 1).
                let half = b / 2;
                let si: Vec<usize> = (0..half)
                    .map(|_| rng.random_range(0..source.data.len()))
                    .collect();
                let ti: Vec<usize> = (0..b - half)
                    .map(|_| rng.random_range(0..target.data.len()))
                    .collect();
                let (mut s, mut ac, mut s2) = (Vec::new(), Vec::new(), Vec::new());
                for (p, idx) in [(source, &si), (target, &ti)] {
                    gather_rows(&p.obs, o, idx, &mut s);
                    gather_rows(&p.act, a, idx, &mut ac);
                    gather_rows(&p.next_obs, o, idx, &mut s2);
                }
                let x = tensor2(
                    classifier_input(&s, &ac, &s2, o, a),
                    [b, 2 * o + a],
                    &device,
                );
                let y: Vec<f32> = (0..b).map(|i| if i < half { 0.0 } else { 1.0 }).collect();
                let y = tensor2(y, [b, 1], &device);
                // Eq. 6: binary cross-entropy of the dynamics classifier.
                bce_with_logits(model.forward(x), y)
            }
            MlpTask::Inverse { target } => {
                let ti: Vec<usize> = (0..b)
                    .map(|_| rng.random_range(0..target.data.len()))
                    .collect();
                let (mut s, mut ac, mut s2) = (Vec::new(), Vec::new(), Vec::new());
                gather_rows(&target.obs, o, &ti, &mut s);
                gather_rows(&target.act, a, &ti, &mut ac);
                gather_rows(&target.next_obs, o, &ti, &mut s2);
                let x = tensor2(inverse_input(&s, &s2, o), [b, 2 * o], &device);
                let y = tensor2(ac, [b, a], &device);
                // Eq. 7: mean-squared error of the target inverse dynamics model.
                (model.forward(x) - y).powi_scalar(2).mean()
            }
        };
        let done = step + 1;
        if done.is_multiple_of(cfg.log_every) || done == scfg.steps {
            let l = to_vec(loss.clone())?.first().copied().unwrap_or(f32::NAN);
            run.log_loss(&bar, stage, done, l)?;
        }
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(scfg.lr, model, grads);
        bar.inc(1);
        let last = scfg.until_auc.as_ref().map_or(scfg.steps, |s| s.max_steps);
        if done.is_multiple_of(cfg.checkpoint_every) && done < last {
            save_progress(run, stage, done, &model, &optim, Vec::new())?;
        }
        step = done;
    }
    bar.finish_and_clear();
    let out = plain_mlp(&model, mcfg, plain)?;
    save_checkpoint(
        run,
        stage,
        &[(
            "model.bpk",
            record_to_bytes(plain_mlp(&model, mcfg, plain)?)?,
        )],
        &StageState { step, done: true },
    )?;
    plot_stage(run, stage);
    Ok((out, step))
}

/// Whether a stage that has done its `scfg.steps` (`step` updates so far) fits on: only the
/// classifier under `until_auc`, below `max_steps`, at a check whose AUC is short of the goal.
/// The check depends on the weights alone, so a resumed run decides as the uninterrupted one.
fn keep_fitting(
    task: &MlpTask<'_>,
    scfg: &MlpStageConfig,
    step: usize,
    model: &Mlp,
    mcfg: &MlpConfig,
    plain: &Device,
    bar: &indicatif::ProgressBar,
) -> Result<bool, ModelError> {
    let (Some(stop), MlpTask::Classifier { source, target }) = (&scfg.until_auc, task) else {
        return Ok(false);
    };
    if step >= stop.max_steps {
        return Ok(false);
    }
    if !(step - scfg.steps).is_multiple_of(stop.check_every) {
        return Ok(true);
    }
    let auc = classifier_auc(&plain_mlp(model, mcfg, plain)?, source, target, plain)?;
    let go_on = auc < stop.auc;
    tracing::info!(step, auc, goal = stop.auc, go_on, "classifier AUC check");
    if go_on {
        bar.set_length(stop.max_steps as u64);
    }
    Ok(go_on)
}

/// Transitions per forward pass when a context model runs over a whole dataset.
const TRANSITION_CHUNK: usize = 4096;

/// The `[i, j)` row ranges that cover `n` transitions in chunks of [`TRANSITION_CHUNK`].
fn transition_chunks(n: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..n)
        .step_by(TRANSITION_CHUNK)
        .map(move |i| (i, (i + TRANSITION_CHUNK).min(n)))
}

/// The classifier's AUC over every training transition, target (label 1) against source
/// (label 0), from its logits (the sigmoid is monotone).
pub fn classifier_auc(
    classifier: &Mlp,
    source: &Prepared,
    target: &Prepared,
    device: &Device,
) -> Result<f64, ModelError> {
    let logits = |d: &Prepared| -> Result<Vec<f32>, ModelError> {
        let (o, a) = (d.data.obs_dim, d.data.act_dim);
        let n = d.data.len();
        let mut out = Vec::with_capacity(n);
        for (i, j) in transition_chunks(n) {
            let x = classifier_input(
                &d.obs[i * o..j * o],
                &d.act[i * a..j * a],
                &d.next_obs[i * o..j * o],
                o,
                a,
            );
            out.extend(to_vec(classifier.forward(tensor2(
                x,
                [j - i, 2 * o + a],
                device,
            )))?);
        }
        Ok(out)
    };
    Ok(super::eval::auc(&logits(target)?, &logits(source)?))
}

/// A stable per-stage seed offset (FNV-1a of `s`).
pub fn hash_str(s: &str) -> u64 {
    // FNV-1a: a stable per-stage seed offset.
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
    })
}

/// The fitted context models and the updates each took.
#[derive(Debug)]
pub struct TrainedContextModels {
    /// Both models.
    pub models: ContextModels,
    /// The classifier's updates (more than its `steps` under `until_auc`).
    pub classifier_steps: usize,
    /// The inverse model's updates.
    pub inverse_steps: usize,
}

/// Algorithm 1, lines 3-5: fit the dynamics classifier over source ∪ target (balanced batches)
/// and the inverse model over target. Resumable per stage.
pub fn train_context_models(
    run: &RunDir,
    cfg: &TrainConfig,
    source: &Prepared,
    target: &Prepared,
    device: &Device,
) -> Result<TrainedContextModels, ModelError> {
    let (o, a) = (target.data.obs_dim, target.data.act_dim);
    let (ccfg, _) = context_mlp_configs(o, a, &cfg.classifier.hidden);
    let (_, icfg) = context_mlp_configs(o, a, &cfg.inverse.hidden);
    let (classifier, classifier_steps) = fit_mlp(
        run,
        "classifier",
        MlpTask::Classifier { source, target },
        &ccfg,
        &cfg.classifier,
        cfg,
        device,
    )?;
    let (inverse, inverse_steps) = fit_mlp(
        run,
        "inverse",
        MlpTask::Inverse { target },
        &icfg,
        &cfg.inverse,
        cfg,
        device,
    )?;
    Ok(TrainedContextModels {
        models: ContextModels {
            classifier,
            inverse,
            obs_dim: o,
            act_dim: a,
        },
        classifier_steps,
        inverse_steps,
    })
}

/// Per-transition outputs of the context models over one dataset.
#[derive(Debug, Clone)]
pub struct TransitionOutputs {
    /// Raw classifier probability per transition (the sigmoid of `logit`).
    pub p: Vec<f32>,
    /// Raw classifier logit per transition.
    pub logit: Vec<f32>,
    /// Raw inverse-model action per transition (`len * act_dim`, normalized units).
    pub inv: Vec<f32>,
}

/// Run both context models over every transition of `d`, in chunks.
pub fn transition_outputs(
    models: &ContextModels,
    d: &Prepared,
    device: &Device,
) -> Result<TransitionOutputs, ModelError> {
    let (o, a) = (d.data.obs_dim, d.data.act_dim);
    let n = d.data.len();
    let mut logit = Vec::with_capacity(n);
    let mut inv = Vec::with_capacity(n * a);
    for (i, j) in transition_chunks(n) {
        let s = &d.obs[i * o..j * o];
        let s2 = &d.next_obs[i * o..j * o];
        logit.extend(models.classifier_logits(s, &d.act[i * a..j * a], s2, device)?);
        inv.extend(models.inverse_actions(s, s2, device)?);
    }
    let p = logit.iter().map(|&z| sigmoid_f32(z)).collect();
    Ok(TransitionOutputs { p, logit, inv })
}

/// How many knots the rank form of the dynamics score records (`dynamics_reference: rank`):
/// the quantiles at every 1/128 of the balanced window distribution.
pub const DYNAMICS_RANK_KNOTS: usize = 129;

/// Each window's mean of `value` (a function of the transition's index) over its valid
/// transitions; `None` for a window with none.
fn window_means(d: &Prepared, value: impl Fn(usize) -> f32) -> Vec<Option<f32>> {
    (0..d.windows.len())
        .map(|w| {
            let start = d.windows.windows[w].start;
            let n = d.windows.valid_len(w);
            (n > 0).then(|| (start..start + n).map(&value).sum::<f32>() / n as f32)
        })
        .collect()
}

/// Contexts of every training window, computed once.
#[derive(Debug, Clone)]
pub struct WindowContexts {
    /// Source windows' `[R, c_dyn, c_inv]` (or `[R, -1, 0]` label for `r+oh`).
    pub source: Vec<[f32; N_CONTEXTS]>,
    /// Target windows' contexts (`[R, +1, 0]` for `r+oh`).
    pub target: Vec<[f32; N_CONTEXTS]>,
    /// The fitted statistics.
    pub stats: ContextStats,
}

/// Fit the context statistics on the training data and compute every window's context
/// (Algorithm 1, lines 10-12, hoisted out of the loop: contexts do not change during training).
pub fn compute_contexts(
    models: &ContextModels,
    cfg: &TrainConfig,
    source: &Prepared,
    target: &Prepared,
    device: &Device,
) -> Result<WindowContexts, ModelError> {
    let a = target.data.act_dim;
    let so = transition_outputs(models, source, device)?;
    let to = transition_outputs(models, target, device)?;
    let mut stats = ContextStats::identity(a);
    stats.eps = DEFAULT_EPS;
    // Min-max of the classifier probability over source ∪ target transitions.
    let (lo, hi) =
        so.p.iter()
            .chain(&to.p)
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), &v| {
                (l.min(v), h.max(v))
            });
    stats.classifier_min = lo;
    stats.classifier_max = hi;
    // Per-dimension min-max of inverse outputs over source ∪ target transitions.
    let mut imin = vec![f32::INFINITY; a];
    let mut imax = vec![f32::NEG_INFINITY; a];
    for row in so.inv.chunks_exact(a).chain(to.inv.chunks_exact(a)) {
        for k in 0..a {
            imin[k] = imin[k].min(row[k]);
            imax[k] = imax[k].max(row[k]);
        }
    }
    stats.inverse_min = imin;
    stats.inverse_max = imax;

    // Per-window mean log-ratio (Eq. 4 with kappa = 1) to fit kappa; a window without valid
    // transitions reads 0.
    let mean_ratio = |d: &Prepared, out: &TransitionOutputs, st: &ContextStats| -> Vec<f32> {
        window_means(d, |i| dynamics_log_ratio(st.p_target(out.p[i]), st.eps))
            .into_iter()
            .map(|m| m.unwrap_or(0.0))
            .collect()
    };
    let sr = mean_ratio(source, &so, &stats);
    let tr = mean_ratio(target, &to, &stats);
    let joint_kappa = sr
        .iter()
        .chain(&tr)
        .fold(0.0f32, |m, v| m.max(v.abs()))
        .max(1e-6);
    let kappa = match cfg.denoiser.dynamics_reference {
        crate::train::DynamicsReference::Joint | crate::train::DynamicsReference::Rank => {
            joint_kappa
        }
        crate::train::DynamicsReference::Target => {
            let mut t = tr.clone();
            t.sort_by(f32::total_cmp);
            match t.get(t.len() / 2) {
                Some(&m) if m > 1e-6 => m,
                median => {
                    tracing::warn!(
                        ?median,
                        "dynamics_reference target: the target windows' median log-ratio is not positive; \
                         kappa falls back to the joint one"
                    );
                    joint_kappa
                }
            }
        }
    };
    stats.kappa = kappa;
    if cfg.denoiser.dynamics_reference == crate::train::DynamicsReference::Rank {
        // The rank form's knots: each window's mean logit, source and target weighted equally
        // (the denoiser's batches are half of each).
        let mean_logit = |d: &Prepared, out: &TransitionOutputs| -> Vec<f32> {
            window_means(d, |i| out.logit[i])
                .into_iter()
                .flatten()
                .collect()
        };
        let knots = dynamics_rank_knots(
            &mean_logit(source, &so),
            &mean_logit(target, &to),
            DYNAMICS_RANK_KNOTS,
        );
        stats.dynamics_ranks = (knots.len() >= 2).then_some(knots);
    }

    // Returns: each dataset's window returns back to raw units, then one [0, 1] scale whose
    // top is the best window over source ∪ target or over target alone (`context::ReturnReference`).
    let gamma = cfg.denoiser.return_gamma;
    let penalty = cfg.denoiser.termination_penalty;
    let label = cfg.denoiser.return_label;
    let returns = |d: &Prepared, penalty: f32| match label {
        crate::context::ReturnLabel::ToGo => window_returns(&d.data, &d.windows, gamma, penalty),
        crate::context::ReturnLabel::Episode => episode_returns(&d.data, &d.windows, penalty),
    };
    let (rs, ss) = returns(source, penalty);
    let (rt, st) = returns(target, penalty);
    let raw_s: Vec<f32> = rs.iter().map(|&r| ss.unscale(r)).collect();
    let raw_t: Vec<f32> = rt.iter().map(|&r| st.unscale(r)).collect();
    let (mut rmin, joint_max) = raw_s
        .iter()
        .chain(&raw_t)
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), &v| {
            (l.min(v), h.max(v))
        });
    if penalty != 0.0 && cfg.denoiser.return_floor == crate::train::ReturnFloor::Unpenalized {
        // The floor of the returns without the penalty: penalized windows below it read 0.
        let (_, ss0) = returns(source, 0.0);
        let (_, st0) = returns(target, 0.0);
        rmin = ss0.min.min(st0.min);
    }
    let rmax = match cfg.denoiser.return_reference {
        crate::context::ReturnReference::Joint => joint_max,
        crate::context::ReturnReference::Target => {
            raw_t.iter().fold(f32::NEG_INFINITY, |h, &v| h.max(v))
        }
    };
    stats.return_gamma = gamma;
    stats.termination_penalty = penalty;
    stats.return_reference = cfg.denoiser.return_reference;
    stats.return_label = label;
    stats.return_min = rmin;
    stats.return_max = rmax;
    let scale = |r: f32| crate::context::minmax(r, rmin, rmax);

    let mut inv_max = 0.0f32;
    let mut contexts = |d: &Prepared,
                        out: &TransitionOutputs,
                        raw: &[f32],
                        label: f32|
     -> Vec<[f32; N_CONTEXTS]> {
        (0..d.windows.len())
            .map(|w| {
                let start = d.windows.windows[w].start;
                let n = d.windows.valid_len(w);
                let ret = scale(raw[w]);
                if cfg.context_set == ContextSet::ROh {
                    return [ret, label, 0.0];
                }
                let ds = stats.window_dynamics_score(&out.logit[start..start + n]);
                let mut pred = out.inv[start * a..(start + n) * a].to_vec();
                let mut act = d.act[start * a..(start + n) * a].to_vec();
                for r in pred.chunks_exact_mut(a) {
                    stats.inverse_unit(r);
                }
                for r in act.chunks_exact_mut(a) {
                    stats.inverse_unit(r);
                }
                let ic = inverse_context(&pred, &act, a);
                inv_max = inv_max.max(ic);
                [ret, ds, ic]
            })
            .collect()
    };
    let source_ctx = contexts(source, &so, &raw_s, -1.0);
    let target_ctx = contexts(target, &to, &raw_t, 1.0);
    stats.inverse_context_max = inv_max.max(1e-6);
    if cfg.context_set.needs_classifier() {
        // What the target context's dynamics score 1 is planned as (ContextStats::planned_context).
        let mut ds: Vec<f32> = target_ctx.iter().map(|c| c[1]).collect();
        ds.sort_by(f32::total_cmp);
        stats.target_dynamics_score = match quantile(&ds, 0.5) {
            Some(m) if m > 0.0 => Some(m),
            median => {
                tracing::warn!(
                    ?median,
                    "the median target window's dynamics score is not positive; \
                     dynamics scores are planned as requested"
                );
                None
            }
        };
    }
    Ok(WindowContexts {
        source: source_ctx,
        target: target_ctx,
        stats,
    })
}

/// Quantiles (min, 10%, 50%, 90%, max) of each context entry over the source and the target
/// training windows: where the target context `[1, 1, 0]` lies relative to what the denoiser
/// saw (a context outside the training range asks the model to extrapolate).
pub fn context_ranges(contexts: &WindowContexts) -> serde_json::Value {
    let names = ["return", "dynamics_score", "inverse_context"];
    let mut out = serde_json::Map::new();
    for (set, rows) in [("source", &contexts.source), ("target", &contexts.target)] {
        let mut per = serde_json::Map::new();
        for (k, name) in names.iter().enumerate() {
            let mut v: Vec<f32> = rows.iter().map(|r| r[k]).collect();
            v.sort_by(f32::total_cmp);
            let q = |f: f64| quantile(&v, f).unwrap_or(f32::NAN);
            per.insert(
                (*name).to_string(),
                serde_json::json!([q(0.0), q(0.1), q(0.5), q(0.9), q(1.0)]),
            );
        }
        out.insert(set.to_string(), serde_json::Value::Object(per));
    }
    serde_json::Value::Object(out)
}

/// The `f`-quantile of `sorted` (ascending) as the nearest rank `round((n - 1) f)`; `None`
/// when empty.
fn quantile(sorted: &[f32], f: f64) -> Option<f32> {
    if sorted.is_empty() {
        return None;
    }
    Some(sorted[((sorted.len() - 1) as f64 * f).round() as usize])
}

/// Fill one trajectory row `[H, act | obs]` (normalized) for window `w` of `d`.
pub fn window_row(
    d: &Prepared,
    w: usize,
    h: usize,
    obs_n: &Normalizer,
    act_n: &Normalizer,
    out: &mut Vec<f32>,
) {
    let (o, a) = (d.data.obs_dim, d.data.act_dim);
    let mut obs = vec![0.0; h * o];
    let mut act = vec![0.0; h * a];
    d.windows.gather(&d.data, w, &mut obs, &mut act);
    obs_n.normalize(&mut obs);
    act_n.normalize(&mut act);
    join_trajectory(&obs, &act, h, a, o, out);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn context_ranges_are_the_quantiles_of_each_entry_per_dataset() {
        // Source: returns 0, 0.1, ..., 1.0 (11 windows); target: one window.
        let source: Vec<[f32; N_CONTEXTS]> = (0..=10)
            .map(|i| [i as f32 / 10.0, -1.0 + i as f32 / 100.0, 0.5])
            .collect();
        let contexts = WindowContexts {
            source,
            target: vec![[0.7, 0.9, 0.02]],
            stats: ContextStats::identity(1),
        };
        let r = context_ranges(&contexts);
        let q = |set: &str, name: &str| -> Vec<f64> {
            r[set][name]
                .as_array()
                .map(|a| a.iter().filter_map(serde_json::Value::as_f64).collect())
                .unwrap_or_default()
        };
        let close = |a: &[f64], b: &[f64]| {
            a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6)
        };
        assert!(close(&q("source", "return"), &[0.0, 0.1, 0.5, 0.9, 1.0]));
        assert!(close(
            &q("source", "dynamics_score"),
            &[-1.0, -0.99, -0.95, -0.91, -0.9]
        ));
        assert!(close(&q("source", "inverse_context"), &[0.5; 5]));
        assert!(close(&q("target", "return"), &[0.7; 5]));
        assert!(close(&q("target", "dynamics_score"), &[0.9; 5]));
    }
}
