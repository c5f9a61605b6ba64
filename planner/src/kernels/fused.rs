//! The inference forms of the layers on host data: the unfold (or Winograd's form) and one
//! matmul, with bias, GroupNorm, Mish and the adds fused into one host pass. No autodiff graph
//! is recorded.

use burn::module::Param;
use burn::nn::GroupNorm;
use burn::nn::conv::{Conv1d, ConvTranspose1d};
use burn::tensor::Tensor;

use super::hostmm::{matmul_into, matmul_lhs_t_into};
use super::loops::{NormMish, TransposeTaps, Unfold};
use super::simd::simd;
use super::tensor::{
    conv_transpose1d_cm, conv1d_fallback, covered_padding, group_norm_cm, transpose_covered,
};
use crate::error::ModelError;
use crate::nn::{tensor3, to_vec};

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
        matmul_lhs_t_into(&mut taps, w, x, dims)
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
    let mut v = if crate::kernels::winograd::applies(k, conv.stride, pl, l, lo, b) {
        crate::kernels::winograd::conv1d_f45(&conv.weight, x, [cin, b, l])?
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
