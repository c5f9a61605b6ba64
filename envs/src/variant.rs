//! Variants: a base environment plus parameter edits, and the registry of named variants.
//!
//! The named variants (the three source envs and the nine settings of the paper's Table 1) live
//! in `envs/variants.json`, embedded here with `include_str!`: every number and every reading
//! of an ambiguous table entry is written down there once, with its rationale, and
//! `docs/variants.md` points to it. New shifts need no new code: a [`Variant`] is data.

use std::sync::OnceLock;

use serde::{Deserialize, Serialize};

use crate::{EnvError, EnvKind};

/// Prefix of the continuous HalfCheetah total-mass family: `halfcheetah-mass-<kg>`.
pub const HALFCHEETAH_MASS_PREFIX: &str = "halfcheetah-mass-";

/// One change to a MuJoCo model parameter, addressed by MuJoCo object name.
///
/// Size edits recompile the model through `MjSpec` (geom masses then follow from the new
/// volume); all other edits are made on the compiled model, after which MuJoCo's derived
/// constants are recomputed with `mj_setConst`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "edit", rename_all = "snake_case", deny_unknown_fields)]
pub enum ParamEdit {
    /// Scale every body's mass and inertia by one factor so that the masses sum to `mass` (kg).
    TotalMass {
        /// New total mass in kg (> 0).
        mass: f64,
    },
    /// Set one body's mass (kg), scaling its inertia by the same factor (same shape, new density).
    BodyMass {
        /// MuJoCo body name.
        body: String,
        /// New mass in kg (> 0).
        mass: f64,
    },
    /// Set a geom's sliding friction coefficient (`geom_friction[0]`).
    GeomFriction {
        /// MuJoCo geom name.
        geom: String,
        /// New sliding friction (>= 0).
        sliding: f64,
    },
    /// Set one entry of a geom's size (capsule: 0 = radius, 1 = half-length); recompiles.
    GeomSize {
        /// MuJoCo geom name.
        geom: String,
        /// Which size entry, 0..3.
        index: usize,
        /// New value (> 0).
        value: f64,
    },
    /// Set an actuator's gear (`actuator_gear[0]`, the joint torque per unit control).
    ActuatorGear {
        /// MuJoCo actuator name.
        actuator: String,
        /// New gear.
        gear: f64,
    },
    /// Set an actuator's control range; MuJoCo clamps controls to it.
    ActuatorCtrlRange {
        /// MuJoCo actuator name.
        actuator: String,
        /// Lower bound.
        low: f64,
        /// Upper bound (> low).
        high: f64,
    },
    /// Set a joint's stiffness (spring towards the joint's reference pose).
    JointStiffness {
        /// MuJoCo joint name.
        joint: String,
        /// New stiffness (>= 0).
        stiffness: f64,
    },
    /// Make an actuator do nothing (all gear entries zero); the action space keeps its size.
    DisableActuator {
        /// MuJoCo actuator name.
        actuator: String,
    },
}

/// A base environment plus the parameter edits that make its dynamics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Variant {
    /// Registry name, e.g. `hopper-foot-friction`.
    pub name: String,
    /// Base environment.
    pub kind: EnvKind,
    /// Edits applied, in order, to the base model.
    pub edits: Vec<ParamEdit>,
}

impl Variant {
    /// The unmodified source dynamics of `kind`.
    pub fn source(kind: EnvKind) -> Variant {
        Variant {
            name: kind.name().to_string(),
            kind,
            edits: Vec::new(),
        }
    }

    /// Whether this variant has no edits (source dynamics).
    pub fn is_source(&self) -> bool {
        self.edits.is_empty()
    }
}

/// One entry of `envs/variants.json`: a named variant with the Table 1 row it implements and
/// why its edits read the table the way they do.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VariantInfo {
    /// Registry name.
    pub name: String,
    /// Base environment.
    pub base: EnvKind,
    /// Table 1 "Property" column (`source` for the unmodified envs).
    pub property: String,
    /// Table 1 "Source" column, as printed.
    pub source: String,
    /// Table 1 "Target" column, as printed.
    pub target: String,
    /// The edits.
    pub edits: Vec<ParamEdit>,
    /// How the table entry was read.
    pub rationale: String,
}

impl VariantInfo {
    /// The [`Variant`] this entry describes.
    pub fn variant(&self) -> Variant {
        Variant {
            name: self.name.clone(),
            kind: self.base,
            edits: self.edits.clone(),
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RegistryFile {
    #[allow(dead_code)]
    about: String,
    variants: Vec<VariantInfo>,
}

static REGISTRY_JSON: &str = include_str!("../variants.json");

/// All entries of `envs/variants.json`, parsed once.
///
/// # Errors
/// [`EnvError::Registry`] if the embedded file is malformed (a build defect, caught by tests).
pub fn registry() -> Result<&'static [VariantInfo], EnvError> {
    static PARSED: OnceLock<Result<Vec<VariantInfo>, String>> = OnceLock::new();
    PARSED
        .get_or_init(|| {
            let file: RegistryFile =
                serde_json::from_str(REGISTRY_JSON).map_err(|e| e.to_string())?;
            let mut seen = std::collections::HashSet::new();
            for v in &file.variants {
                if !seen.insert(v.name.as_str()) {
                    return Err(format!("duplicate variant name {:?}", v.name));
                }
            }
            Ok(file.variants)
        })
        .as_ref()
        .map(Vec::as_slice)
        .map_err(|e| EnvError::Registry(e.clone()))
}

/// Names of every registered variant: the three source envs, then the nine Table 1 settings.
/// The continuous family `halfcheetah-mass-<kg>` is accepted by [`variant`] in addition.
pub fn variant_names() -> Vec<&'static str> {
    registry()
        .map(|r| r.iter().map(|v| v.name.as_str()).collect())
        .unwrap_or_default()
}

/// The nine Table 1 target variants (every registered variant with edits).
pub fn table1_names() -> Vec<&'static str> {
    registry()
        .map(|r| {
            r.iter()
                .filter(|v| !v.edits.is_empty())
                .map(|v| v.name.as_str())
                .collect()
        })
        .unwrap_or_default()
}

/// Look up a variant by name: a registered name, a Gymnasium id such as `Hopper-v4` (source
/// dynamics), or `halfcheetah-mass-<kg>`.
///
/// # Errors
/// [`EnvError::UnknownVariant`] listing every valid name; [`EnvError::InvalidEdit`] for a bad
/// mass in `halfcheetah-mass-<kg>`.
pub fn variant(name: &str) -> Result<Variant, EnvError> {
    let reg = registry()?;
    if let Some(info) = reg.iter().find(|v| v.name == name) {
        return Ok(info.variant());
    }
    if let Some(mass) = name.strip_prefix(HALFCHEETAH_MASS_PREFIX) {
        let m: f64 = mass.parse().map_err(|_| EnvError::InvalidEdit {
            variant: name.to_string(),
            field: "total mass".into(),
            reason: format!("{mass:?} is not a number (expected e.g. halfcheetah-mass-7.5)"),
        })?;
        return halfcheetah_mass(m);
    }
    if let Ok(kind) = name.parse::<EnvKind>() {
        return Ok(Variant::source(kind));
    }
    Err(EnvError::UnknownVariant {
        name: name.to_string(),
        valid: reg.iter().map(|v| v.name.clone()).collect(),
    })
}

/// HalfCheetah with every body mass and inertia scaled so that the total mass is `total_mass`
/// kg (the source model has 14). Named `halfcheetah-mass-<kg>`.
///
/// # Errors
/// [`EnvError::InvalidEdit`] unless `total_mass` is finite and positive.
pub fn halfcheetah_mass(total_mass: f64) -> Result<Variant, EnvError> {
    let name = format!("{HALFCHEETAH_MASS_PREFIX}{total_mass}");
    if !(total_mass.is_finite() && total_mass > 0.0) {
        return Err(EnvError::InvalidEdit {
            variant: name,
            field: "total mass".into(),
            reason: format!("{total_mass} kg: must be finite and positive"),
        });
    }
    Ok(Variant {
        name,
        kind: EnvKind::HalfCheetah,
        edits: vec![ParamEdit::TotalMass { mass: total_mass }],
    })
}
