//! Summary statistics: mean and standard deviation of returns, percentiles of latencies.

use serde::{Deserialize, Serialize};

/// Arithmetic mean; `None` for an empty slice.
pub fn mean(xs: &[f64]) -> Option<f64> {
    if xs.is_empty() {
        return None;
    }
    Some(xs.iter().sum::<f64>() / xs.len() as f64)
}

/// Population standard deviation (divides by `n`, as `numpy.std` and the D4RL literature do);
/// `None` for an empty slice, 0 for one value.
pub fn std_dev(xs: &[f64]) -> Option<f64> {
    let m = mean(xs)?;
    let var = xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / xs.len() as f64;
    Some(var.sqrt())
}

/// Standard error of the mean of a sample whose population standard deviation (divided by
/// `n`, [`std_dev`]) is `std`: the sample standard deviation (divided by `n - 1`) over
/// `sqrt(n)`, i.e. `std / sqrt(n - 1)`; 0 for fewer than two values.
pub fn sem_from_std(std: f64, n: usize) -> f64 {
    if n < 2 {
        0.0
    } else {
        std / ((n - 1) as f64).sqrt()
    }
}

/// Standard error of the mean of `xs` ([`sem_from_std`]); `None` for an empty slice.
pub fn sem(xs: &[f64]) -> Option<f64> {
    Some(sem_from_std(std_dev(xs)?, xs.len()))
}

/// The `q`-th percentile (`q` in `[0, 100]`) of `sorted` (ascending), interpolating linearly
/// between the two nearest ranks (numpy's default `linear` method); `None` if empty.
pub fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let q = q.clamp(0.0, 100.0);
    let pos = q / 100.0 * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    let frac = pos - lo as f64;
    Some(sorted[lo] + (sorted[hi] - sorted[lo]) * frac)
}

/// Count, mean, standard deviation, min and max of a sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Number of values.
    pub n: usize,
    /// Mean (0 when `n` is 0).
    pub mean: f64,
    /// Population standard deviation.
    pub std: f64,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
}

impl Summary {
    /// Summarize `xs`; an empty sample gives `n = 0` and zeros.
    pub fn of(xs: &[f64]) -> Summary {
        Summary {
            n: xs.len(),
            mean: mean(xs).unwrap_or(0.0),
            std: std_dev(xs).unwrap_or(0.0),
            min: xs.iter().copied().reduce(f64::min).unwrap_or(0.0),
            max: xs.iter().copied().reduce(f64::max).unwrap_or(0.0),
        }
    }
}

/// Latency percentiles in milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Latency {
    /// Number of measurements.
    pub n: usize,
    /// Mean.
    pub mean_ms: f64,
    /// Median.
    pub p50_ms: f64,
    /// 90th percentile.
    pub p90_ms: f64,
    /// 99th percentile.
    pub p99_ms: f64,
    /// Largest.
    pub max_ms: f64,
}

impl Latency {
    /// Percentiles of `micros` (latencies in microseconds, any order).
    pub fn of_micros(micros: &[u64]) -> Latency {
        let mut ms: Vec<f64> = micros.iter().map(|&u| u as f64 / 1000.0).collect();
        ms.sort_by(f64::total_cmp);
        Latency {
            n: ms.len(),
            mean_ms: mean(&ms).unwrap_or(0.0),
            p50_ms: percentile(&ms, 50.0).unwrap_or(0.0),
            p90_ms: percentile(&ms, 90.0).unwrap_or(0.0),
            p99_ms: percentile(&ms, 99.0).unwrap_or(0.0),
            max_ms: ms.last().copied().unwrap_or(0.0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn mean_and_population_std() {
        let xs = [2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0];
        assert!(close(mean(&xs).expect("non-empty"), 5.0));
        assert!(close(std_dev(&xs).expect("non-empty"), 2.0));
        assert_eq!(std_dev(&[3.5]), Some(0.0));
        assert_eq!(mean(&[]), None);
        assert_eq!(std_dev(&[]), None);
    }

    #[test]
    fn summary_of_sample_and_of_nothing() {
        let s = Summary::of(&[3.0, -1.0, 4.0]);
        assert_eq!((s.n, s.min, s.max), (3, -1.0, 4.0));
        assert!(close(s.mean, 2.0));
        let empty = Summary::of(&[]);
        assert_eq!((empty.n, empty.mean, empty.std), (0, 0.0, 0.0));
    }

    #[test]
    fn percentiles_interpolate_like_numpy() {
        // numpy.percentile([1, 2, 3, 4], [0, 50, 90, 99, 100]) = 1, 2.5, 3.7, 3.97, 4.
        let xs = [1.0, 2.0, 3.0, 4.0];
        let want = [
            (0.0, 1.0),
            (50.0, 2.5),
            (90.0, 3.7),
            (99.0, 3.97),
            (100.0, 4.0),
        ];
        for (q, v) in want {
            let got = percentile(&xs, q).expect("non-empty");
            assert!((got - v).abs() < 1e-9, "p{q}: {got} != {v}");
        }
        assert_eq!(percentile(&[7.0], 99.0), Some(7.0));
        assert_eq!(percentile(&[], 50.0), None);
    }

    #[test]
    fn latency_sorts_and_converts_to_ms() {
        let l = Latency::of_micros(&[4000, 1000, 3000, 2000]);
        assert_eq!(l.n, 4);
        assert!(close(l.p50_ms, 2.5));
        assert!(close(l.max_ms, 4.0));
        assert!(close(l.mean_ms, 2.5));
    }
}
