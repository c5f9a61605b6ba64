//! Diffuser's value model `J_phi(x_k, k)` (Janner et al. 2022, `ValueFunction`): the temporal
//! U-Net's down half (the same residual blocks as [`crate::unet`]) followed by a linear head,
//! trained to predict a window's discounted return-to-go from noisy windows `x_k` at random
//! diffusion steps `k`, so its gradient can guide every reverse step ([`crate::diffuser`]).
//!
//! Differences from Diffuser's `ValueFunction`, kept small on purpose: one mid residual block
//! (Diffuser has two, each followed by a downsampling that halves the width), and the head is
//! `Linear -> Mish -> Linear` on the flattened bottom features concatenated with the step
//! embedding (Diffuser's `final_block` has the same shape).

use burn::module::Module;
use burn::nn::conv::Conv1d;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::diffusion::forward_process;
use crate::error::ModelError;
use crate::nn::{mish, sinusoidal_embedding};
use crate::unet::{ResidualBlock, UnetConfig, down_level};

/// Shape of the value model: the down half of a U-Net of shape `unet`, and the head's width.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValueConfig {
    /// The U-Net whose down half this is (its `dim`, `dim_mults`, kernel and groups).
    pub unet: UnetConfig,
    /// Planning horizon (the head flattens the bottom features, so it depends on it).
    pub horizon: usize,
    /// Hidden width of the head.
    pub head_hidden: usize,
}

impl ValueConfig {
    /// Check the shape is buildable.
    pub fn validate(&self) -> Result<(), ModelError> {
        self.unet.validate(self.horizon)?;
        if self.head_hidden == 0 {
            return Err(ModelError::Config(
                "value.head_hidden must be positive".into(),
            ));
        }
        Ok(())
    }

    /// Length of the time axis at the bottom of the down half.
    fn bottom_len(&self) -> usize {
        self.horizon >> (self.unet.dim_mults.len() - 1)
    }

    /// Build the network with fresh random weights on `device`.
    pub fn init(&self, device: &Device) -> ValueNet {
        let u = &self.unet;
        let dim = u.dim;
        let mut dims = vec![u.transition_dim];
        dims.extend(u.dim_mults.iter().map(|m| dim * m));
        let n = dims.len() - 1;
        let (k, g) = (u.kernel_size, u.groups);
        let downs = (0..n)
            .map(|i| {
                let (din, dout) = (dims[i], dims[i + 1]);
                let (res0, res1, down) = down_level(din, dout, dim, k, g, i + 1 < n, device);
                ValueLevel { res0, res1, down }
            })
            .collect();
        let mid = dims[n];
        let flat = mid * self.bottom_len();
        ValueNet {
            time_in: LinearConfig::new(dim, dim * 4).init(device),
            time_out: LinearConfig::new(dim * 4, dim).init(device),
            downs,
            mid: ResidualBlock::new(mid, mid, dim, k, g, device),
            head0: LinearConfig::new(flat + dim, self.head_hidden).init(device),
            head1: LinearConfig::new(self.head_hidden, 1).init(device),
            dim,
        }
    }
}

/// One down level of the value model.
#[derive(Module, Debug)]
pub struct ValueLevel {
    res0: ResidualBlock,
    res1: ResidualBlock,
    down: Option<Conv1d>,
}

/// The value model `J_phi(x_k, k)`.
#[derive(Module, Debug)]
pub struct ValueNet {
    time_in: Linear,
    time_out: Linear,
    downs: Vec<ValueLevel>,
    mid: ResidualBlock,
    head0: Linear,
    head1: Linear,
    dim: usize,
}

impl ValueNet {
    /// Predicted (normalized) value of each trajectory: `x` is `[batch, horizon, transition]`
    /// at diffusion step `steps[i]` per row; returns `[batch, 1]`. Uses burn's layers, so it
    /// differentiates on an autodiff device (the guidance needs `grad_x J`).
    pub fn forward(&self, x: Tensor<3>, steps: &[usize]) -> Tensor<2> {
        let device = x.device();
        let t = sinusoidal_embedding(steps, self.dim, &device);
        let t = self.time_out.forward(mish(self.time_in.forward(t)));
        let mut h = x.swap_dims(1, 2);
        for level in &self.downs {
            h = level.res0.forward(h, t.clone());
            h = level.res1.forward(h, t.clone());
            if let Some(down) = &level.down {
                h = down.forward(h);
            }
        }
        h = self.mid.forward(h, t.clone());
        let [b, c, l] = h.dims();
        let flat = h.reshape([b, c * l]);
        let z = Tensor::cat(vec![flat, t], 1);
        self.head1.forward(mish(self.head0.forward(z)))
    }
}

/// One training batch of the value model.
pub struct ValueBatch {
    /// Clean windows `[batch, horizon, transition]` (normalized).
    pub x0: Tensor<3>,
    /// Diffusion step per row, in `0..K`.
    pub steps: Vec<usize>,
    /// Standard normal noise, same shape as `x0`.
    pub noise: Tensor<3>,
    /// Target value per row (the window's scaled discounted return-to-go), `[batch, 1]`.
    pub targets: Tensor<2>,
}

/// Diffuser's value loss (`ValueDiffusion.p_losses`): `E || J_phi(x_k, k) - v ||^2` with
/// `x_k = sqrt(abar_k) x0 + sqrt(1 - abar_k) eps` (the forward process of Eq. 10), the first
/// state of `x_k` inpainted with the true one, and `v` the window's discounted return-to-go.
pub fn value_loss(net: &ValueNet, n_steps: usize, act_dim: usize, batch: ValueBatch) -> Tensor<1> {
    let (xk, _) = forward_process(batch.x0, batch.noise, &batch.steps, n_steps, act_dim);
    let pred = net.forward(xk, &batch.steps);
    (pred - batch.targets).powi_scalar(2).mean()
}
