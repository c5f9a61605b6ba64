//! The channel-major layers in burn tensor ops: they run on every backend and under autodiff
//! (through [`super::autodiff`]'s operations on flex).

use burn::nn::conv::{Conv1d, ConvTranspose1d};
use burn::nn::{GroupNorm, PaddingConfig1d};
use burn::tensor::{Slice, Tensor};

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
pub(super) fn conv1d_fallback(conv: &Conv1d, x: Tensor<3>) -> Tensor<3> {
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
    if let Some(cols) = crate::kernels::autodiff::unfold(&x, k, s, pl, lo) {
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
pub(super) fn unfold_taps(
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
pub(super) fn transpose_covered(conv: &ConvTranspose1d, cin: usize) -> bool {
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
    if let Some(y) = crate::kernels::autodiff::fold(&taps, [cout, b, 2 * l], k, 2, p) {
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
    match crate::kernels::autodiff::group_norm_cm(norm, &x) {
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
pub(super) fn covered_padding(
    conv: &Conv1d,
    cin: usize,
    l: usize,
) -> Option<(usize, usize, usize)> {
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
