//! Every other backend compiled in gives flex's answers: the committed default bundle plans
//! the same trajectory for the same seed (the noise is drawn on the host), and the diffusion
//! training loss (`diffusion_loss_with`) of one batch and its gradient agree, with burn's
//! layers and with the unfold kernels.
//!
//! Only built with a non-default backend: `scripts/backends.sh` runs it with `--features
//! tch,wgpu` (LibTorch on the CPU, and wgpu on a CPU adapter: Mesa's lavapipe Vulkan driver).
//! The GPU devices (`tch-cuda:0`, `wgpu`) join when `OFFDYN_TEST_GPU=1`, on a machine that has
//! one.
#![cfg(any(feature = "tch", feature = "wgpu"))]

use std::path::Path;

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};
use offdyn_models::PlanJob;
use offdyn_models::bundle::load_parts;
use offdyn_models::diffusion::{LossBatch, diffusion_loss_with};
use offdyn_models::nn::{tensor2, tensor3, to_vec};
use offdyn_models::{
    Backend, Kernels, PlanOptions, PlanRequest, Sampler, TARGET_CONTEXT, load_planner_on,
};

fn bundle() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("bundles/default")
}

/// The backends to compare with flex.
fn others() -> Vec<Backend> {
    let gpu = std::env::var("OFFDYN_TEST_GPU").is_ok_and(|v| v == "1");
    Backend::compiled()
        .into_iter()
        .filter(|b| *b != Backend::Flex)
        .filter(|b| gpu || b.is_cpu())
        .collect()
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn plans_match_flex_for_the_same_seed() {
    let dir = bundle();
    let mut flex = load_planner_on(&dir, "flex", Backend::Flex).expect("flex planner");
    let obs = flex.info().obs_dim;
    let requests: Vec<PlanRequest> = (0..3)
        .map(|i| PlanRequest {
            state: (0..obs).map(|j| 0.05 * (i + j) as f32 - 0.2).collect(),
            context: TARGET_CONTEXT,
            guidance: None,
            steps: None,
            seed: Some(11 + i as u64),
            candidates: None,
        })
        .collect();
    let ddim = vec![
        PlanOptions {
            sampler: Some(Sampler::ddim(0.0)),
            ..PlanOptions::default()
        };
        requests.len()
    ];
    let want = flex.plan(&PlanJob::cold(&requests)).expect("flex plans");
    let want_ddim = flex
        .plan(&PlanJob::cold_with_options(&requests, &ddim).expect("one options per request"))
        .expect("flex DDIM");
    for backend in others() {
        let mut other = load_planner_on(&dir, "other", backend).expect("planner loads");
        for (got, want) in [
            (other.plan(&PlanJob::cold(&requests)).expect("plans"), &want),
            (
                other
                    .plan(
                        &PlanJob::cold_with_options(&requests, &ddim)
                            .expect("one options per request"),
                    )
                    .expect("DDIM"),
                &want_ddim,
            ),
        ] {
            for (g, w) in got.iter().zip(want) {
                let d = max_abs_diff(&g.states, &w.states)
                    .max(max_abs_diff(&g.actions, &w.actions))
                    .max(max_abs_diff(&g.action, &w.action));
                assert!(d < 1e-3, "{backend}: plan differs from flex's by {d}");
            }
        }
    }
}

/// One constant-but-varied loss batch of the bundle's shapes on `device`.
fn batch(device: &Device, b: usize, h: usize, c: usize, n_steps: usize) -> LossBatch {
    let vals = |n: usize, k: f32| (0..n).map(|i| ((i as f32) * k).sin()).collect::<Vec<_>>();
    LossBatch {
        x0: tensor3(vals(b * h * c, 0.37), [b, h, c], device),
        context: tensor2(vals(b * 3, 0.9), [b, 3], device),
        keep: tensor2((0..b * 3).map(|i| (i % 2) as f32).collect(), [b, 3], device),
        steps: (0..b).map(|i| (7 * i) % n_steps).collect(),
        noise: tensor3(vals(b * h * c, 0.61), [b, h, c], device),
    }
}

/// The loss and the gradient of the first convolution's weight on `backend`.
fn loss_and_grad(backend: Backend, kernels: Kernels) -> (f32, Vec<f32>) {
    let device = backend.device().expect("device").autodiff();
    let parts = load_parts(&bundle(), &device).expect("bundle");
    let m = parts.manifest.clone();
    let act = m.act_dim;
    let lb = batch(&device, 8, m.horizon, m.obs_dim + act, m.diffusion.n_steps);
    let unet = parts.unet;
    let loss = diffusion_loss_with(&unet, &m.diffusion, act, lb, kernels);
    let value = to_vec(loss.clone()).expect("loss")[0];
    let mut grads = GradientsParams::from_grads(loss.backward(), &unet);
    let mut first = None;
    unet.visit(&mut FirstGrad {
        grads: &mut grads,
        out: &mut first,
    });
    let g = first.expect("a gradient");
    (value, to_vec(g).expect("grad"))
}

/// The gradient of the first 3-d float parameter (a convolution weight).
struct FirstGrad<'a> {
    grads: &'a mut GradientsParams,
    out: &'a mut Option<Tensor<3>>,
}

impl burn::module::ModuleVisitor for FirstGrad<'_> {
    fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
        if D == 3 && self.out.is_none() {
            *self.out = self.grads.remove::<3>(param.id);
        }
    }
}

#[test]
fn loss_and_gradients_match_flex() {
    for kernels in [Kernels::Burn, Kernels::Unfold] {
        let (lf, gf) = loss_and_grad(Backend::Flex, kernels);
        for backend in others() {
            let (lo, go) = loss_and_grad(backend, kernels);
            assert!(
                (lf - lo).abs() <= 1e-4 * lf.abs().max(1.0),
                "{backend} {kernels:?}: loss {lo} vs flex {lf}"
            );
            let scale = gf.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-6);
            let d = max_abs_diff(&gf, &go);
            assert!(
                d <= 1e-3 * scale,
                "{backend} {kernels:?}: gradient differs by {d} (max {scale})"
            );
        }
    }
}
