//! Diffuser's temporal U-Net (Janner et al. 2022) with a context embedding added to the
//! diffusion-step embedding.
//!
//! Input and output are trajectories `[batch, horizon, transition]` with the per-step layout
//! `[action | state]`; internally the net works on `[batch, channels, horizon]`.

use burn::module::{Module, Param};
use burn::nn::conv::{Conv1d, Conv1dConfig, ConvTranspose1d, ConvTranspose1dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, Linear, LinearConfig, PaddingConfig1d};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::error::ModelError;
use crate::kernels::{
    Kernels, conv_block_host, conv_transpose1d_cm, conv_transpose1d_host, conv1d_cm, conv1d_host,
    group_norm_cm,
};
use crate::nn::{mish, sinusoidal_embedding, tensor3, to_vec};

/// Number of context entries: `[return, dynamics score, inverse context]` (Eq. 9).
pub const N_CONTEXTS: usize = 3;

/// Shape of the temporal U-Net.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UnetConfig {
    /// Channels per step: `act_dim + obs_dim`.
    pub transition_dim: usize,
    /// Base width (Diffuser: 32).
    pub dim: usize,
    /// Width multipliers per level (Diffuser: `[1, 2, 4, 8]`); every level but the last halves
    /// the horizon.
    pub dim_mults: Vec<usize>,
    /// Kernel size of the residual blocks' convolutions (Diffuser: 5).
    pub kernel_size: usize,
    /// GroupNorm groups (Diffuser: 8).
    pub groups: usize,
}

impl UnetConfig {
    /// GroupNorm groups for base width `dim`: Diffuser's 8, or `dim` itself below 8.
    pub fn default_groups(dim: usize) -> usize {
        dim.min(8)
    }

    /// This shape at base width `dim` (the same `dim_mults`), with its default groups.
    pub fn with_dim(mut self, dim: usize) -> Self {
        self.dim = dim;
        self.groups = Self::default_groups(dim);
        self
    }

    /// Check the shape is buildable and that `horizon` survives the downsampling.
    pub fn validate(&self, horizon: usize) -> Result<(), ModelError> {
        let bad = |m: String| Err(ModelError::Config(m));
        if self.transition_dim == 0 {
            return bad("unet.transition_dim must be positive".into());
        }
        if self.dim == 0 || !self.dim.is_multiple_of(2) {
            return bad(format!(
                "unet.dim must be positive and even, got {}",
                self.dim
            ));
        }
        if self.dim_mults.is_empty() || self.dim_mults.contains(&0) {
            return bad(format!(
                "unet.dim_mults must be non-empty and positive, got {:?}",
                self.dim_mults
            ));
        }
        if self.kernel_size.is_multiple_of(2) {
            return bad(format!(
                "unet.kernel_size must be odd, got {}",
                self.kernel_size
            ));
        }
        if self.groups == 0 {
            return bad("unet.groups must be positive".into());
        }
        for m in &self.dim_mults {
            if !(self.dim * m).is_multiple_of(self.groups) {
                return bad(format!(
                    "unet.groups {} must divide every level width (dim {} x mult {m})",
                    self.groups, self.dim
                ));
            }
        }
        let factor = 1usize << (self.dim_mults.len() - 1);
        if horizon == 0 || !horizon.is_multiple_of(factor) {
            return bad(format!(
                "horizon {horizon} must be a positive multiple of {factor} for dim_mults {:?}",
                self.dim_mults
            ));
        }
        Ok(())
    }

    /// Floating-point operations of one forward pass per trajectory at `horizon`, counting
    /// the convolutions and linear layers as `2 x multiply-adds` (the convention of PyTorch's
    /// `FlopCounterMode`; norms and activations are not counted).
    pub fn flops_per_sample(&self, horizon: usize) -> u64 {
        let dim = self.dim as u64;
        let k = self.kernel_size as u64;
        let mut dims = vec![self.transition_dim as u64];
        dims.extend(self.dim_mults.iter().map(|m| dim * *m as u64));
        let n = dims.len() - 1;
        let conv = |cin: u64, cout: u64, k: u64, lout: u64| 2 * cin * cout * k * lout;
        // Residual block at length l: two k-convs, the embedding linear, the 1x1 skip.
        let res = |cin: u64, cout: u64, l: u64| {
            conv(cin, cout, k, l)
                + conv(cout, cout, k, l)
                + 2 * dim * cout
                + if cin != cout {
                    conv(cin, cout, 1, l)
                } else {
                    0
                }
        };
        // Step embedding and the three context embeddings.
        let mut f = 2 * dim * 4 * dim * 2 + N_CONTEXTS as u64 * (2 * dim + 2 * dim * dim);
        let mut l = horizon as u64;
        for i in 0..n {
            let (din, dout) = (dims[i], dims[i + 1]);
            f += res(din, dout, l) + res(dout, dout, l);
            if i + 1 < n {
                f += conv(dout, dout, 3, l / 2);
                l /= 2;
            }
        }
        let mid = dims[n];
        f += 2 * res(mid, mid, l);
        for i in (1..n).rev() {
            let (din, dout) = (dims[i], dims[i + 1]);
            f += res(2 * dout, din, l) + res(din, din, l);
            // Transposed k4 s2: every input position meets every tap.
            f += 2 * din * din * 4 * l;
            l *= 2;
        }
        f + conv(dim, dim, k, l) + conv(dim, self.transition_dim as u64, 1, l)
    }

    /// Build the network with fresh random weights on `device`.
    pub fn init(&self, device: &Device) -> TemporalUnet {
        let dim = self.dim;
        let mut dims = vec![self.transition_dim];
        dims.extend(self.dim_mults.iter().map(|m| dim * m));
        let in_out: Vec<(usize, usize)> = dims.windows(2).map(|w| (w[0], w[1])).collect();
        let n = in_out.len();
        let k = self.kernel_size;
        let g = self.groups;
        let emb = dim;
        let downs = in_out
            .iter()
            .enumerate()
            .map(|(i, &(din, dout))| {
                let (res0, res1, down) = down_level(din, dout, emb, k, g, i + 1 < n, device);
                DownLevel { res0, res1, down }
            })
            .collect();
        let mid = *dims.last().unwrap_or(&dim);
        let ups = in_out[1..]
            .iter()
            .rev()
            .map(|&(din, dout)| UpLevel {
                res0: ResidualBlock::new(dout * 2, din, emb, k, g, device),
                res1: ResidualBlock::new(din, din, emb, k, g, device),
                up: ConvTranspose1dConfig::new([din, din], 4)
                    .with_stride(2)
                    .with_padding(1)
                    .init(device),
            })
            .collect();
        TemporalUnet {
            time_in: LinearConfig::new(dim, dim * 4).init(device),
            time_out: LinearConfig::new(dim * 4, dim).init(device),
            ctx_in: (0..N_CONTEXTS)
                .map(|_| LinearConfig::new(1, dim).init(device))
                .collect(),
            ctx_out: (0..N_CONTEXTS)
                .map(|_| LinearConfig::new(dim, dim).init(device))
                .collect(),
            ctx_null: Param::from_tensor(Tensor::zeros([N_CONTEXTS, dim], device)),
            downs,
            mid0: ResidualBlock::new(mid, mid, emb, k, g, device),
            mid1: ResidualBlock::new(mid, mid, emb, k, g, device),
            ups,
            final_block: ConvBlock::new(dim, dim, k, g, device),
            final_conv: Conv1dConfig::new(dim, self.transition_dim, 1).init(device),
            dim,
        }
    }
}

/// Conv1d -> GroupNorm -> Mish.
#[derive(Module, Debug)]
pub struct ConvBlock {
    conv: Conv1d,
    norm: GroupNorm,
}

impl ConvBlock {
    fn new(cin: usize, cout: usize, k: usize, groups: usize, device: &Device) -> Self {
        let pad = k / 2;
        ConvBlock {
            conv: Conv1dConfig::new(cin, cout, k)
                .with_padding(PaddingConfig1d::Explicit(pad, pad))
                .init(device),
            norm: GroupNormConfig::new(groups, cout).init(device),
        }
    }

    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        mish(self.norm.forward(self.conv.forward(x)))
    }

    /// The same on channel-major `[channels, batch, length]` ([`crate::kernels`]).
    /// Under autodiff on flex the whole block is one recorded operation
    /// ([`crate::kernels::train_block`]).
    fn forward_cm(&self, x: Tensor<3>) -> Tensor<3> {
        match crate::kernels::train_block::conv_norm_mish(&self.conv, &self.norm, &x) {
            Some(y) => y,
            None => mish(group_norm_cm(&self.norm, conv1d_cm(&self.conv, x))),
        }
    }
}

/// Residual temporal block: two conv blocks, the embedding (Mish -> Linear) added after the
/// first, and a 1x1 convolution on the skip path when the width changes.
#[derive(Module, Debug)]
pub struct ResidualBlock {
    block0: ConvBlock,
    block1: ConvBlock,
    emb: Linear,
    skip: Option<Conv1d>,
}

impl ResidualBlock {
    /// A block from `cin` to `cout` channels with an `emb`-wide embedding, kernel `k`, `g` groups.
    pub(crate) fn new(
        cin: usize,
        cout: usize,
        emb: usize,
        k: usize,
        g: usize,
        device: &Device,
    ) -> Self {
        ResidualBlock {
            block0: ConvBlock::new(cin, cout, k, g, device),
            block1: ConvBlock::new(cout, cout, k, g, device),
            emb: LinearConfig::new(emb, cout).init(device),
            skip: (cin != cout).then(|| Conv1dConfig::new(cin, cout, 1).init(device)),
        }
    }

    /// `x` is `[batch, channels, length]`, `emb` `[batch, emb]` (before Mish).
    pub(crate) fn forward(&self, x: Tensor<3>, emb: Tensor<2>) -> Tensor<3> {
        let e = self.emb.forward(mish(emb)).unsqueeze_dim::<3>(2);
        let h = self.block1.forward(self.block0.forward(x.clone()) + e);
        let skip = match &self.skip {
            Some(c) => c.forward(x),
            None => x,
        };
        h + skip
    }

    /// The same on channel-major `[channels, batch, length]`; `emb` is `mish` of the
    /// embedding, `[batch, emb]`.
    pub(crate) fn forward_cm(&self, x: Tensor<3>, mish_emb: Tensor<2>) -> Tensor<3> {
        let e = self.emb.forward(mish_emb).transpose().unsqueeze_dim::<3>(2);
        let h = self
            .block1
            .forward_cm(self.block0.forward_cm(x.clone()) + e);
        let skip = match &self.skip {
            Some(c) => conv1d_cm(c, x),
            None => x,
        };
        h + skip
    }

    /// [`ResidualBlock::forward_cm`] on host data (inference only, [`Kernels::Fused`]): `x` is
    /// `[cin, batch, length]` row-major, `mish_emb` as there; returns `[cout, batch, length]`.
    /// The first block's output and the skip path stay host vectors into the second block
    /// ([`crate::kernels::conv_block_host`]).
    fn forward_host(
        &self,
        xv: &[f32],
        [cin, b, l]: [usize; 3],
        mish_emb: &Tensor<2>,
    ) -> Result<Vec<f32>, ModelError> {
        let cout = self.block1.conv.weight.dims()[0];
        let e = to_vec(self.emb.forward(mish_emb.clone()).transpose())?;
        // The 1x1 skip convolution on the host copy too.
        let skip = match &self.skip {
            Some(c) => Some(conv1d_host(c, xv, [cin, b, l])?.ok_or_else(|| {
                ModelError::Config(format!("skip conv {cin}->{cout} has no host form"))
            })?),
            None => None,
        };
        let h = conv_block_host(
            &self.block0.conv,
            &self.block0.norm,
            xv,
            [cin, b, l],
            Some(&e),
            None,
        )?;
        let skip = skip.as_deref().unwrap_or(xv);
        conv_block_host(
            &self.block1.conv,
            &self.block1.norm,
            &h,
            [cout, b, l],
            None,
            Some(skip),
        )
    }
}

/// The layers of one down level from `din` to `dout` channels (`emb`-wide embedding, kernel
/// `k`, `g` groups), in initialisation order: two residual blocks, then the stride-2
/// convolution when `downsample` (every level but the last). The U-Net and the value model
/// ([`crate::value`]) build their down halves with it.
pub(crate) fn down_level(
    din: usize,
    dout: usize,
    emb: usize,
    k: usize,
    g: usize,
    downsample: bool,
    device: &Device,
) -> (ResidualBlock, ResidualBlock, Option<Conv1d>) {
    (
        ResidualBlock::new(din, dout, emb, k, g, device),
        ResidualBlock::new(dout, dout, emb, k, g, device),
        downsample.then(|| {
            Conv1dConfig::new(dout, dout, 3)
                .with_stride(2)
                .with_padding(PaddingConfig1d::Explicit(1, 1))
                .init(device)
        }),
    )
}

/// One down level: two residual blocks, then a stride-2 convolution except at the last level.
#[derive(Module, Debug)]
pub struct DownLevel {
    res0: ResidualBlock,
    res1: ResidualBlock,
    down: Option<Conv1d>,
}

/// One up level: two residual blocks on the skip concatenation, then a transposed convolution.
#[derive(Module, Debug)]
pub struct UpLevel {
    res0: ResidualBlock,
    res1: ResidualBlock,
    up: ConvTranspose1d,
}

/// The context half of the U-Net's embedding for one batch ([`TemporalUnet::context_embedding`]):
/// per context, its MLP's output masked by `keep` and the null embedding masked by `1 - keep`.
#[derive(Debug, Clone)]
pub struct ContextEmbedding {
    terms: Vec<(Tensor<2>, Tensor<2>)>,
    batch: usize,
}

/// The temporal U-Net denoiser `eps_theta(x_k, k, y)`.
#[derive(Module, Debug)]
pub struct TemporalUnet {
    time_in: Linear,
    time_out: Linear,
    /// Per-context embedding `Linear(1, dim) -> Mish -> Linear(dim, dim)`.
    ctx_in: Vec<Linear>,
    ctx_out: Vec<Linear>,
    /// Learned embedding used in place of a dropped context, `[3, dim]`.
    ctx_null: Param<Tensor<2>>,
    downs: Vec<DownLevel>,
    mid0: ResidualBlock,
    mid1: ResidualBlock,
    ups: Vec<UpLevel>,
    final_block: ConvBlock,
    final_conv: Conv1d,
    dim: usize,
}

impl TemporalUnet {
    /// Denoise: `x` is `[batch, horizon, transition]`, `steps` the diffusion step per row,
    /// `context` `[batch, 3]` and `keep` `[batch, 3]` with 1 where a context is given and 0
    /// where it is dropped (all zeros = unconditional). Returns `[batch, horizon, transition]`.
    /// Uses the default [`Kernels`].
    pub fn forward(
        &self,
        x: Tensor<3>,
        steps: &[usize],
        context: Tensor<2>,
        keep: Tensor<2>,
    ) -> Tensor<3> {
        self.forward_with(Kernels::default(), x, steps, context, keep)
    }

    /// [`TemporalUnet::forward`] with a chosen implementation of the layers; both give the
    /// same result to float round-off (tested) and read the same parameters.
    pub fn forward_with(
        &self,
        kernels: Kernels,
        x: Tensor<3>,
        steps: &[usize],
        context: Tensor<2>,
        keep: Tensor<2>,
    ) -> Tensor<3> {
        let emb = self.embedding(&x.device(), steps, context, keep);
        self.body(kernels, x, emb)
    }

    /// The convolutional body after the embedding, with `kernels`' layers.
    fn body(&self, kernels: Kernels, x: Tensor<3>, emb: Tensor<2>) -> Tensor<3> {
        match kernels {
            Kernels::Burn => self.body_burn(x, emb),
            Kernels::Unfold => self.body_cm(x, emb),
            Kernels::Fused if x.is_autodiff() || !crate::backend::is_flex(&x.device()) => {
                self.body_cm(x, emb)
            }
            Kernels::Fused => match self.body_fused(x.clone(), emb.clone()) {
                Ok(out) => out,
                Err(e) => {
                    tracing::warn!("fused U-Net kernels failed ({e}); using the unfused ones");
                    self.body_cm(x, emb)
                }
            },
        }
    }

    /// Step embedding plus the context embeddings (a dropped context gets the learned null
    /// embedding), `[batch, dim]`.
    fn embedding(
        &self,
        device: &Device,
        steps: &[usize],
        context: Tensor<2>,
        keep: Tensor<2>,
    ) -> Tensor<2> {
        self.embedding_with(device, steps, &self.context_embedding(context, keep))
    }

    /// The step embedding plus `ctx`'s terms, added in the order [`TemporalUnet::embedding`]
    /// has always added them (so a cached context gives the same bits as a fresh one).
    fn embedding_with(
        &self,
        device: &Device,
        steps: &[usize],
        ctx: &ContextEmbedding,
    ) -> Tensor<2> {
        let t = sinusoidal_embedding(steps, self.dim, device);
        let mut emb = self.time_out.forward(mish(self.time_in.forward(t)));
        for (given, dropped) in &ctx.terms {
            emb = emb + given.clone() + dropped.clone();
        }
        emb
    }

    /// The context half of the embedding for `context` `[batch, 3]` and `keep` `[batch, 3]`
    /// (as in [`TemporalUnet::forward`]): each context through its MLP where kept, the learned
    /// null embedding where dropped. It does not depend on the diffusion step, so a sampler
    /// computes it once per plan and passes it to [`TemporalUnet::forward_cached`] at every
    /// step.
    pub fn context_embedding(&self, context: Tensor<2>, keep: Tensor<2>) -> ContextEmbedding {
        let [batch, _] = context.dims();
        let null = self.ctx_null.val();
        let terms = (0..N_CONTEXTS)
            .map(|i| {
                let c = context.clone().narrow(1, i, 1);
                let m = keep.clone().narrow(1, i, 1);
                let e = self.ctx_out[i].forward(mish(self.ctx_in[i].forward(c)));
                let n = null.clone().narrow(0, i, 1).expand([batch, self.dim]);
                (e * m.clone(), n * (m.neg() + 1.0))
            })
            .collect();
        ContextEmbedding { terms, batch }
    }

    /// [`TemporalUnet::forward`] with the context half of the embedding computed beforehand
    /// ([`TemporalUnet::context_embedding`]); the result is bitwise the same. A context
    /// embedding made for another batch size is an error.
    pub fn forward_cached(
        &self,
        x: Tensor<3>,
        steps: &[usize],
        ctx: &ContextEmbedding,
    ) -> Result<Tensor<3>, ModelError> {
        let batch = x.dims()[0];
        if ctx.batch != batch || steps.len() != batch {
            return Err(ModelError::Request(format!(
                "denoiser input of {batch} rows with {} steps and a context embedding of {} rows",
                steps.len(),
                ctx.batch
            )));
        }
        let emb = self.embedding_with(&x.device(), steps, ctx);
        Ok(self.body(Kernels::default(), x, emb))
    }

    /// The convolutional body with burn's layers, `[batch, channels, length]` inside.
    fn body_burn(&self, x: Tensor<3>, emb: Tensor<2>) -> Tensor<3> {
        let mut h = x.swap_dims(1, 2);
        let mut skips = Vec::with_capacity(self.downs.len());
        for level in &self.downs {
            h = level.res0.forward(h, emb.clone());
            h = level.res1.forward(h, emb.clone());
            skips.push(h.clone());
            if let Some(down) = &level.down {
                h = down.forward(h);
            }
        }
        h = self.mid0.forward(h, emb.clone());
        h = self.mid1.forward(h, emb.clone());
        for level in &self.ups {
            let skip = skips.pop().unwrap_or_else(|| h.clone());
            h = Tensor::cat(vec![h, skip], 1);
            h = level.res0.forward(h, emb.clone());
            h = level.res1.forward(h, emb.clone());
            h = level.up.forward(h);
        }
        let out = self.final_conv.forward(self.final_block.forward(h));
        out.swap_dims(1, 2)
    }

    /// The convolutional body with [`crate::kernels`], channel-major `[channels, batch,
    /// length]` inside.
    fn body_cm(&self, x: Tensor<3>, emb: Tensor<2>) -> Tensor<3> {
        let memb = mish(emb);
        let mut h = x.permute([2, 0, 1]);
        let mut skips = Vec::with_capacity(self.downs.len());
        for level in &self.downs {
            h = level.res0.forward_cm(h, memb.clone());
            h = level.res1.forward_cm(h, memb.clone());
            skips.push(h.clone());
            if let Some(down) = &level.down {
                h = conv1d_cm(down, h);
            }
        }
        h = self.mid0.forward_cm(h, memb.clone());
        h = self.mid1.forward_cm(h, memb.clone());
        for level in &self.ups {
            let skip = skips.pop().unwrap_or_else(|| h.clone());
            h = Tensor::cat(vec![h, skip], 0);
            h = level.res0.forward_cm(h, memb.clone());
            h = level.res1.forward_cm(h, memb.clone());
            h = conv_transpose1d_cm(&level.up, h);
        }
        let out = conv1d_cm(&self.final_conv, self.final_block.forward_cm(h));
        out.permute([1, 2, 0])
    }

    /// [`TemporalUnet::body_cm`] with the conv blocks fused ([`Kernels::Fused`]), on host
    /// vectors from the input to the output: the activations are read back from a tensor
    /// once, not at every layer, and the skip concatenation is an append (channels are the
    /// outer dimension). A layer without a host form is an error, and the caller falls back
    /// to [`TemporalUnet::body_cm`].
    fn body_fused(&self, x: Tensor<3>, emb: Tensor<2>) -> Result<Tensor<3>, ModelError> {
        let device = x.device();
        let memb = mish(emb);
        let [b, horizon, c] = x.dims();
        let no_host = |what: &str, cin: usize, l: usize| {
            ModelError::Config(format!(
                "{what} on {cin} channels of length {l} has no host form"
            ))
        };
        let mut h = to_vec(x.permute([2, 0, 1]))?;
        let (mut ch, mut l) = (c, horizon);
        let mut skips = Vec::with_capacity(self.downs.len());
        for level in &self.downs {
            for res in [&level.res0, &level.res1] {
                h = res.forward_host(&h, [ch, b, l], &memb)?;
                ch = res.block1.conv.weight.dims()[0];
            }
            if let Some(down) = &level.down {
                let y = conv1d_host(down, &h, [ch, b, l])?
                    .ok_or_else(|| no_host("down conv", ch, l))?;
                skips.push((std::mem::replace(&mut h, y), ch));
                l = h.len() / (ch * b).max(1);
            } else {
                // The last level's output is both its skip and the middle's input: it moves
                // to the skips, and the first middle block reads it there.
                skips.push((std::mem::take(&mut h), ch));
            }
        }
        let kept = self.downs.last().is_some_and(|level| level.down.is_none());
        for (i, res) in [&self.mid0, &self.mid1].into_iter().enumerate() {
            let input = match skips.last() {
                Some((s, _)) if i == 0 && kept => s.as_slice(),
                _ => h.as_slice(),
            };
            h = res.forward_host(input, [ch, b, l], &memb)?;
            ch = res.block1.conv.weight.dims()[0];
        }
        for level in &self.ups {
            // Tensor::cat([h, skip], channels): the skip's channels after h's.
            if let Some((skip, sc)) = skips.pop() {
                h.extend_from_slice(&skip);
                ch += sc;
            } else {
                h.extend_from_within(..);
                ch *= 2;
            }
            for res in [&level.res0, &level.res1] {
                h = res.forward_host(&h, [ch, b, l], &memb)?;
                ch = res.block1.conv.weight.dims()[0];
            }
            h = conv_transpose1d_host(&level.up, &h, [ch, b, l])?
                .ok_or_else(|| no_host("transposed conv", ch, l))?;
            ch = level.up.weight.dims()[1];
            l *= 2;
        }
        let fb = &self.final_block;
        let h = conv_block_host(&fb.conv, &fb.norm, &h, [ch, b, l], None, None)?;
        let ch = fb.conv.weight.dims()[0];
        let out = conv1d_host(&self.final_conv, &h, [ch, b, l])?
            .ok_or_else(|| no_host("final conv", ch, l))?;
        let cout = self.final_conv.weight.dims()[0];
        Ok(tensor3(out, [cout, b, l], &device).permute([1, 2, 0]))
    }
}

#[cfg(test)]
mod tests {
    use burn::tensor::{Device, Distribution, Tensor};

    use super::*;
    use crate::preset::Preset;

    #[test]
    fn unfold_and_fused_kernels_match_burn_layers() {
        let device = Device::flex();
        device.seed(3);
        for (env, preset) in [
            ("hopper", Preset::Cpu),
            ("hopper", Preset::Paper),
            ("halfcheetah", Preset::Cpu),
            ("halfcheetah", Preset::Paper),
            ("walker2d", Preset::Tiny),
        ] {
            let (obs, act) = (11, 3);
            let h = preset.horizon(env);
            let unet = preset.unet(env, obs + act).init(&device);
            // 16 rows take the fused path's Winograd convolutions (crate::kernels::winograd) at every
            // level whose length is a multiple of 4; 3 rows only where 3 * length >= 64.
            for b in [3, 16] {
                let x =
                    Tensor::<3>::random([b, h, obs + act], Distribution::Normal(0.0, 1.0), &device);
                let ctx = Tensor::<2>::random([b, N_CONTEXTS], Distribution::Default, &device);
                let keep = Tensor::<2>::ones([b, N_CONTEXTS], &device);
                let steps: Vec<usize> = (0..b).map(|i| (i * 3) % 10).collect();
                let a =
                    unet.forward_with(Kernels::Burn, x.clone(), &steps, ctx.clone(), keep.clone());
                for kernels in [Kernels::Unfold, Kernels::Fused] {
                    let u =
                        unet.forward_with(kernels, x.clone(), &steps, ctx.clone(), keep.clone());
                    let d = (a.clone() - u)
                        .abs()
                        .max()
                        .into_data()
                        .try_to_vec::<f32>()
                        .expect("f32")[0];
                    assert!(
                        d < 1e-4,
                        "{env} {preset} {kernels:?} batch {b}: max diff {d}"
                    );
                }
            }
        }
    }

    /// The training path (channel-major layers, each conv block one recorded operation)
    /// gives the loss gradient of every parameter that burn's own layers give, to 1e-3 of the
    /// gradient's largest entry (absolute below 1).
    ///
    /// The bound is float rounding, and rounding depends on the CPU: the matrix products on
    /// both sides pick their microkernels at run time (AVX2 or AVX-512), which sum in different
    /// orders. The worst entry measured 2.3e-5 on an AVX2 machine and 1.5e-4 on an AVX-512 one;
    /// a gradient that is wrong by 1% (a bias gradient scaled by 1.01) is off by about 1e-2.
    #[test]
    fn training_gradients_match_burn_layers() {
        use burn::module::{ModuleVisitor, Param};
        use burn::optim::GradientsParams;
        let device = Device::flex().autodiff();
        device.seed(9);
        for (env, preset, b) in [
            ("hopper", Preset::Cpu, 4),
            ("halfcheetah", Preset::Cpu, 3),
            ("walker2d", Preset::Tiny, 2),
        ] {
            let (obs, act) = (11, 3);
            let h = preset.horizon(env);
            let unet = preset.unet(env, obs + act).init(&device);
            let x = Tensor::<3>::random([b, h, obs + act], Distribution::Normal(0.0, 1.0), &device);
            let w = Tensor::<3>::random([b, h, obs + act], Distribution::Normal(0.0, 1.0), &device);
            let ctx = Tensor::<2>::random([b, N_CONTEXTS], Distribution::Default, &device);
            let keep = Tensor::<2>::ones([b, N_CONTEXTS], &device);
            let steps: Vec<usize> = (0..b).map(|i| (i * 3) % 10).collect();
            let grads = |kernels| {
                let y = unet.forward_with(kernels, x.clone(), &steps, ctx.clone(), keep.clone());
                GradientsParams::from_grads((y * w.clone()).sum().backward(), &unet)
            };
            struct Compare {
                want: GradientsParams,
                got: GradientsParams,
                checked: usize,
                worst: f32,
            }
            impl ModuleVisitor for Compare {
                fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                    let want = self.want.remove::<D>(param.id);
                    let got = self.got.remove::<D>(param.id);
                    let (Some(a), Some(b)) = (want, got) else {
                        panic!("parameter {}: a gradient is missing", param.id);
                    };
                    let n: usize = a.dims().iter().product();
                    let value = |t: Tensor<1>| t.into_data().try_to_vec::<f32>().expect("f32")[0];
                    let scale = value(a.clone().abs().reshape([n]).max());
                    let d = value((a - b).abs().reshape([n]).max());
                    self.worst = self.worst.max(d / scale.max(1.0));
                    self.checked += 1;
                }
            }
            let mut cmp = Compare {
                want: grads(Kernels::Burn),
                got: grads(Kernels::Unfold),
                checked: 0,
                worst: 0.0,
            };
            unet.visit(&mut cmp);
            assert!(cmp.checked > 20, "{env}: only {} parameters", cmp.checked);
            assert!(
                cmp.worst < 1e-3,
                "{env} {preset}: a gradient differs by {}",
                cmp.worst
            );
        }
    }

    #[test]
    fn a_cached_context_embedding_gives_the_same_bits_and_checks_its_batch() {
        let device = Device::flex();
        device.seed(5);
        let (obs, act, b) = (11, 3, 4);
        let unet = Preset::Tiny.unet("hopper", obs + act).init(&device);
        let h = Preset::Tiny.horizon("hopper");
        let x = Tensor::<3>::random([b, h, obs + act], Distribution::Normal(0.0, 1.0), &device);
        let ctx = Tensor::<2>::random([b, N_CONTEXTS], Distribution::Default, &device);
        // Rows with every context, some, and none (the unconditional half of a guided plan).
        let keep = Tensor::<2>::from_floats(
            [
                [1.0, 1.0, 1.0],
                [1.0, 0.0, 1.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 0.0],
            ],
            &device,
        );
        let cached = unet.context_embedding(ctx.clone(), keep.clone());
        for step in [0, 3, 7] {
            let steps = vec![step; b];
            let want =
                crate::nn::to_vec(unet.forward(x.clone(), &steps, ctx.clone(), keep.clone()))
                    .expect("fresh");
            let got = crate::nn::to_vec(
                unet.forward_cached(x.clone(), &steps, &cached)
                    .expect("cached"),
            )
            .expect("cached values");
            let same = want
                .iter()
                .zip(&got)
                .all(|(a, b)| a.to_bits() == b.to_bits());
            assert!(
                same && want.len() == got.len(),
                "step {step}: cached context differs"
            );
        }
        let three = x.clone().narrow(0, 0, 3);
        let err = unet
            .forward_cached(three, &[0; 3], &cached)
            .expect_err("a 4-row context for 3 rows");
        assert!(err.to_string().contains("3 rows"), "{err}");
        let err = unet
            .forward_cached(x, &[0; 2], &cached)
            .expect_err("2 steps for 4 rows");
        assert!(err.to_string().contains("2 steps"), "{err}");
    }
}
