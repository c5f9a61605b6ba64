//! Each of the nine Table 1 variants changes the dynamics, and changes exactly the parameter
//! it names (plus, for size and mass edits, the masses and inertias MuJoCo derives from it).

use std::collections::BTreeMap;
use std::sync::Arc;

use offdyn_envs::{Env, EnvKind, EnvModel, Obj, Variant, table1_names, variant};

/// The rows of a MuJoCo array field, flattened.
fn flat<R: AsRef<[f64]>>(rows: &[R]) -> Vec<f64> {
    rows.iter().flat_map(|r| r.as_ref()).copied().collect()
}

/// Flattened copies of the model fields an edit could touch.
fn snapshot(m: &EnvModel) -> BTreeMap<&'static str, Vec<f64>> {
    let mj = m.mj_model();
    let mut s = BTreeMap::new();
    s.insert("body_mass", mj.body_mass().to_vec());
    s.insert("body_inertia", flat(mj.body_inertia()));
    s.insert("body_pos", flat(mj.body_pos()));
    s.insert("body_ipos", flat(mj.body_ipos()));
    s.insert("geom_size", flat(mj.geom_size()));
    s.insert("geom_pos", flat(mj.geom_pos()));
    s.insert("geom_friction", flat(mj.geom_friction()));
    s.insert("actuator_gear", flat(mj.actuator_gear()));
    s.insert("actuator_ctrlrange", flat(mj.actuator_ctrlrange()));
    s.insert("jnt_stiffness", mj.jnt_stiffness().to_vec());
    s.insert("jnt_range", flat(mj.jnt_range()));
    s.insert("dof_damping", mj.dof_damping().to_vec());
    s.insert("dof_armature", mj.dof_armature().to_vec());
    s.insert("qpos0", mj.qpos0().to_vec());
    s.insert("timestep", vec![mj.opt().timestep]);
    s.insert("gravity", mj.opt().gravity.to_vec());
    s
}

/// What a variant may change: exact new values at (field, flat index), and fields that are
/// derived from the edit and may change anywhere (`*`) or only on one body (`body:<name>`).
struct Expect {
    name: &'static str,
    set: Vec<(&'static str, Obj, &'static str, usize, usize, f64)>, // field, object, name, stride, k, value
    derived: Vec<(&'static str, Option<&'static str>)>,             // field, only this body
}

fn cases() -> Vec<Expect> {
    use Obj::*;
    let mut ctrl = Vec::new();
    for a in ["bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot"] {
        ctrl.push(("actuator_ctrlrange", Actuator, a, 2, 0, -0.5));
        ctrl.push(("actuator_ctrlrange", Actuator, a, 2, 1, 0.5));
    }
    vec![
        // Total mass: checked separately (every body scales by 0.5).
        Expect {
            name: "halfcheetah-total-mass",
            set: vec![],
            derived: vec![("body_mass", None), ("body_inertia", None)],
        },
        Expect {
            name: "halfcheetah-torso-size",
            set: vec![("geom_size", Geom, "torso", 3, 0, 0.092)],
            // settotalmass keeps the sum at 14, so every body's mass is rescaled; the torso's
            // centre of mass moves with the heavier torso geom.
            derived: vec![
                ("body_mass", None),
                ("body_inertia", None),
                ("body_ipos", Some("torso")),
            ],
        },
        Expect {
            name: "halfcheetah-control-range",
            set: ctrl,
            derived: vec![],
        },
        // Gear entries 1..6 of a motor are 0 already; entry 0 (the joint torque) goes to zero.
        Expect {
            name: "walker2d-thigh-action",
            set: vec![("actuator_gear", Actuator, "thigh_joint", 6, 0, 0.0)],
            derived: vec![],
        },
        Expect {
            name: "walker2d-foot-gear",
            set: vec![("actuator_gear", Actuator, "foot_joint", 6, 0, 70.0)],
            derived: vec![],
        },
        Expect {
            name: "walker2d-foot-length",
            set: vec![("geom_size", Geom, "foot_geom", 3, 1, 0.25)],
            derived: vec![("body_mass", Some("foot")), ("body_inertia", Some("foot"))],
        },
        Expect {
            name: "hopper-foot-friction",
            set: vec![("geom_friction", Geom, "foot_geom", 3, 0, 1.7)],
            derived: vec![],
        },
        Expect {
            name: "hopper-torso-stiffness",
            set: vec![("jnt_stiffness", Joint, "rooty", 1, 0, 3.0)],
            derived: vec![],
        },
        Expect {
            name: "hopper-leg-size",
            set: vec![("geom_size", Geom, "leg_geom", 3, 0, 0.04 * 4.0 / 3.0)],
            derived: vec![("body_mass", Some("leg")), ("body_inertia", Some("leg"))],
        },
    ]
}

#[test]
fn the_cases_cover_all_nine_table1_variants() {
    let mut names: Vec<_> = cases().iter().map(|c| c.name).collect();
    names.sort();
    let mut table = table1_names();
    table.sort();
    assert_eq!(names, table);
    assert_eq!(table.len(), 9);
}

#[test]
fn each_variant_changes_exactly_the_parameter_it_names() {
    for case in cases() {
        let v = variant(case.name).unwrap();
        let src = EnvModel::new(&Variant::source(v.kind)).unwrap();
        let tgt = EnvModel::new(&v).unwrap();
        let (a, b) = (snapshot(&src), snapshot(&tgt));
        let mut expected: BTreeMap<(&str, usize), f64> = BTreeMap::new();
        for &(field, obj, name, stride, k, value) in &case.set {
            let id = tgt
                .id_of(obj, name)
                .unwrap_or_else(|| panic!("{}: no {name}", case.name));
            expected.insert((field, id * stride + k), value);
        }
        let mut changed = 0;
        for (field, before) in &a {
            let after = &b[field];
            assert_eq!(before.len(), after.len(), "{}: {field} length", case.name);
            let stride = before.len() / usize::max(1, src.mj_model().nbody() as usize);
            for i in 0..before.len() {
                if let Some(&want) = expected.get(&(field, i)) {
                    assert_eq!(after[i], want, "{}: {field}[{i}]", case.name);
                    assert_ne!(
                        before[i], want,
                        "{}: {field}[{i}] was already {want}",
                        case.name
                    );
                    changed += 1;
                    continue;
                }
                let derived = case.derived.iter().find(|(f, _)| f == field);
                let allowed = match derived {
                    Some((_, None)) => true,
                    Some((_, Some(body))) => src.id_of(Obj::Body, body) == Some(i / stride),
                    None => false,
                };
                if !allowed {
                    assert_eq!(
                        before[i].to_bits(),
                        after[i].to_bits(),
                        "{}: {field}[{i}] changed",
                        case.name
                    );
                }
            }
        }
        assert_eq!(changed, expected.len(), "{}", case.name);
        // Derived fields listed for a geometry edit really do change (the recompile ran).
        for (field, body) in &case.derived {
            if let Some(body) = body {
                let id = src.id_of(Obj::Body, body).unwrap();
                let stride = a[field].len() / src.mj_model().nbody() as usize;
                assert_ne!(
                    a[field][id * stride..(id + 1) * stride],
                    b[field][id * stride..(id + 1) * stride],
                    "{}: {field} of {body}",
                    case.name
                );
            }
        }
    }
}

#[test]
fn total_mass_scales_every_body_and_reruns_set_const() {
    let src = EnvModel::new(&Variant::source(EnvKind::HalfCheetah)).unwrap();
    let tgt = EnvModel::new(&variant("halfcheetah-total-mass").unwrap()).unwrap();
    let (ms, mt) = (src.mj_model().body_mass(), tgt.mj_model().body_mass());
    assert!((ms.iter().sum::<f64>() - 14.0).abs() < 1e-9);
    assert!((mt.iter().sum::<f64>() - 7.0).abs() < 1e-9);
    for (i, (s, t)) in ms.iter().zip(mt).enumerate().skip(1) {
        assert!((t / s - 0.5).abs() < 1e-12, "body {i}: {s} -> {t}");
    }
    let (is, it) = (src.mj_model().body_inertia(), tgt.mj_model().body_inertia());
    for (i, (s, t)) in is.iter().zip(it).enumerate().skip(1) {
        for k in 0..3 {
            assert!(
                (t[k] / s[k] - 0.5).abs() < 1e-12,
                "body {i} inertia {s:?} -> {t:?}"
            );
        }
    }
    // body_subtreemass is derived by mj_setConst: it must follow the new masses.
    let torso = tgt.id_of(Obj::Body, "torso").unwrap();
    assert!((tgt.mj_model().body_subtreemass()[torso] - 7.0).abs() < 1e-9);
    // The continuous family gives the same model at 7 kg.
    let cont = EnvModel::new(&offdyn_envs::halfcheetah_mass(7.0).unwrap()).unwrap();
    assert_eq!(cont.mj_model().body_mass(), tgt.mj_model().body_mass());
}

/// Step source and target from the same state with the same actions; the states must differ.
#[test]
fn each_variant_changes_the_dynamics() {
    for name in table1_names() {
        let v = variant(name).unwrap();
        let kind = v.kind;
        let mut src = Env::new(Arc::new(EnvModel::new(&Variant::source(kind)).unwrap()));
        let mut tgt = Env::new(Arc::new(EnvModel::new(&v).unwrap()));
        src.reset(3);
        let (qpos, qvel) = (src.qpos().to_vec(), src.qvel().to_vec());
        tgt.reset_to(&qpos, &qvel).unwrap();
        src.reset_to(&qpos, &qvel).unwrap();
        // Large alternating actions: beyond +-0.5 so the control range matters, on every
        // actuator so a disabled or weakened one matters.
        let mut max_diff = 0.0f64;
        for t in 0..10 {
            let a: Vec<f64> = (0..kind.act_dim())
                .map(|i| if (t + i) % 2 == 0 { 0.9 } else { -0.8 })
                .collect();
            let (rs, rt) = (src.step(&a).unwrap(), tgt.step(&a).unwrap());
            for (x, y) in rs.obs.iter().zip(&rt.obs) {
                max_diff = max_diff.max((x - y).abs());
            }
        }
        assert!(
            max_diff > 1e-6,
            "{name}: next states equal the source's (max diff {max_diff:e})"
        );
        eprintln!("{name}: max |obs diff| after 10 steps {max_diff:.3e}");
    }
}

/// Each base name of the registry (`hopper`, `walker2d`, `halfcheetah`: the source side of
/// every Table 1 setting) is the unedited model: the same compiled fields as a variant built
/// with no edits, and the same 20-step rollout, bit for bit.
#[test]
fn source_variants_equal_the_base_models() {
    for kind in EnvKind::ALL {
        let named = EnvModel::new(&variant(kind.name()).unwrap()).unwrap();
        assert!(named.variant().is_source());
        assert!(
            named.variant().edits.is_empty(),
            "{kind:?}: a source has no edits"
        );
        assert_eq!(named.kind(), kind);
        assert_eq!(named.mj_model().nu() as usize, kind.act_dim());
        let (nq, nv) = (
            named.mj_model().nq() as usize,
            named.mj_model().nv() as usize,
        );
        assert_eq!(nq - 1 + nv, kind.obs_dim());
        let base = EnvModel::new(&Variant::source(kind)).unwrap();
        assert_eq!(
            snapshot(&named),
            snapshot(&base),
            "{kind:?}: compiled fields"
        );
        let (mut a, mut b) = (Env::new(Arc::new(named)), Env::new(Arc::new(base)));
        assert_eq!(a.reset(3), b.reset(3));
        for t in 0..20 {
            let act: Vec<f64> = (0..kind.act_dim())
                .map(|i| ((t * 7 + i * 3) % 11) as f64 / 5.5 - 1.0)
                .collect();
            let (x, y) = (a.step(&act).unwrap(), b.step(&act).unwrap());
            assert_eq!(x.obs, y.obs, "{kind:?}: step {t}");
            assert_eq!(x.reward, y.reward, "{kind:?}: step {t}");
        }
    }
}
