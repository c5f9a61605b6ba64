//! The edit kinds a user's variants file can use, the parametric families, and loading a
//! variants file: each edit changes exactly the compiled fields it names, bad edits and bad
//! files are refused with errors naming the file, the variant and the field.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use offdyn_envs::{
    Env, EnvError, EnvKind, EnvModel, Family, Obj, ParamEdit, Registry, Variant, family_variant,
    variant, variant_in,
};

fn flat<R: AsRef<[f64]>>(rows: &[R]) -> Vec<f64> {
    rows.iter().flat_map(|r| r.as_ref()).copied().collect()
}

/// Flattened copies of every model field an edit could touch, with each field's stride.
fn snapshot(m: &EnvModel) -> BTreeMap<&'static str, (usize, Vec<f64>)> {
    let mj = m.mj_model();
    let mut s = BTreeMap::new();
    s.insert("gravity", (3, mj.opt().gravity.to_vec()));
    s.insert("timestep", (1, vec![mj.opt().timestep]));
    s.insert("body_mass", (1, mj.body_mass().to_vec()));
    s.insert("body_inertia", (3, flat(mj.body_inertia())));
    s.insert("body_pos", (3, flat(mj.body_pos())));
    s.insert("body_ipos", (3, flat(mj.body_ipos())));
    s.insert("geom_size", (3, flat(mj.geom_size())));
    s.insert("geom_pos", (3, flat(mj.geom_pos())));
    s.insert("geom_friction", (3, flat(mj.geom_friction())));
    s.insert("actuator_gear", (6, flat(mj.actuator_gear())));
    s.insert("actuator_ctrlrange", (2, flat(mj.actuator_ctrlrange())));
    s.insert("jnt_stiffness", (1, mj.jnt_stiffness().to_vec()));
    s.insert("jnt_range", (2, flat(mj.jnt_range())));
    s.insert(
        "jnt_limited",
        (
            1,
            mj.jnt_limited()
                .iter()
                .map(|&b| f64::from(u8::from(b)))
                .collect(),
        ),
    );
    s.insert("dof_damping", (1, mj.dof_damping().to_vec()));
    s.insert("dof_armature", (1, mj.dof_armature().to_vec()));
    s.insert("qpos0", (1, mj.qpos0().to_vec()));
    s
}

fn build(kind: EnvKind, edits: Vec<ParamEdit>) -> Result<EnvModel, EnvError> {
    EnvModel::new(&Variant {
        name: "test".into(),
        kind,
        edits,
    })
}

/// Every (field, row) that differs between the base model and the edited one.
fn changed_rows(kind: EnvKind, edits: Vec<ParamEdit>) -> BTreeMap<&'static str, Vec<usize>> {
    let base = snapshot(&EnvModel::new(&Variant::source(kind)).unwrap());
    let edited = snapshot(&build(kind, edits).unwrap());
    let mut out = BTreeMap::new();
    for (field, (stride, a)) in &base {
        let b = &edited[field].1;
        assert_eq!(a.len(), b.len(), "{field}: length");
        let mut rows: Vec<usize> = (0..a.len())
            .filter(|&i| a[i].to_bits() != b[i].to_bits())
            .map(|i| i / stride)
            .collect();
        rows.dedup();
        if !rows.is_empty() {
            out.insert(*field, rows);
        }
    }
    out
}

fn ids(kind: EnvKind, o: Obj, names: &[&str]) -> Vec<usize> {
    let m = EnvModel::new(&Variant::source(kind)).unwrap();
    names.iter().map(|n| m.id_of(o, n).unwrap()).collect()
}

fn base(kind: EnvKind) -> EnvModel {
    EnvModel::new(&Variant::source(kind)).unwrap()
}

#[test]
fn gravity_scale_and_vector_change_only_gravity() {
    let k = EnvKind::Hopper;
    let edit = ParamEdit::Gravity {
        scale: Some(0.5),
        vector: None,
    };
    assert_eq!(
        changed_rows(k, vec![edit.clone()]),
        BTreeMap::from([("gravity", vec![0])])
    );
    let g = build(k, vec![edit]).unwrap().mj_model().opt().gravity;
    assert_eq!(g, base(k).mj_model().opt().gravity.map(|x| x * 0.5));
    let edit = ParamEdit::Gravity {
        scale: None,
        vector: Some([1.0, 0.0, -5.0]),
    };
    let m = build(k, vec![edit.clone()]).unwrap();
    assert_eq!(m.mj_model().opt().gravity, [1.0, 0.0, -5.0]);
    assert_eq!(
        changed_rows(k, vec![edit]),
        BTreeMap::from([("gravity", vec![0])])
    );
}

#[test]
fn friction_scale_changes_sliding_friction_of_all_or_named_geoms() {
    let k = EnvKind::Hopper;
    let b = base(k);
    let all = build(
        k,
        vec![ParamEdit::FrictionScale {
            scale: 2.0,
            geoms: None,
        }],
    )
    .unwrap();
    for (x, y) in b
        .mj_model()
        .geom_friction()
        .iter()
        .zip(all.mj_model().geom_friction())
    {
        assert_eq!(y[0], x[0] * 2.0);
        assert_eq!(y[1..], x[1..]);
    }
    let n = b.mj_model().ngeom() as usize;
    let rows = changed_rows(
        k,
        vec![ParamEdit::FrictionScale {
            scale: 2.0,
            geoms: None,
        }],
    );
    assert_eq!(rows, BTreeMap::from([("geom_friction", (0..n).collect())]));
    let rows = changed_rows(
        k,
        vec![ParamEdit::FrictionScale {
            scale: 0.5,
            geoms: Some(vec!["foot_geom".into()]),
        }],
    );
    assert_eq!(
        rows,
        BTreeMap::from([("geom_friction", ids(k, Obj::Geom, &["foot_geom"]))])
    );
}

#[test]
fn mass_scale_changes_mass_and_inertia_of_all_or_named_bodies() {
    let k = EnvKind::Walker2d;
    let b = base(k);
    let m = build(
        k,
        vec![ParamEdit::MassScale {
            scale: 1.5,
            bodies: None,
        }],
    )
    .unwrap();
    for (x, y) in b
        .mj_model()
        .body_mass()
        .iter()
        .zip(m.mj_model().body_mass())
    {
        assert_eq!(*y, x * 1.5);
    }
    let moving: Vec<usize> = (1..b.mj_model().nbody() as usize).collect();
    let rows = changed_rows(
        k,
        vec![ParamEdit::MassScale {
            scale: 1.5,
            bodies: None,
        }],
    );
    assert_eq!(
        rows,
        BTreeMap::from([("body_inertia", moving.clone()), ("body_mass", moving)])
    );
    let torso = ids(k, Obj::Body, &["torso"]);
    let rows = changed_rows(
        k,
        vec![ParamEdit::MassScale {
            scale: 2.0,
            bodies: Some(vec!["torso".into()]),
        }],
    );
    assert_eq!(
        rows,
        BTreeMap::from([("body_inertia", torso.clone()), ("body_mass", torso)])
    );
}

#[test]
fn joint_damping_and_armature_set_or_scale_the_joints_dofs() {
    let k = EnvKind::HalfCheetah;
    let b = base(k);
    let m = build(
        k,
        vec![ParamEdit::JointDamping {
            joints: None,
            set: None,
            scale: Some(2.0),
        }],
    )
    .unwrap();
    for (x, y) in b
        .mj_model()
        .dof_damping()
        .iter()
        .zip(m.mj_model().dof_damping())
    {
        assert_eq!(*y, x * 2.0);
    }
    // The root joints have zero damping: only the six leg dofs change.
    let legs = ids(
        k,
        Obj::Joint,
        &["bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot"],
    );
    assert_eq!(
        changed_rows(
            k,
            vec![ParamEdit::JointDamping {
                joints: None,
                set: None,
                scale: Some(2.0),
            }]
        ),
        BTreeMap::from([("dof_damping", legs)])
    );
    let shins = ids(k, Obj::Joint, &["bshin", "fshin"]);
    let m = build(
        k,
        vec![ParamEdit::JointArmature {
            joints: Some(vec!["bshin".into(), "fshin".into()]),
            set: Some(0.5),
            scale: None,
        }],
    )
    .unwrap();
    for &j in &shins {
        // Hinge joints: one dof each, at the joint's dof address.
        let d = m.mj_model().jnt_dofadr()[j] as usize;
        assert_eq!(m.mj_model().dof_armature()[d], 0.5);
    }
    let dofs: Vec<usize> = shins
        .iter()
        .map(|&j| b.mj_model().jnt_dofadr()[j] as usize)
        .collect();
    assert_eq!(
        changed_rows(
            k,
            vec![ParamEdit::JointArmature {
                joints: Some(vec!["bshin".into(), "fshin".into()]),
                set: Some(0.5),
                scale: None,
            }]
        ),
        BTreeMap::from([("dof_armature", dofs)])
    );
}

#[test]
fn gear_scale_changes_the_gear_of_all_or_named_actuators() {
    let k = EnvKind::HalfCheetah;
    let b = base(k);
    let m = build(
        k,
        vec![ParamEdit::GearScale {
            scale: 0.5,
            actuators: None,
        }],
    )
    .unwrap();
    for (x, y) in b
        .mj_model()
        .actuator_gear()
        .iter()
        .zip(m.mj_model().actuator_gear())
    {
        assert_eq!(y[0], x[0] * 0.5);
    }
    let rows = changed_rows(
        k,
        vec![ParamEdit::GearScale {
            scale: 0.5,
            actuators: Some(vec!["ffoot".into()]),
        }],
    );
    assert_eq!(
        rows,
        BTreeMap::from([("actuator_gear", ids(k, Obj::Actuator, &["ffoot"]))])
    );
}

#[test]
fn geom_size_scale_recompiles_with_the_new_sizes() {
    let k = EnvKind::Walker2d;
    let b = base(k);
    let edit = ParamEdit::GeomSizeScale {
        scale: 1.5,
        geoms: Some(vec!["foot_geom".into()]),
    };
    let m = build(k, vec![edit.clone()]).unwrap();
    let g = ids(k, Obj::Geom, &["foot_geom"])[0];
    for i in 0..2 {
        let (x, y) = (
            b.mj_model().geom_size()[g][i],
            m.mj_model().geom_size()[g][i],
        );
        assert!((y - 1.5 * x).abs() < 1e-12, "size[{i}]: {x} -> {y}");
    }
    let rows = changed_rows(k, vec![edit]);
    let foot = ids(k, Obj::Body, &["foot"]);
    assert_eq!(rows["geom_size"], vec![g]);
    assert_eq!(rows["body_mass"], foot);
    assert_eq!(rows["body_inertia"], foot);
    for field in rows.keys() {
        assert!(
            ["geom_size", "body_mass", "body_inertia", "body_ipos"].contains(field),
            "{field} changed"
        );
    }
    // All geoms: the floor keeps its size, every robot geom scales; HalfCheetah's torso is a
    // fromto capsule whose half-length (from the segment) scales too.
    let k = EnvKind::HalfCheetah;
    let (b, m) = (
        base(k),
        build(
            k,
            vec![ParamEdit::GeomSizeScale {
                scale: 0.8,
                geoms: None,
            }],
        )
        .unwrap(),
    );
    for g in 0..b.mj_model().ngeom() as usize {
        let (x, y) = (b.mj_model().geom_size()[g], m.mj_model().geom_size()[g]);
        let want = if b.mj_model().geom_bodyid()[g] == 0 {
            1.0
        } else {
            0.8
        };
        for i in 0..3 {
            assert!((y[i] - want * x[i]).abs() < 1e-12, "geom {g} size[{i}]");
        }
    }
    let torso = ids(k, Obj::Geom, &["torso"])[0];
    assert!(b.mj_model().geom_size()[torso][1] > 0.4);
}

#[test]
fn joint_range_sets_the_range_and_makes_the_joint_limited() {
    let k = EnvKind::Hopper;
    let edit = ParamEdit::JointRange {
        joint: "rooty".into(),
        low: -0.5,
        high: 0.5,
    };
    let m = build(k, vec![edit.clone()]).unwrap();
    let j = ids(k, Obj::Joint, &["rooty"])[0];
    assert!(!base(k).mj_model().jnt_limited()[j]);
    assert!(m.mj_model().jnt_limited()[j]);
    assert_eq!(m.mj_model().jnt_range()[j], [-0.5, 0.5]);
    assert_eq!(
        changed_rows(k, vec![edit]),
        BTreeMap::from([("jnt_limited", vec![j]), ("jnt_range", vec![j])])
    );
    let thigh = ids(k, Obj::Joint, &["thigh_joint"])[0];
    assert_eq!(
        changed_rows(
            k,
            vec![ParamEdit::JointRange {
                joint: "thigh_joint".into(),
                low: -1.0,
                high: 0.0,
            }]
        ),
        BTreeMap::from([("jnt_range", vec![thigh])])
    );
}

#[test]
fn invalid_edits_are_refused_naming_the_variant_and_the_field() {
    use ParamEdit::*;
    let cases: Vec<(ParamEdit, &str)> = vec![
        (
            Gravity {
                scale: Some(0.5),
                vector: Some([0.0; 3]),
            },
            "gravity",
        ),
        (
            Gravity {
                scale: None,
                vector: None,
            },
            "gravity",
        ),
        (
            Gravity {
                scale: Some(f64::NAN),
                vector: None,
            },
            "gravity.scale",
        ),
        (
            Gravity {
                scale: None,
                vector: Some([0.0, f64::INFINITY, 0.0]),
            },
            "gravity.vector[1]",
        ),
        (
            FrictionScale {
                scale: -1.0,
                geoms: None,
            },
            "friction_scale.scale",
        ),
        (
            FrictionScale {
                scale: 1.0,
                geoms: Some(vec![]),
            },
            "friction_scale.geoms",
        ),
        (
            FrictionScale {
                scale: 1.0,
                geoms: Some(vec!["foot_geom".into(), "foot_geom".into()]),
            },
            "friction_scale.geoms",
        ),
        (
            MassScale {
                scale: 0.0,
                bodies: None,
            },
            "mass_scale.scale",
        ),
        (
            MassScale {
                scale: 2.0,
                bodies: Some(vec!["world".into()]),
            },
            "mass_scale.bodies",
        ),
        (
            JointDamping {
                joints: None,
                set: Some(1.0),
                scale: Some(1.0),
            },
            "joint_damping",
        ),
        (
            JointArmature {
                joints: None,
                set: Some(-1.0),
                scale: None,
            },
            "joint_armature.set",
        ),
        (
            GearScale {
                scale: f64::NAN,
                actuators: None,
            },
            "gear_scale.scale",
        ),
        (
            GeomSizeScale {
                scale: 0.0,
                geoms: None,
            },
            "geom_size_scale.scale",
        ),
        (
            JointRange {
                joint: "thigh_joint".into(),
                low: 0.5,
                high: 0.5,
            },
            "joint_range[thigh_joint]",
        ),
        (
            JointRange {
                joint: "rooty".into(),
                low: f64::NEG_INFINITY,
                high: 0.0,
            },
            "joint_range[rooty]",
        ),
    ];
    for (edit, field) in cases {
        let err = build(EnvKind::Hopper, vec![edit.clone()]).unwrap_err();
        let msg = err.to_string();
        assert!(
            matches!(err, EnvError::InvalidEdit { .. }),
            "{edit:?}: {msg}"
        );
        assert!(msg.contains("\"test\""), "{edit:?}: {msg}");
        assert!(msg.contains(field), "{edit:?}: {msg} (wanted {field})");
    }
    // Unknown names, in lists and alone, name the object and list the valid ones.
    for edit in [
        FrictionScale {
            scale: 1.0,
            geoms: Some(vec!["foot_geom".into(), "nope".into()]),
        },
        JointRange {
            joint: "nope".into(),
            low: 0.0,
            high: 1.0,
        },
        JointDamping {
            joints: Some(vec!["nope\0".into()]),
            set: Some(1.0),
            scale: None,
        },
        GeomSizeScale {
            scale: 2.0,
            geoms: Some(vec!["nope".into()]),
        },
    ] {
        let err = build(EnvKind::Hopper, vec![edit]).unwrap_err();
        assert!(matches!(err, EnvError::UnknownObject { .. }), "{err}");
        assert!(err.to_string().contains("nope"), "{err}");
    }
}

/// Extreme but finite values are accepted or refused, never a panic, and a model that builds
/// can be stepped.
#[test]
fn extreme_values_never_panic() {
    for scale in [1e-300, 1e300, f64::MAX, f64::MIN_POSITIVE, 0.0] {
        for edit in [
            ParamEdit::MassScale {
                scale,
                bodies: None,
            },
            ParamEdit::Gravity {
                scale: Some(scale),
                vector: None,
            },
            ParamEdit::GearScale {
                scale,
                actuators: None,
            },
            ParamEdit::JointArmature {
                joints: None,
                set: None,
                scale: Some(scale),
            },
        ] {
            if let Ok(m) = build(EnvKind::Hopper, vec![edit]) {
                let mut env = Env::new(Arc::new(m));
                env.reset(0);
                for _ in 0..3 {
                    let _ = env.step(&[1.0, -1.0, 1.0]);
                }
            }
        }
    }
}

#[test]
fn families_resolve_to_their_edits() {
    let v = variant("hopper-gravity-0.5").unwrap();
    assert_eq!(
        v,
        family_variant(EnvKind::Hopper, Family::Gravity, 0.5).unwrap()
    );
    assert_eq!(
        v.edits,
        vec![ParamEdit::Gravity {
            scale: Some(0.5),
            vector: None
        }]
    );
    let v = variant("walker2d-friction-2.0").unwrap();
    assert_eq!(v.name, "walker2d-friction-2");
    assert_eq!(
        v.edits,
        vec![ParamEdit::FrictionScale {
            scale: 2.0,
            geoms: None
        }]
    );
    let v = variant("halfcheetah-mass-scale-1.5").unwrap();
    assert_eq!(v.kind, EnvKind::HalfCheetah);
    assert_eq!(
        v.edits,
        vec![ParamEdit::MassScale {
            scale: 1.5,
            bodies: None
        }]
    );
    // HalfCheetah's total-mass family is unchanged.
    assert_eq!(
        variant("halfcheetah-mass-7").unwrap().edits,
        vec![ParamEdit::TotalMass { mass: 7.0 }]
    );
    for bad in [
        "hopper-gravity-x",
        "hopper-gravity--1",
        "hopper-mass-scale-0",
        "walker2d-friction-nan",
        "walker2d-friction-inf",
    ] {
        let err = variant(bad).unwrap_err();
        assert!(matches!(err, EnvError::InvalidEdit { .. }), "{bad}: {err}");
        assert!(err.to_string().contains("scale"), "{bad}: {err}");
    }
    // Every family builds and changes the dynamics of every env.
    for kind in EnvKind::ALL {
        for family in Family::ALL {
            let v = family_variant(kind, family, 2.0).unwrap();
            assert_eq!(variant(&v.name).unwrap(), v);
            let (mut a, mut b) = (
                Env::new(Arc::new(base(kind))),
                Env::new(Arc::new(EnvModel::new(&v).unwrap())),
            );
            a.reset(1);
            let (q, qd) = (a.qpos().to_vec(), a.qvel().to_vec());
            b.reset_to(&q, &qd).unwrap();
            let mut diff = 0.0f64;
            for t in 0..20 {
                let act: Vec<f64> = (0..kind.act_dim())
                    .map(|i| if (t + i) % 2 == 0 { 0.9 } else { -0.8 })
                    .collect();
                let (x, y) = (a.step(&act).unwrap(), b.step(&act).unwrap());
                for (p, r) in x.obs.iter().zip(&y.obs) {
                    diff = diff.max((p - r).abs());
                }
            }
            assert!(diff > 1e-6, "{}: same dynamics as the source", v.name);
        }
    }
}

fn example() -> &'static Path {
    Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/examples/odrl-shifts.json"
    ))
}

/// A file under a fresh temporary directory.
fn temp_file(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "offdyn-variants-test-{}-{name}",
        std::process::id()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("variants.json");
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn the_example_file_loads_and_its_variants_resolve() {
    let reg = Registry::with_file(example()).unwrap();
    assert_eq!(reg.file(), Some(example()));
    assert!(reg.user_variants().len() >= 10);
    for u in reg.user_variants() {
        let v = reg.variant(&u.name).unwrap();
        assert_eq!(v, variant_in(&u.name, Some(example())).unwrap());
        EnvModel::new(&v).unwrap();
        // Not a built-in name.
        assert!(matches!(
            variant(&u.name),
            Err(EnvError::UnknownVariant { .. })
        ));
    }
    // Built-ins still resolve through a registry with a file.
    assert_eq!(
        reg.variant("hopper-foot-friction").unwrap(),
        variant("hopper-foot-friction").unwrap()
    );
    assert!(reg.names().iter().any(|n| n == "hopper-odrl-gravity-0.5"));
    let err = reg.variant("nope").unwrap_err().to_string();
    assert!(err.contains("hopper-odrl-gravity-0.5"), "{err}");
    // Without a file the user's names are unknown.
    assert!(variant_in("hopper-odrl-gravity-0.5", None).is_err());
}

#[test]
fn bad_files_are_refused_naming_the_file_the_variant_and_the_field() {
    let v = |name: &str, edits: &str| {
        format!(r#"{{"variants": [{{"name": "{name}", "base": "hopper", "edits": [{edits}]}}]}}"#)
    };
    let cases: Vec<(&str, String, Option<&str>, &str)> = vec![
        ("not-json", "{".into(), None, "EOF"),
        ("no-variants", r#"{"about": "x"}"#.into(), None, "variants"),
        ("empty", r#"{"variants": []}"#.into(), None, "empty"),
        (
            "top-field",
            r#"{"variants": [], "extra": 1}"#.into(),
            None,
            "extra",
        ),
        (
            "entry-field",
            r#"{"variants": [{"name": "hopper-x", "base": "hopper", "edit": []}]}"#.into(),
            Some("hopper-x"),
            "edit",
        ),
        (
            "no-name",
            r#"{"variants": [{"base": "hopper", "edits": []}]}"#.into(),
            Some("#0"),
            "name",
        ),
        (
            "bad-base",
            r#"{"variants": [{"name": "x", "base": "ant", "edits": []}]}"#.into(),
            Some("x"),
            "ant",
        ),
        (
            "bad-kind",
            v("hopper-x", r#"{"edit": "wind", "speed": 1}"#),
            Some("hopper-x"),
            "wind",
        ),
        (
            "edit-field",
            v("hopper-x", r#"{"edit": "friction_scale", "scal": 2}"#),
            Some("hopper-x"),
            "scal",
        ),
        (
            "bad-value",
            v("hopper-x", r#"{"edit": "friction_scale", "scale": -2}"#),
            Some("hopper-x"),
            "friction_scale.scale",
        ),
        (
            "unknown-geom",
            v(
                "hopper-x",
                r#"{"edit": "friction_scale", "scale": 2, "geoms": ["paw"]}"#,
            ),
            Some("hopper-x"),
            "paw",
        ),
        (
            "clash-builtin",
            v("hopper-foot-friction", ""),
            Some("hopper-foot-friction"),
            "name",
        ),
        (
            "clash-family",
            v("hopper-gravity-0.5", ""),
            Some("hopper-gravity-0.5"),
            "name",
        ),
        ("clash-gym", v("Hopper-v4", ""), Some("Hopper-v4"), "name"),
        ("bad-name", v("../x", ""), Some("../x"), "name"),
        (
            "twice",
            r#"{"variants": [{"name": "a", "base": "hopper", "edits": []}, {"name": "a", "base": "hopper", "edits": []}]}"#.into(),
            Some("a"),
            "twice",
        ),
    ];
    for (label, text, who, field) in cases {
        let path = temp_file(label, &text);
        let err = Registry::with_file(&path).unwrap_err();
        let msg = err.to_string();
        match &err {
            EnvError::VariantsFile {
                path: p, variant, ..
            } => {
                assert_eq!(p, &path, "{label}");
                match who {
                    Some(w) => assert!(
                        variant.as_deref().is_some_and(|v| v.contains(w)),
                        "{label}: {msg}"
                    ),
                    None => assert!(variant.is_none(), "{label}: {msg}"),
                }
            }
            other => panic!("{label}: not a VariantsFile error: {other}"),
        }
        assert!(msg.contains(&path.display().to_string()), "{label}: {msg}");
        assert!(msg.contains(field), "{label}: {msg} (wanted {field})");
        assert!(variant_in("x", Some(&path)).is_err());
    }
    let missing = Path::new("/nonexistent/variants.json");
    let err = Registry::with_file(missing).unwrap_err().to_string();
    assert!(err.contains("/nonexistent/variants.json"), "{err}");
}
