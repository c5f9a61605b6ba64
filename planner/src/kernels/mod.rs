//! Faster formulations of the U-Net's layers for burn's flex CPU backend.
//!
//! burn's flex convolutions run a tiled im2col and one small gemm per batch row, and copy the
//! weights into a transposed layout on every call; at the U-Net's sizes (horizon 4..32,
//! 32..256 channels) that is several times slower than the kernels here (docs/performance.md).
//! Here the network works in the *channel-major* layout `[channels, batch, length]`, in which
//! every convolution is one matmul over all rows at once and the weights are used in their
//! stored layout (a free reshape):
//!
//! - [`conv1d_cm`]: unfold (im2col, `K` shifted views stacked) + `W[out, in*K] @ cols[in*K,
//!   batch*length]`; stride 2 through stepped views; 1x1 convolutions skip the unfold.
//! - [`conv_transpose1d_cm`]: one matmul `W^T[out*K, in] @ x[in, batch*length]` gives every
//!   tap's contribution, then the stride-2 output is the interleave of its even and odd
//!   positions, each a sum of two shifted taps (a transposed convolution is two interleaved
//!   convolutions).
//! - [`group_norm_cm`]: GroupNorm over `[groups, channels/groups, batch, length]`.
//!
//! Every function reads the parameters of burn's own module (`Conv1d`, `ConvTranspose1d`,
//! `GroupNorm`), so records and checkpoints are unchanged; each is checked against the burn
//! layer's output in this module's tests. Everything is built from burn tensor ops, so it runs
//! under autodiff too. Shapes the fast path does not cover (groups, dilation, `Same` padding,
//! other strides) fall back to burn's layer.
//!
//! Layers, bottom up (each file uses only those below it):
//!
//! - `simd`: the run-time SIMD dispatch of host loops ([`HostLoop`](simd::HostLoop)) and the
//!   branch-free `exp` and Mish they use.
//! - `loops`: the host loops themselves (unfold, fold, the transposed convolution's taps, the
//!   fused bias + GroupNorm + Mish pass) and the shift masks they share.
//! - `host`: flex tensors' host values, read in place.
//! - `hostmm`: matrix products of host slices into a caller's buffer (`gemm`).
//! - `autodiff`: the custom autodiff operations built on those loops (GroupNorm, Mish, unfold,
//!   fold), shared with training.
//! - `train_block`: the conv block (Conv1d -> GroupNorm -> Mish) as one autodiff operation.
//! - `winograd`: Winograd's F(4, 5) convolution of host data.
//! - `tensor`: the channel-major tensor-op forms (`conv1d_cm`, `conv_transpose1d_cm`,
//!   `group_norm_cm`), which record autodiff graphs.
//! - `fused`: the inference forms on host data (`conv1d_host`, `conv_block_host`, ...).

use serde::{Deserialize, Serialize};

pub(crate) mod autodiff;
mod fused;
pub(crate) mod host;
pub(crate) mod hostmm;
pub(crate) mod loops;
pub(crate) mod simd;
pub(crate) mod tensor;
pub(crate) mod train_block;
pub(crate) mod winograd;

pub use fused::{conv_block_fused_cm, conv_transpose1d_fused_cm, conv1d_fused_cm};
pub(crate) use fused::{conv_block_host, conv_transpose1d_host, conv1d_host};
pub use tensor::{conv_transpose1d_cm, conv1d_cm, group_norm_cm, to_channel_major};

/// Which implementation of the convolutions and norms the U-Net uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Kernels {
    /// burn's own layers, in `[batch, channels, length]`.
    Burn,
    /// This module's channel-major formulations (unfold + matmul), all burn tensor ops.
    Unfold,
    /// [`Kernels::Unfold`] with each conv block's bias, GroupNorm, Mish, embedding add and
    /// residual add fused into one host loop over the matmul's output
    /// ([`conv_block_fused_cm`]). Inference on flex only: on an autodiff device it runs
    /// [`Kernels::Unfold`], so gradients are never lost, and on another backend too (its host
    /// loop would copy every activation off the device). The default (docs/performance.md).
    #[default]
    Fused,
}

impl Kernels {
    /// Name used on command lines and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Kernels::Burn => "burn",
            Kernels::Unfold => "unfold",
            Kernels::Fused => "fused",
        }
    }
}

/// Best GFLOP/s of an `n x n` f32 matmul on burn flex over `reps` timed calls (after one
/// warm-up): the machine's matmul peak as this backend reaches it, the denominator of the
/// benchmarks' percent-of-peak figures.
pub fn flex_sgemm_gflops(n: usize, reps: usize) -> f64 {
    use burn::tensor::{Device, Distribution, Tensor};
    let d = Device::flex();
    let a = Tensor::<2>::random([n, n], Distribution::Default, &d);
    let b = Tensor::<2>::random([n, n], Distribution::Default, &d);
    let _ = a.clone().matmul(b.clone()).into_data();
    (0..reps)
        .map(|_| {
            let t0 = std::time::Instant::now();
            let _ = a.clone().matmul(b.clone()).into_data();
            2.0 * (n as f64).powi(3) / t0.elapsed().as_secs_f64() / 1e9
        })
        .fold(0.0, f64::max)
}

/// The machine a benchmark ran on, for its report: the CPU model (`/proc/cpuinfo`; "unknown
/// CPU" elsewhere) and the number of cores available to this process.
pub fn machine_description() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    format!("{cpu}, {cores} cores")
}

#[cfg(test)]
mod tests;
