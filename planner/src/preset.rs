//! Model size presets.
//!
//! | preset | U-Net dim | dim_mults | horizon | diffusion steps | context MLPs |
//! |---|---|---|---|---|---|
//! | `tiny` | 8 | 1, 2 | 8 | 5 | 2 x 16 |
//! | `cpu` | 16 | 1, 2, 4 | 16 | 10 | 2 x 32 |
//! | `paper` | 32 | 1, 2, 4, 8 | 32 | 20 | 2 x 32 |
//!
//! HalfCheetah (any env name containing `halfcheetah`): horizon 4; `paper` uses dim_mults
//! 1, 4, 8 (Diffuser), `cpu` 1, 4 and `tiny` 1, 2. Diffuser turns attention on for HalfCheetah;
//! we do not implement attention (documented difference).

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::diffusion::DiffusionConfig;
use crate::error::ModelError;
use crate::unet::UnetConfig;

/// A model size preset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum Preset {
    /// For tests and smoke runs: seconds to train, a few milliseconds to plan.
    Tiny,
    /// A small U-Net sized for a 2-core CPU, training to a useful model there.
    Cpu,
    /// Diffuser's defaults (Janner et al. 2022, `config/locomotion.py`) and the paper's step
    /// counts (needs a GPU-class budget).
    Paper,
}

/// Whether `env` names an environment of `family` (lowercase, no separators), ignoring case
/// and the separators '-' and '_': `Walker2d-v4`, `walker2d-foot-length` and `walker_2d` all
/// name the family `walker2d`.
fn names_family(env: &str, family: &str) -> bool {
    env.to_ascii_lowercase()
        .replace(['-', '_'], "")
        .contains(family)
}

impl Preset {
    /// The name used in configs and manifests.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Tiny => "tiny",
            Preset::Cpu => "cpu",
            Preset::Paper => "paper",
        }
    }

    /// Whether `env` names HalfCheetah (any variant), whose presets use horizon 4 and their
    /// own U-Net widths.
    pub fn is_cheetah(env: &str) -> bool {
        names_family(env, "halfcheetah")
    }

    /// Whether `env` names Walker2d (any variant), which the `cpu` preset plans over its own
    /// horizon and U-Net width (`offdyn_models::train::{cpu_horizon, cpu_unet_dim}`).
    pub fn is_walker(env: &str) -> bool {
        names_family(env, "walker2d")
    }

    /// Planning horizon for `env`.
    pub fn horizon(self, env: &str) -> usize {
        if Self::is_cheetah(env) {
            return 4;
        }
        match self {
            Preset::Tiny => 8,
            Preset::Cpu => 16,
            Preset::Paper => 32,
        }
    }

    /// U-Net shape for `env` with `transition_dim = act_dim + obs_dim`.
    pub fn unet(self, env: &str, transition_dim: usize) -> UnetConfig {
        let cheetah = Self::is_cheetah(env);
        let (dim, dim_mults) = match (self, cheetah) {
            (Preset::Tiny, _) => (8, vec![1, 2]),
            (Preset::Cpu, false) => (16, vec![1, 2, 4]),
            (Preset::Cpu, true) => (16, vec![1, 4]),
            (Preset::Paper, false) => (32, vec![1, 2, 4, 8]),
            (Preset::Paper, true) => (32, vec![1, 4, 8]),
        };
        UnetConfig {
            transition_dim,
            dim,
            dim_mults,
            kernel_size: 5,
            groups: UnetConfig::default_groups(dim),
        }
    }

    /// Diffusion settings (Diffuser: x0 prediction, action weight 10).
    pub fn diffusion(self) -> DiffusionConfig {
        DiffusionConfig {
            n_steps: match self {
                Preset::Tiny => 5,
                Preset::Cpu => 10,
                Preset::Paper => 20,
            },
            predict_epsilon: false,
            action_weight: 10.0,
            clip_denoised: None,
            noise_scale: 1.0,
        }
    }

    /// Hidden widths of the classifier and inverse-dynamics MLPs.
    pub fn context_hidden(self) -> Vec<usize> {
        match self {
            Preset::Tiny => vec![16, 16],
            _ => vec![32, 32],
        }
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Preset {
    type Err = ModelError;
    fn from_str(s: &str) -> Result<Self, ModelError> {
        match s.to_ascii_lowercase().as_str() {
            "tiny" => Ok(Preset::Tiny),
            "cpu" => Ok(Preset::Cpu),
            "paper" => Ok(Preset::Paper),
            _ => Err(ModelError::Config(format!(
                "unknown preset `{s}` (expected tiny, cpu or paper)"
            ))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn env_families_ignore_case_and_separators_and_tell_the_three_apart() {
        for env in [
            "Walker2d-v4",
            "walker2d-foot-length",
            "walker_2d",
            "WALKER-2D",
        ] {
            assert!(Preset::is_walker(env), "{env}");
            assert!(!Preset::is_cheetah(env), "{env}");
        }
        for env in ["HalfCheetah-v4", "halfcheetah-total-mass", "half_cheetah"] {
            assert!(Preset::is_cheetah(env), "{env}");
            assert!(!Preset::is_walker(env), "{env}");
        }
        for env in ["Hopper-v4", "hopper-leg-size", "walker", "cheetah"] {
            assert!(!Preset::is_walker(env) && !Preset::is_cheetah(env), "{env}");
        }
        assert_eq!(Preset::Cpu.horizon("half_cheetah"), 4);
        assert_eq!(Preset::Cpu.horizon("hopper-leg-size"), 16);
    }
}
