//! The workloads the planner bench (`benches/planner.rs`) and the perf report
//! (`examples/perf.rs`) both time, so that their figures measure the same thing.

use burn::tensor::{Device, TensorData};
use offdyn_models::diffusion::LossBatch;
use offdyn_models::kernels::Kernels;
use offdyn_models::nn::{tensor2, tensor3};
use offdyn_models::unet::TemporalUnet;

/// One guided denoising pass at batch `b`: one U-Net call on `2 b` rows (conditional rows
/// with every context kept, then unconditional rows with every context dropped) of constant
/// trajectories at diffusion step 5.
pub struct GuidedPass {
    rows: usize,
    shape: [usize; 3],
    x: Vec<f32>,
    ctx: Vec<f32>,
    keep: Vec<f32>,
}

impl GuidedPass {
    /// The inputs of a pass at batch `b` over trajectories of `horizon` steps of `transition`
    /// values.
    pub fn new(b: usize, horizon: usize, transition: usize) -> Self {
        let rows = 2 * b;
        let mut keep = vec![1.0f32; b * 3];
        keep.extend(vec![0.0f32; b * 3]);
        GuidedPass {
            rows,
            shape: [rows, horizon, transition],
            x: vec![0.1f32; rows * horizon * transition],
            ctx: vec![1.0f32; rows * 3],
            keep,
        }
    }

    /// Run the pass through `unet` with `kernels`, reading the output back to the host.
    pub fn run(&self, unet: &TemporalUnet, kernels: Kernels, device: &Device) -> TensorData {
        let rows = self.rows;
        let out = unet.forward_with(
            kernels,
            tensor3(self.x.clone(), self.shape, device),
            &vec![5; rows],
            tensor2(self.ctx.clone(), [rows, 3], device),
            tensor2(self.keep.clone(), [rows, 3], device),
        );
        out.into_data()
    }
}

/// One constant training batch of `b` windows (`horizon` x `transition`) for a denoiser
/// trained with `n_steps` diffusion steps, on `device` (an autodiff device for a training step).
pub fn train_batch(
    b: usize,
    horizon: usize,
    transition: usize,
    n_steps: usize,
    device: &Device,
) -> LossBatch {
    let shape = [b, horizon, transition];
    LossBatch {
        x0: tensor3(vec![0.2; b * horizon * transition], shape, device),
        context: tensor2(vec![0.5; b * 3], [b, 3], device),
        keep: tensor2(vec![1.0; b * 3], [b, 3], device),
        steps: (0..b).map(|i| i % n_steps).collect(),
        noise: tensor3(vec![0.3; b * horizon * transition], shape, device),
    }
}
