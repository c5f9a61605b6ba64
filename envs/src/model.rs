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

        let mut model = if v.edits.iter().any(ParamEdit::recompiles) {
            let mut spec = MjSpec::from_xml_string(xml).map_err(|e| compile_err(e.to_string()))?;
            for edit in &v.edits {
                match edit {
                    ParamEdit::GeomSize { geom, index, value } => {
                        let g = spec
                            .geom_mut(geom)
                            .ok_or_else(|| unknown(v, &base, Obj::Geom, geom))?;
                        g.size_mut()[*index] = *value;
                    }
                    ParamEdit::GeomSizeScale { scale, geoms } => {
                        for name in size_scale_targets(v, &base, geoms.as_deref())? {
                            let g = spec
                                .geom_mut(&name)
                                .ok_or_else(|| unknown(v, &base, Obj::Geom, &name))?;
                            let (mut size, mut fromto) = (*g.size(), *g.fromto());
                            scale_geom_size(&mut size, &mut fromto, *scale);
                            *g.size_mut() = size;
                            *g.fromto_mut() = fromto;
                        }
                    }
                    _ => {}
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

/// `set` if given, else `x` times `scale` (validation guarantees exactly one).
fn set_or_scale(x: f64, set: Option<f64>, scale: Option<f64>) -> f64 {
    match (set, scale) {
        (Some(v), _) => v,
        (None, Some(s)) => x * s,
        (None, None) => x,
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
        ParamEdit::Gravity { scale, vector } => match (scale, vector) {
            (Some(s), None) => non_negative("gravity.scale".into(), *s),
            (None, Some(g)) => {
                for (k, x) in g.iter().enumerate() {
                    if !x.is_finite() {
                        return Err(invalid(
                            v,
                            format!("gravity.vector[{k}]"),
                            format!("{x}: must be finite"),
                        ));
                    }
                }
                Ok(())
            }
            _ => Err(invalid(
                v,
                "gravity".into(),
                "give exactly one of `scale` (a factor on the model's gravity) and `vector` \
                 ([x, y, z] in m/s^2)"
                    .into(),
            )),
        },
        ParamEdit::FrictionScale { scale, geoms } => {
            non_negative("friction_scale.scale".into(), *scale)?;
            targets(v, m, Obj::Geom, "friction_scale.geoms", geoms.as_deref()).map(|_| ())
        }
        ParamEdit::MassScale { scale, bodies } => {
            positive("mass_scale.scale".into(), *scale)?;
            let ids = targets(v, m, Obj::Body, "mass_scale.bodies", bodies.as_deref())?;
            if bodies.is_some() && ids.contains(&0) {
                return Err(invalid(
                    v,
                    "mass_scale.bodies".into(),
                    "the world body has no mass".into(),
                ));
            }
            Ok(())
        }
        ParamEdit::JointDamping { joints, set, scale }
        | ParamEdit::JointArmature { joints, set, scale } => {
            let kind = edit.kind_name();
            match (set, scale) {
                (Some(x), None) => non_negative(format!("{kind}.set"), *x)?,
                (None, Some(x)) => non_negative(format!("{kind}.scale"), *x)?,
                _ => {
                    return Err(invalid(
                        v,
                        kind.into(),
                        "give exactly one of `set` (a new value) and `scale` (a factor on \
                         the model's value)"
                            .into(),
                    ));
                }
            }
            targets(
                v,
                m,
                Obj::Joint,
                &format!("{kind}.joints"),
                joints.as_deref(),
            )
            .map(|_| ())
        }
        ParamEdit::GearScale { scale, actuators } => {
            if !scale.is_finite() {
                return Err(invalid(
                    v,
                    "gear_scale.scale".into(),
                    format!("{scale}: must be finite"),
                ));
            }
            targets(
                v,
                m,
                Obj::Actuator,
                "gear_scale.actuators",
                actuators.as_deref(),
            )
            .map(|_| ())
        }
        ParamEdit::GeomSizeScale { scale, geoms } => {
            positive("geom_size_scale.scale".into(), *scale)?;
            targets(v, m, Obj::Geom, "geom_size_scale.geoms", geoms.as_deref())?;
            size_scale_targets(v, m, geoms.as_deref()).map(|_| ())
        }
        ParamEdit::JointRange { joint, low, high } => {
            let j = lookup(v, m, Obj::Joint, joint)?;
            let field = format!("joint_range[{joint}]");
            match m.jnt_type()[j] {
                MjtJoint::mjJNT_HINGE | MjtJoint::mjJNT_SLIDE => {}
                other => {
                    return Err(invalid(
                        v,
                        field,
                        format!("{other:?}: only hinge and slide joints have a range"),
                    ));
                }
            }
            if low.is_finite() && high.is_finite() && low < high {
                Ok(())
            } else {
                Err(invalid(
                    v,
                    field,
                    format!("[{low}, {high}]: bounds must be finite with low < high"),
                ))
            }
        }
    }
}

/// Ids of the objects an edit addresses: the named ones, or all of that kind when `names` is
/// absent. An empty list, a repeated name or an unknown name is an error.
fn targets(
    v: &Variant,
    m: &MjModel,
    object: Obj,
    field: &str,
    names: Option<&[String]>,
) -> Result<Vec<usize>, EnvError> {
    let Some(names) = names else {
        return Ok((0..object.count(m)).collect());
    };
    if names.is_empty() {
        return Err(invalid(
            v,
            field.into(),
            format!(
                "an empty list; name at least one {}, or leave the field out for all",
                object.label()
            ),
        ));
    }
    let mut ids = Vec::with_capacity(names.len());
    for (k, name) in names.iter().enumerate() {
        if names[..k].contains(name) {
            return Err(invalid(
                v,
                field.into(),
                format!("{name:?} is listed twice"),
            ));
        }
        ids.push(lookup(v, m, object, name)?);
    }
    Ok(ids)
}

/// Names of the geoms a [`ParamEdit::GeomSizeScale`] resizes: the named ones, or every geom
/// not on the world body.
fn size_scale_targets(
    v: &Variant,
    m: &MjModel,
    names: Option<&[String]>,
) -> Result<Vec<String>, EnvError> {
    if let Some(names) = names {
        return Ok(names.to_vec());
    }
    let mut out = Vec::new();
    for g in 0..Obj::Geom.count(m) {
        if m.geom_bodyid()[g] == 0 {
            continue;
        }
        match m.id_to_name(MjtObjBase::mjOBJ_GEOM, g) {
            Some(name) if !name.is_empty() => out.push(name.to_string()),
            _ => {
                return Err(invalid(
                    v,
                    "geom_size_scale.geoms".into(),
                    format!("geom #{g} has no name, so it cannot be resized; list the geoms"),
                ));
            }
        }
    }
    Ok(out)
}

/// Scale a spec geom's size entries by `s`; a set `fromto` segment is stretched about its
/// midpoint by the same factor.
fn scale_geom_size(size: &mut [f64; 3], fromto: &mut [f64; 6], s: f64) {
    for x in size.iter_mut() {
        *x *= s;
    }
    if fromto.iter().all(|x| x.is_finite()) {
        for k in 0..3 {
            let (a, b) = (fromto[k], fromto[k + 3]);
            let c = (a + b) / 2.0;
            let h = (b - a) / 2.0 * s;
            fromto[k] = c - h;
            fromto[k + 3] = c + h;
        }
    }
}

/// The degrees of freedom (`qvel` indices) of joint `j`.
fn joint_dofs(m: &MjModel, j: usize) -> std::ops::Range<usize> {
    let start = usize::try_from(m.jnt_dofadr()[j]).unwrap_or(0);
    let n = match m.jnt_type()[j] {
        MjtJoint::mjJNT_FREE => 6,
        MjtJoint::mjJNT_BALL => 3,
        _ => 1,
    };
    start..start + n
}

/// Apply one already-validated edit to the compiled model. Returns whether it was a runtime
/// edit (one that needs `mj_setConst`); size edits were applied through `MjSpec` already.
fn apply(m: &mut MjModel, edit: &ParamEdit) -> Result<bool, EnvError> {
    let id = |m: &MjModel, o: Obj, name: &str| {
        m.name_to_id(o.mj(), name).ok_or_else(|| {
            EnvError::Mujoco(format!("{} {name:?} vanished after recompiling", o.label()))
        })
    };
    let ids = |m: &MjModel, o: Obj, names: Option<&[String]>| match names {
        None => Ok((0..o.count(m)).collect::<Vec<_>>()),
        Some(names) => names.iter().map(|n| id(m, o, n)).collect(),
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
        ParamEdit::Gravity { scale, vector } => {
            let g = &mut m.opt_mut().gravity;
            match (scale, vector) {
                (Some(s), _) => {
                    for x in g.iter_mut() {
                        *x *= *s;
                    }
                }
                (None, Some(new)) => *g = *new,
                (None, None) => {}
            }
        }
        ParamEdit::FrictionScale { scale, geoms } => {
            for g in ids(m, Obj::Geom, geoms.as_deref())? {
                m.geom_friction_mut()[g][0] *= *scale;
            }
        }
        ParamEdit::MassScale { scale, bodies } => {
            for b in ids(m, Obj::Body, bodies.as_deref())? {
                m.body_mass_mut()[b] *= *scale;
                for x in &mut m.body_inertia_mut()[b] {
                    *x *= *scale;
                }
            }
        }
        ParamEdit::JointDamping { joints, set, scale } => {
            for j in ids(m, Obj::Joint, joints.as_deref())? {
                for d in joint_dofs(m, j) {
                    let x = &mut m.dof_damping_mut()[d];
                    *x = set_or_scale(*x, *set, *scale);
                }
            }
        }
        ParamEdit::JointArmature { joints, set, scale } => {
            for j in ids(m, Obj::Joint, joints.as_deref())? {
                for d in joint_dofs(m, j) {
                    let x = &mut m.dof_armature_mut()[d];
                    *x = set_or_scale(*x, *set, *scale);
                }
            }
        }
        ParamEdit::GearScale { scale, actuators } => {
            for a in ids(m, Obj::Actuator, actuators.as_deref())? {
                for x in &mut m.actuator_gear_mut()[a] {
                    *x *= *scale;
                }
            }
        }
        ParamEdit::GeomSizeScale { .. } => return Ok(false),
        ParamEdit::JointRange { joint, low, high } => {
            let j = id(m, Obj::Joint, joint)?;
            m.jnt_range_mut()[j] = [*low, *high];
            m.jnt_limited_mut()[j] = true;
        }
    }
    Ok(true)
}
