//! Public API behaviour: names, bad input, resets, parallel stepping, serde, scores.

use std::sync::Arc;

use offdyn_envs::*;

fn model(name: &str) -> Arc<EnvModel> {
    Arc::new(EnvModel::new(&variant(name).unwrap()).unwrap())
}

#[test]
fn every_registered_variant_builds_and_steps() {
    let names = variant_names();
    assert_eq!(names.len(), 12);
    for name in names {
        let mut env = Env::from_name(name).unwrap();
        let obs = env.reset(1);
        assert_eq!(obs.len(), env.obs_dim(), "{name}");
        let r = env.step(&vec![0.3; env.act_dim()]).unwrap();
        assert!(
            r.reward.is_finite() && r.obs.iter().all(|x| x.is_finite()),
            "{name}"
        );
    }
}

#[test]
fn unknown_name_lists_the_valid_names() {
    let err = variant("hopper-moon-gravity").unwrap_err();
    assert!(matches!(err, EnvError::UnknownVariant { .. }));
    let msg = err.to_string();
    assert!(msg.contains("hopper-moon-gravity"), "{msg}");
    for name in variant_names() {
        assert!(msg.contains(name), "{msg} lacks {name}");
    }
    assert!(msg.contains("halfcheetah-mass-<kg>"), "{msg}");
    assert!(Env::from_name("ant").is_err());
    let kind_err = "ant".parse::<EnvKind>().unwrap_err().to_string();
    assert!(
        kind_err.contains("hopper") && kind_err.contains("halfcheetah"),
        "{kind_err}"
    );
}

#[test]
fn names_and_kinds_parse() {
    assert_eq!("Hopper-v4".parse::<EnvKind>().unwrap(), EnvKind::Hopper);
    assert_eq!(
        "half_cheetah".parse::<EnvKind>().unwrap(),
        EnvKind::HalfCheetah
    );
    assert_eq!(
        variant("Walker2d-v4").unwrap(),
        Variant::source(EnvKind::Walker2d)
    );
    let v = variant("halfcheetah-mass-3.5").unwrap();
    assert_eq!(v.edits, vec![ParamEdit::TotalMass { mass: 3.5 }]);
    assert_eq!(v, halfcheetah_mass(3.5).unwrap());
    for k in EnvKind::ALL {
        assert_eq!(k.name().parse::<EnvKind>().unwrap(), k);
        assert_eq!(
            serde_json::to_string(&k).unwrap(),
            format!("\"{}\"", k.name())
        );
    }
}

#[test]
fn bad_actions_are_errors_and_leave_the_state_alone() {
    let mut env = Env::new(model("hopper"));
    env.reset(0);
    let before = (env.qpos().to_vec(), env.qvel().to_vec());
    for bad in [vec![0.0; 2], vec![0.0; 4], vec![]] {
        let e = env.step(&bad).unwrap_err();
        assert!(
            matches!(e, EnvError::ActionLength { got, expected: 3, .. } if got == bad.len()),
            "{e}"
        );
    }
    for x in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e300] {
        let e = env.step(&[0.0, x, 0.0]).unwrap_err();
        assert!(
            matches!(e, EnvError::ActionNotFinite { index: 1, .. }),
            "{e}"
        );
    }
    assert_eq!((env.qpos().to_vec(), env.qvel().to_vec()), before);
    assert_eq!(env.elapsed_steps(), 0);
    assert!(env.reset_to(&[0.0; 5], &[0.0; 6]).is_err());
    assert!(
        env.reset_to(&[0.0, 1.25, f64::NAN, 0.0, 0.0, 0.0], &[0.0; 6])
            .is_err()
    );
}

fn edit_err(kind: EnvKind, edit: ParamEdit) -> String {
    let v = Variant {
        name: "custom".into(),
        kind,
        edits: vec![edit],
    };
    EnvModel::new(&v).unwrap_err().to_string()
}

#[test]
fn invalid_edits_are_clear_errors() {
    // Each edit, and the parts its error message must name.
    let cases: Vec<(EnvKind, ParamEdit, &[&str])> = vec![
        (
            EnvKind::Hopper,
            ParamEdit::BodyMass {
                body: "wing".into(),
                mass: 1.0,
            },
            &["no body named \"wing\"", "torso", "foot"],
        ),
        (
            EnvKind::Hopper,
            ParamEdit::BodyMass {
                body: "torso".into(),
                mass: -1.0,
            },
            &["body_mass[torso]", "-1"],
        ),
        (
            EnvKind::Hopper,
            ParamEdit::BodyMass {
                body: "torso".into(),
                mass: f64::NAN,
            },
            &["NaN"],
        ),
        (
            EnvKind::Walker2d,
            ParamEdit::GeomFriction {
                geom: "foot".into(),
                sliding: 1.0,
            },
            &["no geom named \"foot\"", "foot_geom"],
        ),
        (
            EnvKind::Walker2d,
            ParamEdit::GeomSize {
                geom: "foot_geom".into(),
                index: 3,
                value: 0.1,
            },
            &["index 3"],
        ),
        (
            EnvKind::Walker2d,
            ParamEdit::GeomSize {
                geom: "foot_geom".into(),
                index: 0,
                value: 0.0,
            },
            &["geom_size[foot_geom][0]"],
        ),
        (
            EnvKind::HalfCheetah,
            ParamEdit::ActuatorCtrlRange {
                actuator: "bthigh".into(),
                low: 1.0,
                high: -1.0,
            },
            &["low < high"],
        ),
        (
            EnvKind::HalfCheetah,
            ParamEdit::JointStiffness {
                joint: "tail".into(),
                stiffness: 1.0,
            },
            &["joint", "bthigh"],
        ),
        (
            EnvKind::HalfCheetah,
            ParamEdit::DisableActuator {
                actuator: "nul\0name".into(),
            },
            &["actuator"],
        ),
        (
            EnvKind::HalfCheetah,
            ParamEdit::TotalMass { mass: 0.0 },
            &["total mass"],
        ),
    ];
    for (kind, edit, wants) in cases {
        let msg = edit_err(kind, edit);
        for want in wants {
            assert!(msg.contains(want), "{want:?} not in: {msg}");
        }
    }
    assert!(halfcheetah_mass(-3.0).is_err());
    assert!(halfcheetah_mass(f64::NAN).is_err());
    assert!(
        variant("halfcheetah-mass-heavy")
            .unwrap_err()
            .to_string()
            .contains("not a number")
    );
}

#[test]
fn general_edits_build_new_variants_without_new_code() {
    let v: Variant = serde_json::from_str(
        r#"{"name":"hopper-heavy-torso","kind":"hopper","edits":[
            {"edit":"body_mass","body":"torso","mass":5.0},
            {"edit":"actuator_gear","actuator":"leg_joint","gear":150.0}]}"#,
    )
    .unwrap();
    let m = EnvModel::new(&v).unwrap();
    let torso = m.id_of(Obj::Body, "torso").unwrap();
    assert_eq!(m.mj_model().body_mass()[torso], 5.0);
    let leg = m.id_of(Obj::Actuator, "leg_joint").unwrap();
    assert_eq!(m.mj_model().actuator_gear()[leg][0], 150.0);
    let back: Variant = serde_json::from_str(&serde_json::to_string(&v).unwrap()).unwrap();
    assert_eq!(back, v);
    // Unknown fields are rejected, not ignored.
    let bad = r#"{"name":"x","kind":"hopper","edits":[{"edit":"body_mass","body":"torso","mass":5.0,"scale":2}]}"#;
    assert!(serde_json::from_str::<Variant>(bad).is_err());
}

#[test]
fn registry_entries_have_rationales_and_docs_name_them() {
    let docs = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/variants.md"))
        .unwrap();
    for info in registry().unwrap() {
        assert!(!info.rationale.is_empty(), "{}", info.name);
        assert_eq!(
            info.edits.is_empty(),
            info.property == "source",
            "{}",
            info.name
        );
        assert!(
            docs.contains(&format!("`{}`", info.name)),
            "docs/variants.md does not name {}",
            info.name
        );
    }
}

#[test]
fn reset_is_seeded_and_follows_gymnasiums_noise() {
    for kind in EnvKind::ALL {
        let m = Arc::new(EnvModel::new(&Variant::source(kind)).unwrap());
        let qpos0 = m.mj_model().qpos0().to_vec();
        let mut env = Env::new(Arc::clone(&m));
        let a = env.reset(42);
        assert_eq!(a, env.reset(42), "{kind}: same seed, same start");
        assert_ne!(a, env.reset(43), "{kind}: other seed, other start");
        let (pos_bound, n) = if kind == EnvKind::HalfCheetah {
            (0.1, 300)
        } else {
            (5e-3, 300)
        };
        let (mut vel_sq, mut vel_n, mut pos_max) = (0.0, 0.0, 0.0f64);
        for seed in 0..n {
            env.reset(seed);
            for (q, q0) in env.qpos().iter().zip(&qpos0) {
                let d = q - q0;
                assert!(d.abs() < pos_bound, "{kind} seed {seed}: qpos noise {d}");
                pos_max = pos_max.max(d.abs());
            }
            for v in env.qvel() {
                if kind == EnvKind::HalfCheetah {
                    vel_sq += v * v;
                    vel_n += 1.0;
                } else {
                    assert!(v.abs() < 5e-3, "{kind} seed {seed}: qvel noise {v}");
                }
            }
        }
        assert!(
            pos_max > 0.9 * pos_bound,
            "{kind}: uniform noise should reach near its bound"
        );
        if kind == EnvKind::HalfCheetah {
            let std = (vel_sq / vel_n).sqrt();
            assert!(
                (std - 0.1).abs() < 0.01,
                "halfcheetah qvel noise std {std}, want 0.1"
            );
        }
        assert_eq!(env.elapsed_steps(), 0);
    }
}

#[test]
fn vec_env_matches_single_envs_and_checks_batches() {
    let m = model("walker2d-foot-length");
    let seeds: Vec<u64> = (0..5).collect();
    let actions: Vec<Vec<f64>> = (0..5).map(|i| vec![0.1 * i as f64 - 0.2; 6]).collect();
    let mut singles: Vec<Env> = (0..5).map(|_| Env::new(Arc::clone(&m))).collect();
    let want: Vec<StepResult> = singles
        .iter_mut()
        .zip(&seeds)
        .zip(&actions)
        .map(|((e, s), a)| {
            e.reset(*s);
            e.step(a).unwrap()
        })
        .collect();
    for threads in [1, 2, 3, 8] {
        let mut v = VecEnv::new(Arc::clone(&m), 5, threads);
        v.reset(&seeds).unwrap();
        assert_eq!(v.step(&actions).unwrap(), want, "threads {threads}");
    }
    let mut v = VecEnv::new(Arc::clone(&m), 5, 2);
    assert!(matches!(
        v.reset(&[1, 2]),
        Err(EnvError::BatchSize {
            envs: 5,
            got: 2,
            ..
        })
    ));
    assert!(v.step(&actions[..4]).is_err());
    let mut bad = actions.clone();
    bad[3][2] = f64::NAN;
    v.reset(&seeds).unwrap();
    assert!(v.step(&bad).is_err());
    assert!(
        v.envs().iter().all(|e| e.elapsed_steps() == 0),
        "no env may move on a bad batch"
    );
}

#[test]
fn time_limit_truncates_at_1000() {
    let mut env = Env::new(model("halfcheetah"));
    env.reset(0);
    for t in 1..=MAX_EPISODE_STEPS {
        let r = env.step(&[0.0; 6]).unwrap();
        assert!(!r.terminated);
        assert_eq!(r.truncated, t == MAX_EPISODE_STEPS, "step {t}");
    }
    env.reset(0);
    assert_eq!(env.elapsed_steps(), 0);
}

#[test]
fn hopper_terminates_when_it_falls_and_is_paid_on_that_step() {
    let mut env = Env::new(model("hopper"));
    env.reset(0);
    let mut steps = 0;
    // Hopper-v4: dt = frame_skip 4 x timestep 0.002; control cost 1e-3 * sum(a^2) = 3e-3.
    let dt = 4.0 * 0.002;
    loop {
        let x_before = env.qpos()[0];
        let r = env.step(&[1.0, -1.0, 1.0]).unwrap();
        let x_velocity = (env.qpos()[0] - x_before) / dt;
        steps += 1;
        // reward = x velocity + healthy reward 1.0 - control cost, on every step.
        let healthy_reward = r.reward - x_velocity + 3e-3;
        if r.terminated {
            // The healthy reward is paid on the terminating step too (v4 with
            // terminate_when_unhealthy), although the robot is no longer healthy.
            assert!(!env.is_healthy());
            assert!(
                (healthy_reward - 1.0).abs() < 1e-9,
                "terminating step paid a healthy reward of {healthy_reward}"
            );
            break;
        }
        assert!(
            (healthy_reward - 1.0).abs() < 1e-9,
            "step {steps}: {healthy_reward}"
        );
        assert!(steps < 1000, "hopper never fell");
    }
}

#[test]
fn normalized_score_uses_d4rl_constants() {
    // D4RL's REF_MIN_SCORE / REF_MAX_SCORE of the v2 locomotion datasets (d4rl/infos.py),
    // pinned: a wrong constant would move every score in every table.
    let pinned = [
        (EnvKind::Hopper, -20.272305, 3234.3),
        (EnvKind::HalfCheetah, -280.178953, 12135.0),
        (EnvKind::Walker2d, 1.629008, 4592.3),
    ];
    for (kind, lo, hi) in pinned {
        assert_eq!(reference_returns(kind), (lo, hi), "{kind:?}");
    }
    assert_eq!(EnvKind::ALL.len(), pinned.len());
    for kind in EnvKind::ALL {
        let (lo, hi) = reference_returns(kind);
        assert!(normalized_score(kind, lo).abs() < 1e-12);
        assert!((normalized_score(kind, hi) - 100.0).abs() < 1e-9);
        assert!((normalized_score(kind, (lo + hi) / 2.0) - 50.0).abs() < 1e-9);
    }
    assert!((normalized_score(EnvKind::Hopper, 3234.3) - 100.0).abs() < 1e-9);
    assert!((normalized_score(EnvKind::HalfCheetah, -280.178953)).abs() < 1e-12);
}

#[test]
fn half_cheetah_never_writes_mujoco_log() {
    // settotalmass in half_cheetah.xml makes MuJoCo warn; the warning must go to tracing.
    let _ = model("halfcheetah");
    let _ = model("halfcheetah-torso-size");
    assert!(
        !std::path::Path::new("MUJOCO_LOG.TXT").exists(),
        "MuJoCo wrote MUJOCO_LOG.TXT in {:?}",
        std::env::current_dir()
    );
}
