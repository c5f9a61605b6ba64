//! The conditional denoiser's training loop (Eq. 10): stratified source/target batches, context
//! dropout, Adam with clipping and the EMA.

use burn::tensor::Device;
use offdyn_data::StratifiedSampler;
use rand::Rng;
use rand_distr::StandardNormal;

use super::checkpoint::{
    LossWindow, StageState, adam, load_into, read_state, record_to_bytes, resume_progress,
    save_checkpoint, save_progress, step_rng, with_params,
};
use super::config::TrainConfig;
use super::context::{WindowContexts, hash_str, window_row};
use super::dataset::Prepared;
use super::plot::plot_stage;
use super::run_dir::RunDir;
use crate::ModelError;
use crate::diffusion::LossBatch;
use crate::nn::tensor2;
use crate::nn::tensor3;
use crate::params::Ema;
use crate::params::collect_params;
use crate::unet::N_CONTEXTS;
use crate::unet::TemporalUnet;

/// Result of the denoiser stage.
#[derive(Debug)]
pub struct DenoiserResult {
    /// The EMA weights on the plain device (what the bundle holds).
    pub ema: TemporalUnet,
    /// Mean loss over the last logged window of steps.
    pub final_loss: f32,
    /// Loss at the first logged step of this process (NaN when resumed finished).
    pub first_loss: f32,
}

/// What the denoiser trains on: both prepared datasets and the contexts of their windows.
#[derive(Debug, Clone, Copy)]
pub struct DenoiserData<'a> {
    /// The source dataset, prepared.
    pub source: &'a Prepared,
    /// The target dataset, prepared.
    pub target: &'a Prepared,
    /// The contexts of every window of both.
    pub contexts: &'a WindowContexts,
}

/// Algorithm 1, lines 7-16: train the conditional denoiser on stratified 1:1 batches with
/// context dropout, Adam, gradient clipping and EMA. Resumable. After each update count of
/// `denoiser.snapshots` that this process reaches, `on_snapshot` gets the count and the
/// weights the bundle would hold then (the EMA).
pub fn train_denoiser(
    run: &RunDir,
    cfg: &TrainConfig,
    manifest: &crate::bundle::Manifest,
    data: DenoiserData<'_>,
    plain: &Device,
    on_snapshot: &mut dyn FnMut(usize, TemporalUnet) -> Result<(), ModelError>,
) -> Result<DenoiserResult, ModelError> {
    let DenoiserData {
        source,
        target,
        contexts,
    } = data;
    let stage = "denoiser";
    let d = &cfg.denoiser;
    let (o, a, h) = (manifest.obs_dim, manifest.act_dim, manifest.horizon);
    let c = o + a;
    let device = plain.clone().autodiff();
    let dir = run.stage_dir(stage);
    let state = read_state(run, stage)?;
    if let Some(StageState { done: true, .. }) = state {
        let ema = load_into(&dir.join("ema.bpk"), manifest.unet.init(plain))?;
        return Ok(DenoiserResult {
            ema,
            final_loss: f32::NAN,
            first_loss: f32::NAN,
        });
    }
    device.seed(cfg.seed ^ hash_str(stage));
    let mut model = manifest.unet.init(&device);
    let mut optim = adam(d.grad_clip_norm);
    let mut start = 0;
    let mut ema = Ema::new(d.ema_decay, collect_params(&model));
    if let Some(s) = state {
        (model, optim) = resume_progress(run, stage, s.step, model, optim)?;
        let e = load_into(&dir.join("ema.bpk"), manifest.unet.init(plain))?;
        ema = Ema::new(d.ema_decay, collect_params(&e));
        start = s.step;
    }
    let seed = cfg.seed ^ hash_str(stage);
    let mut sampler = StratifiedSampler::new(source.windows.len(), target.windows.len(), seed)
        .map_err(|e| ModelError::Config(format!("denoiser: {e}")))?;
    // Resuming replays the sampler's epoch permutations over the finished steps (index draws
    // only, no compute), and every other draw of a step depends on (seed, step) alone: a run
    // killed at any checkpoint and resumed repeats the uninterrupted run exactly.
    let (n_source, n_target) = d.batch_split();
    let (mut source_idx, mut target_idx) = (vec![0; n_source], vec![0; n_target]);
    for _ in 0..start {
        sampler.fill(&mut source_idx, &mut target_idx);
    }
    let active = manifest.context_set.active();
    let bar = run.progress(stage, d.steps, start);
    let b = d.batch_size;
    let k_steps = manifest.diffusion.n_steps;
    let mut losses = LossWindow::new(cfg.log_every);
    let ema_module = |ema: &Ema| with_params(manifest.unet.init(plain), &ema.values, "U-Net");
    for step in start..d.steps {
        if !run.take_step() {
            let ema_file = ("ema.bpk", record_to_bytes(ema_module(&ema)?)?);
            save_progress(run, stage, step, &model, &optim, vec![ema_file])?;
            bar.finish_and_clear();
            return Err(ModelError::Paused {
                stage: stage.to_string(),
                step,
            });
        }
        // Algorithm 1, line 9: stratified batch.
        sampler.fill(&mut source_idx, &mut target_idx);
        let mut rng = step_rng(seed.wrapping_add(1), step);
        let mut x0 = Vec::with_capacity(b * h * c);
        let mut ctx = Vec::with_capacity(b * N_CONTEXTS);
        let mut keep = Vec::with_capacity(b * N_CONTEXTS);
        for (p, idx, cs) in [
            (source, &source_idx, &contexts.source),
            (target, &target_idx, &contexts.target),
        ] {
            for &w in idx.iter() {
                window_row(
                    p,
                    w,
                    h,
                    &manifest.obs_normalizer,
                    &manifest.act_normalizer,
                    &mut x0,
                );
                ctx.extend_from_slice(&cs[w]);
                d.context_dropout_mode.keep(
                    &active,
                    d.context_dropout,
                    || rng.random::<f32>(),
                    &mut keep,
                );
            }
        }
        let steps: Vec<usize> = (0..b).map(|_| rng.random_range(0..k_steps)).collect();
        let noise: Vec<f32> = (0..b * h * c).map(|_| rng.sample(StandardNormal)).collect();
        let lb = LossBatch {
            x0: tensor3(x0, [b, h, c], &device),
            context: tensor2(ctx, [b, N_CONTEXTS], &device),
            keep: tensor2(keep, [b, N_CONTEXTS], &device),
            steps,
            noise: tensor3(noise, [b, h, c], &device),
        };
        // The batch is split across rayon's threads, one part each (crate::parallel).
        let (loss, grads) = crate::parallel::diffusion_grads(
            &model,
            &manifest.diffusion,
            a,
            lb,
            crate::kernels::Kernels::default(),
        )?;
        let done = step + 1;
        losses.push(loss);
        if done.is_multiple_of(cfg.log_every) || done == d.steps {
            run.log_loss(&bar, stage, done, losses.mean())?;
        }
        model = optim.step(d.lr_at(step), model, grads);
        ema.track(&model, done, d.ema_start, d.ema_every);
        bar.inc(1);
        if d.snapshots.contains(&done) {
            let mut snap = ema.clone();
            if done < d.ema_start {
                // As at the end of a run this long: before the EMA starts, the weights.
                snap.reset(collect_params(&model));
            }
            on_snapshot(done, ema_module(&snap)?)?;
        }
        if done.is_multiple_of(cfg.checkpoint_every) && done < d.steps {
            let ema_file = ("ema.bpk", record_to_bytes(ema_module(&ema)?)?);
            save_progress(run, stage, done, &model, &optim, vec![ema_file])?;
        }
    }
    bar.finish_and_clear();
    if d.steps < d.ema_start {
        // EMA never started: the bundle holds the final weights.
        ema.reset(collect_params(&model));
    }
    let ema_m = ema_module(&ema)?;
    save_checkpoint(
        run,
        stage,
        &[("ema.bpk", record_to_bytes(ema_module(&ema)?)?)],
        &StageState {
            step: d.steps,
            done: true,
        },
    )?;
    plot_stage(run, stage);
    Ok(DenoiserResult {
        ema: ema_m,
        final_loss: losses.mean(),
        first_loss: losses.first,
    })
}
