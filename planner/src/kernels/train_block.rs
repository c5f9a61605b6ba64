//! The U-Net's conv block (Conv1d -> GroupNorm -> Mish) under autodiff on flex as **one**
//! recorded operation, with one host forward and one host backward pass.
//!
//! Composed from [`super::autodiff`]'s unfold, GroupNorm and Mish operations and burn's
//! matmul and bias add, the same block records five operations: burn's matmul allocates and
//! copies its output, the bias add is a broadcast pass with a reduction in its backward, and
//! every operation reads its input into a fresh buffer and writes a new output. Here the
//! forward is the unfold, one product into the output buffer, and one vectorized pass per
//! group for the bias, the statistics, the affine transform and Mish; the backward is one
//! vectorized pass through Mish and GroupNorm (its input gradient, the affine parameters'
//! and the bias's), two products for the weight and the unfolded input, and the fold.
//!
//! Statistics are per (group, batch row) over the group's channels and the length, biased
//! variance, summed per position in f32 across the group's channels and then over the length
//! in f64, as the inference kernel ([`super::loops::NormMish`]). The tests hold the forward to
//! 1e-5 and every gradient to 1e-4 of burn's own layers.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops};
use burn::backend::flex::FlexTensor;
use burn::backend::{Autodiff, Flex};
use burn::nn::GroupNorm;
use burn::nn::conv::Conv1d;
use burn::tensor::Tensor;

use super::autodiff::{FoldGeometry, record};
use super::host::{flex, with_host};
use super::hostmm::{matmul_into, matmul_lhs_t_into, matmul_rhs_t_into};
use super::loops::{GroupStats, broadcast, repeat_each, row_sums};
use super::simd::{HostLoop, mish_fast, mish_grad_fast, simd};
use super::tensor::covered_padding;

type AdFlex = Autodiff<Flex>;

/// The sum of `v` in f64, accumulated in 16 f32 lanes (so that it vectorizes) over runs of at
/// most 16 values per lane before each lane's partial sum is added in f64.
#[inline(always)]
fn sum_f64(v: &[f32]) -> f64 {
    let mut total = 0f64;
    for block in v.chunks(256) {
        let mut lanes = [0f32; 16];
        let mut it = block.chunks_exact(16);
        for c in &mut it {
            for (l, &x) in lanes.iter_mut().zip(c) {
                *l += x;
            }
        }
        for (l, &x) in lanes.iter_mut().zip(it.remainder()) {
            *l += x;
        }
        total += lanes.iter().map(|&l| f64::from(l)).sum::<f64>();
    }
    total
}

/// The forward pass over the unbiased convolution output `v` `[c, b, l]`, in place: on return
/// `v` holds the block's output and `xhat` the normalized input `(v + bias - mean) rstd`;
/// `rstd` `[groups, b]` the inverse standard deviations.
struct Forward<'a> {
    v: &'a mut [f32],
    xhat: &'a mut [f32],
    rstd: &'a mut [f32],
    dims: [usize; 3],
    groups: usize,
    epsilon: f64,
    bias: &'a [f32],
    gamma: &'a [f32],
    beta: &'a [f32],
}

impl HostLoop for Forward<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        let Forward {
            v,
            xhat,
            rstd,
            dims: [c, b, l],
            groups: g,
            epsilon,
            bias,
            gamma,
            beta,
        } = self;
        let (cg, row) = (c / g, b * l);
        let mut stats = GroupStats::new([c, b, l], g, epsilon);
        for (gi, (vg, xg)) in v
            .chunks_mut(cg * row)
            .zip(xhat.chunks_mut(cg * row))
            .enumerate()
        {
            stats.compute(vg, Some(&bias[gi * cg..(gi + 1) * cg]));
            for (r, &p) in rstd[gi * b..(gi + 1) * b].iter_mut().zip(&stats.rstd) {
                *r = p as f32;
            }
            let (mu, rs) = (&stats.mu, &stats.rs);
            // Normalize, the affine transform and Mish, one pass per channel.
            for (cl, (ch, xh)) in vg.chunks_mut(row).zip(xg.chunks_mut(row)).enumerate() {
                let (gm, bt) = (gamma[gi * cg + cl], beta[gi * cg + cl]);
                for (((y, x), &m), &r) in ch.iter_mut().zip(xh.iter_mut()).zip(mu).zip(rs) {
                    let n = (*y - m) * r;
                    *x = n;
                    *y = mish_fast(n * gm + bt);
                }
            }
        }
    }
}

/// The gradients of the block's norm and activation.
struct NormGrads {
    /// Of the convolution's output (bias included), `[c, b, l]`.
    dv: Vec<f32>,
    dgamma: Vec<f32>,
    dbeta: Vec<f32>,
    dbias: Vec<f32>,
}

/// The backward pass through Mish and GroupNorm: from the output gradient `dy` to the
/// gradient of the convolution's output `dv = rstd (dxhat - mean(dxhat) - xhat
/// mean(dxhat xhat))` per (group, batch row), `dxhat = dz gamma`, `dz = dy mish'(z)`,
/// `z = xhat gamma + beta`; and those of gamma, beta and the bias.
struct Backward1<'a> {
    dy: &'a [f32],
    xhat: &'a [f32],
    rstd: &'a [f32],
    dims: [usize; 3],
    groups: usize,
    gamma: &'a [f32],
    beta: &'a [f32],
}

impl HostLoop for Backward1<'_> {
    type Output = NormGrads;
    #[inline(always)]
    fn run(self) -> NormGrads {
        let Backward1 {
            dy,
            xhat,
            rstd,
            dims: [c, b, l],
            groups: g,
            gamma,
            beta,
        } = self;
        let (cg, row) = (c / g, b * l);
        let (inv_n, block) = (1.0 / (cg * l) as f64, cg * row);
        let mut dv = vec![0f32; c * b * l];
        let (mut dgamma, mut dbeta, mut dbias) = (vec![0f32; c], vec![0f32; c], vec![0f32; c]);
        let (mut acc1, mut acc2) = (vec![0f32; row], vec![0f32; row]);
        let (mut m1, mut m2, mut rs) = (vec![0f32; row], vec![0f32; row], vec![0f32; row]);
        let (mut per_row, mut scratch) = (vec![0f64; b], vec![0f32; b]);
        let blocks = dv
            .chunks_mut(block)
            .zip(dy.chunks(block))
            .zip(xhat.chunks(block));
        for (gi, ((dvg, dyg), xg)) in blocks.enumerate() {
            // Through Mish (dz kept in `dv` for now), the affine parameters' gradients, and
            // the sums per position of dxhat and dxhat xhat over the group's channels.
            acc1.fill(0.0);
            acc2.fill(0.0);
            let chans = dvg.chunks_mut(row).zip(dyg.chunks(row)).zip(xg.chunks(row));
            for (cl, ((dz, d), xh)) in chans.enumerate() {
                let ci = gi * cg + cl;
                let (gm, bt) = (gamma[ci], beta[ci]);
                for ((z, &d), &x) in dz.iter_mut().zip(d).zip(xh) {
                    *z = d * mish_grad_fast(x * gm + bt);
                }
                for (((a1, a2), &z), &x) in acc1.iter_mut().zip(acc2.iter_mut()).zip(&*dz).zip(xh) {
                    let dxh = z * gm;
                    *a1 += dxh;
                    *a2 += dxh * x;
                }
                // dgamma = sum dz xhat, dbeta = sum dz; the products go through `m1` as
                // scratch, which is overwritten below.
                for ((s, &z), &x) in m1.iter_mut().zip(&*dz).zip(xh) {
                    *s = z * x;
                }
                dgamma[ci] = sum_f64(&m1) as f32;
                dbeta[ci] = sum_f64(dz) as f32;
            }
            row_sums(&acc1, l, inv_n, &mut per_row);
            broadcast(&per_row, l, &mut scratch, &mut m1);
            row_sums(&acc2, l, inv_n, &mut per_row);
            broadcast(&per_row, l, &mut scratch, &mut m2);
            repeat_each(&rstd[gi * b..(gi + 1) * b], l, &mut rs);
            for (cl, (dz, xh)) in dvg.chunks_mut(row).zip(xg.chunks(row)).enumerate() {
                let ci = gi * cg + cl;
                let gm = gamma[ci];
                let terms = dz.iter_mut().zip(xh).zip(m1.iter().zip(&m2)).zip(&rs);
                for (((z, &x), (&a, &q)), &r) in terms {
                    *z = r * (*z * gm - a - x * q);
                }
                dbias[ci] = sum_f64(dz) as f32;
            }
        }
        NormGrads {
            dv,
            dgamma,
            dbeta,
            dbias,
        }
    }
}

/// What the block's backward needs from its forward.
#[derive(Clone, Debug)]
struct BlockState {
    /// The unfolded input `[in * K, batch * length_out]`.
    cols: Vec<f32>,
    /// The weight `[out, in, K]`, contiguous.
    weight: FlexTensor,
    xhat: Vec<f32>,
    /// `[groups, batch]`.
    rstd: Vec<f32>,
    gamma: Vec<f32>,
    beta: Vec<f32>,
    geo: FoldGeometry,
    /// `[out, groups]`.
    out: [usize; 2],
}

#[derive(Debug)]
struct BlockOp;

impl Backward<Flex, 5> for BlockOp {
    type State = BlockState;

    fn backward(
        self,
        ops: Ops<Self::State, 5>,
        grads: &mut Gradients,
        _checkpointer: &mut Checkpointer,
    ) {
        let [px, pw, pbias, pgamma, pbeta] = ops.parents;
        let dy = grads.consume::<Flex>(&ops.node);
        let BlockState {
            cols,
            weight,
            xhat,
            rstd,
            gamma,
            beta,
            geo,
            out: [cout, groups],
        } = ops.state;
        let [cin, b, _] = geo.dims;
        let (ck, n) = (cin * geo.k, b * geo.lo);
        let Some(grads_norm) = with_host(&dy, |dy| {
            simd(Backward1 {
                dy,
                xhat: &xhat,
                rstd: &rstd,
                dims: [cout, b, geo.lo],
                groups,
                gamma: &gamma,
                beta: &beta,
            })
        }) else {
            unreachable!("conv block gradient is not f32");
        };
        let NormGrads {
            dv,
            dgamma,
            dbeta,
            dbias,
        } = grads_norm;
        if let Some(p) = pw {
            // dW = dv colsᵀ, `[out, in * K]`.
            let mut dw = vec![0f32; cout * ck];
            if matmul_rhs_t_into(&mut dw, &dv, &cols, [cout, n, ck]).is_err() {
                unreachable!("conv block columns do not match their recorded shape");
            }
            grads.register::<Flex>(p.id, flex(dw, &[cout, cin, geo.k]));
        }
        if let Some(p) = px {
            // dcols = Wᵀ dv, `[in * K, batch * length_out]`, folded back onto the input.
            let mut dcols = vec![0f32; ck * n];
            let done = with_host(&weight, |ws| {
                matmul_lhs_t_into(&mut dcols, ws, &dv, [ck, cout, n])
            });
            if !matches!(done, Some(Ok(()))) {
                unreachable!("conv block weight does not match its recorded shape");
            }
            grads.register::<Flex>(p.id, flex(geo.fold(&dcols), &geo.folded_shape()));
        }
        for (p, g) in [(pbias, dbias), (pgamma, dgamma), (pbeta, dbeta)] {
            if let Some(p) = p {
                grads.register::<Flex>(p.id, flex(g, &[cout]));
            }
        }
    }
}

/// Conv1d -> GroupNorm -> Mish on a channel-major `[in, batch, length]` input, giving `[out,
/// batch, length_out]`, under autodiff on flex as one recorded operation (module docs).
/// `None` where it does not apply (no autodiff, another backend or dtype, a convolution the
/// unfold does not cover, a bias or an affine parameter missing); the caller then composes the
/// block from its layers.
pub fn conv_norm_mish(conv: &Conv1d, norm: &GroupNorm, x: &Tensor<3>) -> Option<Tensor<3>> {
    let [cin, b, l] = x.dims();
    let [cout, _, k] = conv.weight.dims();
    let (pl, _, lo) = covered_padding(conv, cin, l)?;
    let groups = norm.num_groups;
    let (bias, gamma, beta) = (
        conv.bias.as_ref()?,
        norm.gamma.as_ref()?,
        norm.beta.as_ref()?,
    );
    if groups == 0 || !cout.is_multiple_of(groups) || cin * b * lo * cout == 0 {
        return None;
    }
    let xp = x.clone().try_into_primitive::<AdFlex>().ok()?;
    let wp = conv.weight.val().try_into_primitive::<AdFlex>().ok()?;
    let bp = bias.val().try_into_primitive::<AdFlex>().ok()?;
    let gp = gamma.val().try_into_primitive::<AdFlex>().ok()?;
    let ep = beta.val().try_into_primitive::<AdFlex>().ok()?;
    let read = |t: &FlexTensor| with_host(t, <[f32]>::to_vec).filter(|v| v.len() == cout);
    let (bs, gs, es) = (
        read(bp.primitive())?,
        read(gp.primitive())?,
        read(ep.primitive())?,
    );
    let geo = FoldGeometry {
        dims: [cin, b, l],
        k,
        s: conv.stride,
        pl,
        lo,
    };
    let cols = with_host(xp.primitive(), |v| geo.unfold(v))?;
    let weight = wp.primitive().to_contiguous();
    let mut v = vec![0f32; cout * b * lo];
    with_host(&weight, |ws| {
        matmul_into(&mut v, ws, &cols, [cout, cin * k, b * lo])
    })?
    .ok()?;
    let mut xhat = vec![0f32; v.len()];
    let mut rstd = vec![0f32; groups * b];
    simd(Forward {
        v: &mut v,
        xhat: &mut xhat,
        rstd: &mut rstd,
        dims: [cout, b, lo],
        groups,
        epsilon: norm.epsilon,
        bias: &bs,
        gamma: &gs,
        beta: &es,
    });
    let nodes = [xp.node(), wp.node(), bp.node(), gp.node(), ep.node()];
    let state = BlockState {
        cols,
        weight,
        xhat,
        rstd,
        gamma: gs,
        beta: es,
        geo,
        out: [cout, groups],
    };
    Some(record(BlockOp, nodes, state, flex(v, &[cout, b, lo])))
}

#[cfg(test)]
mod tests {
    use burn::module::Param;
    use burn::nn::conv::Conv1dConfig;
    use burn::nn::{GroupNormConfig, PaddingConfig1d};
    use burn::tensor::{Device, Distribution, Tensor};

    use super::*;
    use crate::kernels::autodiff::tests::max_err;
    use crate::kernels::to_channel_major;

    fn flat<const D: usize>(t: Tensor<D>) -> Tensor<1> {
        let n: usize = t.dims().iter().product();
        t.inner().reshape([n])
    }

    /// The block as one operation equals burn's Conv1d, GroupNorm and the tensor-op Mish:
    /// forward to 1e-5, the gradients of the input, weight, bias, gamma and beta to 1e-4
    /// (relative to the reference's largest magnitude, see `max_err`).
    #[test]
    fn conv_block_matches_burn_layers() {
        let device = Device::flex().autodiff();
        device.seed(17);
        // (in, out, kernel, stride, padding, groups, batch, length): the U-Net's blocks
        // (kernel 5, padding 2, 8 groups) at cpu and paper widths and lengths 1-32, and
        // other geometries the unfold covers.
        let cases = [
            (14, 32, 5, 1, 2, 8, 4, 16),
            (32, 64, 5, 1, 2, 8, 3, 8),
            (64, 64, 5, 1, 2, 8, 2, 4),
            (16, 32, 5, 1, 2, 8, 5, 1),
            (6, 8, 3, 1, 1, 2, 2, 7),
            (4, 6, 3, 2, 1, 3, 3, 8),
            (3, 4, 1, 1, 0, 1, 2, 5),
        ];
        for (cin, cout, k, s, p, g, b, l) in cases {
            let conv = Conv1dConfig::new(cin, cout, k)
                .with_stride(s)
                .with_padding(PaddingConfig1d::Explicit(p, p))
                .init(&device);
            let mut norm = GroupNormConfig::new(g, cout).init(&device);
            let rand = |n| Tensor::<1>::random([n], Distribution::Normal(0.0, 1.0), &device);
            norm.gamma = Some(Param::from_tensor(rand(cout) + 1.0));
            norm.beta = Some(Param::from_tensor(rand(cout)));
            let x0 = Tensor::<3>::random([b, cin, l], Distribution::Normal(0.3, 1.5), &device);
            let lo = (l + 2 * p - k) / s + 1;
            let w = Tensor::<3>::random([b, cout, lo], Distribution::Normal(0.0, 1.0), &device);
            let run = |custom: bool| {
                let x = x0.clone().detach().require_grad();
                let y = if custom {
                    let cm = conv_norm_mish(&conv, &norm, &to_channel_major(x.clone()))
                        .expect("applies under autodiff on flex");
                    to_channel_major(cm)
                } else {
                    crate::nn::mish_ops(norm.forward(conv.forward(x.clone())))
                };
                let grads = (y.clone() * w.clone()).sum().backward();
                let grad1 = |t: Option<&Param<Tensor<1>>>| {
                    t.and_then(|p| p.val().grad(&grads))
                        .expect("parameter grad")
                };
                [
                    flat(y),
                    flat(x.grad(&grads).expect("x grad")),
                    flat(conv.weight.val().grad(&grads).expect("weight grad")),
                    grad1(conv.bias.as_ref()),
                    grad1(norm.gamma.as_ref()),
                    grad1(norm.beta.as_ref()),
                ]
            };
            let (got, want) = (run(true), run(false));
            let names = ["forward", "dx", "dweight", "dbias", "dgamma", "dbeta"];
            for ((name, a), b_) in names.into_iter().zip(got).zip(want) {
                let tol = if name == "forward" { 1e-5 } else { 1e-4 };
                let err = max_err(a, b_);
                assert!(
                    err < tol,
                    "in {cin} out {cout} k {k} s {s} g {g} b {b} l {l}: {name} off by {err}"
                );
            }
        }
    }

    /// Without autodiff (inference on flex) the operation does not apply.
    #[test]
    fn conv_block_declines_without_autodiff() {
        let device = Device::flex();
        let conv = Conv1dConfig::new(2, 4, 3)
            .with_padding(PaddingConfig1d::Explicit(1, 1))
            .init(&device);
        let norm = GroupNormConfig::new(2, 4).init(&device);
        let x = Tensor::<3>::zeros([2, 1, 3], &device);
        assert!(conv_norm_mish(&conv, &norm, &x).is_none());
    }
}
