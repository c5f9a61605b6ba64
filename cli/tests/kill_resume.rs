//! Fault: `offdyn train` (Algorithm 1) killed with SIGKILL mid-run resumes from its last
//! checkpoint and then produces exactly the uninterrupted run's later results.
//!
//! Real things only: the `offdyn` binary, tiny datasets collected in real MuJoCo by the
//! committed policies, a real `kill -9` (`Child::kill`), real checkpoint files.

mod common;

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

use common::{collect_tiny_hopper, command, offdyn, text};
use serde_json::Value;

/// Every logged loss of a run, keyed by (stage, step).
fn losses(run: &Path) -> BTreeMap<(String, u64), f64> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .expect("metrics.jsonl")
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter_map(|v| {
            Some((
                (v["stage"].as_str()?.to_string(), v["step"].as_u64()?),
                v["loss"].as_f64()?,
            ))
        })
        .collect()
}

/// A tiny-preset config for `run` with a denoiser long enough to be killed in.
fn write_config(dir: &Path, data: &Path, run: &str) -> std::path::PathBuf {
    let o = offdyn(
        &[
            "train",
            "--env",
            "hopper-leg-size",
            "--source",
            data.join("hopper-medium-expert.hdf5").to_str().unwrap(),
            "--target",
            data.join("hopper-leg-size-target.hdf5").to_str().unwrap(),
            "--run-dir",
            run,
            "--preset",
            "tiny",
            "--denoiser-steps",
            "3000",
            "--print-config",
        ],
        dir,
    );
    assert!(o.status.success(), "print-config: {}", text(&o));
    let mut cfg: Value = serde_json::from_slice(&o.stdout).expect("a JSON config");
    cfg["checkpoint_every"] = Value::from(100);
    let path = dir.join(format!("{run}.json"));
    std::fs::write(&path, serde_json::to_vec_pretty(&cfg).unwrap()).unwrap();
    path
}

#[test]
fn training_killed_mid_run_resumes_to_the_uninterrupted_result() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let data = dir.join("data");
    collect_tiny_hopper(&data, dir);
    let cfg_a = write_config(dir, &data, "a");
    let cfg_b = write_config(dir, &data, "b");

    // The uninterrupted run.
    let o = offdyn(&["train", "--config", cfg_a.to_str().unwrap()], dir);
    assert!(o.status.success(), "train a: {}", text(&o));

    // The same config in another run directory, killed with SIGKILL once the denoiser has
    // written a checkpoint and trained on past it.
    let mut child = command(&["train", "--config", cfg_b.to_str().unwrap()], dir)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("train b starts");
    let state = dir.join("b/checkpoints/denoiser/state.json");
    let t0 = Instant::now();
    while !state.is_file() {
        assert!(
            child.try_wait().unwrap().is_none(),
            "train b ended before its first denoiser checkpoint"
        );
        assert!(t0.elapsed() < Duration::from_secs(300), "no checkpoint");
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(300));
    child.kill().expect("kill -9");
    child.wait().unwrap();
    let killed_at: Value = serde_json::from_slice(&std::fs::read(&state).unwrap()).unwrap();
    assert_eq!(
        killed_at["done"], false,
        "killed mid-run, not after the end"
    );
    assert!(
        !dir.join("b/bundle/manifest.json").exists(),
        "no bundle from a killed run"
    );

    // Resume to the end.
    let o = offdyn(&["train", "--config", cfg_b.to_str().unwrap()], dir);
    assert!(o.status.success(), "resume b: {}", text(&o));

    let (la, lb) = (losses(&dir.join("a")), losses(&dir.join("b")));
    let last_denoiser = la
        .keys()
        .filter(|(s, _)| s == "denoiser")
        .map(|(_, n)| *n)
        .max();
    assert_eq!(last_denoiser, Some(3000));
    let resumed_from = killed_at["step"].as_u64().unwrap();
    let later: Vec<_> = la
        .iter()
        .filter(|((s, n), _)| s == "denoiser" && *n > resumed_from)
        .collect();
    assert!(!later.is_empty());
    for ((stage, step), loss) in later {
        assert_eq!(
            lb.get(&(stage.clone(), *step)),
            Some(loss),
            "{stage} step {step} after resuming from step {resumed_from}"
        );
    }

    // The bundles ship the same weights (decoded tensors, not file bytes): the denoiser's
    // EMA and both context models.
    let device = Default::default();
    let parts = |run: &str| {
        offdyn_models::bundle::load_parts(&dir.join(run).join("bundle"), &device).expect("bundle")
    };
    let (a, b) = (parts("a"), parts("b"));
    use offdyn_models::params::collect_params;
    assert_eq!(collect_params(&a.unet), collect_params(&b.unet), "denoiser");
    assert_eq!(
        collect_params(&a.context.classifier),
        collect_params(&b.context.classifier),
        "classifier"
    );
    assert_eq!(
        collect_params(&a.context.inverse),
        collect_params(&b.context.inverse),
        "inverse model"
    );
}
