//! Winograd's minimal filtering for the U-Net's kernel-5 convolutions at large batches:
//! F(4, 5) computes 4 outputs of a 5-tap filter from 8 inputs with 8 multiplications where the
//! direct form needs 20.
//!
//! As a layer: the input is cut into tiles of 4 positions (each batch row separately, so the
//! length must be a multiple of 4), each tile's 8 inputs (2 on either side, zero past the row's
//! ends: `Same` padding) are transformed, `V = Bᵀ d`, the filters too, `U = G g`, and the
//! products summed over input channels are 8 independent matmuls, `M[ξ] = U[ξ] V[ξ]`
//! (`[out, in] x [in, tiles]`). The outputs are `y = Aᵀ M`. The matmuls do 2 / 5 of the direct
//! convolution's multiply-adds, and the input transform writes 2 values per input value where
//! the unfold writes 5.
//!
//! The transforms are exact rational matrices for the interpolation points 0, ±1, ±2, ±1/2 and
//! infinity (Lavin and Gray, "Fast Algorithms for Convolutional Neural Networks", 2016), as
//! derived by `scripts/perf/winograd_matrices.py`. In f32 that script measures the form within
//! 1.1e-6 of exact over 64 input channels, against 4.8e-7 for the direct form; the tests hold it
//! to the direct form within 1e-5, scaled by the square root of the channels past 64.
//! Transformed kernels are cached per parameter, each entry holding the kernel tensor it was
//! made from: it is used while the parameter still holds that very storage, a check of two
//! pointers (training gives a parameter new storage under the same id).
//!
//! A row of exactly 4 positions is a single tile whose neighbours are all padding; it takes a
//! 7-point form instead ([`Form::Lone`], the transpose of Toom-Cook's 4 x 4 polynomial
//! product), which cut a batch-32 plan's time by 10% (paper) and 9% (cpu) on top of F(4, 5)
//! (`scripts/perf/ab-batch.sh`, minimum over 5 rounds; `docs/perf/943f4b2/ab_lone_*.txt`).
//!
//! Only [`crate::kernels::conv_block_host`] uses it, and only where [`applies`] says yes: a
//! guided plan of one request on the `cpu` preset (2 rows of at most 16 positions) is computed
//! exactly as before, while the `paper` preset's first level (2 x 32) and every larger batch
//! move by float rounding.

use std::cell::RefCell;
use std::collections::HashMap;
use std::sync::{Arc, Mutex, PoisonError};

use burn::backend::Flex;
use burn::backend::flex::FlexTensor;
use burn::module::{Param, ParamId};
use burn::tensor::Tensor;

use super::host::with_host;
use super::hostmm::matmul_into;
use super::loops::shift_mask;
use super::simd::{HostLoop, simd};
use crate::error::ModelError;
use crate::nn::to_vec;

/// Positions per tile (the `m` of F(m, r)).
const TILE: usize = 4;
/// Transformed values per tile, `m + r - 1`.
const POINTS: usize = 8;
/// Transformed values of a lone tile ([`Form::Lone`]).
const LONE_POINTS: usize = 7;

/// The two transform sets. A batch row of length 4 is one tile whose neighbours are all
/// padding: its 4 outputs are a 4 x 4 Toeplitz product with the kernel, which takes 7
/// multiplications instead of F(4, 5)'s 8.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
enum Form {
    /// F(4, 5): tiles of 4 with 2 neighbours on either side, 8 points.
    F45,
    /// Rows of exactly one tile (length 4): 7 points.
    Lone,
}

impl Form {
    fn points(self) -> usize {
        match self {
            Form::F45 => POINTS,
            Form::Lone => LONE_POINTS,
        }
    }
}

/// Whether a stride-1, `Same`-padded kernel-5 convolution over `[cin, batch, length]` should
/// run as F(4, 5): the length a multiple of 4 and at least [`MIN_COLUMNS`] positions in the
/// batch. Below that the direct form's one matmul is as fast or faster: the transforms and the eight smaller matmuls have fixed costs.
pub(crate) fn applies(k: usize, s: usize, pl: usize, l: usize, lo: usize, b: usize) -> bool {
    k == 5 && s == 1 && pl == 2 && lo == l && l.is_multiple_of(TILE) && b * l >= MIN_COLUMNS
}

/// Fewest `batch * length` positions for [`applies`]. Chosen with
/// `models/examples/batch_scaling.rs` on one thread (cpu preset, hopper): at 32 positions and
/// batch 2 the direct form was 7% slower; at 64 batches 1 to 4 were unchanged and batch 8 was
/// 16% faster (`docs/perf/4c2d916-dirty/threshold_exploration.txt`).
pub(crate) const MIN_COLUMNS: usize = 64;

/// Transformed kernels by parameter, each beside the flex tensor it was made from. A parameter
/// keeps its id when training updates it, so an entry is used only while the parameter still
/// holds that very tensor storage (the same shared buffer and layout); anything else
/// transforms again and replaces the entry.
///
/// Why the same storage means the same values: the entry holds a clone of the source tensor,
/// so its buffer stays alive (its address cannot be handed to another tensor) and is shared
/// (flex writes to a tensor's storage only through copy-on-write, `Arc::make_mut`, or where it
/// is uniquely owned, so a write through any other handle copies it first).
static TRANSFORMED: Mutex<Option<HashMap<(ParamId, Form), Cached>>> = Mutex::new(None);

/// One cache entry: the kernel's storage as it was transformed, and `U = G g` (`[points,
/// cout, cin]`, row-major), shared with the plans that use it.
struct Cached {
    source: FlexTensor,
    transformed: Arc<Vec<f32>>,
}

/// Most cached kernels of live models; past this the cache starts over (a U-Net has a few
/// dozen).
const MAX_CACHED: usize = 1024;

/// Whether two flex tensors are views of the same live storage with the same layout.
fn same_storage(a: &FlexTensor, b: &FlexTensor) -> bool {
    Arc::ptr_eq(&a.data_arc(), &b.data_arc()) && a.layout() == b.layout() && a.dtype() == b.dtype()
}

/// `U = G g` of a conv's kernel in `form`, `[points, cout, cin]` row-major, from the cache when
/// the parameter still holds the storage it was made from (a cached kernel is shared, not
/// copied).
fn transformed(weight: &Param<Tensor<3>>, form: Form) -> Result<Arc<Vec<f32>>, ModelError> {
    let w = weight.val();
    let make = |w: &[f32]| {
        Arc::new(match form {
            Form::F45 => simd(WeightTransform { w }),
            Form::Lone => simd(LoneWeightTransform { w }),
        })
    };
    // Flex tensors are read in place; other backends copy the kernel out and skip the cache.
    let Ok(flex) = w.clone().try_into_primitive::<Flex>() else {
        return Ok(make(&to_vec(w)?));
    };
    // A poisoned lock is used as it is: entries are only ever read through `same_storage`,
    // so a panic elsewhere while it was held leaves at worst a missing entry.
    let cache = || TRANSFORMED.lock().unwrap_or_else(PoisonError::into_inner);
    let key = (weight.id, form);
    if let Some(found) = cache().as_ref().and_then(|m| m.get(&key))
        && same_storage(&found.source, &flex)
    {
        return Ok(Arc::clone(&found.transformed));
    }
    let Some(u) = with_host(&flex, make) else {
        return Ok(make(&to_vec(w)?));
    };
    let mut cache = cache();
    let map = cache.get_or_insert_with(HashMap::new);
    // An entry whose kernel storage nobody but the cache holds belongs to a dropped model (or
    // to values training has replaced): it can never match again, so it goes, and the cache
    // holds only live models' kernels. This runs on misses only.
    map.retain(|_, e| !e.source.is_unique());
    if map.len() >= MAX_CACHED {
        map.clear();
    }
    let entry = Cached {
        source: flex,
        transformed: Arc::clone(&u),
    };
    map.insert(key, entry);
    Ok(u)
}

/// Per-thread buffers for `V`, `M` and the input's phases, reused from call to call: both are written whole before
/// they are read, so they are never cleared, and they only grow (to the largest convolution
/// the thread has run: `8 x channels x tiles` values each).
#[derive(Default)]
struct Scratch {
    v: Vec<f32>,
    m: Vec<f32>,
    /// The input's four phases, [`InputTransform`]'s intermediate.
    own: Vec<f32>,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::default();
}

/// `buf`'s first `len` values, growing it when it is shorter.
fn take(buf: &mut Vec<f32>, len: usize) -> &mut [f32] {
    if buf.len() < len {
        buf.resize(len, 0.0);
    }
    &mut buf[..len]
}

/// The unbiased convolution of `x` `[cin, b, l]` (row-major on the host) with the kernel
/// `weight` `[cout, cin, 5]`, `Same`-padded, as F(4, 5): `[cout, b, l]`.
pub(crate) fn conv1d_f45(
    weight: &Param<Tensor<3>>,
    x: &[f32],
    [cin, b, l]: [usize; 3],
) -> Result<Vec<f32>, ModelError> {
    let [cout, wcin, k] = weight.dims();
    if k != 5 || wcin != cin || !l.is_multiple_of(TILE) || x.len() != cin * b * l {
        return Err(ModelError::Config(format!(
            "F(4, 5) convolution of a [{cout}, {wcin}, {k}] kernel on {} values as [{cin}, {b}, {l}]",
            x.len()
        )));
    }
    let tiles = b * l / TILE;
    if cout * tiles * cin == 0 {
        return Ok(vec![0.0; cout * b * l]);
    }
    let form = if l == TILE { Form::Lone } else { Form::F45 };
    let points = form.points();
    let u = transformed(weight, form)?;
    let run = |scratch: &mut Scratch| -> Result<Vec<f32>, ModelError> {
        let v = take(&mut scratch.v, points * cin * tiles);
        match form {
            Form::F45 => {
                let own = take(&mut scratch.own, TILE * cin * tiles);
                simd(InputTransform {
                    x,
                    v: &mut *v,
                    own,
                    cin,
                    l,
                    tiles,
                });
            }
            Form::Lone => simd(LoneInputTransform { x, v: &mut *v }),
        }
        let m = take(&mut scratch.m, points * cout * tiles);
        // The independent products M[ξ] = U[ξ] V[ξ], one per point.
        let planes = u
            .chunks_exact(cout * cin)
            .zip(v.chunks_exact(cin * tiles))
            .zip(m.chunks_exact_mut(cout * tiles));
        for ((uk, vk), mk) in planes {
            matmul_into(mk, uk, vk, [cout, cin, tiles])?;
        }
        Ok(match form {
            Form::F45 => simd(OutputTransform { m, cout, tiles }),
            Form::Lone => simd(LoneOutputTransform { m, n: cout * tiles }),
        })
    };
    // The buffers are borrowed only inside this call, which never re-enters itself; should one
    // be borrowed anyway, fresh buffers do the same work.
    SCRATCH.with(|s| match s.try_borrow_mut() {
        Ok(mut scratch) => run(&mut scratch),
        Err(_) => run(&mut Scratch::default()),
    })
}

/// `v` cut into `P` consecutive planes of `plane` values (empty past its end).
#[inline(always)]
fn planes<const P: usize>(v: &mut [f32], plane: usize) -> [&mut [f32]; P] {
    let mut it = v.chunks_mut(plane.max(1));
    std::array::from_fn(|_| it.next().unwrap_or_default())
}

/// [`planes`] for reading.
#[inline(always)]
fn planes_ref<const P: usize>(v: &[f32], plane: usize) -> [&[f32]; P] {
    let mut it = v.chunks(plane.max(1));
    std::array::from_fn(|_| it.next().unwrap_or_default())
}

/// `U = G g` for every (out, in) pair of a `[cout, cin, 5]` kernel: `[8, cout, cin]`.
struct WeightTransform<'a> {
    w: &'a [f32],
}

impl HostLoop for WeightTransform<'_> {
    type Output = Vec<f32>;
    #[inline(always)]
    fn run(self) -> Vec<f32> {
        let pairs = self.w.len() / 5;
        // The taps as five planes first, so that the transform runs along contiguous planes.
        let mut g = vec![0f32; 5 * pairs];
        {
            let [g0, g1, g2, g3, g4] = planes(&mut g, pairs).map(|p| &mut p[..pairs]);
            let w = &self.w[..5 * pairs];
            for p in 0..pairs {
                let t = &w[5 * p..5 * p + 5];
                (g0[p], g1[p], g2[p], g3[p], g4[p]) = (t[0], t[1], t[2], t[3], t[4]);
            }
        }
        let mut u = vec![0f32; POINTS * pairs];
        {
            let [g0, g1, g2, g3, g4] = planes_ref(&g, pairs).map(|p| &p[..pairs]);
            let [u0, u1, u2, u3, u4, u5, u6, u7] = planes(&mut u, pairs).map(|p| &mut p[..pairs]);
            for p in 0..pairs {
                let (a0, a1, a2, a3, a4) = (g0[p], g1[p], g2[p], g3[p], g4[p]);
                // G's rows: -1 0 0 0 0; -2/9 (1 1 1 1 1); -2/9 (1 -1 1 -1 1);
                // (1/90 1/45 2/45 4/45 8/45) and its odd terms negated; (32 16 8 4 2) / 45 and
                // its odd terms negated; 0 0 0 0 1.
                let (even, odd) = (a0 + a2 + a4, a1 + a3);
                let e3 = a0 * (1.0 / 90.0) + a2 * (2.0 / 45.0) + a4 * (8.0 / 45.0);
                let o3 = a1 * (1.0 / 45.0) + a3 * (4.0 / 45.0);
                let e5 = a0 * (32.0 / 45.0) + a2 * (8.0 / 45.0) + a4 * (2.0 / 45.0);
                let o5 = a1 * (16.0 / 45.0) + a3 * (4.0 / 45.0);
                u0[p] = -a0;
                u1[p] = (even + odd) * (-2.0 / 9.0);
                u2[p] = (even - odd) * (-2.0 / 9.0);
                u3[p] = e3 + o3;
                u4[p] = e3 - o3;
                u5[p] = e5 + o5;
                u6[p] = e5 - o5;
                u7[p] = a4;
            }
        }
        u
    }
}

/// `V = Bᵀ d` for every tile of every input channel of `x` `[cin, b, l]`: `[8, cin, tiles]`.
struct InputTransform<'a> {
    x: &'a [f32],
    /// `[8, cin, tiles]`, written whole.
    v: &'a mut [f32],
    /// `[4, cin, tiles]` of scratch, written whole before it is read.
    own: &'a mut [f32],
    cin: usize,
    l: usize,
    tiles: usize,
}

/// One tile's `Bᵀ d`: Bᵀ's rows, paired where they differ only in the sign of the odd terms.
#[inline(always)]
fn input_tile([a0, a1, a2, a3, a4, a5, a6, a7]: [f32; 8]) -> [f32; 8] {
    let (e1, o1) = (a2 - a4 * 4.25 + a6, a1 - a3 * 4.25 + a5);
    let (e3, o3) = (a2 * 0.25 - a4 * 1.25 + a6, a1 * 0.5 - a3 * 2.5 + a5 * 2.0);
    let (e5, o5) = (a2 * 4.0 - a4 * 5.0 + a6, a1 * 2.0 - a3 * 2.5 + a5 * 0.5);
    [
        a6 - a0 + (a2 - a4) * 5.25,
        e1 + o1,
        e1 - o1,
        e3 + o3,
        e3 - o3,
        e5 + o5,
        e5 - o5,
        a7 - a1 + (a3 - a5) * 5.25,
    ]
}

impl HostLoop for InputTransform<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        let InputTransform {
            x,
            v,
            own,
            cin,
            l,
            tiles,
        } = self;
        // All channels' tiles as one flat run of `cin * tiles`: a channel's tiles are whole
        // batch rows, so every tile of a row, and only those, is a neighbour of another.
        let n = cin * tiles;
        let per_row = l / TILE;
        if n == 0 {
            return;
        }
        // The input's four phases: `own[q][t]` is position `4t + q`.
        {
            let [o0, o1, o2, o3] = planes(own, n).map(|p| &mut p[..n]);
            let x = &x[..TILE * n];
            for t in 0..n {
                let q = &x[TILE * t..TILE * t + TILE];
                (o0[t], o1[t], o2[t], o3[t]) = (q[0], q[1], q[2], q[3]);
            }
        }
        let [p0, p1, p2, p3] = planes_ref(own, n).map(|p| &p[..n]);
        // Tile `t`'s inputs are positions `4t - 2 .. 4t + 6`: phases 2 and 3 of the tile
        // before, its own four, phases 0 and 1 of the tile after, the neighbours masked to
        // zero across a batch row's ends (`Same` padding). They are read shifted in place.
        let keep_left = shift_mask(-1, per_row, n);
        let keep_right = shift_mask(1, per_row, n);
        let masked = |v: f32, k: u32| f32::from_bits(v.to_bits() & k);
        let mut out = planes(v, n).map(|p| &mut p[..n]);
        let gather = |t: usize| {
            let left = |p: &[f32]| t.checked_sub(1).map_or(0.0, |s| masked(p[s], keep_left[t]));
            let right = |p: &[f32]| p.get(t + 1).map_or(0.0, |&v| masked(v, keep_right[t]));
            [
                left(p2),
                left(p3),
                p0[t],
                p1[t],
                p2[t],
                p3[t],
                right(p0),
                right(p1),
            ]
        };
        // The first and the last tile, whose neighbours may lie outside the run.
        for t in [0, n - 1] {
            for (o, v) in out.iter_mut().zip(input_tile(gather(t))) {
                o[t] = v;
            }
        }
        // Every other tile `t = i + 1`, all reads as equal-length slices so the loop vectorizes.
        if n > 2 {
            let m = n - 2;
            let (l2, l3) = (&p2[..m], &p3[..m]);
            let [c0, c1, c2, c3] = [p0, p1, p2, p3].map(|p| &p[1..m + 1]);
            let (r0, r1) = (&p0[2..m + 2], &p1[2..m + 2]);
            let (kl, kr) = (&keep_left[1..m + 1], &keep_right[1..m + 1]);
            let [v0, v1, v2, v3, v4, v5, v6, v7] = out.each_mut().map(|p| &mut p[1..m + 1]);
            for i in 0..m {
                let [w0, w1, w2, w3, w4, w5, w6, w7] = input_tile([
                    masked(l2[i], kl[i]),
                    masked(l3[i], kl[i]),
                    c0[i],
                    c1[i],
                    c2[i],
                    c3[i],
                    masked(r0[i], kr[i]),
                    masked(r1[i], kr[i]),
                ]);
                (v0[i], v1[i], v2[i], v3[i]) = (w0, w1, w2, w3);
                (v4[i], v5[i], v6[i], v7[i]) = (w4, w5, w6, w7);
            }
        }
    }
}

/// `y = Aᵀ M` for every tile of every output channel, `M` `[8, cout, tiles]`: `[cout, b, l]`.
struct OutputTransform<'a> {
    m: &'a [f32],
    cout: usize,
    tiles: usize,
}

impl HostLoop for OutputTransform<'_> {
    type Output = Vec<f32>;
    #[inline(always)]
    fn run(self) -> Vec<f32> {
        let OutputTransform { m, cout, tiles } = self;
        // All channels' tiles as one flat run, as in the input transform.
        let n = cout * tiles;
        let [m0, m1, m2, m3, m4, m5, m6, m7] = planes_ref(m, n).map(|p| &p[..n]);
        let mut y = vec![0f32; TILE * n];
        let y4 = &mut y[..TILE * n];
        for t in 0..n {
            // Aᵀ's rows: the points' powers 0 to 3, the last row also taking infinity's.
            let (s12, d12) = (m1[t] + m2[t], m1[t] - m2[t]);
            let (s34, d34) = (m3[t] + m4[t], m3[t] - m4[t]);
            let (s56, d56) = (m5[t] + m6[t], m5[t] - m6[t]);
            let q = &mut y4[TILE * t..TILE * t + TILE];
            q[0] = m0[t] + s12 + s34 + s56;
            q[1] = d12 + d34 * 2.0 + d56 * 0.5;
            q[2] = s12 + s34 * 4.0 + s56 * 0.25;
            q[3] = d12 + d34 * 8.0 + d56 * 0.125 + m7[t];
        }
        y
    }
}

/// The lone-tile transforms, for rows of length 4 ([`Form::Lone`]). The 4 outputs of a row are
/// the transpose of Toom-Cook's 4 x 4 polynomial product at the 7 points 0, ±1, ±2 and ±1/2:
/// with `E` the points' Vandermonde matrix for degree 3 and `V` the one for degree 6,
/// `reverse(y) = Eᵀ [(E x) ⊙ (V⁻ᵀ [0, g, 0])]`, so `Bᵀ = E`, `G` is `V⁻ᵀ` without its first
/// and last column, and `Aᵀ` is `Eᵀ` with its rows reversed. `scripts/perf/winograd_matrices.py`
/// derives them and measures the f32 form within 1.9e-6 of exact over 64 input channels and
/// 3.9e-6 over 512, where the direct form's errors are 3.8e-7 and 1.5e-6.
///
/// `U = G g` for every (out, in) pair of a `[cout, cin, 5]` kernel: `[7, cout, cin]`.
struct LoneWeightTransform<'a> {
    w: &'a [f32],
}

impl HostLoop for LoneWeightTransform<'_> {
    type Output = Vec<f32>;
    #[inline(always)]
    fn run(self) -> Vec<f32> {
        let pairs = self.w.len() / 5;
        let mut u = vec![0f32; LONE_POINTS * pairs];
        let [u0, u1, u2, u3, u4, u5, u6] = planes(&mut u, pairs).map(|p| &mut p[..pairs]);
        for (p, t) in self.w.chunks_exact(5).take(pairs).enumerate() {
            let (a0, a1, a2, a3, a4) = (t[0], t[1], t[2], t[3], t[4]);
            // G's rows, paired where they differ in the sign of the even terms:
            // 21/4 (0 -1 0 1 0); (-2/9 -2/9 17/18 17/18 -2/9) and its even terms negated;
            // (1 1/2 -5 -5/2 4) / 180 likewise; (256 512 -320 -640 64) / 180 likewise.
            let (e1, o1) = (
                (a2 * 4.25 - (a0 + a4)) * (1.0 / 4.5),
                (a3 * 4.25 - a1) * (1.0 / 4.5),
            );
            let (e3, o3) = (
                (a0 - a2 * 5.0 + a4 * 4.0) * (1.0 / 180.0),
                (a1 * 0.5 - a3 * 2.5) * (1.0 / 180.0),
            );
            let (e5, o5) = (
                (a0 * 256.0 - a2 * 320.0 + a4 * 64.0) * (1.0 / 180.0),
                (a1 * 512.0 - a3 * 640.0) * (1.0 / 180.0),
            );
            u0[p] = (a3 - a1) * 5.25;
            u1[p] = e1 + o1;
            u2[p] = o1 - e1;
            u3[p] = e3 + o3;
            u4[p] = o3 - e3;
            u5[p] = e5 + o5;
            u6[p] = o5 - e5;
        }
        u
    }
}

/// `V = Bᵀ x` for rows of 4 positions, `x` `[cin, b, 4]`: `[7, cin, b]` (a row is a tile).
struct LoneInputTransform<'a> {
    x: &'a [f32],
    /// `[7, cin, b]`, written whole.
    v: &'a mut [f32],
}

impl HostLoop for LoneInputTransform<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        let n = self.x.len() / TILE;
        let [v0, v1, v2, v3, v4, v5, v6] = planes(self.v, n).map(|p| &mut p[..n]);
        for (t, q) in self.x.chunks_exact(TILE).take(n).enumerate() {
            let (x0, x1, x2, x3) = (q[0], q[1], q[2], q[3]);
            // The points' powers: even terms x0 + p² x2, odd terms p x1 + p³ x3.
            let (e1, o1) = (x0 + x2, x1 + x3);
            let (e3, o3) = (x0 + x2 * 4.0, x1 * 2.0 + x3 * 8.0);
            let (e5, o5) = (x0 + x2 * 0.25, x1 * 0.5 + x3 * 0.125);
            v0[t] = x0;
            (v1[t], v2[t]) = (e1 + o1, e1 - o1);
            (v3[t], v4[t]) = (e3 + o3, e3 - o3);
            (v5[t], v6[t]) = (e5 + o5, e5 - o5);
        }
    }
}

/// `y = Aᵀ M` for the lone tiles, `M` `[7, n]` (`n` = out channels x rows): `[n, 4]`.
struct LoneOutputTransform<'a> {
    m: &'a [f32],
    n: usize,
}

impl HostLoop for LoneOutputTransform<'_> {
    type Output = Vec<f32>;
    #[inline(always)]
    fn run(self) -> Vec<f32> {
        let n = self.n;
        let [m0, m1, m2, m3, m4, m5, m6] = planes_ref(self.m, n).map(|p| &p[..n]);
        let mut y = vec![0f32; TILE * n];
        for (t, q) in y.chunks_exact_mut(TILE).enumerate() {
            let (s12, d12) = (m1[t] + m2[t], m1[t] - m2[t]);
            let (s34, d34) = (m3[t] + m4[t], m3[t] - m4[t]);
            let (s56, d56) = (m5[t] + m6[t], m5[t] - m6[t]);
            // Eᵀ's rows from the last: the points' cubes, squares, first powers, ones.
            q[0] = d12 + d34 * 8.0 + d56 * 0.125;
            q[1] = s12 + s34 * 4.0 + s56 * 0.25;
            q[2] = d12 + d34 * 2.0 + d56 * 0.5;
            q[3] = m0[t] + s12 + s34 + s56;
        }
        y
    }
}

#[cfg(test)]
mod tests {
    use burn::tensor::{Device, Distribution, Tensor};

    use super::*;
    use crate::kernels::loops::Unfold;

    /// The direct form: unfold, then one matmul.
    fn direct(w: Tensor<3>, x: &[f32], [cin, b, l]: [usize; 3], device: &Device) -> Vec<f32> {
        let [cout, _, k] = w.dims();
        let cols = simd(Unfold {
            x,
            dims: [cin, b, l],
            k,
            s: 1,
            pl: 2,
            lo: l,
        });
        let cols = crate::nn::tensor2(cols, [cin * k, b * l], device);
        to_vec(w.reshape([cout, cin * k]).matmul(cols)).expect("direct")
    }

    fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
        a.iter()
            .zip(b)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max)
    }

    /// A `[cin, b, l]` input of standard normal values, on the host.
    fn random_input([cin, b, l]: [usize; 3], device: &Device) -> Vec<f32> {
        let normal = Distribution::Normal(0.0, 1.0);
        to_vec(Tensor::<3>::random([cin, b, l], normal, device)).expect("x")
    }

    /// A `[cout, cin, 5]` kernel of values uniform in ±0.3.
    fn random_kernel(cout: usize, cin: usize, device: &Device) -> Tensor<3> {
        Tensor::<3>::random([cout, cin, 5], Distribution::Uniform(-0.3, 0.3), device)
    }

    #[test]
    fn f45_matches_the_direct_convolution() {
        let device = Device::default();
        for (cin, cout, b, l) in [
            (3, 5, 1, 4),
            (16, 32, 3, 8),
            (64, 64, 2, 16),
            (14, 16, 5, 32),
            (5, 7, 3, 12),
            // Rows of one tile (the lone form), up to the paper preset's widest.
            (256, 256, 32, 4),
            (512, 128, 8, 4),
        ] {
            let x = random_input([cin, b, l], &device);
            let bound = 1.0 / ((cin * 5) as f64).sqrt();
            let w = Tensor::<3>::random(
                [cout, cin, 5],
                Distribution::Uniform(-bound, bound),
                &device,
            );
            let want = direct(w.clone(), &x, [cin, b, l], &device);
            let w = Param::from_tensor(w);
            let got = conv1d_f45(&w, &x, [cin, b, l]).expect("f45");
            // Again from the cache: the same values.
            assert_eq!(conv1d_f45(&w, &x, [cin, b, l]).expect("cached"), got);
            let diff = max_abs_diff(&want, &got);
            assert_eq!(want.len(), got.len());
            // Both forms round a sum over `cin * 5` products, so their difference grows like the
            // square root of the channels: 1e-5 up to 64 input channels, scaled past that (the
            // lone form at 512 channels once measured 1.16e-5 against the direct form here).
            let bound = 1e-5 * ((cin as f32) / 64.0).sqrt().max(1.0);
            assert!(diff < bound, "[{cin}->{cout}, {b}, {l}]: max |diff| {diff}");
        }
    }

    #[test]
    fn a_parameter_with_new_values_is_transformed_again() {
        // Training keeps a parameter's id while its values change: the cache must notice.
        let device = Device::default();
        let (cin, cout, b, l) = (8, 8, 4, 16);
        let x = random_input([cin, b, l], &device);
        let first = random_kernel(cout, cin, &device);
        let w = Param::from_tensor(first);
        conv1d_f45(&w, &x, [cin, b, l]).expect("first");
        let second = random_kernel(cout, cin, &device);
        let w2 = Param::initialized(w.id, second.clone());
        let got = conv1d_f45(&w2, &x, [cin, b, l]).expect("second");
        let want = direct(second, &x, [cin, b, l], &device);
        let diff = max_abs_diff(&want, &got);
        assert!(diff < 1e-5, "stale transformed kernel: max |diff| {diff}");
    }

    #[test]
    fn a_parameter_updated_by_an_in_place_op_is_transformed_again() {
        // `Param::map` hands the parameter's own tensor to the op, which flex may run in place
        // when the storage is unique: the cache's clone must make it copy instead, so that the
        // stale entry no longer matches.
        let device = Device::default();
        let (cin, cout, b, l) = (6, 4, 4, 16);
        let x = random_input([cin, b, l], &device);
        let first = random_kernel(cout, cin, &device);
        let w = Param::from_tensor(first);
        let before = conv1d_f45(&w, &x, [cin, b, l]).expect("first");
        let id = w.id;
        let w = w.map(|t| t.mul_scalar(2.0).add_scalar(0.1));
        assert_eq!(w.id, id);
        let got = conv1d_f45(&w, &x, [cin, b, l]).expect("after the update");
        let want = direct(w.val(), &x, [cin, b, l], &device);
        let diff = max_abs_diff(&want, &got);
        assert!(diff < 1e-5, "stale transformed kernel: max |diff| {diff}");
        assert!(
            max_abs_diff(&before, &got) > 0.1,
            "the update changed nothing"
        );
    }

    /// Whether the cache holds an entry for `id` in either form.
    fn cached(id: ParamId) -> bool {
        let cache = TRANSFORMED.lock().unwrap_or_else(PoisonError::into_inner);
        cache
            .as_ref()
            .is_some_and(|m| m.contains_key(&(id, Form::F45)) || m.contains_key(&(id, Form::Lone)))
    }

    #[test]
    fn a_dropped_models_kernels_leave_the_cache() {
        let device = Device::default();
        let (cin, cout, b, l) = (4, 4, 8, 8);
        let x = vec![0.5f32; cin * b * l];
        let kernel = || random_kernel(cout, cin, &device);
        let first = Param::from_tensor(kernel());
        conv1d_f45(&first, &x, [cin, b, l]).expect("first");
        let id = first.id;
        assert!(cached(id));
        drop(first);
        // The next miss sweeps the entry whose storage only the cache still held.
        let second = Param::from_tensor(kernel());
        conv1d_f45(&second, &x, [cin, b, l]).expect("second");
        assert!(!cached(id), "a dropped parameter's kernel stayed cached");
        assert!(cached(second.id));
    }

    #[test]
    fn f45_refuses_lengths_it_cannot_tile() {
        let device = Device::default();
        let w = Param::from_tensor(Tensor::<3>::zeros([2, 3, 5], &device));
        let err = conv1d_f45(&w, &[0.0; 3 * 6], [3, 1, 6]).expect_err("length 6");
        assert!(err.to_string().contains("[3, 1, 6]"), "{err}");
        assert!(conv1d_f45(&w, &[0.0; 5], [3, 1, 4]).is_err());
        assert!(!applies(5, 1, 2, 6, 6, 100));
        assert!(!applies(3, 1, 1, 16, 16, 100));
        assert!(applies(5, 1, 2, 16, 16, 4));
        assert!(!applies(5, 1, 2, 16, 16, 2));
    }
}
