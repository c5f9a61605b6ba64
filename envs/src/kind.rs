//! The three base environments and their fixed Gymnasium v4 constants.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::EnvError;

/// One of the three MuJoCo locomotion tasks, with Gymnasium v4 semantics.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EnvKind {
    /// Hopper-v4: one leg, 11-dim observation, 3 actuators.
    Hopper,
    /// Walker2d-v4: two legs, 17-dim observation, 6 actuators.
    Walker2d,
    /// HalfCheetah-v4: never terminates, 17-dim observation, 6 actuators.
    HalfCheetah,
}

impl EnvKind {
    /// All kinds, in a fixed order.
    pub const ALL: [EnvKind; 3] = [EnvKind::Hopper, EnvKind::Walker2d, EnvKind::HalfCheetah];

    /// Lower-case name used everywhere in offdyn (and by D4RL): `hopper`, `walker2d`, `halfcheetah`.
    pub fn name(&self) -> &'static str {
        match self {
            EnvKind::Hopper => "hopper",
            EnvKind::Walker2d => "walker2d",
            EnvKind::HalfCheetah => "halfcheetah",
        }
    }

    /// The Gymnasium id whose semantics this env reproduces.
    pub fn gym_id(&self) -> &'static str {
        match self {
            EnvKind::Hopper => "Hopper-v4",
            EnvKind::Walker2d => "Walker2d-v4",
            EnvKind::HalfCheetah => "HalfCheetah-v4",
        }
    }

    /// Observation size: `qpos[1..]` followed by `qvel`.
    pub fn obs_dim(&self) -> usize {
        match self {
            EnvKind::Hopper => 11,
            EnvKind::Walker2d | EnvKind::HalfCheetah => 17,
        }
    }

    /// Action size (number of actuators).
    pub fn act_dim(&self) -> usize {
        match self {
            EnvKind::Hopper => 3,
            EnvKind::Walker2d | EnvKind::HalfCheetah => 6,
        }
    }

    /// MuJoCo steps per env step.
    pub fn frame_skip(&self) -> usize {
        match self {
            EnvKind::Hopper | EnvKind::Walker2d => 4,
            EnvKind::HalfCheetah => 5,
        }
    }

    /// The MJCF model, embedded from `envs/assets/`.
    pub fn xml(&self) -> &'static str {
        match self {
            EnvKind::Hopper => include_str!("../assets/hopper.xml"),
            EnvKind::Walker2d => include_str!("../assets/walker2d.xml"),
            EnvKind::HalfCheetah => include_str!("../assets/half_cheetah.xml"),
        }
    }
}

impl fmt::Display for EnvKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for EnvKind {
    type Err = EnvError;

    /// Accepts the offdyn names (`hopper`, `walker2d`, `halfcheetah`), case-insensitively, and
    /// the Gymnasium ids (`Hopper-v4`, ...) and `half_cheetah`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let lower = s.to_ascii_lowercase();
        let base = lower.strip_suffix("-v4").unwrap_or(&lower);
        match base.replace(['_', '-'], "").as_str() {
            "hopper" => Ok(EnvKind::Hopper),
            "walker2d" => Ok(EnvKind::Walker2d),
            "halfcheetah" => Ok(EnvKind::HalfCheetah),
            _ => Err(EnvError::UnknownKind {
                name: s.to_string(),
            }),
        }
    }
}
