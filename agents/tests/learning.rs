//! Learning, not just running: behaviour cloning of the committed Hopper expert, trained for a
//! few seconds on a dataset the expert collects here, must beat the zero-action policy on
//! environment return in real MuJoCo, on fixed seeds, by a stated margin.

use std::path::Path;

use offdyn_agents::collect::{CollectConfig, collect};
use offdyn_agents::offline::{Algo, Mode, OfflineConfig, OfflinePolicy, train_offline};
use offdyn_agents::policy::Policy;
use offdyn_envs::{Env, variant};

/// Episode steps per rollout (the return is summed over at most this many).
const STEPS: usize = 300;
/// Reset seeds of the compared rollouts.
const SEEDS: [u64; 3] = [11, 12, 13];

/// Mean return of `act` over [`SEEDS`], each episode at most [`STEPS`] steps.
fn mean_return(act: &mut dyn FnMut(&[f64]) -> Vec<f64>) -> f64 {
    let mut total = 0.0;
    for &seed in &SEEDS {
        let mut env = Env::from_name("hopper").expect("hopper");
        let mut obs = env.reset(seed);
        for _ in 0..STEPS {
            let s = env.step(&act(&obs)).expect("step");
            total += s.reward;
            obs = s.obs;
            if s.terminated || s.truncated {
                break;
            }
        }
    }
    total / SEEDS.len() as f64
}

#[test]
fn behaviour_cloning_beats_the_zero_policy() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let expert = Policy::load(&root.join("policies/hopper-expert.ckpt")).expect("expert policy");
    let (data, _) = collect(
        &variant("hopper").expect("hopper"),
        &[(&expert, 3_000)],
        "test",
        &CollectConfig {
            seed: 5,
            n_envs: 4,
            threads: 1,
            revision: "test".into(),
        },
    )
    .expect("collect");

    let tmp = tempfile::tempdir().expect("tempdir");
    let mut cfg = OfflineConfig::cpu(Algo::Bc, Mode::Target, "hopper", 0);
    cfg.updates = 1_500;
    cfg.log_every = 500;
    cfg.checkpoint_every = 1_500;
    let summary = train_offline(tmp.path(), &cfg, &data, &data, None).expect("train");
    let bc = OfflinePolicy::load(&summary.policy.expect("policy")).expect("load");

    let zero = mean_return(&mut |_| vec![0.0; 3]);
    let cloned = mean_return(&mut |obs| {
        let s: Vec<f32> = obs.iter().map(|&v| v as f32).collect();
        bc.act(&s, None, 0)
            .expect("act")
            .into_iter()
            .map(f64::from)
            .collect()
    });
    let teacher = mean_return(&mut |obs| expert.act(&[obs.to_vec()]).remove(0));
    eprintln!(
        "mean return over {STEPS} steps: zero {zero:.1}, bc {cloned:.1}, expert {teacher:.1}"
    );
    // The margin: twice the zero policy's return and 300 more (about a hundred steps of the
    // expert's gait), well inside what the clone reaches and far outside the zero policy.
    assert!(
        cloned > 2.0 * zero && cloned > zero + 300.0,
        "bc {cloned:.1} does not beat the zero policy {zero:.1} by the margin (expert {teacher:.1})"
    );
}

/// Every committed behaviour policy still reaches the score its provenance records: its
/// deterministic evaluation on the recorded seeds (`POLICY_EVAL_SEED`, as `pick-policies`
/// evaluated it) returns the recorded returns, to 1e-6 relative.
#[test]
fn committed_policies_reach_their_recorded_scores() {
    use std::sync::Arc;

    use offdyn_agents::eval::evaluate;
    use offdyn_agents::policy::POLICY_EVAL_SEED;
    use offdyn_envs::EnvModel;

    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    for name in [
        "hopper-expert",
        "hopper-medium",
        "walker2d-expert",
        "walker2d-medium",
        "halfcheetah-expert",
        "halfcheetah-medium",
    ] {
        let ckpt = root.join(format!("policies/{name}.ckpt"));
        let policy = Policy::load(&ckpt).expect("policy");
        let meta: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(root.join(format!("policies/{name}.json"))).expect("json"),
        )
        .expect("json");
        let recorded: Vec<f64> = meta["eval"]["returns"]
            .as_array()
            .expect("returns")
            .iter()
            .map(|v| v.as_f64().expect("number"))
            .collect();
        let seeds: Vec<u64> = (0..recorded.len() as u64)
            .map(|i| POLICY_EVAL_SEED + i)
            .collect();
        let model = Arc::new(EnvModel::new(&variant(&policy.provenance.env).unwrap()).unwrap());
        let stats = evaluate(policy.actor(), &model, &seeds, 2).expect("evaluate");
        assert_eq!(stats.returns.len(), recorded.len(), "{name}");
        for (got, want) in stats.returns.iter().zip(&recorded) {
            assert!(
                (got - want).abs() <= 1e-6 * want.abs().max(1.0),
                "{name}: return {got} where the provenance records {want}"
            );
        }
    }
}
