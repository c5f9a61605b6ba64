//! Matrix products of host slices straight into a caller's buffer, through the `gemm` crate
//! that burn flex itself calls.
//!
//! burn's matmul allocates its output zeroed, copies that into an aligned buffer, and reading
//! the result back as a `Vec` copies it once more. In a batch-32 `paper` plan, memmove and
//! memset were 7.3% of the time, the copy in burn flex's `FlexTensor::empty` alone 2%
//! (`perf record --call-graph dwarf` on `batch_scaling --untrained paper --sizes 32`, at
//! 49106c0). The host kernels ([`crate::kernels::winograd`], [`crate::kernels`]) hold their
//! operands
//! on the host already, so they multiply here, into buffers they own or reuse.
//!
//! This is the crate's one `unsafe` block: `gemm::gemm` takes raw pointers and strides. The
//! safe wrapper checks every length against the dimensions, so the pointers it passes cover
//! exactly the slices it was given.

use crate::error::ModelError;

/// `dst = lhs · rhs` for row-major, contiguous `lhs` `[m, k]`, `rhs` `[k, n]` and `dst`
/// `[m, n]`, on the calling thread (the callers already split the batch across threads).
/// A length that does not match the dimensions is an error and leaves `dst` untouched.
pub(crate) fn matmul_into(
    dst: &mut [f32],
    lhs: &[f32],
    rhs: &[f32],
    dims: [usize; 3],
) -> Result<(), ModelError> {
    product(dst, lhs, false, rhs, false, dims)
}

/// [`matmul_into`] with `rhs` stored transposed: `dst = lhs · rhsᵀ` for `rhs` `[n, k]`.
pub(crate) fn matmul_rhs_t_into(
    dst: &mut [f32],
    lhs: &[f32],
    rhs: &[f32],
    dims: [usize; 3],
) -> Result<(), ModelError> {
    product(dst, lhs, false, rhs, true, dims)
}

/// [`matmul_into`] with `lhs` stored transposed: `dst = lhsᵀ · rhs` for `lhs` `[k, m]`.
pub(crate) fn matmul_lhs_t_into(
    dst: &mut [f32],
    lhs: &[f32],
    rhs: &[f32],
    dims: [usize; 3],
) -> Result<(), ModelError> {
    product(dst, lhs, true, rhs, false, dims)
}

/// `dst = op(lhs) · op(rhs)`, `op` the identity or (with `lhs_t`) the transpose of a row-major
/// `[k, m]` `lhs`, and (with `rhs_t`) the transpose of a row-major `[n, k]` `rhs`.
fn product(
    dst: &mut [f32],
    lhs: &[f32],
    lhs_t: bool,
    rhs: &[f32],
    rhs_t: bool,
    [m, k, n]: [usize; 3],
) -> Result<(), ModelError> {
    let want = [m.checked_mul(n), m.checked_mul(k), k.checked_mul(n)];
    let got = [dst.len(), lhs.len(), rhs.len()];
    if want.iter().zip(got).any(|(w, g)| *w != Some(g)) {
        return Err(ModelError::Config(format!(
            "matmul [{m}, {k}] x [{k}, {n}] -> [{m}, {n}] on slices of {got:?} values"
        )));
    }
    if m == 0 || n == 0 {
        return Ok(());
    }
    if k == 0 {
        dst.fill(0.0);
        return Ok(());
    }
    let (Ok(n_), Ok(k_), Ok(m_)) = (isize::try_from(n), isize::try_from(k), isize::try_from(m))
    else {
        return Err(ModelError::Config(format!(
            "matmul dimensions {m}, {k}, {n} overflow"
        )));
    };
    // Element (i, p) of op(lhs) is at i * k + p, or at p * m + i when stored transposed.
    let (lhs_cs, lhs_rs) = if lhs_t { (m_, 1) } else { (1, k_) };
    // Element (p, j) of op(rhs) is at p * n + j, or at j * k + p when stored transposed.
    let (rhs_cs, rhs_rs) = if rhs_t { (k_, 1) } else { (1, n_) };
    #[allow(unsafe_code)]
    // SAFETY: `dst` holds exactly m * n values, `lhs` m * k and `rhs` k * n (checked above).
    // With the strides given, every element gemm reads or writes lies inside its slice: (i, j)
    // of `dst` at i * n + j, of op(`rhs`) at i * n + j (or j * k + i), of op(`lhs`) at
    // i * k + j (or j * m + i). `dst` is borrowed mutably, so it aliases
    // neither operand. With `read_dst` false gemm only writes `dst` (`dst = 1 · lhs · rhs`).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n_,
            false,
            lhs.as_ptr(),
            lhs_cs,
            lhs_rs,
            rhs.as_ptr(),
            rhs_cs,
            rhs_rs,
            0.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The textbook triple loop.
    fn naive(lhs: &[f32], rhs: &[f32], [m, k, n]: [usize; 3]) -> Vec<f32> {
        let mut out = vec![0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                out[i * n + j] = (0..k).map(|p| lhs[i * k + p] * rhs[p * n + j]).sum();
            }
        }
        out
    }

    /// Deterministic `[m, k]` and `[k, n]` operands with varied values.
    fn operands([m, k, n]: [usize; 3]) -> (Vec<f32>, Vec<f32>) {
        let lhs = (0..m * k).map(|i| ((i * 7 % 13) as f32 - 6.0) / 8.0);
        let rhs = (0..k * n).map(|i| ((i * 5 % 11) as f32 - 5.0) / 4.0);
        (lhs.collect(), rhs.collect())
    }

    fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
        a.iter()
            .zip(b)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max)
    }

    #[test]
    fn matches_the_triple_loop() {
        for dims in [[1, 1, 1], [3, 5, 7], [32, 160, 48], [70, 9, 130], [2, 0, 3]] {
            let [m, _, n] = dims;
            let (lhs, rhs) = operands(dims);
            // Stale values in `dst` must not leak into the product.
            let mut dst = vec![f32::NAN; m * n];
            matmul_into(&mut dst, &lhs, &rhs, dims).expect("matmul");
            let want = naive(&lhs, &rhs, dims);
            let diff = max_abs_diff(&want, &dst);
            assert!(diff < 1e-4, "{dims:?}: max |diff| {diff}");
        }
    }

    #[test]
    fn a_transposed_lhs_matches_the_triple_loop() {
        let [m, k, n] = [40, 24, 19];
        let (lhs, rhs) = operands([m, k, n]);
        // `lhs` stored as `[k, m]`.
        let stored: Vec<f32> = (0..k * m).map(|t| lhs[(t % m) * k + t / m]).collect();
        let mut dst = vec![f32::NAN; m * n];
        matmul_lhs_t_into(&mut dst, &stored, &rhs, [m, k, n]).expect("matmul");
        let want = naive(&lhs, &rhs, [m, k, n]);
        let diff = max_abs_diff(&want, &dst);
        assert!(diff < 1e-4, "max |diff| {diff}");
    }

    #[test]
    fn a_transposed_rhs_matches_the_triple_loop() {
        let [m, k, n] = [37, 21, 26];
        let (lhs, rhs) = operands([m, k, n]);
        // `rhs` stored as `[n, k]`.
        let stored: Vec<f32> = (0..n * k).map(|t| rhs[(t % k) * n + t / k]).collect();
        let mut dst = vec![f32::NAN; m * n];
        matmul_rhs_t_into(&mut dst, &lhs, &stored, [m, k, n]).expect("matmul");
        let want = naive(&lhs, &rhs, [m, k, n]);
        let diff = max_abs_diff(&want, &dst);
        assert!(diff < 1e-4, "max |diff| {diff}");
    }

    #[test]
    fn refuses_slices_that_do_not_match_the_dimensions() {
        let mut dst = vec![7f32; 6];
        let err = matmul_into(&mut dst, &[1.0; 6], &[1.0; 8], [2, 3, 3]).expect_err("rhs of 8");
        assert!(err.to_string().contains("[2, 3] x [3, 3]"), "{err}");
        assert!(matmul_into(&mut dst[..5], &[1.0; 6], &[1.0; 9], [2, 3, 3]).is_err());
        assert!(dst.iter().all(|&v| v == 7.0), "an error wrote to dst");
    }
}
