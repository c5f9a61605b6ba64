//! Per-dimension normalizers for states and actions, and the min-max scale of window returns.
//!
//! Two kinds: [`NormalizerKind::Gaussian`] (`(x - mean) / std`, the default, as in Diffuser's
//! locomotion config) and [`NormalizerKind::MinMax`] (Diffuser's `LimitsNormalizer`: per-dim
//! `[min, max]` to `[-1, 1]`). Statistics are fitted in f64 and stored as f32.

use serde::{Deserialize, Serialize};

/// Bad input to fitting or a deserialized normalizer that does not hold together.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid input: {0}")]
pub struct NormalizerError(pub String);

type Result<T, E = NormalizerError> = std::result::Result<T, E>;

/// Which normalization a [`Normalizer`] applies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NormalizerKind {
    /// `(x - mean) / std` per dimension, with `std` floored at [`Normalizer::MIN_SCALE`].
    #[default]
    Gaussian,
    /// `2 (x - min) / (max - min) - 1` per dimension, mapping the fitted range onto `[-1, 1]`;
    /// the range is floored at [`Normalizer::MIN_SCALE`] (a constant dimension maps to 0).
    MinMax,
}

/// A fitted per-dimension affine normalizer: `normalize(x) = (x - shift) / scale`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normalizer {
    /// The kind it was fitted as.
    pub kind: NormalizerKind,
    /// Dimension of one row.
    pub dim: usize,
    /// Per-dimension shift (`mean` for Gaussian, `(min + max) / 2` for MinMax).
    pub shift: Vec<f32>,
    /// Per-dimension divisor (`std` for Gaussian, `(max - min) / 2` for MinMax), each at least
    /// `MIN_SCALE` (or half of it for MinMax).
    pub scale: Vec<f32>,
}

impl Normalizer {
    /// Floor on a fitted standard deviation or range, so near-constant dimensions do not blow up.
    pub const MIN_SCALE: f32 = 1e-4;

    /// Fits a Gaussian normalizer (the default kind) on `data`, rows of width `dim`.
    pub fn fit(data: &[f32], dim: usize) -> Result<Self> {
        Self::fit_kind(NormalizerKind::Gaussian, data, dim)
    }

    /// Fits a normalizer of `kind` on `data`, rows of width `dim`. Errors if `dim == 0`, the
    /// data is empty or not a whole number of rows, or holds a non-finite value.
    pub fn fit_kind(kind: NormalizerKind, data: &[f32], dim: usize) -> Result<Self> {
        if dim == 0 {
            return Err(NormalizerError(
                "normalizer dimension must be positive".into(),
            ));
        }
        if data.is_empty() || !data.len().is_multiple_of(dim) {
            return Err(NormalizerError(format!(
                "normalizer data has {} values, not a positive multiple of dim {dim}",
                data.len()
            )));
        }
        if let Some(k) = data.iter().position(|v| !v.is_finite()) {
            return Err(NormalizerError(format!(
                "normalizer data holds non-finite value {} at row {}, column {}",
                data[k],
                k / dim,
                k % dim
            )));
        }
        let rows = data.len() / dim;
        let (shift, scale) = match kind {
            NormalizerKind::Gaussian => {
                let mut mean = vec![0.0f64; dim];
                for row in data.chunks_exact(dim) {
                    for (m, &x) in mean.iter_mut().zip(row) {
                        *m += f64::from(x);
                    }
                }
                mean.iter_mut().for_each(|m| *m /= rows as f64);
                let mut var = vec![0.0f64; dim];
                for row in data.chunks_exact(dim) {
                    for ((v, &x), m) in var.iter_mut().zip(row).zip(&mean) {
                        let d = f64::from(x) - m;
                        *v += d * d;
                    }
                }
                let std = var
                    .iter()
                    .map(|v| ((v / rows as f64).sqrt() as f32).max(Self::MIN_SCALE))
                    .collect();
                (mean.iter().map(|&m| m as f32).collect(), std)
            }
            NormalizerKind::MinMax => {
                let mut lo = vec![f32::INFINITY; dim];
                let mut hi = vec![f32::NEG_INFINITY; dim];
                for row in data.chunks_exact(dim) {
                    for ((l, h), &x) in lo.iter_mut().zip(hi.iter_mut()).zip(row) {
                        *l = l.min(x);
                        *h = h.max(x);
                    }
                }
                let shift = lo.iter().zip(&hi).map(|(l, h)| (l + h) / 2.0).collect();
                let scale = lo
                    .iter()
                    .zip(&hi)
                    .map(|(l, h)| (h - l).max(Self::MIN_SCALE) / 2.0)
                    .collect();
                (shift, scale)
            }
        };
        Ok(Self {
            kind,
            dim,
            shift,
            scale,
        })
    }

    /// Normalizes `data` (rows of width `dim`) in place.
    ///
    /// # Panics
    /// If `data.len()` is not a multiple of `dim`.
    pub fn normalize(&self, data: &mut [f32]) {
        self.check_len(data.len());
        for row in data.chunks_exact_mut(self.dim) {
            for ((x, s), c) in row.iter_mut().zip(&self.shift).zip(&self.scale) {
                *x = (*x - s) / c;
            }
        }
    }

    /// Inverse of [`Normalizer::normalize`], in place.
    ///
    /// # Panics
    /// If `data.len()` is not a multiple of `dim`.
    pub fn unnormalize(&self, data: &mut [f32]) {
        self.check_len(data.len());
        for row in data.chunks_exact_mut(self.dim) {
            for ((x, s), c) in row.iter_mut().zip(&self.shift).zip(&self.scale) {
                *x = *x * c + s;
            }
        }
    }

    /// Checks a deserialized normalizer: lengths equal `dim`, scales positive and finite.
    pub fn validate(&self) -> Result<()> {
        if self.dim == 0 || self.shift.len() != self.dim || self.scale.len() != self.dim {
            return Err(NormalizerError(format!(
                "normalizer of dim {} has {} shifts and {} scales",
                self.dim,
                self.shift.len(),
                self.scale.len()
            )));
        }
        if let Some((i, c)) = self
            .scale
            .iter()
            .enumerate()
            .find(|(_, c)| !(c.is_finite() && **c > 0.0))
        {
            return Err(NormalizerError(format!(
                "normalizer scale[{i}] = {c} is not positive and finite"
            )));
        }
        if let Some(i) = self.shift.iter().position(|s| !s.is_finite()) {
            return Err(NormalizerError(format!(
                "normalizer shift[{i}] is not finite"
            )));
        }
        Ok(())
    }

    fn check_len(&self, len: usize) {
        assert!(
            len.is_multiple_of(self.dim),
            "normalizer of dim {} given {len} values",
            self.dim
        );
    }
}

/// The min-max scale that maps raw discounted window returns into `[0, 1]`:
/// `scaled = (raw - min) / (max - min)`. Kept with a model so that a target return given at
/// evaluation (e.g. 0.9) can be read back in reward units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReturnScale {
    /// Discount used for the raw returns.
    pub gamma: f32,
    /// Smallest raw discounted window return in the dataset.
    pub min: f32,
    /// Largest raw discounted window return in the dataset.
    pub max: f32,
}

impl ReturnScale {
    /// Maps a raw return into the scaled space. When `max - min` is below `1e-8` (all windows
    /// have the same return) every return scales to 0.5: the condition carries no information.
    pub fn scale(&self, raw: f32) -> f32 {
        let range = self.max - self.min;
        if range < 1e-8 {
            0.5
        } else {
            (raw - self.min) / range
        }
    }
    /// Inverse of [`ReturnScale::scale`] (returns `min` when the range is degenerate).
    pub fn unscale(&self, scaled: f32) -> f32 {
        self.min + scaled * (self.max - self.min)
    }
}
