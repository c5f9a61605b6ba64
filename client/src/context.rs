//! Contexts `y = [return, dynamics score, inverse context]` as the client sends them, and the
//! context schedule of the robustness sweep (paper Section V-D, Figure 3).

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::ClientError;

/// Each context entry must lie in this range (the API's bound, `planner.proto`).
pub const CONTEXT_BOUND: f32 = 1.5;

/// A context `[return, dynamics score, inverse context]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Context(pub [f32; 3]);

impl Context {
    /// The paper's target context `[1, 1, 0]`: a high return, transitions that look like the
    /// target domain (dynamics score 1, Eq. 4) and actions that agree with the target inverse
    /// model (inverse context 0, Eq. 5). The server uses it when a request carries none.
    pub const TARGET: Context = Context([1.0, 1.0, 0.0]);

    /// The default source context of the sweep, `[1, -1, 0.5]`: a high return, transitions
    /// that look like the source domain (dynamics score -1) and a moderate inverse context.
    /// The inverse context of source windows depends on the trained inverse model; pass the
    /// value measured on the source data with `--source-context` when known.
    pub const SOURCE_DEFAULT: Context = Context([1.0, -1.0, 0.5]);

    /// Linear interpolation `self + t (other - self)`.
    pub fn lerp(self, other: Context, t: f32) -> Context {
        let mut out = [0.0; 3];
        for (i, o) in out.iter_mut().enumerate() {
            *o = self.0[i] + t * (other.0[i] - self.0[i]);
        }
        Context(out)
    }
}

impl fmt::Display for Context {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{},{},{}", self.0[0], self.0[1], self.0[2])
    }
}

impl FromStr for Context {
    type Err = ClientError;

    /// Parses `r,ds,ic`, e.g. `1,1,0`; every entry finite and within +-1.5.
    fn from_str(s: &str) -> Result<Self, ClientError> {
        let bad = |m: String| ClientError::invalid("context", format!("{s:?}: {m}"));
        let parts: Vec<&str> = s.split(',').map(str::trim).collect();
        if parts.len() != 3 {
            return Err(bad(format!(
                "expected three comma-separated numbers r,ds,ic (e.g. 1,1,0), got {}",
                parts.len()
            )));
        }
        let mut out = [0.0f32; 3];
        for (i, p) in parts.iter().enumerate() {
            let v: f32 = p
                .parse()
                .map_err(|_| bad(format!("entry {i} ({p:?}) is not a number")))?;
            if !v.is_finite() || v.abs() > CONTEXT_BOUND {
                return Err(bad(format!(
                    "entry {i} is {v}; each entry must lie in [-1.5, 1.5]"
                )));
            }
            out[i] = v;
        }
        Ok(Context(out))
    }
}

/// The context schedule of the mass sweep: which context to condition on at a total mass.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SweepSchedule {
    /// Mass of the target domain (kg); the paper's 7.
    pub target_mass: f64,
    /// Mass of the source domain (kg); the paper's 14.
    pub source_mass: f64,
    /// Context used at (and below) the target mass.
    pub target: Context,
    /// Context used at (and above) the source mass.
    pub source: Context,
}

impl Default for SweepSchedule {
    fn default() -> Self {
        SweepSchedule {
            target_mass: 7.0,
            source_mass: 14.0,
            target: Context::TARGET,
            source: Context::SOURCE_DEFAULT,
        }
    }
}

impl SweepSchedule {
    /// Check that the two masses are finite, positive and distinct.
    pub fn validate(&self) -> Result<(), ClientError> {
        let ok = |m: f64| m.is_finite() && m > 0.0;
        if !ok(self.target_mass) || !ok(self.source_mass) || self.target_mass == self.source_mass {
            return Err(ClientError::invalid(
                "sweep masses",
                format!(
                    "target mass {} and source mass {} must be positive, finite and different",
                    self.target_mass, self.source_mass
                ),
            ));
        }
        Ok(())
    }

    /// The context at total mass `mass` (paper Section V-D): between the target and source
    /// masses the contexts are interpolated linearly in the mass; outside that range the
    /// context of the nearer end is held (masses lighter than the target use the target
    /// context, as the paper does for its extrapolation to 3..6 kg).
    pub fn context_at(&self, mass: f64) -> Context {
        let t = ((mass - self.target_mass) / (self.source_mass - self.target_mass)).clamp(0.0, 1.0);
        self.target.lerp(self.source, t as f32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Context, b: [f32; 3]) -> bool {
        a.0.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6)
    }

    #[test]
    fn parses_and_refuses_contexts() {
        assert_eq!("1, 1,0".parse::<Context>().expect("valid"), Context::TARGET);
        for (text, why) in [
            ("1,1", "three"),
            ("1,x,0", "entry 1"),
            ("1,2,0", "[-1.5, 1.5]"),
            ("1,NaN,0", "entry 1"),
        ] {
            let err = text.parse::<Context>().expect_err(text).to_string();
            assert!(err.contains(why), "{text}: `{err}` should mention `{why}`");
        }
    }

    #[test]
    fn sweep_holds_target_below_and_interpolates_between() {
        let s = SweepSchedule {
            target: Context([1.0, 1.0, 0.0]),
            source: Context([1.0, -1.0, 0.7]),
            ..SweepSchedule::default()
        };
        for m in [3.0, 4.0, 5.0, 6.0, 7.0] {
            assert!(close(s.context_at(m), [1.0, 1.0, 0.0]), "mass {m}");
        }
        // 7 kg -> t = 0, 14 kg -> t = 1, 10.5 kg halfway.
        assert!(close(s.context_at(10.5), [1.0, 0.0, 0.35]));
        assert!(close(s.context_at(8.0), [1.0, 1.0 - 2.0 / 7.0, 0.1]));
        assert!(close(s.context_at(13.0), [1.0, 1.0 - 12.0 / 7.0, 0.6]));
        assert!(close(s.context_at(14.0), [1.0, -1.0, 0.7]));
        assert!(close(s.context_at(20.0), [1.0, -1.0, 0.7]));
    }

    #[test]
    fn schedule_refuses_equal_masses() {
        let s = SweepSchedule {
            source_mass: 7.0,
            ..SweepSchedule::default()
        };
        assert!(s.validate().is_err());
        assert!(SweepSchedule::default().validate().is_ok());
    }
}
