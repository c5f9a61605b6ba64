//! Custom autodiff operations on burn flex: one forward and one backward host pass each, in
//! place of the dozen recorded tensor ops (and their backward steps) that the same layer costs
//! when written with burn's tensor API.
//!
//! - [`group_norm_cm`]: GroupNorm with affine parameters on a channel-major
//!   `[channels, batch, length]` input. Written with tensor ops under autodiff it was the
//!   costliest layer of a paper-preset training step (docs/performance.md).
//!
//! - [`unfold`] and [`fold`]: a convolution's im2col and a transposed convolution's
//!   overlap-add, each the other's adjoint, so each one's backward pass is the other's
//!   forward. In tensor ops they were a padding concatenation, `K` slices and a stack (or
//!   shifts, sums and an interleave), each op with its own backward step.
//!
//! Each operation is reached through burn 0.22's extension path
//! (`Tensor::try_into_primitive::<Autodiff<Flex>>` and `Tensor::from_primitive`). It returns
//! `None` where it does not apply (another backend, no autodiff, another dtype), and the
//! caller then uses its tensor-op formulation. Its tests check forward and gradients against
//! that formulation.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, NodeGuard, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::{Autodiff, Flex};
use burn::nn::{GroupNorm, Linear};
use burn::tensor::{DType, Tensor};

use super::host::{flex, host, with_host};
use super::hostmm::{matmul_into, matmul_lhs_t_into, matmul_rhs_t_into};
use super::loops::{Fold, Unfold};
use super::simd::{HostLoop, mish_fast, mish_grad_fast, simd};

type AdFlex = Autodiff<Flex>;

/// Records `op` on the autodiff graph over the parents `nodes` with the flex output `out`:
/// tracked (with `state` for the backward) where a parent requires a gradient, untracked
/// otherwise. Every operation of this module and of [`super::train_block`] ends here.
pub(super) fn record<const D: usize, const N: usize, O>(
    op: O,
    nodes: [NodeGuard; N],
    state: O::State,
    out: FlexTensor,
) -> Tensor<D>
where
    O: Backward<Flex, N>,
{
    let out = match op
        .prepare::<NoCheckpointing>(nodes)
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(prep) => prep.finish(state, out),
        OpsKind::UnTracked(prep) => prep.finish(out),
    };
    Tensor::from_primitive::<AdFlex>(out)
}

/// What GroupNorm's backward needs from its forward.
#[derive(Clone, Debug)]
struct GroupNormState {
    /// Normalized input `(x - mean) * rstd`, `[c, b, l]`.
    xhat: Vec<f32>,
    /// `1 / sqrt(var + eps)` per (group, batch row), `[g, b]`.
    rstd: Vec<f64>,
    gamma: Vec<f32>,
    /// `[c, b, l, groups]`.
    dims: [usize; 4],
}

#[derive(Debug)]
struct GroupNormBackward;

impl Backward<Flex, 3> for GroupNormBackward {
    type State = GroupNormState;

    fn backward(
        self,
        ops: Ops<Self::State, 3>,
        grads: &mut Gradients,
        _checkpointer: &mut Checkpointer,
    ) {
        let [px, pgamma, pbeta] = ops.parents;
        let dy = grads.consume::<Flex>(&ops.node);
        let GroupNormState {
            xhat,
            rstd,
            gamma,
            dims: [c, b, l, g],
        } = ops.state;
        let Some(dy) = host(&dy) else {
            // Only f32 tensors enter the forward; a gradient of another dtype cannot arrive.
            unreachable!("GroupNorm gradient is not f32");
        };
        let cg = c / g;
        let n = (cg * l) as f64;
        let mut dgamma = vec![0f32; c];
        let mut dbeta = vec![0f32; c];
        for ci in 0..c {
            let run = ci * b * l..(ci + 1) * b * l;
            let (mut sg, mut sb) = (0f64, 0f64);
            for (&d, &xh) in dy[run.clone()].iter().zip(&xhat[run]) {
                sg += f64::from(d) * f64::from(xh);
                sb += f64::from(d);
            }
            dgamma[ci] = sg as f32;
            dbeta[ci] = sb as f32;
        }
        if let Some(px) = px {
            // dx = rstd (dxhat - mean(dxhat) - xhat mean(dxhat xhat)) over each (group, row),
            // with dxhat = dy gamma.
            let mut dx = vec![0f32; c * b * l];
            for gi in 0..g {
                for bi in 0..b {
                    let (mut s1, mut s2) = (0f64, 0f64);
                    let group = gi * cg..(gi + 1) * cg;
                    for (ci, &gm) in group.clone().zip(&gamma[group.clone()]) {
                        let at = (ci * b + bi) * l;
                        let gm = f64::from(gm);
                        for t in at..at + l {
                            let dxh = f64::from(dy[t]) * gm;
                            s1 += dxh;
                            s2 += dxh * f64::from(xhat[t]);
                        }
                    }
                    let (m1, m2, r) = (s1 / n, s2 / n, rstd[gi * b + bi]);
                    for (ci, &gm) in group.clone().zip(&gamma[group]) {
                        let at = (ci * b + bi) * l;
                        let gm = f64::from(gm);
                        for t in at..at + l {
                            let dxh = f64::from(dy[t]) * gm;
                            dx[t] = (r * (dxh - m1 - f64::from(xhat[t]) * m2)) as f32;
                        }
                    }
                }
            }
            grads.register::<Flex>(px.id, flex(dx, &[c, b, l]));
        }
        if let Some(p) = pgamma {
            grads.register::<Flex>(p.id, flex(dgamma, &[c]));
        }
        if let Some(p) = pbeta {
            grads.register::<Flex>(p.id, flex(dbeta, &[c]));
        }
    }
}

/// GroupNorm of `norm` (which must have both affine parameters) on a channel-major
/// `[channels, batch, length]` input under autodiff on flex, as one recorded operation.
/// Statistics per (group, batch row) over the group's channels and the length, biased
/// variance, in f64. `None` where it does not apply; the caller falls back.
pub fn group_norm_cm(norm: &GroupNorm, x: &Tensor<3>) -> Option<Tensor<3>> {
    let (gamma, beta) = (norm.gamma.as_ref()?, norm.beta.as_ref()?);
    let [c, b, l] = x.dims();
    let g = norm.num_groups;
    if g == 0 || !c.is_multiple_of(g) || c * b * l == 0 {
        return None;
    }
    let xp = x.clone().try_into_primitive::<AdFlex>().ok()?;
    let gp = gamma.val().try_into_primitive::<AdFlex>().ok()?;
    let bp = beta.val().try_into_primitive::<AdFlex>().ok()?;
    let xs = host(xp.primitive())?;
    let gs = host(gp.primitive())?;
    let bs = host(bp.primitive())?;
    if gs.len() != c || bs.len() != c {
        return None;
    }
    let cg = c / g;
    let n = (cg * l) as f64;
    let mut rstd = vec![0f64; g * b];
    let mut xhat = vec![0f32; c * b * l];
    let mut y = vec![0f32; c * b * l];
    for gi in 0..g {
        for bi in 0..b {
            let rows = || (gi * cg..(gi + 1) * cg).map(|ci| (ci * b + bi) * l);
            let sum: f64 = rows()
                .flat_map(|at| &xs[at..at + l])
                .map(|&v| f64::from(v))
                .sum();
            let mean = sum / n;
            let var: f64 = rows()
                .flat_map(|at| &xs[at..at + l])
                .map(|&v| (f64::from(v) - mean).powi(2))
                .sum::<f64>()
                / n;
            let r = 1.0 / (var + norm.epsilon).sqrt();
            rstd[gi * b + bi] = r;
            for (ci, at) in (gi * cg..(gi + 1) * cg).zip(rows()) {
                for t in at..at + l {
                    let xh = ((f64::from(xs[t]) - mean) * r) as f32;
                    xhat[t] = xh;
                    y[t] = xh * gs[ci] + bs[ci];
                }
            }
        }
    }
    let out = flex(y, &[c, b, l]);
    let state = GroupNormState {
        xhat,
        rstd,
        gamma: gs,
        dims: [c, b, l, g],
    };
    let nodes = [xp.node(), gp.node(), bp.node()];
    Some(record(GroupNormBackward, nodes, state, out))
}

/// Mish's forward over `x`: the inference kernels' [`mish_fast`].
struct MishForward<'a>(&'a [f32]);

impl HostLoop for MishForward<'_> {
    type Output = Vec<f32>;
    #[inline(always)]
    fn run(self) -> Vec<f32> {
        self.0.iter().map(|&x| mish_fast(x)).collect()
    }
}

/// Mish's backward: `dy` times [`mish_grad_fast`].
struct MishBackward<'a> {
    x: &'a [f32],
    dy: &'a [f32],
}

impl HostLoop for MishBackward<'_> {
    type Output = Vec<f32>;
    #[inline(always)]
    fn run(self) -> Vec<f32> {
        self.x
            .iter()
            .zip(self.dy)
            .map(|(&x, &dy)| dy * mish_grad_fast(x))
            .collect()
    }
}

#[derive(Debug)]
struct MishOp;

impl Backward<Flex, 1> for MishOp {
    /// The input, `[n]` flat, and its shape.
    type State = (FlexTensor, Vec<usize>);

    fn backward(
        self,
        ops: Ops<Self::State, 1>,
        grads: &mut Gradients,
        _checkpointer: &mut Checkpointer,
    ) {
        let [parent] = ops.parents;
        let dy = grads.consume::<Flex>(&ops.node);
        let Some(parent) = parent else { return };
        let (x, shape) = ops.state;
        let (Some(x), Some(dy)) = (host(&x), host(&dy)) else {
            unreachable!("Mish tensors are f32");
        };
        let dx = simd(MishBackward { x: &x, dy: &dy });
        grads.register::<Flex>(parent.id, flex(dx, &shape));
    }
}

/// Mish (`x tanh(softplus(x))`) under autodiff on flex as one recorded operation, with a
/// host forward and backward pass. `None` where it does not apply; the caller falls back.
pub fn mish<const D: usize>(x: &Tensor<D>) -> Option<Tensor<D>> {
    let shape = x.dims().to_vec();
    let xp = x.clone().try_into_primitive::<AdFlex>().ok()?;
    let xs = host(xp.primitive())?;
    let out = flex(simd(MishForward(&xs)), &shape);
    let input = xp.primitive().clone();
    Some(record(MishOp, [xp.node()], (input, shape), out))
}

/// What a fused linear layer's backward needs from its forward.
#[derive(Clone, Debug)]
struct LinearState {
    /// The input `[m, k]`.
    x: FlexTensor,
    /// The weight `[k, n]`.
    w: FlexTensor,
    /// The output `[m, n]` after ReLU, when the layer has one (its mask).
    relu_out: Option<FlexTensor>,
    /// `[m, k, n]`.
    dims: [usize; 3],
}

/// A linear layer's backward through its ReLU, in place on the output gradient `g` `[m, n]`
/// (zero where the output `relu_out` was not positive, NaN passing as in burn's
/// `relu_backward`), and the bias's gradient, the column sums of the masked `g`, summed row
/// by row in order.
struct MaskBiasGrad<'a> {
    g: &'a mut [f32],
    relu_out: Option<&'a [f32]>,
    n: usize,
}

impl HostLoop for MaskBiasGrad<'_> {
    type Output = Vec<f32>;
    #[inline(always)]
    fn run(self) -> Vec<f32> {
        let MaskBiasGrad { g, relu_out, n } = self;
        let mut db = vec![0f32; n];
        match relu_out {
            Some(out) => {
                for (row, orow) in g.chunks_exact_mut(n).zip(out.chunks_exact(n)) {
                    for ((d, gv), &ov) in db.iter_mut().zip(row.iter_mut()).zip(orow) {
                        let keep = ov.is_nan() || ov > 0.0;
                        *gv = if keep { *gv } else { 0.0 };
                        *d += *gv;
                    }
                }
            }
            None => {
                for row in g.chunks_exact(n) {
                    for (d, &v) in db.iter_mut().zip(row) {
                        *d += v;
                    }
                }
            }
        }
        db
    }
}

/// A linear layer's bias and ReLU (when `relu`) over its product `out` `[m, n]`, in place.
struct BiasRelu<'a> {
    out: &'a mut [f32],
    bias: &'a [f32],
    relu: bool,
}

impl HostLoop for BiasRelu<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        let BiasRelu { out, bias, relu } = self;
        let n = bias.len();
        for row in out.chunks_exact_mut(n) {
            for (o, &b) in row.iter_mut().zip(bias) {
                let v = *o + b;
                // As burn's `relu`: NaN passes through.
                *o = if relu && !(v.is_nan() || v > 0.0) {
                    0.0
                } else {
                    v
                };
            }
        }
    }
}

#[derive(Debug)]
struct LinearOp;

impl Backward<Flex, 3> for LinearOp {
    type State = LinearState;

    fn backward(
        self,
        ops: Ops<Self::State, 3>,
        grads: &mut Gradients,
        _checkpointer: &mut Checkpointer,
    ) {
        let [px, pw, pb] = ops.parents;
        let mut dy = grads.consume::<Flex>(&ops.node);
        let LinearState {
            x,
            w,
            relu_out,
            dims: [m, k, n],
        } = ops.state;
        // The gradient is masked in place when this operation owns its contiguous storage
        // (the usual case between layers), else in a host copy (a broadcast from the loss).
        let direct = dy.dtype() == DType::F32
            && dy.is_unique()
            && dy.layout().start_offset() == 0
            && dy.as_slice::<f32>().is_some_and(|v| v.len() == m * n)
            && dy.storage::<f32>().len() == m * n;
        let mut copy;
        let g: &mut [f32] = if direct {
            dy.storage_mut::<f32>()
        } else {
            let Some(v) = host(&dy) else {
                unreachable!("linear gradient is not f32");
            };
            copy = v;
            &mut copy
        };
        // Through the ReLU (the gradient where the output was positive, or NaN, as burn's
        // `relu_backward`; zero elsewhere) and the bias's gradient (the column sums), in one
        // vectorized pass.
        let db = match &relu_out {
            Some(out) => with_host(out, |o| {
                simd(MaskBiasGrad {
                    g: &mut *g,
                    relu_out: Some(o),
                    n,
                })
            }),
            None => Some(simd(MaskBiasGrad {
                g: &mut *g,
                relu_out: None,
                n,
            })),
        };
        let Some(db) = db else {
            unreachable!("linear output is not f32");
        };
        if let Some(p) = pb {
            grads.register::<Flex>(p.id, flex(db, &[n]));
        }
        if let Some(p) = pw {
            // dW = xᵀ g, `[k, n]`.
            let mut dw = vec![0f32; k * n];
            let done = with_host(&x, |xs| matmul_lhs_t_into(&mut dw, xs, g, [k, m, n]));
            if !matches!(done, Some(Ok(()))) {
                unreachable!("linear input does not match its recorded shape");
            }
            grads.register::<Flex>(p.id, flex(dw, &[k, n]));
        }
        if let Some(p) = px {
            // dx = g Wᵀ, `[m, k]`.
            let mut dx = vec![0f32; m * k];
            let done = with_host(&w, |ws| matmul_rhs_t_into(&mut dx, g, ws, [m, n, k]));
            if !matches!(done, Some(Ok(()))) {
                unreachable!("linear weight does not match its recorded shape");
            }
            grads.register::<Flex>(p.id, flex(dx, &[m, k]));
        }
    }
}

/// `x W + b`, then ReLU when `relu`, on host slices: one product into the output buffer and
/// one pass for the bias and the activation.
fn linear_host(
    xs: &[f32],
    ws: &[f32],
    bs: &[f32],
    [m, k, n]: [usize; 3],
    relu: bool,
) -> Option<Vec<f32>> {
    if bs.len() != n {
        return None;
    }
    let mut out = vec![0f32; m * n];
    matmul_into(&mut out, xs, ws, [m, k, n]).ok()?;
    simd(BiasRelu {
        out: &mut out,
        bias: bs,
        relu,
    });
    Some(out)
}

/// A linear layer `x W + b` (burn's `Linear`, weight `[in, out]`), followed by ReLU when
/// `relu`, on a `[rows, in]` input, as one operation on flex: one matrix product straight into
/// the output and one pass for the bias and the activation, where burn's layer allocates and
/// copies the product's output, then adds the bias and applies the activation as two more
/// passes (and records each for the backward). Under autodiff it is one recorded operation
/// whose backward masks the gradient, sums it for the bias and makes the two products of
/// `dW = xᵀ g` and `dx = g Wᵀ` (the latter only when the input is tracked). On the plain
/// flex device it is the forward alone. `None` where it does not apply (another backend,
/// another dtype, no bias); the caller falls back to burn's layer.
pub fn linear(x: &Tensor<2>, layer: &Linear, relu: bool) -> Option<Tensor<2>> {
    let bias = layer.bias.as_ref()?;
    let [m, k] = x.dims();
    let [kw, n] = layer.weight.dims();
    if kw != k || m * n * k == 0 {
        return None;
    }
    if let Ok(xp) = x.clone().try_into_primitive::<AdFlex>() {
        let wp = layer.weight.val().try_into_primitive::<AdFlex>().ok()?;
        let bp = bias.val().try_into_primitive::<AdFlex>().ok()?;
        let xc = xp.primitive().to_contiguous();
        let wc = wp.primitive().to_contiguous();
        let out = with_host(&xc, |xs| {
            with_host(&wc, |ws| {
                with_host(bp.primitive(), |bs| {
                    linear_host(xs, ws, bs, [m, k, n], relu)
                })
            })
        })????;
        let out = flex(out, &[m, n]);
        let state = LinearState {
            x: xc,
            w: wc,
            relu_out: relu.then(|| out.clone()),
            dims: [m, k, n],
        };
        let nodes = [xp.node(), wp.node(), bp.node()];
        return Some(record(LinearOp, nodes, state, out));
    }
    let xp = x.clone().try_into_primitive::<Flex>().ok()?;
    let wp = layer.weight.val().try_into_primitive::<Flex>().ok()?;
    let bp = bias.val().try_into_primitive::<Flex>().ok()?;
    let out = with_host(&xp, |xs| {
        with_host(&wp, |ws| {
            with_host(&bp, |bs| linear_host(xs, ws, bs, [m, k, n], relu))
        })
    })????;
    Some(Tensor::from_primitive::<Flex>(flex(out, &[m, n])))
}

/// The geometry shared by an unfold and its adjoint fold: the folded side is
/// `[in, batch, length]`, the unfolded side `[in * K, batch * lo]`.
#[derive(Clone, Copy, Debug)]
pub(super) struct FoldGeometry {
    /// `[in, batch, length]` of the folded side.
    pub(super) dims: [usize; 3],
    /// Kernel size, stride, left padding, unfolded row length.
    pub(super) k: usize,
    pub(super) s: usize,
    pub(super) pl: usize,
    pub(super) lo: usize,
}

impl FoldGeometry {
    pub(super) fn unfold(self, x: &[f32]) -> Vec<f32> {
        let FoldGeometry { dims, k, s, pl, lo } = self;
        simd(Unfold {
            x,
            dims,
            k,
            s,
            pl,
            lo,
        })
    }

    pub(super) fn fold(self, cols: &[f32]) -> Vec<f32> {
        let FoldGeometry { dims, k, s, pl, lo } = self;
        simd(Fold {
            cols,
            dims,
            k,
            s,
            pl,
            lo,
        })
    }

    pub(super) fn folded_shape(self) -> [usize; 3] {
        self.dims
    }

    fn unfolded_shape(self) -> [usize; 2] {
        let [c, b, _] = self.dims;
        [c * self.k, b * self.lo]
    }
}

/// The unfold (im2col) of a convolution; its backward folds the gradient back.
#[derive(Debug)]
struct UnfoldOp;

impl Backward<Flex, 1> for UnfoldOp {
    type State = FoldGeometry;

    fn backward(
        self,
        ops: Ops<Self::State, 1>,
        grads: &mut Gradients,
        _checkpointer: &mut Checkpointer,
    ) {
        let [parent] = ops.parents;
        let dcols = grads.consume::<Flex>(&ops.node);
        let Some(parent) = parent else { return };
        let geo = ops.state;
        let Some(dx) = with_host(&dcols, |d| geo.fold(d)) else {
            unreachable!("unfold gradient is not f32");
        };
        grads.register::<Flex>(parent.id, flex(dx, &geo.folded_shape()));
    }
}

/// The fold (overlap-add) of a transposed convolution; its backward unfolds the gradient.
#[derive(Debug)]
struct FoldOp;

impl Backward<Flex, 1> for FoldOp {
    type State = FoldGeometry;

    fn backward(
        self,
        ops: Ops<Self::State, 1>,
        grads: &mut Gradients,
        _checkpointer: &mut Checkpointer,
    ) {
        let [parent] = ops.parents;
        let dy = grads.consume::<Flex>(&ops.node);
        let Some(parent) = parent else { return };
        let geo = ops.state;
        let Some(dcols) = with_host(&dy, |d| geo.unfold(d)) else {
            unreachable!("fold gradient is not f32");
        };
        grads.register::<Flex>(parent.id, flex(dcols, &geo.unfolded_shape()));
    }
}

/// The unfold of a convolution with kernel `k`, stride `s` and left padding `pl` on a
/// channel-major `[in, batch, length]` input, giving `[in * k, batch * lo]` (row `(c, j)`
/// holds `x[c, b, o s + j - pl]`, zero outside), under autodiff on flex as one recorded
/// operation whose backward is the fold ([`crate::kernels`]'s host loops). In tensor ops it
/// is a padding concatenation, `k` slices and a stack, each with its own backward step.
/// `None` where it does not apply; the caller falls back.
pub fn unfold(x: &Tensor<3>, k: usize, s: usize, pl: usize, lo: usize) -> Option<Tensor<2>> {
    let dims = x.dims();
    if k == 0 || s == 0 || dims.iter().product::<usize>() == 0 || lo == 0 {
        return None;
    }
    let geo = FoldGeometry { dims, k, s, pl, lo };
    let xp = x.clone().try_into_primitive::<AdFlex>().ok()?;
    let cols = with_host(xp.primitive(), |v| geo.unfold(v))?;
    let out = flex(cols, &geo.unfolded_shape());
    Some(record(UnfoldOp, [xp.node()], geo, out))
}

/// The adjoint of [`unfold`]: `cols` `[in * k, batch * lo]` summed into `dims` =
/// `[in, batch, length]` at `o s + j - pl` (the overlap-add that turns a transposed
/// convolution's per-tap products into its output), under autodiff on flex as one recorded
/// operation whose backward is the unfold. `None` where it does not apply.
pub fn fold(
    cols: &Tensor<2>,
    dims: [usize; 3],
    k: usize,
    s: usize,
    pl: usize,
) -> Option<Tensor<3>> {
    let [rows, n] = cols.dims();
    let [c, b, _] = dims;
    if k == 0 || s == 0 || b == 0 || rows != c * k || !n.is_multiple_of(b) || n == 0 {
        return None;
    }
    let geo = FoldGeometry {
        dims,
        k,
        s,
        pl,
        lo: n / b,
    };
    let cp = cols.clone().try_into_primitive::<AdFlex>().ok()?;
    let y = with_host(cp.primitive(), |v| geo.fold(v))?;
    let out = flex(y, &geo.folded_shape());
    Some(record(FoldOp, [cp.node()], geo, out))
}

#[cfg(test)]
pub(super) mod tests {
    use burn::module::Param;
    use burn::nn::GroupNormConfig;
    use burn::tensor::{Device, Distribution, Tensor};

    use super::*;

    /// The largest difference of `a` from the reference `b`, relative to `b`'s largest
    /// magnitude where that exceeds 1 (absolute below it). An f32 sum's rounding grows
    /// with its terms, and the reference's summation order follows the thread count, so
    /// a gradient of magnitude 100 differs by more than 1e-4 between two correct orders.
    pub(crate) fn max_err(a: Tensor<1>, b: Tensor<1>) -> f32 {
        let scale: f32 = b.clone().abs().max().into_scalar();
        let d: f32 = (a - b).abs().max().into_scalar();
        d / scale.max(1.0)
    }

    /// Forward and the gradients of x, gamma and beta equal the tensor-op formulation's.
    #[test]
    fn group_norm_matches_tensor_ops() {
        let device = Device::flex().autodiff();
        device.seed(11);
        for &(c, g, b, l) in &[(8, 2, 3, 5), (32, 8, 4, 16), (6, 3, 1, 1), (4, 1, 2, 7)] {
            let mut norm = GroupNormConfig::new(g, c).init(&device);
            let rand = |n| Tensor::<1>::random([n], Distribution::Normal(0.0, 1.0), &device);
            norm.gamma = Some(Param::from_tensor(rand(c) + 1.0));
            norm.beta = Some(Param::from_tensor(rand(c)));
            let x0 = Tensor::<3>::random([c, b, l], Distribution::Normal(0.5, 2.0), &device);
            let w = Tensor::<3>::random([c, b, l], Distribution::Normal(0.0, 1.0), &device);
            let run = |custom: bool| {
                let x = x0.clone().detach().require_grad();
                let y = if custom {
                    group_norm_cm(&norm, &x).expect("applies under autodiff on flex")
                } else {
                    crate::kernels::tensor::group_norm_cm_ops(&norm, x.clone())
                };
                let grads = (y.clone() * w.clone()).sum().backward();
                let gx = x.grad(&grads).expect("x grad");
                let gg = norm.gamma.as_ref().and_then(|p| p.val().grad(&grads));
                let gb = norm.beta.as_ref().and_then(|p| p.val().grad(&grads));
                (
                    y.inner().reshape([c * b * l]),
                    gx.reshape([c * b * l]),
                    gg.expect("gamma grad"),
                    gb.expect("beta grad"),
                )
            };
            let (y1, gx1, gg1, gb1) = run(true);
            let (y2, gx2, gg2, gb2) = run(false);
            let what = format!("c {c} g {g} b {b} l {l}");
            assert!(max_err(y1, y2) < 1e-5, "{what}: forward");
            assert!(max_err(gx1, gx2) < 1e-4, "{what}: dx");
            assert!(max_err(gg1, gg2) < 1e-4, "{what}: dgamma");
            assert!(max_err(gb1, gb2) < 1e-4, "{what}: dbeta");
        }
    }

    /// Forward output and the gradients of input, weight and bias of one layer, flattened,
    /// for the loss `sum(y * w)`.
    fn layer_grads(
        x0: &Tensor<3>,
        w: &Tensor<3>,
        forward: impl Fn(Tensor<3>) -> Tensor<3>,
        weight: &Param<Tensor<3>>,
        bias: Option<&Param<Tensor<1>>>,
    ) -> [Tensor<1>; 4] {
        let flat = |t: Tensor<3>| {
            let n: usize = t.dims().iter().product();
            t.inner().reshape([n])
        };
        let x = x0.clone().detach().require_grad();
        let y = forward(x.clone());
        let grads = (y.clone() * w.clone()).sum().backward();
        let gw = weight.val().grad(&grads).expect("weight grad");
        let gb = bias.and_then(|p| p.val().grad(&grads)).expect("bias grad");
        [flat(y), flat(x.grad(&grads).expect("x grad")), flat(gw), gb]
    }

    /// The forward to 1e-5 and the gradients to 1e-4.
    fn assert_layer_close(what: &str, got: [Tensor<1>; 4], want: [Tensor<1>; 4]) {
        let names = ["forward", "dx", "dweight", "dbias"];
        for ((name, a), b) in names.into_iter().zip(got).zip(want) {
            let tol = if name == "forward" { 1e-5 } else { 1e-4 };
            assert!(max_err(a, b) < tol, "{what}: {name}");
        }
    }

    /// A convolution and a transposed convolution through the recorded unfold and fold equal
    /// burn's own layers: forward, and the gradients of the input, weight and bias.
    #[test]
    fn unfold_and_fold_convolutions_match_burn_layers() {
        use crate::kernels::{conv_transpose1d_cm, conv1d_cm, to_channel_major};
        use burn::nn::PaddingConfig1d;
        use burn::nn::conv::{Conv1dConfig, ConvTranspose1dConfig};
        let device = Device::flex().autodiff();
        device.seed(3);
        let rand =
            |shape: [usize; 3]| Tensor::<3>::random(shape, Distribution::Normal(0.0, 1.0), &device);
        // (in, out, kernel, stride, padding, batch, length)
        let convs = [
            (3, 5, 5, 1, 2, 2, 8),
            (4, 4, 3, 2, 1, 3, 8),
            (2, 3, 5, 1, 2, 1, 1),
            (6, 2, 3, 2, 1, 2, 5),
            (3, 2, 3, 1, 1, 4, 4),
        ];
        for (cin, cout, k, s, p, b, l) in convs {
            let conv = Conv1dConfig::new(cin, cout, k)
                .with_stride(s)
                .with_padding(PaddingConfig1d::Explicit(p, p))
                .init(&device);
            let x0 = rand([b, cin, l]);
            let lo = (l + 2 * p - k) / s + 1;
            let probe = to_channel_major(x0.clone());
            assert!(unfold(&probe, k, s, p, lo).is_some(), "the op applies");
            let w = rand([b, cout, lo]);
            let (weight, bias) = (&conv.weight, conv.bias.as_ref());
            let got = layer_grads(
                &x0,
                &w,
                |x| to_channel_major(conv1d_cm(&conv, to_channel_major(x))),
                weight,
                bias,
            );
            let want = layer_grads(&x0, &w, |x| conv.forward(x), weight, bias);
            let what = format!("conv in {cin} out {cout} k {k} s {s} p {p} b {b} l {l}");
            assert_layer_close(&what, got, want);
        }
        // (in, out, padding, batch, length): stride 2, kernel 2 (padding + 1).
        for (cin, cout, p, b, l) in [(4, 3, 1, 2, 4), (2, 5, 0, 3, 3), (3, 3, 1, 1, 1)] {
            let k = 2 * p + 2;
            let conv = ConvTranspose1dConfig::new([cin, cout], k)
                .with_stride(2)
                .with_padding(p)
                .init(&device);
            let x0 = rand([b, cin, l]);
            let probe = Tensor::<2>::zeros([cout * k, b * l], &device);
            assert!(
                fold(&probe, [cout, b, 2 * l], k, 2, p).is_some(),
                "the op applies"
            );
            let w = rand([b, cout, 2 * l]);
            let (weight, bias) = (&conv.weight, conv.bias.as_ref());
            let got = layer_grads(
                &x0,
                &w,
                |x| to_channel_major(conv_transpose1d_cm(&conv, to_channel_major(x))),
                weight,
                bias,
            );
            let want = layer_grads(&x0, &w, |x| conv.forward(x), weight, bias);
            let what = format!("transposed in {cin} out {cout} p {p} b {b} l {l}");
            assert_layer_close(&what, got, want);
        }
    }

    /// Without autodiff (inference on flex) the op does not apply.
    #[test]
    fn group_norm_declines_without_autodiff() {
        let device = Device::flex();
        let norm = GroupNormConfig::new(2, 4).init(&device);
        let x = Tensor::<3>::zeros([4, 1, 3], &device);
        assert!(group_norm_cm(&norm, &x).is_none());
    }

    /// Mish's forward and gradient equal the tensor-op closed form's, across its clamp.
    #[test]
    fn mish_matches_tensor_ops() {
        let device = Device::flex().autodiff();
        device.seed(5);
        let x0 = Tensor::<2>::random([7, 33], Distribution::Normal(0.0, 6.0), &device);
        let x0 = x0.clone().slice_assign(
            [0..1, 0..3],
            Tensor::from_floats([[25.0, -30.0, 0.0]], &device),
        );
        let w = Tensor::<2>::random([7, 33], Distribution::Normal(0.0, 1.0), &device);
        let run = |custom: bool| {
            let x = x0.clone().detach().require_grad();
            let y = if custom {
                mish(&x).expect("applies under autodiff on flex")
            } else {
                crate::nn::mish_ops(x.clone())
            };
            let grads = (y.clone() * w.clone()).sum().backward();
            let gx = x.grad(&grads).expect("x grad");
            (y.inner().reshape([7 * 33]), gx.reshape([7 * 33]))
        };
        let (y1, g1) = run(true);
        let (y2, g2) = run(false);
        assert!(max_err(y1, y2) < 1e-5, "forward");
        assert!(max_err(g1, g2) < 1e-4, "gradient");
    }
}
