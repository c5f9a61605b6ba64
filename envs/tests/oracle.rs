//! The test oracle: replay Gymnasium's own v4 runs (recorded by
//! `scripts/oracle/make_fixtures.py` into `fixtures/gymnasium_v4.json`) and match every
//! observation and reward to 1e-9 and every termination / truncation flag exactly.

mod common;
use common::{TOL, assert_close};
use std::sync::Arc;

use offdyn_envs::{Env, EnvKind, EnvModel, Variant};
use serde::Deserialize;

#[derive(Deserialize)]
struct Fixture {
    gymnasium: String,
    mujoco: String,
    episodes: std::collections::BTreeMap<String, Vec<Episode>>,
    reference: std::collections::BTreeMap<String, Reference>,
    long: std::collections::BTreeMap<String, Long>,
}

#[derive(Deserialize)]
struct Episode {
    seed: u64,
    qpos: Vec<f64>,
    qvel: Vec<f64>,
    actions: Vec<Vec<f64>>,
    obs: Vec<Vec<f64>>,
    rewards: Vec<f64>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
}

#[derive(Deserialize)]
struct Reference {
    qpos: Vec<f64>,
    qvel: Vec<f64>,
    action: f64,
    reward: f64,
}

#[derive(Deserialize)]
struct Long {
    qpos: Vec<f64>,
    qvel: Vec<f64>,
    rewards: Vec<f64>,
    obs_every: usize,
    obs: Vec<Vec<f64>>,
    terminated_at: Option<usize>,
    truncated_at: Option<usize>,
}

fn fixture() -> Fixture {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/gymnasium_v4.json"
    );
    let text = std::fs::read_to_string(path).expect("fixture file");
    let f: Fixture = serde_json::from_str(&text).expect("fixture JSON");
    assert_eq!(f.mujoco, "3.17.0");
    assert!(f.gymnasium.starts_with("1."), "gymnasium {}", f.gymnasium);
    f
}

fn env_for(kind: EnvKind) -> Env {
    Env::new(Arc::new(EnvModel::new(&Variant::source(kind)).unwrap()))
}

fn replay(kind: EnvKind) {
    let f = fixture();
    let episodes = &f.episodes[kind.name()];
    let mut env = env_for(kind);
    let (mut steps, mut terminations, mut worst) = (0, 0, 0.0f64);
    for (e, ep) in episodes.iter().enumerate() {
        let obs0 = env.reset_to(&ep.qpos, &ep.qvel).unwrap();
        assert_eq!(obs0.len(), kind.obs_dim());
        for t in 0..ep.actions.len() {
            let what = format!("{} episode {e} (seed {}) step {t}", kind.name(), ep.seed);
            let r = env.step(&ep.actions[t]).unwrap();
            worst = worst.max(assert_close(&format!("{what} obs"), &r.obs, &ep.obs[t]));
            let dr = (r.reward - ep.rewards[t]).abs();
            assert!(
                dr <= TOL,
                "{what} reward: offdyn {} vs gymnasium {}",
                r.reward,
                ep.rewards[t]
            );
            worst = worst.max(dr);
            assert_eq!(r.terminated, ep.terminated[t], "{what} terminated");
            assert_eq!(r.truncated, ep.truncated[t], "{what} truncated");
            terminations += usize::from(r.terminated);
            steps += 1;
        }
    }
    assert!(
        steps >= 200,
        "{}: only {steps} steps in the fixture",
        kind.name()
    );
    if kind != EnvKind::HalfCheetah {
        assert!(
            terminations >= 1,
            "{}: fixture has no termination",
            kind.name()
        );
    }
    eprintln!(
        "{}: {steps} steps, {terminations} terminations, max |diff| {worst:e}",
        kind.name()
    );
}

#[test]
fn hopper_matches_gymnasium() {
    replay(EnvKind::Hopper);
}

#[test]
fn walker2d_matches_gymnasium() {
    replay(EnvKind::Walker2d);
}

#[test]
fn halfcheetah_matches_gymnasium() {
    replay(EnvKind::HalfCheetah);
}

/// HalfCheetah never terminates; Gymnasium's TimeLimit truncates it at step 1000.
#[test]
fn halfcheetah_long_episode_truncates_at_1000_like_gymnasium() {
    let f = fixture();
    let long = &f.long["halfcheetah"];
    let mut env = env_for(EnvKind::HalfCheetah);
    env.reset_to(&long.qpos, &long.qvel).unwrap();
    let mut checkpoints = long.obs.iter();
    for t in 0..long.rewards.len() {
        let a: Vec<f64> = (0..6)
            .map(|i| ((7 * t + 3 * i) % 11) as f64 / 5.0 - 1.0)
            .collect();
        let r = env.step(&a).unwrap();
        assert!(
            (r.reward - long.rewards[t]).abs() <= TOL,
            "step {t}: {} vs {}",
            r.reward,
            long.rewards[t]
        );
        assert_eq!(
            r.terminated,
            long.terminated_at == Some(t),
            "step {t} terminated"
        );
        assert_eq!(
            r.truncated,
            long.truncated_at == Some(t),
            "step {t} truncated"
        );
        if (t + 1) % long.obs_every == 0 {
            assert_close(
                &format!("step {t} obs"),
                &r.obs,
                checkpoints.next().unwrap(),
            );
        }
    }
    assert_eq!(long.truncated_at, Some(999));
    assert_eq!(env.elapsed_steps(), 1000);
}

/// Gymnasium 1.4.0's v4 envs on mujoco 3.17.0 (`scripts/oracle/make_fixtures.py`): `reset(seed=0)`,
/// then one step with every action component 0.5.
#[test]
fn reference_one_step_rewards() {
    let f = fixture();
    let expected = [
        (EnvKind::Hopper, 1.026081300718969),
        (EnvKind::Walker2d, 1.07146848828332),
        (EnvKind::HalfCheetah, 0.36456283752209606),
    ];
    for (kind, want) in expected {
        let rf = &f.reference[kind.name()];
        assert_eq!(
            rf.reward, want,
            "fixture disagrees with Gymnasium's reference reward"
        );
        let mut env = env_for(kind);
        env.reset_to(&rf.qpos, &rf.qvel).unwrap();
        let r = env.step(&vec![rf.action; kind.act_dim()]).unwrap();
        assert!(
            (r.reward - want).abs() <= TOL,
            "{kind}: {} vs {want}",
            r.reward
        );
        eprintln!("{kind}: reward {:?} (Gymnasium {want:?})", r.reward);
    }
}
