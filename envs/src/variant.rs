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

/// A parametric family of variants over every base env, named `<env>-<family>-<scale>`
/// (e.g. `hopper-gravity-0.5`, `walker2d-friction-2`, `halfcheetah-mass-scale-1.5`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Family {
    /// `<env>-gravity-<scale>`: gravity times `scale` (>= 0), [`ParamEdit::Gravity`].
    Gravity,
    /// `<env>-friction-<scale>`: sliding friction of every geom times `scale` (>= 0),
    /// [`ParamEdit::FrictionScale`].
    Friction,
    /// `<env>-mass-scale-<scale>`: mass and inertia of every body times `scale` (> 0),
    /// [`ParamEdit::MassScale`].
    MassScale,
}

impl Family {
    /// Every family, in the order names are matched (`mass-scale` before HalfCheetah's
    /// `mass-<kg>`).
    pub const ALL: [Family; 3] = [Family::MassScale, Family::Gravity, Family::Friction];

    /// The part of the name between `<env>-` and the scale, with its trailing dash.
    pub fn infix(self) -> &'static str {
        match self {
            Family::Gravity => "gravity-",
            Family::Friction => "friction-",
            Family::MassScale => "mass-scale-",
        }
    }

    /// The edit at `scale`.
    pub fn edit(self, scale: f64) -> ParamEdit {
        match self {
            Family::Gravity => ParamEdit::Gravity {
                scale: Some(scale),
                vector: None,
            },
            Family::Friction => ParamEdit::FrictionScale { scale, geoms: None },
            Family::MassScale => ParamEdit::MassScale {
                scale,
                bodies: None,
            },
        }
    }

    fn allows(self, scale: f64) -> bool {
        scale.is_finite()
            && match self {
                Family::MassScale => scale > 0.0,
                Family::Gravity | Family::Friction => scale >= 0.0,
            }
    }
}

/// The variant `<env>-<family>-<scale>`: `kind` with the family's edit at `scale`.
///
/// # Errors
/// [`EnvError::InvalidEdit`] for a scale the family does not allow (not finite; negative;
/// zero for `mass-scale`).
pub fn family_variant(kind: EnvKind, family: Family, scale: f64) -> Result<Variant, EnvError> {
    let name = format!("{}-{}{scale}", kind.name(), family.infix());
    if !family.allows(scale) {
        let bound = if family == Family::MassScale {
            "> 0"
        } else {
            ">= 0"
        };
        return Err(EnvError::InvalidEdit {
            variant: name,
            field: format!("{}scale", family.infix()),
            reason: format!("{scale}: must be finite and {bound}"),
        });
    }
    Ok(Variant {
        name,
        kind,
        edits: vec![family.edit(scale)],
    })
}

/// A family name's variant, if `name` has the shape `<env>-<family>-<rest>`.
fn family_lookup(name: &str) -> Option<Result<Variant, EnvError>> {
    for kind in EnvKind::ALL {
        let Some(rest) = name
            .strip_prefix(kind.name())
            .and_then(|r| r.strip_prefix('-'))
        else {
            continue;
        };
        for family in Family::ALL {
            if let Some(num) = rest.strip_prefix(family.infix()) {
                return Some(match num.parse::<f64>() {
                    Ok(scale) => family_variant(kind, family, scale),
                    Err(_) => Err(EnvError::InvalidEdit {
                        variant: name.to_string(),
                        field: format!("{}scale", family.infix()),
                        reason: format!(
                            "{num:?} is not a number (expected e.g. {}-{}0.5)",
                            kind.name(),
                            family.infix()
                        ),
                    }),
                });
            }
        }
    }
    None
}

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
    /// Change gravity (`opt.gravity`): either `scale` times the model's vector (-9.81 m/s^2
    /// along z) or a full `vector`; exactly one of the two.
    Gravity {
        /// Factor on the model's gravity vector (finite, >= 0).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        scale: Option<f64>,
        /// New gravity vector in m/s^2 (finite components).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        vector: Option<[f64; 3]>,
    },
    /// Multiply the sliding friction (`geom_friction[0]`) of the named geoms, or of every geom
    /// (the floor included) when `geoms` is absent, by `scale`.
    FrictionScale {
        /// Factor (finite, >= 0).
        scale: f64,
        /// MuJoCo geom names; absent: all geoms.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        geoms: Option<Vec<String>>,
    },
    /// Multiply the mass and the inertia of the named bodies, or of every body when `bodies` is
    /// absent, by `scale` (same shapes, new density).
    MassScale {
        /// Factor (finite, > 0).
        scale: f64,
        /// MuJoCo body names (not `world`); absent: all bodies.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        bodies: Option<Vec<String>>,
    },
    /// Set or scale the damping (`dof_damping`) of the named joints' degrees of freedom, or of
    /// every joint's when `joints` is absent; exactly one of `set` and `scale`.
    JointDamping {
        /// MuJoCo joint names; absent: all joints.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        joints: Option<Vec<String>>,
        /// New damping (finite, >= 0).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        set: Option<f64>,
        /// Factor on the model's damping (finite, >= 0).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        scale: Option<f64>,
    },
    /// Set or scale the armature (`dof_armature`, rotor inertia added to the joint) of the named
    /// joints, or of every joint when `joints` is absent; exactly one of `set` and `scale`.
    JointArmature {
        /// MuJoCo joint names; absent: all joints.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        joints: Option<Vec<String>>,
        /// New armature (finite, >= 0).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        set: Option<f64>,
        /// Factor on the model's armature (finite, >= 0).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        scale: Option<f64>,
    },
    /// Multiply the gear (`actuator_gear`, all six entries) of the named actuators, or of every
    /// actuator when `actuators` is absent, by `scale`.
    GearScale {
        /// Factor (finite; 0 disables, negative reverses).
        scale: f64,
        /// MuJoCo actuator names; absent: all actuators.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        actuators: Option<Vec<String>>,
    },
    /// Multiply every size entry of the named geoms, or of every geom not on the world body
    /// (the robot's, not the floor) when `geoms` is absent, by `scale`; a geom given by
    /// `fromto` has its segment stretched about its midpoint by the same factor. Recompiles,
    /// like [`ParamEdit::GeomSize`], so masses and inertias follow from the new volumes.
    GeomSizeScale {
        /// Factor (finite, > 0).
        scale: f64,
        /// MuJoCo geom names; absent: every geom of the robot.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        geoms: Option<Vec<String>>,
    },
    /// Set a hinge or slide joint's range (`jnt_range`, radians or metres) and make the joint
    /// limited (`jnt_limited`): a kinematic shift.
    JointRange {
        /// MuJoCo joint name.
        joint: String,
        /// Lower limit.
        low: f64,
        /// Upper limit (> low).
        high: f64,
    },
}

impl ParamEdit {
    /// The edit's kind as written in JSON (`edit` field), e.g. `friction_scale`.
    pub fn kind_name(&self) -> &'static str {
        match self {
            ParamEdit::TotalMass { .. } => "total_mass",
            ParamEdit::BodyMass { .. } => "body_mass",
            ParamEdit::GeomFriction { .. } => "geom_friction",
            ParamEdit::GeomSize { .. } => "geom_size",
            ParamEdit::ActuatorGear { .. } => "actuator_gear",
            ParamEdit::ActuatorCtrlRange { .. } => "actuator_ctrl_range",
            ParamEdit::JointStiffness { .. } => "joint_stiffness",
            ParamEdit::DisableActuator { .. } => "disable_actuator",
            ParamEdit::Gravity { .. } => "gravity",
            ParamEdit::FrictionScale { .. } => "friction_scale",
            ParamEdit::MassScale { .. } => "mass_scale",
            ParamEdit::JointDamping { .. } => "joint_damping",
            ParamEdit::JointArmature { .. } => "joint_armature",
            ParamEdit::GearScale { .. } => "gear_scale",
            ParamEdit::GeomSizeScale { .. } => "geom_size_scale",
            ParamEdit::JointRange { .. } => "joint_range",
        }
    }

    /// Whether the edit goes through `MjSpec` and a recompile (geom sizes).
    pub fn recompiles(&self) -> bool {
        matches!(
            self,
            ParamEdit::GeomSize { .. } | ParamEdit::GeomSizeScale { .. }
        )
    }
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
    /// Table 1 "Property" column (`source` for the unmodified envs); free text, optional in a
    /// user's variants file.
    #[serde(default)]
    pub property: String,
    /// Table 1 "Source" column, as printed; optional in a user's file.
    #[serde(default)]
    pub source: String,
    /// Table 1 "Target" column, as printed; optional in a user's file.
    #[serde(default)]
    pub target: String,
    /// The edits.
    pub edits: Vec<ParamEdit>,
    /// How the table entry was read; optional in a user's file.
    #[serde(default)]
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

/// Look up a built-in variant by name: a registered name, a Gymnasium id such as `Hopper-v4`
/// (source dynamics), `halfcheetah-mass-<kg>`, or a [`Family`] name `<env>-<family>-<scale>`.
///
/// # Errors
/// [`EnvError::UnknownVariant`] listing every valid name; [`EnvError::InvalidEdit`] for a bad
/// number in a family name.
pub fn variant(name: &str) -> Result<Variant, EnvError> {
    let reg = registry()?;
    if let Some(info) = reg.iter().find(|v| v.name == name) {
        return Ok(info.variant());
    }
    if let Some(v) = family_lookup(name) {
        return v;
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
