//! [`EnvModel`]: the compiled MuJoCo model of one [`Variant`], shared by many [`crate::Env`]s.

use std::sync::Arc;

use mujoco_rs::prelude::*;

use crate::{EnvError, EnvKind, ParamEdit, Variant};

/// The compiled `MjModel` of a [`Variant`] plus the constants an env step needs.
///
/// Immutable once built; `Send + Sync`, so one model (in an `Arc`) serves any number of envs
/// on any number of threads, each with its own `MjData`.
#[derive(Debug)]
pub struct EnvModel {
    variant: Variant,
    model: Arc<MjModel>,
    dt: f64,
}

impl EnvModel {
    /// Compile the base model of `v.kind` and apply `v.edits` in order: geom size edits
    /// through `MjSpec` and a recompile, all others on the compiled model followed by
    /// `mj_setConst`.
    ///
    /// # Errors
    /// [`EnvError::UnknownObject`] for an edit naming an object the model lacks (the message
    /// lists the names it has), [`EnvError::InvalidEdit`] for a value MuJoCo cannot use
    /// (negative or NaN mass, inverted ctrl range, ...), [`EnvError::Compile`] if MuJoCo
    /// rejects the model.
    pub fn new(v: &Variant) -> Result<Self, EnvError> {
        crate::logging::install();
        let xml = v.kind.xml();
        let compile_err = |message: String| EnvError::Compile {
            variant: v.name.clone(),
            message,
        };
        let base = MjModel::from_xml_string(xml).map_err(|e| compile_err(e.to_string()))?;
        for edit in &v.edits {
            validate(v, &base, edit)?;
        }

        let mut model = if v
            .edits
            .iter()
            .any(|e| matches!(e, ParamEdit::GeomSize { .. }))
        {
            let mut spec = MjSpec::from_xml_string(xml).map_err(|e| compile_err(e.to_string()))?;
            for edit in &v.edits {
                if let ParamEdit::GeomSize { geom, index, value } = edit {
                    let g = spec
                        .geom_mut(geom)
                        .ok_or_else(|| unknown(v, &base, Obj::Geom, geom))?;
                    g.size_mut()[*index] = *value;
                }
            }
            spec.compile().map_err(|e| compile_err(e.to_string()))?
        } else {
            base
        };

        let mut runtime_edits = false;
        for edit in &v.edits {
            runtime_edits |= apply(&mut model, edit)?;
        }
        if runtime_edits {
            let mut data = MjData::new(&mut model);
            data.set_const();
        }
        let dt = model.opt().timestep * v.kind.frame_skip() as f64;
        tracing::debug!(variant = %v.name, edits = v.edits.len(), "compiled env model");
        Ok(EnvModel {
            variant: v.clone(),
            model: Arc::new(model),
            dt,
        })
    }

    /// Compile the model of a registered variant name (see [`crate::variant`]).
    ///
    /// # Errors
    /// As [`crate::variant`] and [`EnvModel::new`].
    pub fn from_name(name: &str) -> Result<Self, EnvError> {
        EnvModel::new(&crate::variant(name)?)
    }

    /// The variant this model was built from.
    pub fn variant(&self) -> &Variant {
        &self.variant
    }

    /// The base environment.
    pub fn kind(&self) -> EnvKind {
        self.variant.kind
    }

    /// The compiled MuJoCo model (read-only).
    pub fn mj_model(&self) -> &MjModel {
        &self.model
    }

    /// Shared handle to the compiled model, for building `MjData`.
    pub(crate) fn mj_model_arc(&self) -> Arc<MjModel> {
        Arc::clone(&self.model)
    }

    /// Seconds of simulated time per env step: `timestep * frame_skip`.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// Number of MuJoCo steps per env step.
    pub fn frame_skip(&self) -> usize {
        self.variant.kind.frame_skip()
    }

    /// Id of a named MuJoCo body, geom, joint or actuator, for tests and tools.
    pub fn id_of(&self, object: Obj, name: &str) -> Option<usize> {
        if name.contains('\0') {
            return None;
        }
        self.model.name_to_id(object.mj(), name)
    }
}

/// A kind of named MuJoCo object that edits address.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Obj {
    /// `<body>`.
    Body,
    /// `<geom>`.
    Geom,
    /// `<joint>`.
    Joint,
    /// `<motor>` and other actuators.
    Actuator,
}

impl Obj {
    fn mj(self) -> MjtObjBase {
        match self {
            Obj::Body => MjtObjBase::mjOBJ_BODY,
            Obj::Geom => MjtObjBase::mjOBJ_GEOM,
            Obj::Joint => MjtObjBase::mjOBJ_JOINT,
            Obj::Actuator => MjtObjBase::mjOBJ_ACTUATOR,
        }
    }

    fn label(self) -> &'static str {
        match self {
            Obj::Body => "body",
            Obj::Geom => "geom",
            Obj::Joint => "joint",
            Obj::Actuator => "actuator",
        }
    }

    fn count(self, m: &MjModel) -> usize {
        let n = match self {
            Obj::Body => m.nbody(),
            Obj::Geom => m.ngeom(),
            Obj::Joint => m.njnt(),
            Obj::Actuator => m.nu(),
        };
        usize::try_from(n).unwrap_or(0)
    }
}

fn unknown(v: &Variant, m: &MjModel, object: Obj, name: &str) -> EnvError {
    let available = (0..object.count(m))
        .filter_map(|i| m.id_to_name(object.mj(), i).map(str::to_string))
        .filter(|n| !n.is_empty())
        .collect();
    EnvError::UnknownObject {
        variant: v.name.clone(),
        env: v.kind.name(),
        object: object.label(),
        name: name.to_string(),
        available,
    }
}

fn lookup(v: &Variant, m: &MjModel, object: Obj, name: &str) -> Result<usize, EnvError> {
    if name.contains('\0') {
        return Err(unknown(v, m, object, name));
    }
    m.name_to_id(object.mj(), name)
        .ok_or_else(|| unknown(v, m, object, name))
}

fn invalid(v: &Variant, field: String, reason: String) -> EnvError {
    EnvError::InvalidEdit {
        variant: v.name.clone(),
        field,
        reason,
    }
}

/// Check names and values of one edit against the base model, before anything is changed.
fn validate(v: &Variant, m: &MjModel, edit: &ParamEdit) -> Result<(), EnvError> {
    let positive = |field: String, x: f64| {
        if x.is_finite() && x > 0.0 {
            Ok(())
        } else {
            Err(invalid(v, field, format!("{x}: must be finite and > 0")))
        }
    };
    let non_negative = |field: String, x: f64| {
        if x.is_finite() && x >= 0.0 {
            Ok(())
        } else {
            Err(invalid(v, field, format!("{x}: must be finite and >= 0")))
        }
    };
    match edit {
        ParamEdit::TotalMass { mass } => positive("total mass".into(), *mass),
        ParamEdit::BodyMass { body, mass } => {
            let id = lookup(v, m, Obj::Body, body)?;
            if id == 0 {
                return Err(invalid(
                    v,
                    "body_mass[world]".into(),
                    "the world body has no mass".into(),
                ));
            }
            positive(format!("body_mass[{body}]"), *mass)?;
            if m.body_mass()[id] <= 0.0 {
                return Err(invalid(
                    v,
                    format!("body_mass[{body}]"),
                    "the body has zero mass in the base model, so there is no inertia to scale"
                        .into(),
                ));
            }
            Ok(())
        }
        ParamEdit::GeomFriction { geom, sliding } => {
            lookup(v, m, Obj::Geom, geom)?;
            non_negative(format!("geom_friction[{geom}]"), *sliding)
        }
        ParamEdit::GeomSize { geom, index, value } => {
            lookup(v, m, Obj::Geom, geom)?;
            if *index >= 3 {
                return Err(invalid(
                    v,
                    format!("geom_size[{geom}]"),
                    format!("index {index}: must be 0, 1 or 2"),
                ));
            }
            positive(format!("geom_size[{geom}][{index}]"), *value)
        }
        ParamEdit::ActuatorGear { actuator, gear } => {
            lookup(v, m, Obj::Actuator, actuator)?;
            if gear.is_finite() {
                Ok(())
            } else {
                Err(invalid(
                    v,
                    format!("actuator_gear[{actuator}]"),
                    format!("{gear}: must be finite"),
                ))
            }
        }
        ParamEdit::ActuatorCtrlRange {
            actuator,
            low,
            high,
        } => {
            lookup(v, m, Obj::Actuator, actuator)?;
            if low.is_finite() && high.is_finite() && low < high {
                Ok(())
            } else {
                Err(invalid(
                    v,
                    format!("actuator_ctrlrange[{actuator}]"),
                    format!("[{low}, {high}]: bounds must be finite with low < high"),
                ))
            }
        }
        ParamEdit::JointStiffness { joint, stiffness } => {
            lookup(v, m, Obj::Joint, joint)?;
            non_negative(format!("jnt_stiffness[{joint}]"), *stiffness)
        }
        ParamEdit::DisableActuator { actuator } => {
            lookup(v, m, Obj::Actuator, actuator).map(|_| ())
        }
    }
}

/// Apply one already-validated edit to the compiled model. Returns whether it was a runtime
/// edit (one that needs `mj_setConst`); size edits were applied through `MjSpec` already.
fn apply(m: &mut MjModel, edit: &ParamEdit) -> Result<bool, EnvError> {
    let id = |m: &MjModel, o: Obj, name: &str| {
        m.name_to_id(o.mj(), name).ok_or_else(|| {
            EnvError::Mujoco(format!("{} {name:?} vanished after recompiling", o.label()))
        })
    };
    match edit {
        ParamEdit::GeomSize { .. } => return Ok(false),
        ParamEdit::TotalMass { mass } => m.set_totalmass(*mass),
        ParamEdit::BodyMass { body, mass } => {
            let b = id(m, Obj::Body, body)?;
            let scale = *mass / m.body_mass()[b];
            m.body_mass_mut()[b] = *mass;
            for x in &mut m.body_inertia_mut()[b] {
                *x *= scale;
            }
        }
        ParamEdit::GeomFriction { geom, sliding } => {
            let g = id(m, Obj::Geom, geom)?;
            m.geom_friction_mut()[g][0] = *sliding;
        }
        ParamEdit::ActuatorGear { actuator, gear } => {
            let a = id(m, Obj::Actuator, actuator)?;
            m.actuator_gear_mut()[a][0] = *gear;
        }
        ParamEdit::ActuatorCtrlRange {
            actuator,
            low,
            high,
        } => {
            let a = id(m, Obj::Actuator, actuator)?;
            m.actuator_ctrlrange_mut()[a] = [*low, *high];
        }
        ParamEdit::JointStiffness { joint, stiffness } => {
            let j = id(m, Obj::Joint, joint)?;
            m.jnt_stiffness_mut()[j] = *stiffness;
        }
        ParamEdit::DisableActuator { actuator } => {
            let a = id(m, Obj::Actuator, actuator)?;
            m.actuator_gear_mut()[a] = [0.0; 6];
        }
    }
    Ok(true)
}
