//! Speed of the denoiser on the flex CPU backend: one guided denoising pass (conditional and
//! unconditional halves in one batch) at batch 1, 2 and 64, a full plan, and one training step
//! at batch 32, for the `cpu` and `paper` presets (hopper sizes: obs 11, act 3).
//!
//! Each U-Net figure is taken with burn's layers and with [`Kernels::Unfold`].
//!
//! Run: `cargo bench -p offdyn-models --bench planner`.

use std::hint::black_box;
use std::time::Duration;

use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::Device;
use criterion::{Criterion, criterion_group, criterion_main};
use offdyn_models::PlanJob;
use offdyn_models::bundle::{default_manifest, load_parts, write_untrained_bundle};
use offdyn_models::diffusion::diffusion_loss_with;
use offdyn_models::kernels::Kernels;
use offdyn_models::{ContextSet, PlanRequest, Preset, TARGET_CONTEXT, load_planner};

mod common;
use common::{GuidedPass, train_batch};

const OBS: usize = 11;
const ACT: usize = 3;
const ENV: &str = "hopper";

fn bench(c: &mut Criterion) {
    let tmp = tempfile::tempdir().expect("tempdir");
    for preset in [Preset::Cpu, Preset::Paper] {
        let dir = tmp.path().join(preset.name());
        write_untrained_bundle(&dir, ENV, OBS, ACT, preset, 0).expect("bundle");
        let device = Device::flex();
        let parts = load_parts(&dir, &device).expect("load");
        let h = parts.manifest.horizon;
        let ch = OBS + ACT;
        let mut g = c.benchmark_group(format!("{}_guided_pass", preset.name()));
        g.sample_size(10)
            .warm_up_time(Duration::from_millis(500))
            .measurement_time(Duration::from_secs(3));
        for (b, kernels) in [1usize, 2, 64]
            .into_iter()
            .flat_map(|b| [Kernels::Burn, Kernels::Unfold, Kernels::Fused].map(|k| (b, k)))
        {
            // One guided pass = one U-Net call on 2b rows (conditional + unconditional).
            let pass = GuidedPass::new(b, h, ch);
            g.bench_function(format!("{}_batch{b}", kernels.name()), |bn| {
                bn.iter(|| black_box(pass.run(&parts.unet, kernels, &device)))
            });
        }
        g.finish();

        let mut planner = load_planner(&dir, "bench").expect("planner");
        let steps = planner.info().default_steps;
        let mut g = c.benchmark_group(format!("{}_plan", preset.name()));
        g.sample_size(10)
            .warm_up_time(Duration::from_millis(500))
            .measurement_time(Duration::from_secs(3));
        let req = PlanRequest {
            state: vec![0.0; OBS],
            context: TARGET_CONTEXT,
            guidance: None,
            steps: None,
            seed: Some(1),
            candidates: None,
        };
        g.bench_function(format!("batch1_{steps}steps"), |bn| {
            bn.iter(|| {
                black_box(
                    planner
                        .plan(&PlanJob::cold(std::slice::from_ref(&req)))
                        .expect("plan"),
                )
            })
        });
        // 32 requests in one batch, one seed each: what the server runs at 32 clients (its
        // time / 32 against batch 1's is the most batching can gain; docs/performance.md).
        let batch: Vec<PlanRequest> = (0..32)
            .map(|i| PlanRequest {
                seed: Some(i),
                ..req.clone()
            })
            .collect();
        let jobs = PlanJob::cold(&batch);
        g.bench_function(format!("batch32_{steps}steps"), |bn| {
            bn.iter(|| black_box(planner.plan(&jobs).expect("plan")))
        });
        g.finish();

        // One training step at batch 32 (forward, backward, Adam).
        let ad = Device::flex().autodiff();
        let m = default_manifest(ENV, OBS, ACT, preset, ContextSet::RDsId);
        let mut g = c.benchmark_group(format!("{}_train", preset.name()));
        g.sample_size(10)
            .warm_up_time(Duration::from_millis(500))
            .measurement_time(Duration::from_secs(5));
        for kernels in [Kernels::Burn, Kernels::Unfold] {
            let mut model = m.unet.init(&ad);
            let mut optim = AdamConfig::new().init();
            let b = 32;
            g.bench_function(format!("{}_step_batch32", kernels.name()), |bn| {
                bn.iter(|| {
                    let lb = train_batch(b, h, ch, m.diffusion.n_steps, &ad);
                    let loss = diffusion_loss_with(&model, &m.diffusion, ACT, lb, kernels);
                    let grads = GradientsParams::from_grads(loss.backward(), &model);
                    model = optim.step(2e-4, model.clone(), grads);
                })
            });
        }
        g.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
