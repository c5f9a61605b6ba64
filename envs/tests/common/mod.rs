//! What the oracle tests share: the tolerance against Gymnasium and the element-wise check.

/// Largest absolute difference from Gymnasium's value allowed.
pub const TOL: f64 = 1e-9;

/// Asserts `got` equals `want` element-wise within [`TOL`] (errors name `what` and the index)
/// and returns the largest difference.
pub fn assert_close(what: &str, got: &[f64], want: &[f64]) -> f64 {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let mut worst = 0.0f64;
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let d = (g - w).abs();
        assert!(
            d <= TOL,
            "{what}[{i}]: offdyn {g} vs gymnasium {w} (diff {d:e})"
        );
        worst = worst.max(d);
    }
    worst
}
