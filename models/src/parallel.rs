//! Data-parallel training steps: the batch is cut into one part per rayon thread, each part's
//! loss and gradients are computed on its own thread, and the gradients are summed.
//!
//! burn-autodiff merges the graphs of operations that share a node, and a model's parameters
//! are such nodes. So each part runs on a copy of the model whose parameters are fresh
//! autodiff leaves (detached, then requiring grad again). The copy keeps every `ParamId`, so
//! its gradients are keyed as the model's own. Each part's loss is scaled by its share of the
//! rows, and the sum of the parts' gradients is the gradient of the whole batch's mean loss
//! (up to float rounding).

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::Tensor;
use rayon::prelude::*;

use crate::ModelError;
use crate::diffusion::{DiffusionConfig, LossBatch, diffusion_loss_with};
use crate::kernels::Kernels;
use crate::nn::to_vec;
use crate::unet::TemporalUnet;

/// Fewest rows per part: below this a part's ops are too small to gain from a thread.
const MIN_ROWS_PER_PART: usize = 8;

/// Replaces every float parameter by a fresh autodiff leaf with the same value and id.
struct FreshLeaves;

impl ModuleMapper for FreshLeaves {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        param.map(|t| t.detach().require_grad())
    }
}

/// Sums the parts' gradients per parameter into one [`GradientsParams`].
struct SumGrads {
    parts: Vec<GradientsParams>,
    out: GradientsParams,
}

impl ModuleVisitor for SumGrads {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let mut acc: Option<Tensor<D>> = None;
        for g in &mut self.parts {
            if let Some(t) = g.remove::<D>(param.id) {
                acc = Some(match acc {
                    Some(a) => a + t,
                    None => t,
                });
            }
        }
        if let Some(a) = acc {
            self.out.register(param.id, a);
        }
    }
}

/// Rows `[start, end)` of a loss batch.
fn rows(batch: &LossBatch, start: usize, end: usize) -> LossBatch {
    LossBatch {
        x0: batch.x0.clone().narrow(0, start, end - start),
        context: batch.context.clone().narrow(0, start, end - start),
        keep: batch.keep.clone().narrow(0, start, end - start),
        steps: batch.steps[start..end].to_vec(),
        noise: batch.noise.clone().narrow(0, start, end - start),
    }
}

/// [`diffusion_loss_with`] on `batch` (its value) and its gradients with respect to `model`'s
/// parameters, the batch cut into one part per rayon thread (at least
/// [`MIN_ROWS_PER_PART`] rows each; one part runs on the calling thread as the plain
/// `loss.backward()` would).
pub fn diffusion_grads(
    model: &TemporalUnet,
    cfg: &DiffusionConfig,
    act_dim: usize,
    batch: LossBatch,
    kernels: Kernels,
) -> Result<(f32, GradientsParams), ModelError> {
    let b = batch.steps.len();
    // On another backend the backend runs its own threads (or a GPU): one part.
    let parts = if crate::backend::is_flex(&batch.x0.device()) {
        rayon::current_num_threads()
            .min(b / MIN_ROWS_PER_PART)
            .max(1)
    } else {
        1
    };
    if parts == 1 {
        let loss = diffusion_loss_with(model, cfg, act_dim, batch, kernels);
        let value = to_vec(loss.clone())?.first().copied().unwrap_or(f32::NAN);
        return Ok((value, GradientsParams::from_grads(loss.backward(), model)));
    }
    let bounds: Vec<(usize, usize)> = (0..parts)
        .map(|i| (i * b / parts, (i + 1) * b / parts))
        .collect();
    let results: Vec<Result<(f32, GradientsParams), ModelError>> = bounds
        .into_par_iter()
        .map(|(start, end)| {
            let copy = model.clone().map(&mut FreshLeaves);
            let part = rows(&batch, start, end);
            let share = (end - start) as f64 / b as f64;
            let loss = diffusion_loss_with(&copy, cfg, act_dim, part, kernels) * share;
            let value = to_vec(loss.clone())?.first().copied().unwrap_or(f32::NAN);
            Ok((value, GradientsParams::from_grads(loss.backward(), &copy)))
        })
        .collect();
    let mut value = 0.0;
    let mut grads = Vec::with_capacity(parts);
    for r in results {
        let (v, g) = r?;
        value += v;
        grads.push(g);
    }
    let mut sum = SumGrads {
        parts: grads,
        out: GradientsParams::new(),
    };
    model.visit(&mut sum);
    Ok((value, sum.out))
}

#[cfg(test)]
mod tests {
    use burn::tensor::{Distribution, Tensor};

    use super::*;
    use crate::bundle::default_manifest;
    use crate::context::ContextSet;
    use crate::preset::Preset;

    /// Two parts on two threads give the loss and every gradient of the whole batch.
    #[test]
    fn split_gradients_equal_the_whole_batch() {
        let device = burn::tensor::Device::flex().autodiff();
        device.seed(2);
        let m = default_manifest("hopper", 11, 3, Preset::Tiny, ContextSet::RDsId);
        let (h, c, k) = (m.horizon, 14, m.diffusion.n_steps);
        let model = m.unet.init(&device);
        let b = 18;
        let rand3 = || Tensor::<3>::random([b, h, c], Distribution::Normal(0.0, 1.0), &device);
        let batch = LossBatch {
            x0: rand3(),
            context: Tensor::random([b, 3], Distribution::Uniform(0.0, 1.0), &device),
            keep: Tensor::ones([b, 3], &device),
            steps: (0..b).map(|i| (i * 7) % k).collect(),
            noise: rand3(),
        };
        let again = || LossBatch {
            x0: batch.x0.clone(),
            context: batch.context.clone(),
            keep: batch.keep.clone(),
            steps: batch.steps.clone(),
            noise: batch.noise.clone(),
        };
        let whole = diffusion_loss_with(&model, &m.diffusion, 3, again(), Kernels::Fused);
        let want_loss = to_vec(whole.clone()).expect("loss")[0];
        let mut want = GradientsParams::from_grads(whole.backward(), &model);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .expect("pool");
        let (loss, mut got) = pool
            .install(|| diffusion_grads(&model, &m.diffusion, 3, again(), Kernels::Fused))
            .expect("grads");
        assert!((loss - want_loss).abs() < 1e-5, "{loss} vs {want_loss}");
        assert_eq!(got.len(), want.len());
        struct Compare<'a> {
            want: &'a mut GradientsParams,
            got: &'a mut GradientsParams,
            checked: usize,
        }
        impl ModuleVisitor for Compare<'_> {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                let (Some(a), Some(b)) = (
                    self.want.remove::<D>(param.id),
                    self.got.remove::<D>(param.id),
                ) else {
                    return;
                };
                let n: usize = a.dims().iter().product();
                let diff = to_vec((a - b).abs().reshape([n]).max()).expect("diff")[0];
                assert!(diff < 1e-5, "parameter {}: differs by {diff}", param.id);
                self.checked += 1;
            }
        }
        let mut cmp = Compare {
            want: &mut want,
            got: &mut got,
            checked: 0,
        };
        model.visit(&mut cmp);
        assert!(cmp.checked > 10, "only {} parameters compared", cmp.checked);
    }
}
