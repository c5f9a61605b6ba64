//! The training loop, resume, policy picking and dataset collection, end to end on a tiny
//! budget in real MuJoCo Hopper, with real files.

use offdyn_agents::collect::{CollectConfig, collect};
use offdyn_agents::policy::{Policy, pick_policies};
use offdyn_agents::train::{LogRecord, RunDir, TrainConfig, read_log, train};
use offdyn_envs::variant;

fn tiny(total: u64) -> TrainConfig {
    let mut c = TrainConfig::new("hopper", total, 3);
    c.sac.hidden = vec![32, 32];
    c.sac.batch_size = 32;
    c.sac.warmup_steps = 100;
    c.eval_every = 100;
    c.eval_episodes = 1;
    c.checkpoint_every = 100;
    c
}

#[test]
fn train_resume_pick_and_collect_deterministically() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");

    // First session: 200 steps. Second: resume to 300 without redoing steps.
    let s1 = train(&run, &tiny(200), &mut |_| {}).unwrap();
    assert_eq!((s1.steps, s1.steps_this_call), (200, 200));
    let s2 = train(&run, &tiny(300), &mut |_| {}).unwrap();
    assert_eq!((s2.steps, s2.steps_this_call), (300, 100));
    let log = read_log(&RunDir::new(&run).log()).unwrap();
    let eval_steps: Vec<u64> = log
        .iter()
        .filter_map(|r| match r {
            LogRecord::Eval { step, .. } => Some(*step),
            _ => None,
        })
        .collect();
    assert_eq!(eval_steps, vec![100, 200, 300]);
    let ep_steps: Vec<u64> = log
        .iter()
        .filter_map(|r| match r {
            LogRecord::Episode { step, .. } => Some(*step),
            _ => None,
        })
        .collect();
    assert!(ep_steps.windows(2).all(|w| w[0] < w[1]), "{ep_steps:?}");
    assert!(RunDir::new(&run).curve().is_file());

    // A different run in the same directory is refused.
    let mut other = tiny(300);
    other.seed = 4;
    let err = train(&run, &other, &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("different run"), "{err}");

    // Pick and reload policies.
    let pol = dir.path().join("policies");
    let provs = pick_policies(&run, &pol, 1, "test-rev", "test").unwrap();
    assert_eq!(provs.len(), 2);
    let expert = Policy::load(&pol.join("hopper-expert.ckpt")).unwrap();
    let medium = Policy::load(&pol.join("hopper-medium.ckpt")).unwrap();
    assert_eq!(expert.provenance.revision, "test-rev");
    assert_eq!(expert.provenance.hidden, vec![32, 32]);

    // Collect twice with the same seed: same bytes; another seed: different bytes.
    let v = variant("hopper").unwrap();
    let cfg = |seed, revision: &str| CollectConfig {
        seed,
        n_envs: 3,
        threads: 2,
        revision: revision.into(),
    };
    let write_at = |seed: u64, name: &str, revision: &str| {
        let (ds, stats) = collect(
            &v,
            &[(&medium, 150), (&expert, 150)],
            "source-medium-expert",
            &cfg(seed, revision),
        )
        .unwrap();
        assert_eq!(ds.len(), 300);
        assert_eq!(stats.len(), 2);
        assert_eq!(ds.obs_dim, 11);
        assert!(ds.terminals.iter().zip(&ds.timeouts).all(|(t, o)| !(t & o)));
        // Each segment ends an episode (its last transition is flagged).
        assert!(ds.terminals[149] || ds.timeouts[149]);
        assert!(ds.terminals[299] || ds.timeouts[299]);
        // next_observations continue observations inside an episode.
        for i in 0..299 {
            if !(ds.terminals[i] || ds.timeouts[i]) {
                assert_eq!(ds.next_obs(i), ds.obs(i + 1), "row {i}");
            }
        }
        let p = dir.path().join(name);
        offdyn_data::write_hdf5(&ds, &p).unwrap();
        let back = offdyn_data::read_hdf5(&p).unwrap();
        assert_eq!(back.observations, ds.observations);
        assert_eq!(back.metadata["env"], "hopper");
        assert_eq!(back.content_sha256(), ds.content_sha256());
        (std::fs::read(&p).unwrap(), ds.content_sha256())
    };
    let write = |seed: u64, name: &str| write_at(seed, name, "test-rev");
    let a = write(11, "a.hdf5");
    let b = write(11, "b.hdf5");
    let c = write(12, "c.hdf5");
    assert_eq!(a, b, "same seed must give the same bytes");
    assert_ne!(a.0, c.0, "a different seed must give different data");
    assert_ne!(
        a.1, c.1,
        "a different seed must give a different content hash"
    );
    // Collected by another revision of the code: the file's bytes differ (the revision is in
    // its metadata), the content hash a bundle's provenance records does not.
    let d = write_at(11, "d.hdf5", "another-rev");
    assert_ne!(a.0, d.0);
    assert_eq!(
        a.1, d.1,
        "the content hash must not depend on the collector's revision"
    );
}

#[test]
fn missing_policy_file_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let err = Policy::load(&dir.path().join("nope.ckpt"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("nope.json"), "{err}");
}
