//! The oracle of every edit kind a variants file can use: Gymnasium's v4 envs with the same
//! edits applied by MuJoCo's Python bindings (`scripts/oracle/make_fixtures_edits.py`, from
//! the variants of `envs/examples/odrl-shifts.json`), replayed here: the compiled fields the
//! edits touch and every observation and reward to 1e-9, every flag exactly.

mod common;
use common::assert_close;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::sync::Arc;

use offdyn_envs::{Env, EnvKind, EnvModel, ParamEdit, Registry, Variant};
use serde::Deserialize;

#[derive(Deserialize)]
struct Fixture {
    gymnasium: String,
    mujoco: String,
    variants: Vec<FixtureVariant>,
}

#[derive(Deserialize)]
struct FixtureVariant {
    name: String,
    base: EnvKind,
    edits: Vec<ParamEdit>,
    model: BTreeMap<String, Vec<f64>>,
    episodes: Vec<Episode>,
}

#[derive(Deserialize)]
struct Episode {
    qpos: Vec<f64>,
    qvel: Vec<f64>,
    actions: Vec<Vec<f64>>,
    obs: Vec<Vec<f64>>,
    rewards: Vec<f64>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
}

fn fixture() -> Fixture {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/gymnasium_v4_edits.json"
    );
    let f: Fixture =
        serde_json::from_str(&std::fs::read_to_string(path).expect("fixture file")).unwrap();
    assert_eq!(f.mujoco, "3.17.0");
    assert!(f.gymnasium.starts_with("1."), "gymnasium {}", f.gymnasium);
    f
}

fn example() -> &'static Path {
    Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/examples/odrl-shifts.json"
    ))
}

fn flat<R: AsRef<[f64]>>(rows: &[R]) -> Vec<f64> {
    rows.iter().flat_map(|r| r.as_ref()).copied().collect()
}

fn fields(m: &EnvModel) -> BTreeMap<String, Vec<f64>> {
    let mj = m.mj_model();
    let mut s = BTreeMap::new();
    s.insert("gravity".into(), mj.opt().gravity.to_vec());
    s.insert("geom_friction".into(), flat(mj.geom_friction()));
    s.insert("geom_size".into(), flat(mj.geom_size()));
    s.insert("body_mass".into(), mj.body_mass().to_vec());
    s.insert("body_inertia".into(), flat(mj.body_inertia()));
    s.insert("dof_damping".into(), mj.dof_damping().to_vec());
    s.insert("dof_armature".into(), mj.dof_armature().to_vec());
    s.insert("actuator_gear".into(), flat(mj.actuator_gear()));
    s.insert("jnt_range".into(), flat(mj.jnt_range()));
    s.insert(
        "jnt_limited".into(),
        mj.jnt_limited()
            .iter()
            .map(|&b| f64::from(u8::from(b)))
            .collect(),
    );
    s
}

#[test]
fn every_edit_kind_matches_gymnasium_with_the_same_edit() {
    let f = fixture();
    let mut per_kind: BTreeMap<&'static str, f64> = BTreeMap::new();
    let mut steps = 0;
    for fv in &f.variants {
        let v = Variant {
            name: fv.name.clone(),
            kind: fv.base,
            edits: fv.edits.clone(),
        };
        let model = Arc::new(EnvModel::new(&v).unwrap());
        let mut worst = 0.0f64;
        let ours = fields(&model);
        for (field, want) in &fv.model {
            worst = worst.max(assert_close(
                &format!("{}: {field}", fv.name),
                &ours[field],
                want,
            ));
        }
        let mut env = Env::new(Arc::clone(&model));
        for (e, ep) in fv.episodes.iter().enumerate() {
            env.reset_to(&ep.qpos, &ep.qvel).unwrap();
            for t in 0..ep.actions.len() {
                let what = format!("{} episode {e} step {t}", fv.name);
                let r = env.step(&ep.actions[t]).unwrap();
                worst = worst.max(assert_close(&format!("{what} obs"), &r.obs, &ep.obs[t]));
                worst = worst.max(assert_close(
                    &format!("{what} reward"),
                    &[r.reward],
                    &[ep.rewards[t]],
                ));
                assert_eq!(r.terminated, ep.terminated[t], "{what} terminated");
                assert_eq!(r.truncated, ep.truncated[t], "{what} truncated");
                steps += 1;
            }
        }
        for e in &fv.edits {
            let w = per_kind.entry(e.kind_name()).or_insert(0.0);
            *w = w.max(worst);
        }
        eprintln!("{}: max |diff| {worst:e}", fv.name);
    }
    for (kind, w) in &per_kind {
        eprintln!("edit kind {kind}: max |diff| {w:e}");
    }
    let kinds: BTreeSet<_> = per_kind.keys().copied().collect();
    for want in [
        "gravity",
        "friction_scale",
        "mass_scale",
        "joint_damping",
        "joint_armature",
        "gear_scale",
        "geom_size_scale",
        "joint_range",
    ] {
        assert!(kinds.contains(want), "the fixture has no {want} edit");
    }
    assert!(steps >= 1000, "only {steps} steps in the fixture");
}

/// The fixture was made from the example file as it is now.
#[test]
fn the_fixture_replays_the_example_file() {
    let f = fixture();
    let reg = Registry::with_file(example()).unwrap();
    let names: Vec<_> = reg.user_variants().iter().map(|u| u.name.clone()).collect();
    let recorded: Vec<_> = f.variants.iter().map(|v| v.name.clone()).collect();
    assert_eq!(
        names, recorded,
        "rerun scripts/oracle/make_fixtures_edits.py"
    );
    for fv in &f.variants {
        let v = reg.variant(&fv.name).unwrap();
        assert_eq!(v.kind, fv.base, "{}", fv.name);
        assert_eq!(v.edits, fv.edits, "{}: rerun the fixture script", fv.name);
    }
}
