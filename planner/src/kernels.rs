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

use burn::module::Param;
use burn::nn::conv::{Conv1d, ConvTranspose1d};
use burn::nn::{GroupNorm, PaddingConfig1d};
use burn::tensor::{Slice, Tensor};
use serde::{Deserialize, Serialize};

use crate::error::ModelError;
use crate::hostmm::matmul_into;
use crate::nn::{tensor3, to_vec};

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

/// `[batch, channels, length]` to channel-major `[channels, batch, length]` (and back: the
/// permutation is its own inverse).
pub fn to_channel_major(x: Tensor<3>) -> Tensor<3> {
    x.swap_dims(0, 1)
}

/// Zero-pad the last (length) axis by `left` and `right`.
fn pad_length(x: Tensor<3>, left: usize, right: usize) -> Tensor<3> {
    if left == 0 && right == 0 {
        return x;
    }
    let [c, b, _] = x.dims();
    let device = x.device();
    let mut parts = Vec::with_capacity(3);
    if left > 0 {
        parts.push(Tensor::zeros([c, b, left], &device));
    }
    parts.push(x);
    if right > 0 {
        parts.push(Tensor::zeros([c, b, right], &device));
    }
    Tensor::cat(parts, 2)
}

fn add_bias(y: Tensor<3>, bias: Option<Tensor<1>>) -> Tensor<3> {
    match bias {
        Some(b) => {
            let [c] = b.dims();
            y + b.reshape([c, 1, 1])
        }
        None => y,
    }
}

/// burn's layer applied to a channel-major input (the fallback for uncovered shapes).
fn conv1d_fallback(conv: &Conv1d, x: Tensor<3>) -> Tensor<3> {
    to_channel_major(conv.forward(to_channel_major(x)))
}

/// `conv.forward` for a channel-major input `[in, batch, length]`, giving `[out, batch,
/// length_out]`: unfold the input into `[in * K, batch * length_out]` and multiply once by the
/// weight `[out, in * K]` (its stored layout).
pub fn conv1d_cm(conv: &Conv1d, x: Tensor<3>) -> Tensor<3> {
    match conv1d_cm_unbiased(conv, x) {
        ConvOut::Unbiased(y) => add_bias(y, conv.bias.as_ref().map(|p| p.val())),
        ConvOut::Complete(y) => y,
    }
}

/// What [`conv1d_cm_unbiased`] produced.
enum ConvOut {
    /// `W @ unfold(x)`, the bias still to add.
    Unbiased(Tensor<3>),
    /// burn's complete layer output (bias included), for shapes the fast path does not cover.
    Complete(Tensor<3>),
}

/// The matmul part of [`conv1d_cm`], without the bias.
fn conv1d_cm_unbiased(conv: &Conv1d, x: Tensor<3>) -> ConvOut {
    let [cin, b, l] = x.dims();
    let w = conv.weight.val();
    let [cout, cin_w, k] = w.dims();
    let (pl, pr) = match conv.padding {
        PaddingConfig1d::Explicit(a, z) => (a, z),
        PaddingConfig1d::Valid => (0, 0),
        PaddingConfig1d::Same => return ConvOut::Complete(conv1d_fallback(conv, x)),
    };
    let s = conv.stride;
    if conv.groups != 1 || conv.dilation != 1 || cin_w != cin || s == 0 || l + pl + pr < k {
        return ConvOut::Complete(conv1d_fallback(conv, x));
    }
    let lo = (l + pl + pr - k) / s + 1;
    if k == 1 && s == 1 && pl == 0 && pr == 0 {
        return ConvOut::Unbiased(
            w.reshape([cout, cin])
                .matmul(x.reshape([cin, b * l]))
                .reshape([cout, b, l]),
        );
    }
    // Under autodiff on flex: the unfold as one recorded operation, its backward a fold.
    if let Some(cols) = crate::autodiff_ops::unfold(&x, k, s, pl, lo) {
        return ConvOut::Unbiased(
            w.reshape([cout, cin * k])
                .matmul(cols)
                .reshape([cout, b, lo]),
        );
    }
    let stepped = crate::backend::is_flex(&x.device());
    let taps = unfold_taps(x, k, s, (pl, pr), lo, stepped);
    // [in, K, batch, length_out]: row (c, j) of the unfolded matrix is tap j of channel c,
    // matching the weight's `[out, in, K]` order.
    let cols: Tensor<4> = Tensor::stack(taps, 1);
    ConvOut::Unbiased(
        w.reshape([cout, cin * k])
            .matmul(cols.reshape([cin * k, b * lo]))
            .reshape([cout, b, lo]),
    )
}

/// The `k` taps of a convolution's unfold: tap `j` is `[in, batch, lo]` with element `m` at
/// padded position `j + s m`. With `stepped`, a stride is a stepped slice (flex). Without it,
/// it is a reshape: burn-tch's backward of a stepped slice fails on a non-contiguous
/// gradient. `s - 1` more zeros on the right keep every tap's `s * lo` window in bounds, and
/// position `j + s m` is element 0 of row `m` of that window viewed `[lo, s]`.
fn unfold_taps(
    x: Tensor<3>,
    k: usize,
    s: usize,
    (pl, pr): (usize, usize),
    lo: usize,
    stepped: bool,
) -> Vec<Tensor<3>> {
    let [cin, b, _] = x.dims();
    let reshaped = s > 1 && !stepped;
    let xp = pad_length(x, pl, pr + if reshaped { s - 1 } else { 0 });
    (0..k)
        .map(|j| {
            if s == 1 {
                xp.clone().narrow(2, j, lo)
            } else if reshaped {
                xp.clone()
                    .narrow(2, j, s * lo)
                    .reshape([cin, b, lo, s])
                    .narrow(3, 0, 1)
                    .reshape([cin, b, lo])
            } else {
                let end = j + s * (lo - 1) + 1;
                xp.clone()
                    .slice_dim(2, Slice::new(j as isize, Some(end as isize), s as isize))
            }
        })
        .collect()
}

/// Whether the fast path of [`conv_transpose1d_cm`] (stride 2, `kernel = 2 (padding + 1)`, no
/// groups, dilation or output padding) covers `conv` on `cin` input channels.
fn transpose_covered(conv: &ConvTranspose1d, cin: usize) -> bool {
    let [cin_w, _, k] = conv.weight.dims();
    conv.groups == 1
        && conv.dilation == 1
        && conv.stride == 2
        && conv.padding_out == 0
        && cin_w == cin
        && k == 2 * conv.padding + 2
}

/// `conv.forward` for a channel-major input `[in, batch, length]`, giving `[out, batch,
/// length_out]`. Stride 2 with `kernel = 2 (padding + 1)` (the U-Net's k4 s2 p1) runs as one
/// matmul plus an interleave; other shapes fall back to burn's layer.
pub fn conv_transpose1d_cm(conv: &ConvTranspose1d, x: Tensor<3>) -> Tensor<3> {
    let [cin, b, l] = x.dims();
    let device = x.device();
    let w = conv.weight.val();
    let [_, cout, k] = w.dims();
    let p = conv.padding;
    if !transpose_covered(conv, cin) {
        return to_channel_major(conv.forward(to_channel_major(x)));
    }
    // out[o] = sum_i x[i] W[o + p - 2 i]. Output 2m + r (r = 0, 1) takes taps j = 2t + q with
    // q = (r + p) mod 2 from input m + (r + p - j) / 2 = m + floor((r+p)/2) - t.
    //
    // taps[(o, j), (b, i)] = sum_c W[c, o, j] x[c, b, i], i.e. W^T @ x with W viewed [in, out*K].
    let taps = w
        .reshape([cin, cout * k])
        .transpose()
        .matmul(x.reshape([cin, b * l]));
    let bias = conv.bias.as_ref().map(|p| p.val());
    // Under autodiff on flex: the overlap-add as one recorded fold, its backward an unfold.
    if let Some(y) = crate::autodiff_ops::fold(&taps, [cout, b, 2 * l], k, 2, p) {
        return add_bias(y, bias);
    }
    let taps = taps.reshape([cout, k, b, l]);
    let half = k / 2; // taps per output phase
    let mut phases = Vec::with_capacity(2);
    for r in 0..2usize {
        let q = (r + p) % 2;
        let base = (r + p) / 2; // input offset of tap t = 0
        let mut acc: Option<Tensor<3>> = None;
        for t in 0..half {
            let j = 2 * t + q;
            // Contribution at output m reads input m + base - t: shift the tap's row by
            // (base - t), zero-filling what falls outside [0, l).
            let tap = taps.clone().narrow(1, j, 1).reshape([cout, b, l]);
            let shift = base as isize - t as isize;
            let shifted = shift_length(tap, shift);
            acc = Some(match acc {
                Some(a) => a + shifted,
                None => shifted,
            });
        }
        let phase = acc.unwrap_or_else(|| Tensor::zeros([cout, b, l], &device));
        phases.push(phase);
    }
    // Interleave even and odd outputs: [out, batch, l, 2] -> [out, batch, 2l].
    let y: Tensor<4> = Tensor::stack(phases, 3);
    add_bias(y.reshape([cout, b, 2 * l]), bias)
}

/// `y[.., m] = x[.., m + shift]`, zero where `m + shift` is outside the length.
fn shift_length(x: Tensor<3>, shift: isize) -> Tensor<3> {
    let [_, _, l] = x.dims();
    let s = shift.unsigned_abs();
    if shift == 0 {
        x
    } else if s >= l {
        x.zeros_like()
    } else if shift > 0 {
        pad_length(x.narrow(2, s, l - s), 0, s)
    } else {
        pad_length(x.narrow(2, 0, l - s), s, 0)
    }
}

/// `norm.forward` for a channel-major input `[channels, batch, length]`: statistics per
/// (group, batch row) over the group's channels and the length, biased variance, then the
/// affine transform per channel.
pub fn group_norm_cm(norm: &GroupNorm, x: Tensor<3>) -> Tensor<3> {
    // Under autodiff on flex: one recorded operation with a host backward.
    match crate::autodiff_ops::group_norm_cm(norm, &x) {
        Some(y) => y,
        None => group_norm_cm_ops(norm, x),
    }
}

/// [`group_norm_cm`] in burn tensor ops (any backend; the reference of the autodiff op).
pub(crate) fn group_norm_cm_ops(norm: &GroupNorm, x: Tensor<3>) -> Tensor<3> {
    let [c, b, l] = x.dims();
    let g = norm.num_groups;
    if g == 0 || !c.is_multiple_of(g) {
        return to_channel_major(norm.forward(to_channel_major(x)));
    }
    let n = ((c / g) * l) as f64;
    let xg = x.reshape([g, c / g, b, l]);
    let mean = xg.clone().sum_dim(3).sum_dim(1) / n;
    let centered = xg - mean;
    let var = centered.clone().square().sum_dim(3).sum_dim(1) / n;
    let y = (centered / (var + norm.epsilon).sqrt()).reshape([c, b, l]);
    match (&norm.gamma, &norm.beta) {
        (Some(gamma), Some(beta)) => {
            y * gamma.val().reshape([c, 1, 1]) + beta.val().reshape([c, 1, 1])
        }
        (Some(gamma), None) => y * gamma.val().reshape([c, 1, 1]),
        (None, Some(beta)) => y + beta.val().reshape([c, 1, 1]),
        (None, None) => y,
    }
}

/// Padding of a covered convolution, or `None` where the fast paths do not apply.
fn covered_padding(conv: &Conv1d, cin: usize, l: usize) -> Option<(usize, usize, usize)> {
    let [_, cin_w, k] = conv.weight.dims();
    let (pl, pr) = match conv.padding {
        PaddingConfig1d::Explicit(a, z) => (a, z),
        PaddingConfig1d::Valid => (0, 0),
        PaddingConfig1d::Same => return None,
    };
    let s = conv.stride;
    if conv.groups != 1 || conv.dilation != 1 || cin_w != cin || s == 0 || l + pl + pr < k {
        return None;
    }
    Some((pl, pr, (l + pl + pr - k) / s + 1))
}

/// A host loop that [`simd`] runs compiled for the best instruction set this CPU has.
pub(crate) trait HostLoop {
    type Output;
    /// The loop itself; implementations are `#[inline(always)]` so that they are compiled
    /// inside the target-feature function that `pulp` picks.
    fn run(self) -> Self::Output;
}

/// Adapts a [`HostLoop`] to `pulp`'s dispatch.
struct Dispatch<T>(T);

impl<T: HostLoop> pulp::WithSimd for Dispatch<T> {
    type Output = T::Output;
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) -> T::Output {
        self.0.run()
    }
}

/// Run a host loop compiled for the best instruction set this CPU has (AVX-512, AVX2 + FMA,
/// or the SSE2 baseline): `pulp` detects it at run time and inlines `op` into a function built
/// with those target features, so its loops vectorize 8 or 16 wide instead of 4. Plain
/// multiplies and adds are never fused, so the results are bitwise those of the baseline build
/// (`models/examples/batch_scaling.rs` prints a digest of the plans to check it).
pub(crate) fn simd<T: HostLoop>(op: T) -> T::Output {
    pulp::Arch::new().dispatch(Dispatch(op))
}

/// Unfold on the host: `x` `[in, batch, length]` to `[in * K, batch * lo]`, row `(c, j)`
/// holding tap `j` of channel `c` (`x[c, b, o s + j - pl]`, zero outside).
pub(crate) struct Unfold<'a> {
    pub(crate) x: &'a [f32],
    /// `[in, batch, length]` of `x`.
    pub(crate) dims: [usize; 3],
    /// Kernel size, stride, left padding, output length.
    pub(crate) k: usize,
    pub(crate) s: usize,
    pub(crate) pl: usize,
    pub(crate) lo: usize,
}

/// Where the taps of a stride-1 unfold with `lo == length` come from: for tap `j`, all ones
/// at the positions `i` of a flat `[batch * length]` row whose source `i % length + j - pl`
/// lies inside the row, else zero. `value & mask` is then exactly the value or `0.0`.
fn tap_masks(k: usize, pl: usize, l: usize, n: usize) -> Vec<Vec<u32>> {
    (0..k)
        .map(|j| shift_mask(j as isize - pl as isize, l, n))
        .collect()
}

/// All ones at the positions `i` of a flat `[batch * l]` run (`n` long) whose source
/// `i % l + sh` lies inside its batch row, else zero.
pub(crate) fn shift_mask(sh: isize, l: usize, n: usize) -> Vec<u32> {
    // One batch row's pattern, repeated: no division per position (the `i % l` per entry was
    // 4% of a batch-32 plan).
    let row: Vec<u32> = (0..l as isize)
        .map(|p| {
            if (0..l as isize).contains(&(p + sh)) {
                u32::MAX
            } else {
                0
            }
        })
        .collect();
    let mut mask = row.repeat(n.checked_div(l).unwrap_or(0));
    mask.extend_from_slice(&row[..n - mask.len()]);
    mask
}

/// The windows of a flat shift by `sh` over runs `n` long: `dst[i]` pairs with `src[i + sh]`
/// for the `i` of the first range and the `i + sh` of the second, both inside `0..n`. The
/// masked shifted passes of [`Unfold`], [`Fold`] and [`TransposeTaps`] all take their slices
/// from here.
#[inline(always)]
pub(crate) fn shift_windows(
    sh: isize,
    n: usize,
) -> (std::ops::Range<usize>, std::ops::Range<usize>) {
    let m = sh.unsigned_abs().min(n);
    if sh >= 0 {
        (0..n - m, m..n)
    } else {
        (m..n, 0..n - m)
    }
}

/// `dst[i] = src[i]` where `keep[i]` is all ones, `0.0` where it is zero (a bit mask, so the
/// loop has no branch and vectorizes).
#[inline(always)]
pub(crate) fn masked_copy(dst: &mut [f32], src: &[f32], keep: &[u32]) {
    for ((d, &v), &mk) in dst.iter_mut().zip(src).zip(keep) {
        *d = f32::from_bits(v.to_bits() & mk);
    }
}

/// `dst[i] += src[i]` where `keep[i]` is all ones; masked positions add exactly `0.0`.
#[inline(always)]
fn masked_add(dst: &mut [f32], src: &[f32], keep: &[u32]) {
    for ((d, &v), &mk) in dst.iter_mut().zip(src).zip(keep) {
        *d += f32::from_bits(v.to_bits() & mk);
    }
}

/// The adjoint of [`Unfold`] (col2im): `cols` `[in * K, batch * lo]` summed back into
/// `[in, batch, length]`, `x[c, b, o s + j - pl] += cols[(c, j), (b, o)]` wherever that index
/// exists. It is the unfold's backward pass, and the overlap-add of a transposed convolution
/// (whose output is the fold of its per-tap products).
pub(crate) struct Fold<'a> {
    pub(crate) cols: &'a [f32],
    /// `[in, batch, length]` of the result.
    pub(crate) dims: [usize; 3],
    /// Kernel size, stride, left padding, and the length `lo` of the unfolded rows.
    pub(crate) k: usize,
    pub(crate) s: usize,
    pub(crate) pl: usize,
    pub(crate) lo: usize,
}

impl HostLoop for Fold<'_> {
    type Output = Vec<f32>;
    #[inline(always)]
    fn run(self) -> Vec<f32> {
        let Fold {
            cols,
            dims: [cin, b, l],
            k,
            s,
            pl,
            lo,
        } = self;
        let n = b * lo;
        let mut x = vec![0f32; cin * b * l];
        if s == 1 && lo == l {
            // The unfold's masked shift run backwards: row (c, j) is added into channel c's
            // flat `[batch, length]` block shifted back by `j - pl`, the masked taps adding
            // exactly 0.0.
            let keep = tap_masks(k, pl, l, n);
            for ci in 0..cin {
                let dst = &mut x[ci * n..(ci + 1) * n];
                for (j, keep) in keep.iter().enumerate() {
                    let row = &cols[(ci * k + j) * n..(ci * k + j + 1) * n];
                    // dst[i + sh] += row[i], the mask aligned with the row.
                    let sh = j as isize - pl as isize;
                    let (d, r) = shift_windows(-sh, n);
                    masked_add(&mut dst[d], &row[r.clone()], &keep[r]);
                }
            }
            return x;
        }
        for ci in 0..cin {
            for j in 0..k {
                let row = &cols[(ci * k + j) * n..(ci * k + j + 1) * n];
                for bi in 0..b {
                    let dst = &mut x[(ci * b + bi) * l..(ci * b + bi + 1) * l];
                    for (o, &v) in row[bi * lo..(bi + 1) * lo].iter().enumerate() {
                        let i = o * s + j;
                        if i >= pl && i - pl < l {
                            dst[i - pl] += v;
                        }
                    }
                }
            }
        }
        x
    }
}

impl HostLoop for Unfold<'_> {
    type Output = Vec<f32>;
    #[inline(always)]
    fn run(self) -> Vec<f32> {
        let Unfold {
            x,
            dims: [cin, b, l],
            k,
            s,
            pl,
            lo,
        } = self;
        let n = b * lo;
        let mut cols = vec![0f32; cin * k * n];
        if s == 1 && lo == l {
            // Row (c, j) is channel c's `[batch, length]` block shifted by `sh = j - pl` as one
            // flat pass, with the `|sh|` values that crossed a batch row's edge masked to zero:
            // one long vectorized pass instead of `batch` copies of `length` values (the
            // horizon-4 rows are 4 long). `keep[j][i]` is all ones where position `i % l` of
            // the shifted row has a source value, else zero; the AND gives exactly 0.0 or the
            // value.
            let keep = tap_masks(k, pl, l, n);
            for ci in 0..cin {
                let src = &x[ci * n..(ci + 1) * n];
                for (j, keep) in keep.iter().enumerate() {
                    let row = &mut cols[(ci * k + j) * n..(ci * k + j + 1) * n];
                    // row[i] = src[i + sh]; the positions outside the window stay as they
                    // are, since `cols` starts zeroed.
                    let (d, r) = shift_windows(j as isize - pl as isize, n);
                    masked_copy(&mut row[d.clone()], &src[r], &keep[d]);
                }
            }
            return cols;
        }
        for ci in 0..cin {
            for j in 0..k {
                let row = &mut cols[(ci * k + j) * n..(ci * k + j + 1) * n];
                for bi in 0..b {
                    let src = &x[(ci * b + bi) * l..(ci * b + bi + 1) * l];
                    let dst = &mut row[bi * lo..(bi + 1) * lo];
                    if s == 1 {
                        // dst[o] = src[o + j - pl] where that index exists.
                        let o0 = pl.saturating_sub(j);
                        let o1 = (l + pl).saturating_sub(j).min(lo);
                        if o0 < o1 {
                            dst[o0..o1].copy_from_slice(&src[o0 + j - pl..o1 + j - pl]);
                        }
                    } else {
                        for (o, d) in dst.iter_mut().enumerate() {
                            let i = o * s + j;
                            if i >= pl && i - pl < l {
                                *d = src[i - pl];
                            }
                        }
                    }
                }
            }
        }
        cols
    }
}

/// `x` holds exactly `[cin, b, l]` values, else an error naming `what`.
fn check_input(what: &str, x: &[f32], [cin, b, l]: [usize; 3]) -> Result<(), ModelError> {
    if x.len() == cin * b * l {
        return Ok(());
    }
    Err(ModelError::Config(format!(
        "{what} input of {} values where [{cin}, {b}, {l}] needs {}",
        x.len(),
        cin * b * l
    )))
}

/// A covered convolution of host data for inference: `x` `[in, batch, length]` row-major to
/// `[out, batch, lo]` with the bias, as the host unfold (none for a 1x1 kernel) and one matmul
/// into the output. `None` for the shapes [`covered_padding`] leaves to burn's layer.
pub(crate) fn conv1d_host(
    conv: &Conv1d,
    x: &[f32],
    [cin, b, l]: [usize; 3],
) -> Result<Option<Vec<f32>>, ModelError> {
    let Some((pl, pr, lo)) = covered_padding(conv, cin, l) else {
        return Ok(None);
    };
    check_input("conv", x, [cin, b, l])?;
    let w = conv.weight.val();
    let [cout, _, k] = w.dims();
    let s = conv.stride;
    let unfolded;
    let cols = if k == 1 && s == 1 && pl == 0 && pr == 0 {
        x
    } else {
        unfolded = simd(Unfold {
            x,
            dims: [cin, b, l],
            k,
            s,
            pl,
            lo,
        });
        &unfolded[..]
    };
    let n = b * lo;
    let mut y = vec![0f32; cout * n];
    // The kernel `[out, in, K]` is the matrix `[out, in * K]`, read in place.
    crate::nn::with_values(w, |w| matmul_into(&mut y, w, cols, [cout, cin * k, n]))??;
    if let Some(bias) = &conv.bias {
        crate::nn::with_values(bias.val(), |bias| {
            for (yc, &bc) in y.chunks_exact_mut(n).zip(bias) {
                yc.iter_mut().for_each(|v| *v += bc);
            }
        })?;
    }
    Ok(Some(y))
}

/// [`conv1d_cm`] for inference ([`conv1d_host`]); no autodiff graph is recorded.
pub fn conv1d_fused_cm(conv: &Conv1d, x: Tensor<3>) -> Result<Tensor<3>, ModelError> {
    let [cin, b, l] = x.dims();
    let Some((_, _, lo)) = covered_padding(conv, cin, l) else {
        return Ok(conv1d_fallback(conv, x));
    };
    let device = x.device();
    let cout = conv.weight.dims()[0];
    match conv1d_host(conv, &to_vec(x)?, [cin, b, l])? {
        Some(y) => Ok(tensor3(y, [cout, b, lo], &device)),
        None => Err(ModelError::Config(format!(
            "conv {cin}->{cout} on length {l} has no host form"
        ))),
    }
}

/// [`conv_transpose1d_cm`] for inference: the taps matmul, then shift, sum, interleave and
/// bias in one host pass; no autodiff graph is recorded.
pub fn conv_transpose1d_fused_cm(
    conv: &ConvTranspose1d,
    x: Tensor<3>,
) -> Result<Tensor<3>, ModelError> {
    let [cin, b, l] = x.dims();
    if !transpose_covered(conv, cin) {
        return Ok(conv_transpose1d_cm(conv, x));
    }
    let device = x.device();
    let cout = conv.weight.dims()[1];
    match conv_transpose1d_host(conv, &to_vec(x)?, [cin, b, l])? {
        Some(out) => Ok(tensor3(out, [cout, b, 2 * l], &device)),
        None => Err(ModelError::Config(format!(
            "transposed conv {cin}->{cout} has no host form"
        ))),
    }
}

/// [`conv_transpose1d_fused_cm`] on host data: `x` `[in, batch, length]` row-major to `[out,
/// batch, 2 length]`, or `None` for a shape it does not cover (burn's layer computes those).
pub(crate) fn conv_transpose1d_host(
    conv: &ConvTranspose1d,
    x: &[f32],
    [cin, b, l]: [usize; 3],
) -> Result<Option<Vec<f32>>, ModelError> {
    let [_, cout, k] = conv.weight.dims();
    let p = conv.padding;
    if !transpose_covered(conv, cin) {
        return Ok(None);
    }
    check_input("transposed conv", x, [cin, b, l])?;
    // The kernel `[in, out, K]` is the matrix `[in, out * K]`, read in place and used
    // transposed: `taps = Wᵀ x`, `[out * K, batch * length]`.
    let mut taps = vec![0f32; cout * k * b * l];
    let dims = [cout * k, cin, b * l];
    crate::nn::with_values(conv.weight.val(), |w| {
        crate::hostmm::matmul_lhs_t_into(&mut taps, w, x, dims)
    })??;
    let bias = conv.bias.as_ref().map(|p| to_vec(p.val())).transpose()?;
    Ok(Some(simd(TransposeTaps {
        taps: &taps,
        bias: bias.as_deref(),
        dims: [cout, b, l],
        k,
        p,
    })))
}

/// The host pass of [`conv_transpose1d_fused_cm`]: `taps` `[out * K, batch * length]` (the
/// per-tap products) shifted, summed, interleaved and biased into `[out, batch, 2 length]`.
struct TransposeTaps<'a> {
    taps: &'a [f32],
    bias: Option<&'a [f32]>,
    /// `[out, batch, length]` of the input side.
    dims: [usize; 3],
    k: usize,
    p: usize,
}

impl HostLoop for TransposeTaps<'_> {
    type Output = Vec<f32>;
    #[inline(always)]
    fn run(self) -> Vec<f32> {
        let TransposeTaps {
            taps,
            bias,
            dims: [cout, b, l],
            k,
            p,
        } = self;
        let n = b * l;
        // Output position `2 m + r` of batch row `bi` is phase `r` at `i = bi l + m` of the
        // flat `[batch, length]` run: the sum over `t` of tap `2 t + q` at input `m + base - t`
        // (see conv_transpose1d_cm). Each phase is built over the whole run with shifted,
        // masked adds (`masks[r][t]`, as in the unfold), then the two phases are interleaved:
        // channel `o`'s output run is exactly `[ph0[0], ph1[0], ph0[1], ph1[1], ...]`.
        let phase = |r: usize| ((r + p) % 2, (r + p) / 2);
        let masks: Vec<Vec<Vec<u32>>> = (0..2)
            .map(|r| {
                let (_, base) = phase(r);
                (0..k / 2)
                    .map(|t| shift_mask(base as isize - t as isize, l, n))
                    .collect()
            })
            .collect();
        let mut out = Vec::with_capacity(cout * 2 * n);
        let mut ph = [vec![0f32; n], vec![0f32; n]];
        for o in 0..cout {
            let bo = bias.map_or(0.0, |v| v[o]);
            for (r, acc) in ph.iter_mut().enumerate() {
                let (q, base) = phase(r);
                acc.fill(bo);
                for (t, keep) in masks[r].iter().enumerate() {
                    let row = &taps[(o * k + 2 * t + q) * n..][..n];
                    // acc[i] += row[i + sh] where that input is inside the batch row.
                    let (d, r) = shift_windows(base as isize - t as isize, n);
                    masked_add(&mut acc[d.clone()], &row[r], &keep[d]);
                }
            }
            out.extend(ph[0].iter().zip(&ph[1]).flat_map(|(&a, &z)| [a, z]));
        }
        out
    }
}

/// `e^x` for `x` in `[-87, 20]` (clamped to it), to about 3e-7 relative: `x = n ln 2 + r`
/// with `n` the integer nearest `x log2 e` and `|r| <= ln 2 / 2`, `e^r` by its Taylor series to
/// degree 7, and `2^n` built in the exponent bits. Branch-free with no library call, so loops over it
/// vectorize (the scalar `expf` call was 9% of a batch-32 plan).
#[inline(always)]
pub(crate) fn exp_fast(x: f32) -> f32 {
    // Adding and subtracting 1.5 * 2^23 rounds to the nearest integer in f32 arithmetic.
    const ROUND: f32 = 12_582_912.0;
    // ln 2 split in two (Cody and Waite) so that `x - n ln 2` keeps its precision.
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let x = x.clamp(-87.0, 20.0);
    let t = x * std::f32::consts::LOG2_E + ROUND;
    let nf = t - ROUND;
    let r = (x - nf * LN2_HI) - nf * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0
                    + r * (1.0 / 24.0
                        + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    // `t` lies in [2^23, 2^24), where one unit of the last place is 1, so its bits are
    // ROUND's plus `n` (two's complement): integer ops only, where the saturating `nf as i32`
    // did not vectorize (7% of a batch-32 plan). n is in [-126, 29], so the biased exponent
    // n + 127 is a normal one.
    let n = t.to_bits().wrapping_sub(ROUND.to_bits());
    let two_n = f32::from_bits(n.wrapping_add(127) << 23);
    p * two_n
}

/// Mish in the closed form of [`crate::nn::mish`] (`x n / (n + 2)`, `n = e^x (e^x + 2)`, the
/// exponent clamped at 20) with [`exp_fast`]; within 1e-6 of it (tested).
#[inline(always)]
pub(crate) fn mish_fast(x: f32) -> f32 {
    let e = exp_fast(x);
    let n = e * (e + 2.0);
    x * n / (n + 2.0)
}

/// `out[i * l + t] = src[i]`: each value of `src` repeated `l` times (a batch row's value
/// broadcast over its length). The common short lengths get a loop with the length known at
/// compile time, where a `fill` call per batch row cost more than the values it wrote (64
/// channels x 32 rows of 4 in a horizon-16 U-Net's deepest block).
#[inline(always)]
fn repeat_each(src: &[f32], l: usize, out: &mut [f32]) {
    #[inline(always)]
    fn fixed<const L: usize>(src: &[f32], out: &mut [f32]) {
        for (o, &e) in out.chunks_exact_mut(L).zip(src) {
            o.copy_from_slice(&[e; L]);
        }
    }
    match l {
        1 => out[..src.len()].copy_from_slice(src),
        2 => fixed::<2>(src, out),
        4 => fixed::<4>(src, out),
        8 => fixed::<8>(src, out),
        16 => fixed::<16>(src, out),
        32 => fixed::<32>(src, out),
        _ => {
            for (o, &e) in out.chunks_mut(l).zip(src) {
                o.fill(e);
            }
        }
    }
}

/// The host pass of [`conv_block_fused_cm`] over the unbiased convolution output `v`
/// `[c, b, l]`, in place: bias, GroupNorm statistics and affine, Mish, then the adds.
struct NormMish<'a> {
    v: &'a mut [f32],
    dims: [usize; 3],
    groups: usize,
    epsilon: f64,
    bias: Option<&'a [f32]>,
    gamma: Option<&'a [f32]>,
    beta: Option<&'a [f32]>,
    /// `[c, b]`, broadcast over the length.
    add: Option<&'a [f32]>,
    /// `[c, b, l]`.
    residual: Option<&'a [f32]>,
}

impl HostLoop for NormMish<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        let NormMish {
            v,
            dims: [c, b, l],
            groups: g,
            epsilon,
            bias,
            gamma,
            beta,
            add,
            residual,
        } = self;
        let cg = c / g;
        let inv_n = 1.0 / (cg * l) as f64;
        let (row, block) = (b * l, cg * b * l);
        // Per batch row, broadcast over its `l` positions so that every pass below runs over
        // the long contiguous `[batch, length]` run of one channel and vectorizes (the rows
        // themselves are only `l` = 1..32 long).
        let (mut acc, mut mu, mut rs) = (vec![0f32; row], vec![0f32; row], vec![0f32; row]);
        // Per batch row: its sum over the group (f64), then its mean or 1 / std.
        let mut per_row = vec![0f64; b];
        let mut add_row = vec![0f32; row];
        // Sum each batch row's `l` entries of `acc` into `per_row` (in f64), then map the
        // whole `per_row` at once, so that the divisions and square roots vectorize across
        // batch rows instead of waiting on each other row by row.
        let row_sums = |acc: &[f32], per_row: &mut [f64]| {
            for (p, r) in per_row.iter_mut().zip(acc.chunks(l)) {
                *p = r.iter().map(|&a| f64::from(a)).sum::<f64>();
            }
        };
        let mut per_row32 = vec![0f32; b];
        let mut broadcast = |per_row: &[f64], out: &mut [f32]| {
            for (o, &p) in per_row32.iter_mut().zip(per_row) {
                *o = p as f32;
            }
            repeat_each(&per_row32, l, out);
        };
        // Group `gi` is the contiguous block of channels `gi*cg..(gi+1)*cg`, all batch rows; in
        // it, local channel `cl` of batch row `bi` is `vg[cl*row + bi*l..][..l]`.
        for (gi, vg) in v.chunks_mut(block).enumerate() {
            // Bias, and the statistics per batch row over the group's channels and the length,
            // two-pass (mean, then centered squares): channels are summed elementwise into
            // `acc`, then each row's `l` sums in f64.
            acc.fill(0.0);
            for (cl, ch) in vg.chunks_mut(row).enumerate() {
                match bias {
                    Some(bias) => {
                        let bc = bias[gi * cg + cl];
                        for (a, y) in acc.iter_mut().zip(ch.iter_mut()) {
                            *y += bc;
                            *a += *y;
                        }
                    }
                    None => acc.iter_mut().zip(&*ch).for_each(|(a, &y)| *a += y),
                }
            }
            row_sums(&acc, &mut per_row);
            per_row.iter_mut().for_each(|p| *p *= inv_n);
            broadcast(&per_row, &mut mu);
            acc.fill(0.0);
            for ch in vg.chunks(row) {
                for ((a, &y), &m) in acc.iter_mut().zip(ch).zip(&mu) {
                    *a += (y - m) * (y - m);
                }
            }
            row_sums(&acc, &mut per_row);
            per_row
                .iter_mut()
                .for_each(|p| *p = 1.0 / (*p * inv_n + epsilon).sqrt());
            broadcast(&per_row, &mut rs);
            // One pass per channel: affine `(y - mean) rstd gamma + beta`, Mish, then the
            // residual and the embedding.
            for (cl, ch) in vg.chunks_mut(row).enumerate() {
                let ci = gi * cg + cl;
                let gamma = gamma.map_or(1.0, |v| v[ci]);
                let beta = beta.map_or(0.0, |v| v[ci]);
                let norm_mish = |y: f32, m: f32, r: f32| mish_fast((y - m) * (r * gamma) + beta);
                let stats = ch.iter_mut().zip(&mu).zip(&rs);
                let res = residual.map(|r| &r[(gi * cg + cl) * row..][..row]);
                if let Some(add) = add {
                    repeat_each(&add[ci * b..(ci + 1) * b], l, &mut add_row);
                }
                match (res, add) {
                    (Some(res), Some(_)) => {
                        for (((y, &m), &s), (&r, &a)) in stats.zip(res.iter().zip(&add_row)) {
                            *y = norm_mish(*y, m, s) + r + a;
                        }
                    }
                    (Some(res), None) => {
                        for (((y, &m), &s), &r) in stats.zip(res) {
                            *y = norm_mish(*y, m, s) + r;
                        }
                    }
                    (None, Some(_)) => {
                        for (((y, &m), &s), &a) in stats.zip(&add_row) {
                            *y = norm_mish(*y, m, s) + a;
                        }
                    }
                    (None, None) => stats.for_each(|((y, &m), &s)| *y = norm_mish(*y, m, s)),
                }
            }
        }
    }
}

/// A whole conv block for inference on channel-major `[in, batch, length]`:
/// `mish(GroupNorm(conv(x))) + add + residual`, where `add` is `[out, batch]` (the residual
/// block's embedding, broadcast over the length) and `residual` `[out, batch, length]`.
/// The convolution is [`conv1d_cm`]'s matmul; bias, norm statistics (in f64), affine, Mish and
/// both adds then happen in one pass over its output on the host, in place of about twenty
/// tensor ops. No autodiff graph is recorded: use it only where no gradient is needed.
pub fn conv_block_fused_cm(
    conv: &Conv1d,
    norm: &GroupNorm,
    x: Tensor<3>,
    add: Option<Tensor<2>>,
    residual: Option<Tensor<3>>,
) -> Result<Tensor<3>, ModelError> {
    let device = x.device();
    let dims = x.dims();
    let [cin, b, l] = dims;
    if covered_padding(conv, cin, l).is_none() {
        // Uncovered conv shape: burn's output already has its bias; norm it the tensor way.
        let y = conv1d_fused_cm(conv, x)?;
        let mut h = crate::nn::mish(group_norm_cm(norm, y));
        if let Some(a) = add {
            h = h + a.unsqueeze_dim::<3>(2);
        }
        if let Some(r) = residual {
            h = h + r;
        }
        return Ok(h);
    }
    let xv = to_vec(x)?;
    let add = add.map(to_vec).transpose()?;
    let residual = residual.map(to_vec).transpose()?;
    let cout = conv.weight.dims()[0];
    let lo = covered_padding(conv, cin, l).map_or(l, |(_, _, lo)| lo);
    let v = conv_block_host(conv, norm, &xv, dims, add.as_deref(), residual.as_deref())?;
    Ok(tensor3(v, [cout, b, lo], &device))
}

/// [`conv_block_fused_cm`] on host data: `x` is `[in, batch, length]` row-major, `add`
/// `[out, batch]`, `residual` `[out, batch, lo]`; returns `[out, batch, lo]`. A chain of blocks
/// ([`crate::unet`]'s fused residual block) passes host vectors from one to the next instead of
/// a tensor, which would be copied back to the host at each step. Shapes that
/// [`conv_block_fused_cm`] hands to burn's layer (a `Same`-padded, grouped or dilated
/// convolution) are an error here, and so are inputs of the wrong length.
pub(crate) fn conv_block_host(
    conv: &Conv1d,
    norm: &GroupNorm,
    x: &[f32],
    [cin, b, l]: [usize; 3],
    add: Option<&[f32]>,
    residual: Option<&[f32]>,
) -> Result<Vec<f32>, ModelError> {
    let w = conv.weight.val();
    let [cout, _, k] = w.dims();
    let Some((pl, _, lo)) = covered_padding(conv, cin, l) else {
        return Err(ModelError::Config(format!(
            "conv {cin}->{cout} kernel {k} on length {l} has no host block"
        )));
    };
    let g = norm.num_groups;
    if g == 0 || !cout.is_multiple_of(g) {
        return Err(ModelError::Config(format!(
            "group norm of {cout} channels in {g} groups"
        )));
    }
    let lengths = [
        ("input", Some(x.len()), cin * b * l),
        ("embedding", add.map(<[f32]>::len), cout * b),
        ("residual", residual.map(<[f32]>::len), cout * b * lo),
    ];
    for (what, got, want) in lengths {
        if got.is_some_and(|n| n != want) {
            return Err(ModelError::Config(format!(
                "conv block {what} of {} values where [{cin}->{cout}, {b}, {l}] needs {want}",
                got.unwrap_or(0)
            )));
        }
    }
    if cout * b * lo == 0 {
        return Ok(Vec::new());
    }
    let mut v = if crate::winograd::applies(k, conv.stride, pl, l, lo, b) {
        crate::winograd::conv1d_f45(&conv.weight, x, [cin, b, l])?
    } else {
        let cols = simd(Unfold {
            x,
            dims: [cin, b, l],
            k,
            s: conv.stride,
            pl,
            lo,
        });
        // The kernel `[out, in, K]` is the matrix `[out, in * K]`, read in place.
        let mut v = vec![0f32; cout * b * lo];
        let dims = [cout, cin * k, b * lo];
        crate::nn::with_values(w, |w| matmul_into(&mut v, w, &cols, dims))??;
        v
    };
    // Bias, gamma and beta read in place (no copy of the parameters per call).
    with_param(conv.bias.as_ref(), |bias| {
        with_param(norm.gamma.as_ref(), |gamma| {
            with_param(norm.beta.as_ref(), |beta| {
                simd(NormMish {
                    v: &mut v,
                    dims: [cout, b, lo],
                    groups: g,
                    epsilon: norm.epsilon,
                    bias,
                    gamma,
                    beta,
                    add,
                    residual,
                })
            })
        })
    })???;
    Ok(v)
}

/// `f` applied to an optional parameter's values, read in place where they are a flex
/// tensor's ([`crate::nn::with_values`]); `None` when there is no parameter.
fn with_param<R>(
    p: Option<&Param<Tensor<1>>>,
    f: impl FnOnce(Option<&[f32]>) -> R,
) -> Result<R, ModelError> {
    match p {
        Some(p) => crate::nn::with_values(p.val(), |v| f(Some(v))),
        None => Ok(f(None)),
    }
}

#[cfg(test)]
mod tests {
    use burn::module::Param;
    use burn::nn::conv::{Conv1dConfig, ConvTranspose1dConfig};
    use burn::nn::{GroupNormConfig, PaddingConfig1d};
    use burn::tensor::{Device, Distribution, Tensor};

    use super::*;

    fn max_abs_diff(a: Tensor<3>, b: Tensor<3>) -> f32 {
        assert_eq!(a.dims(), b.dims());
        let d = (a - b).abs().max().into_data();
        d.try_to_vec::<f32>().expect("f32")[0]
    }

    /// `got_cm` (channel-major) equals `want` (batch-major) to 1e-5; `what` names the case.
    fn assert_cm_close(want: Tensor<3>, got_cm: Tensor<3>, what: impl std::fmt::Display) {
        let d = max_abs_diff(want, to_channel_major(got_cm));
        assert!(d < 1e-5, "{what}: {d}");
    }

    fn rand3(shape: [usize; 3], device: &Device) -> Tensor<3> {
        Tensor::random(shape, Distribution::Normal(0.0, 1.0), device)
    }

    #[test]
    fn conv1d_matches_burn() {
        let device = Device::flex();
        device.seed(7);
        // (in, out, kernel, stride, padding, batch, length): the U-Net's k5 p2, k3 s2 p1, 1x1.
        for &(cin, cout, k, s, p, b, l) in &[
            (14, 32, 5, 1, 2, 2, 32),
            (64, 32, 5, 1, 2, 3, 8),
            (32, 32, 3, 2, 1, 2, 16),
            (16, 16, 3, 2, 1, 1, 4),
            (64, 32, 1, 1, 0, 4, 8),
            (7, 5, 4, 1, 0, 2, 9),
            (6, 4, 3, 3, 2, 2, 11),
            // The horizon-4 U-Net's deepest rows: shorter than the kernel's reach.
            (16, 8, 5, 1, 2, 3, 2),
            (16, 8, 5, 1, 2, 3, 1),
        ] {
            let conv = Conv1dConfig::new(cin, cout, k)
                .with_stride(s)
                .with_padding(PaddingConfig1d::Explicit(p, p))
                .init(&device);
            let x = rand3([b, cin, l], &device);
            let want = conv.forward(x.clone());
            let what = format!("conv1d {cin}->{cout} k{k} s{s} p{p} b{b} l{l}");
            assert_cm_close(
                want.clone(),
                conv1d_cm(&conv, to_channel_major(x.clone())),
                &what,
            );
            let host = conv1d_fused_cm(&conv, to_channel_major(x)).expect("host unfold");
            assert_cm_close(want, host, format_args!("host {what}"));
        }
    }

    #[test]
    fn reshaped_stride_taps_equal_stepped_slices() {
        let device = Device::flex();
        device.seed(9);
        // (kernel, stride, padding left, right, length): the U-Net's k3 s2 p1 and odd cases.
        for &(k, s, pl, pr, l) in &[
            (3, 2, 1, 1, 16),
            (3, 2, 1, 1, 5),
            (3, 3, 2, 2, 11),
            (4, 2, 0, 0, 9),
        ] {
            let x = rand3([3, 2, l], &device);
            let lo = (l + pl + pr - k) / s + 1;
            let a = unfold_taps(x.clone(), k, s, (pl, pr), lo, true);
            let b = unfold_taps(x, k, s, (pl, pr), lo, false);
            for (j, (a, b)) in a.into_iter().zip(b).enumerate() {
                assert_eq!(a.dims(), b.dims());
                let d = max_abs_diff(a, b);
                assert!(d == 0.0, "k{k} s{s} p{pl},{pr} l{l} tap {j}: {d}");
            }
        }
    }

    #[test]
    fn conv_transpose1d_matches_burn() {
        let device = Device::flex();
        device.seed(8);
        for &(cin, cout, k, p, b, l) in &[
            (64, 64, 4, 1, 2, 4),
            (32, 32, 4, 1, 3, 16),
            (16, 8, 4, 1, 1, 1),
            (8, 6, 6, 2, 2, 5),
            (8, 6, 2, 0, 2, 5),
        ] {
            let conv = ConvTranspose1dConfig::new([cin, cout], k)
                .with_stride(2)
                .with_padding(p)
                .init(&device);
            let x = rand3([b, cin, l], &device);
            let want = conv.forward(x.clone());
            let what = format!("conv_t {cin}->{cout} k{k} p{p} b{b} l{l}");
            let got = conv_transpose1d_cm(&conv, to_channel_major(x.clone()));
            assert_cm_close(want.clone(), got, &what);
            let host = conv_transpose1d_fused_cm(&conv, to_channel_major(x)).expect("host");
            assert_cm_close(want, host, format_args!("host {what}"));
        }
    }

    #[test]
    fn fused_conv_block_matches_burn_layers() {
        let device = Device::flex();
        device.seed(10);
        // Lengths 32, 8, 4 and 16 take `repeat_each`'s fixed-length loops, 3 its general one.
        let shapes = [
            (14, 32, 8, 2, 32),
            (64, 32, 8, 3, 8),
            (256, 256, 8, 2, 4),
            (16, 16, 8, 4, 16),
            (8, 16, 4, 3, 3),
        ];
        for &(cin, cout, g, b, l) in &shapes {
            let conv = Conv1dConfig::new(cin, cout, 5)
                .with_padding(PaddingConfig1d::Explicit(2, 2))
                .init(&device);
            let mut norm = GroupNormConfig::new(g, cout).init(&device);
            norm.gamma = Some(Param::from_tensor(Tensor::random(
                [cout],
                Distribution::Normal(1.0, 0.5),
                &device,
            )));
            let x = rand3([b, cin, l], &device);
            let add = Tensor::<2>::random([cout, b], Distribution::Default, &device);
            let res = rand3([cout, b, l], &device);
            let want = crate::nn::mish(norm.forward(conv.forward(x.clone())))
                + to_channel_major(add.clone().unsqueeze_dim::<3>(2))
                + to_channel_major(res.clone());
            let got = conv_block_fused_cm(&conv, &norm, to_channel_major(x), Some(add), Some(res))
                .expect("fused");
            assert_cm_close(
                want,
                got,
                format_args!("fused block {cin}->{cout} b{b} l{l}"),
            );
        }
    }

    #[test]
    fn host_conv_block_refuses_inputs_of_the_wrong_length() {
        let device = Device::flex();
        let conv = Conv1dConfig::new(4, 8, 5)
            .with_padding(PaddingConfig1d::Explicit(2, 2))
            .init(&device);
        let norm = GroupNormConfig::new(4, 8).init(&device);
        let (b, l) = (3, 4);
        let x = vec![0.5f32; 4 * b * l];
        let (add, res) = (vec![0.1f32; 8 * b], vec![0.2f32; 8 * b * l]);
        let ok = conv_block_host(&conv, &norm, &x, [4, b, l], Some(&add), Some(&res));
        assert_eq!(ok.expect("right lengths").len(), 8 * b * l);
        for (x, add, res, what) in [
            (&x[1..], &add[..], &res[..], "input"),
            (&x[..], &add[1..], &res[..], "embedding"),
            (&x[..], &add[..], &res[..res.len() - 1], "residual"),
        ] {
            let err =
                conv_block_host(&conv, &norm, x, [4, b, l], Some(add), Some(res)).expect_err(what);
            assert!(err.to_string().contains(what), "{what}: {err}");
        }
    }

    #[test]
    fn fused_conv_block_without_extras_and_with_offset_inputs_matches() {
        let device = Device::flex();
        device.seed(11);
        for &(cin, cout, g, b, l) in &[(8, 16, 8, 5, 4), (32, 64, 8, 4, 1), (16, 32, 4, 3, 2)] {
            let conv = Conv1dConfig::new(cin, cout, 5)
                .with_padding(PaddingConfig1d::Explicit(2, 2))
                .init(&device);
            let mut norm = GroupNormConfig::new(g, cout).init(&device);
            norm.beta = Some(Param::from_tensor(Tensor::random(
                [cout],
                Distribution::Normal(0.0, 0.5),
                &device,
            )));
            // A large common offset: the two-pass statistics must not lose the variance.
            let x = rand3([b, cin, l], &device) * 3.0 + 5.0;
            let want = crate::nn::mish(norm.forward(conv.forward(x.clone())));
            let got =
                conv_block_fused_cm(&conv, &norm, to_channel_major(x), None, None).expect("fused");
            assert_cm_close(
                want,
                got,
                format_args!("bare block {cin}->{cout} b{b} l{l}"),
            );
        }
    }

    #[test]
    fn fast_exp_and_mish_match_the_library_ones() {
        let mut worst_exp = 0f32;
        let mut worst_mish = 0f32;
        for i in -20_000..=6_000 {
            let x = i as f32 * 0.005; // -100 .. 30
            let want = x.min(20.0).exp();
            if x >= -87.0 {
                worst_exp = worst_exp.max((exp_fast(x) - want).abs() / want);
            }
            let e = want;
            let n = e * (e + 2.0);
            let mish = x * n / (n + 2.0);
            worst_mish = worst_mish.max((mish_fast(x) - mish).abs() / mish.abs().max(1.0));
        }
        assert!(worst_exp < 5e-7, "exp relative error {worst_exp}");
        assert!(worst_mish < 1e-6, "mish error {worst_mish}");
        assert!(mish_fast(f32::NAN).is_nan());
    }

    #[test]
    fn group_norm_matches_burn() {
        let device = Device::flex();
        device.seed(9);
        for &(c, g, b, l) in &[(32, 8, 2, 32), (256, 8, 3, 4), (16, 8, 1, 16), (6, 3, 2, 5)] {
            let mut norm = GroupNormConfig::new(g, c).init(&device);
            // Non-trivial affine parameters.
            norm.gamma = Some(Param::from_tensor(Tensor::random(
                [c],
                Distribution::Normal(1.0, 0.5),
                &device,
            )));
            norm.beta = Some(Param::from_tensor(Tensor::random(
                [c],
                Distribution::Normal(0.0, 0.5),
                &device,
            )));
            let x = rand3([b, c, l], &device) * 3.0 + 1.0;
            assert_cm_close(
                norm.forward(x.clone()),
                group_norm_cm(&norm, to_channel_major(x)),
                format_args!("group norm c{c} g{g} b{b} l{l}"),
            );
        }
    }
}
