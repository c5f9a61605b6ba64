//! The host loops of the inference and autodiff kernels: unfold and fold, the transposed
//! convolution's taps, the fused bias + GroupNorm + Mish pass, and the shift masks they share.
//! Each runs through [`simd`](super::simd::simd).

use super::simd::{HostLoop, mish_fast};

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

/// The host pass of [`conv_transpose1d_fused_cm`]: `taps` `[out * K, batch * length]` (the
/// per-tap products) shifted, summed, interleaved and biased into `[out, batch, 2 length]`.
pub(super) struct TransposeTaps<'a> {
    pub(super) taps: &'a [f32],
    pub(super) bias: Option<&'a [f32]>,
    /// `[out, batch, length]` of the input side.
    pub(super) dims: [usize; 3],
    pub(super) k: usize,
    pub(super) p: usize,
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

/// `out[i * l + t] = src[i]`: each value of `src` repeated `l` times (a batch row's value
/// broadcast over its length). The common short lengths get a loop with the length known at
/// compile time, where a `fill` call per batch row cost more than the values it wrote (64
/// channels x 32 rows of 4 in a horizon-16 U-Net's deepest block).
#[inline(always)]
pub(super) fn repeat_each(src: &[f32], l: usize, out: &mut [f32]) {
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

/// GroupNorm's statistics of one group, per batch row and broadcast over its `l` positions
/// (so that every pass runs over the long contiguous `[batch, length]` run of one channel
/// and vectorizes; the rows themselves are only `l` = 1..32 long), with the buffers they
/// reuse from group to group.
pub(super) struct GroupStats {
    /// The mean and `1 / std` of each position's batch row, `[b, l]`.
    pub(super) mu: Vec<f32>,
    pub(super) rs: Vec<f32>,
    /// After [`GroupStats::compute`], each batch row's `1 / std` in f64, `[b]`.
    pub(super) rstd: Vec<f64>,
    acc: Vec<f32>,
    scratch: Vec<f32>,
    l: usize,
    inv_n: f64,
    epsilon: f64,
}

impl GroupStats {
    /// Buffers for `[c, b, l]` in `groups` groups.
    #[inline(always)]
    pub(super) fn new([c, b, l]: [usize; 3], groups: usize, epsilon: f64) -> Self {
        let row = b * l;
        GroupStats {
            mu: vec![0f32; row],
            rs: vec![0f32; row],
            rstd: vec![0f64; b],
            acc: vec![0f32; row],
            scratch: vec![0f32; b],
            l,
            inv_n: 1.0 / ((c / groups) * l) as f64,
            epsilon,
        }
    }

    /// The bias (the group's `cg` entries, when given) added to the group's block `vg` in
    /// place, then the statistics per batch row over the group's channels and the length,
    /// two-pass (mean, then centered squares, biased variance): channels are summed
    /// elementwise into `acc`, then each row's `l` sums in f64.
    #[inline(always)]
    pub(super) fn compute(&mut self, vg: &mut [f32], bias: Option<&[f32]>) {
        let row = self.acc.len();
        self.acc.fill(0.0);
        for (cl, ch) in vg.chunks_mut(row).enumerate() {
            match bias {
                Some(bias) => {
                    let bc = bias[cl];
                    for (a, y) in self.acc.iter_mut().zip(ch.iter_mut()) {
                        *y += bc;
                        *a += *y;
                    }
                }
                None => self.acc.iter_mut().zip(&*ch).for_each(|(a, &y)| *a += y),
            }
        }
        row_sums(&self.acc, self.l, self.inv_n, &mut self.rstd);
        broadcast(&self.rstd, self.l, &mut self.scratch, &mut self.mu);
        self.acc.fill(0.0);
        for ch in vg.chunks(row) {
            for ((a, &y), &m) in self.acc.iter_mut().zip(ch).zip(&self.mu) {
                *a += (y - m) * (y - m);
            }
        }
        row_sums(&self.acc, self.l, self.inv_n, &mut self.rstd);
        let eps = self.epsilon;
        self.rstd
            .iter_mut()
            .for_each(|p| *p = 1.0 / (*p + eps).sqrt());
        broadcast(&self.rstd, self.l, &mut self.scratch, &mut self.rs);
    }
}

/// Each batch row's `l` entries of `acc` (`[b, l]`) summed in f64, times `scale`.
#[inline(always)]
pub(super) fn row_sums(acc: &[f32], l: usize, scale: f64, out: &mut [f64]) {
    for (p, r) in out.iter_mut().zip(acc.chunks(l)) {
        *p = r.iter().map(|&a| f64::from(a)).sum::<f64>() * scale;
    }
}

/// `per_row` (`[b]`, f64) in f32, each repeated `l` times into `out` (`[b, l]`).
#[inline(always)]
pub(super) fn broadcast(per_row: &[f64], l: usize, scratch: &mut [f32], out: &mut [f32]) {
    for (o, &p) in scratch.iter_mut().zip(per_row) {
        *o = p as f32;
    }
    repeat_each(scratch, l, out);
}

/// The host pass of [`conv_block_fused_cm`] over the unbiased convolution output `v`
/// `[c, b, l]`, in place: bias, GroupNorm statistics and affine, Mish, then the adds.
pub(super) struct NormMish<'a> {
    pub(super) v: &'a mut [f32],
    pub(super) dims: [usize; 3],
    pub(super) groups: usize,
    pub(super) epsilon: f64,
    pub(super) bias: Option<&'a [f32]>,
    pub(super) gamma: Option<&'a [f32]>,
    pub(super) beta: Option<&'a [f32]>,
    /// `[c, b]`, broadcast over the length.
    pub(super) add: Option<&'a [f32]>,
    /// `[c, b, l]`.
    pub(super) residual: Option<&'a [f32]>,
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
        let (cg, row) = (c / g, b * l);
        let mut stats = GroupStats::new([c, b, l], g, epsilon);
        let mut add_row = vec![0f32; row];
        // Group `gi` is the contiguous block of channels `gi*cg..(gi+1)*cg`, all batch rows; in
        // it, local channel `cl` of batch row `bi` is `vg[cl*row + bi*l..][..l]`.
        for (gi, vg) in v.chunks_mut(cg * row).enumerate() {
            stats.compute(vg, bias.map(|v| &v[gi * cg..(gi + 1) * cg]));
            let (mu, rs) = (&stats.mu, &stats.rs);
            // One pass per channel: affine `(y - mean) rstd gamma + beta`, Mish, then the
            // residual and the embedding.
            for (cl, ch) in vg.chunks_mut(row).enumerate() {
                let ci = gi * cg + cl;
                let gamma = gamma.map_or(1.0, |v| v[ci]);
                let beta = beta.map_or(0.0, |v| v[ci]);
                let norm_mish = |y: f32, m: f32, r: f32| mish_fast((y - m) * (r * gamma) + beta);
                let stats = ch.iter_mut().zip(mu).zip(rs);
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
