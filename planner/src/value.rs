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
use crate::kernels::{Kernels, conv1d_cm};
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
    /// at diffusion step `steps[i]` per row; returns `[batch, 1]`. Runs the channel-major
    /// layers ([`Kernels::Unfold`]), which differentiate on an autodiff device (training, and
    /// the guidance's `grad_x J`).
    pub fn forward(&self, x: Tensor<3>, steps: &[usize]) -> Tensor<2> {
        self.forward_with(Kernels::default(), x, steps)
    }

    /// [`ValueNet::forward`] with a chosen implementation of the layers: [`Kernels::Burn`] is
    /// burn's own layers in `[batch, channels, length]`; [`Kernels::Unfold`] and
    /// [`Kernels::Fused`] (which has no host form here) the channel-major ones of
    /// [`crate::kernels`], equal to float round-off (tested) and several times faster to train.
    pub fn forward_with(&self, kernels: Kernels, x: Tensor<3>, steps: &[usize]) -> Tensor<2> {
        let device = x.device();
        let t = sinusoidal_embedding(steps, self.dim, &device);
        let t = self.time_out.forward(mish(self.time_in.forward(t)));
        let flat = match kernels {
            Kernels::Burn => {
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
                h.reshape([b, c * l])
            }
            Kernels::Unfold | Kernels::Fused => {
                let memb = mish(t.clone());
                let mut h = x.permute([2, 0, 1]);
                for level in &self.downs {
                    h = level.res0.forward_cm(h, memb.clone());
                    h = level.res1.forward_cm(h, memb.clone());
                    if let Some(down) = &level.down {
                        h = conv1d_cm(down, h);
                    }
                }
                h = self.mid.forward_cm(h, memb);
                let [c, b, l] = h.dims();
                h.swap_dims(0, 1).reshape([b, c * l])
            }
        };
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

#[cfg(test)]
mod tests {
    use burn::module::{ModuleVisitor, Param};
    use burn::optim::GradientsParams;
    use burn::tensor::Distribution;

    use super::*;
    use crate::nn::to_vec;
    use crate::preset::Preset;

    fn max_diff<const D: usize>(a: Tensor<D>, b: Tensor<D>) -> f32 {
        let v = to_vec(a).expect("a");
        let w = to_vec(b).expect("b");
        assert_eq!(v.len(), w.len());
        v.iter()
            .zip(&w)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    /// The channel-major layers give burn's layers' values, the gradient of every parameter
    /// and the gradient with respect to the input (the guidance's), to float round-off.
    #[test]
    fn channel_major_value_net_matches_burn_layers_and_their_gradients() {
        let device = Device::flex().autodiff();
        device.seed(7);
        for (env, preset) in [
            ("hopper", Preset::Cpu),
            ("hopper", Preset::Paper),
            ("halfcheetah", Preset::Cpu),
        ] {
            let (c, h, b) = (14, preset.horizon(env), 5);
            let cfg = ValueConfig {
                unet: preset.unet(env, c),
                horizon: h,
                head_hidden: 64,
            };
            let net = cfg.init(&device);
            let x = Tensor::<3>::random([b, h, c], Distribution::Normal(0.0, 1.0), &device)
                .require_grad();
            let steps: Vec<usize> = (0..b).map(|i| (i * 3) % 10).collect();
            let run = |kernels| {
                let y = net.forward_with(kernels, x.clone(), &steps);
                // A loss whose gradient differs per row.
                let w = Tensor::<2>::from_data(
                    burn::tensor::TensorData::new((1..=b).map(|i| i as f32).collect(), [b, 1]),
                    &device,
                );
                let grads = (y.clone() * w).sum().backward();
                let gx = x.grad(&grads).expect("x grad");
                (y, gx, GradientsParams::from_grads(grads, &net))
            };
            let (ya, gxa, mut ga) = run(Kernels::Burn);
            let (yb, gxb, mut gb) = run(Kernels::Unfold);
            let d = max_diff(ya.inner(), yb.inner());
            assert!(d < 1e-5, "{env} {preset}: values differ by {d}");
            let d = max_diff(gxa, gxb);
            assert!(d < 1e-4, "{env} {preset}: input gradients differ by {d}");
            struct Compare<'a> {
                a: &'a mut GradientsParams,
                b: &'a mut GradientsParams,
                checked: usize,
                worst: f32,
            }
            impl ModuleVisitor for Compare<'_> {
                fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                    let (Some(a), Some(b)) =
                        (self.a.remove::<D>(param.id), self.b.remove::<D>(param.id))
                    else {
                        panic!("parameter {} has a gradient on one side only", param.id);
                    };
                    // Relative to the gradient's own scale.
                    let scale = to_vec(a.clone().abs().max()).expect("scale")[0].max(1.0);
                    self.worst = self.worst.max(max_diff(a, b) / scale);
                    self.checked += 1;
                }
            }
            let n = ga.len();
            let mut cmp = Compare {
                a: &mut ga,
                b: &mut gb,
                checked: 0,
                worst: 0.0,
            };
            net.visit(&mut cmp);
            let (checked, worst) = (cmp.checked, cmp.worst);
            assert_eq!(checked, n, "{env} {preset}: every parameter compared");
            assert!(
                worst < 1e-4,
                "{env} {preset}: parameter gradients differ by {worst}"
            );
        }
    }
}
