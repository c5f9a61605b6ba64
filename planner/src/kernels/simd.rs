//! Run-time SIMD dispatch of the host loops, and the branch-free math they vectorize.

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

/// Mish's derivative at `x`: `t + x (1 - t^2) e / (1 + e)` with `e = exp(x)` and
/// `t = tanh(softplus(x)) = n / (n + 2)`, `n = e (e + 2)`; the exponent clamped at 20 as in
/// [`mish_fast`] (beyond it `t` is 1 and the derivative 1 to f32 precision).
#[inline(always)]
pub(crate) fn mish_grad_fast(x: f32) -> f32 {
    let e = exp_fast(x.min(20.0));
    let n = e * (e + 2.0);
    let t = n / (n + 2.0);
    t + x * (1.0 - t * t) * (e / (1.0 + e))
}
