//! The experiment grid's Kubernetes Indexed Job, run here: two indices of a tiny grid through
//! the exact command and arguments of `deploy/k8s/experiment/experiment-job.yaml`, the way the
//! kubelet would start its pods (the completion index substituted for `$(GRID_INDEX)`, the
//! working directory set to the shared runs volume), then `offdyn report` over the shared
//! directory, as the cluster's report step does.
//!
//! Real things only: the real `offdyn` binary, datasets collected by it with the committed
//! behaviour policies in real MuJoCo, and each run served and evaluated through the real
//! planning service on a loopback port.

mod common;

use std::process::Output;

use common::{collect_tiny_hopper, offdyn, repo_root, text};
use serde_json::Value;

/// The run container of the Job manifest: `(command, args, workingDir, the env var the index
/// comes from)`.
fn job_container() -> (Vec<String>, Vec<String>, String, String) {
    let path = repo_root().join("deploy/k8s/experiment/experiment-job.yaml");
    let yaml = std::fs::read_to_string(&path).expect("the Job manifest exists");
    let doc: Value = serde_yaml_ng::from_str(&yaml).expect("the Job manifest is YAML");
    assert_eq!(doc["kind"], "Job");
    assert_eq!(doc["spec"]["completionMode"], "Indexed");
    let c = &doc["spec"]["template"]["spec"]["containers"][0];
    let strings = |v: &Value| -> Vec<String> {
        v.as_array()
            .expect("a list of strings")
            .iter()
            .map(|s| s.as_str().expect("a string").to_string())
            .collect()
    };
    let index_var = c["env"]
        .as_array()
        .expect("env")
        .iter()
        .find(|e| {
            e["valueFrom"]["fieldRef"]["fieldPath"]
                .as_str()
                .is_some_and(|p| p.contains("job-completion-index"))
        })
        .and_then(|e| e["name"].as_str())
        .expect("an env var carries the completion index")
        .to_string();
    (
        strings(&c["command"]),
        strings(&c["args"]),
        c["workingDir"].as_str().expect("workingDir").to_string(),
        index_var,
    )
}

/// The grid file path and the runs directory the manifest's arguments name.
fn arg_after<'a>(args: &'a [String], flag: &str) -> &'a str {
    let i = args
        .iter()
        .position(|a| a == flag)
        .unwrap_or_else(|| panic!("the Job's args have {flag}"));
    &args[i + 1]
}

#[test]
fn two_indices_of_the_indexed_job_run_locally_and_report() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    let data = root.join("datasets");
    let runs = root.join("runs");
    std::fs::create_dir_all(&runs).unwrap();
    let data_s = data.to_str().unwrap();

    // Tiny datasets from the committed hopper policies (real MuJoCo).
    collect_tiny_hopper(&data, root);

    // A two-run grid at the tiny budget, in the place the ConfigMap would mount it.
    let grid_path = root.join("grid.json");
    let grid = serde_json::json!({
        "name": "job-check",
        "about": "two runs of the Indexed Job, run locally by cli/tests/grid_job.rs",
        "budget": "tiny",
        "datasets_dir": data_s,
        "blocks": [
            {"settings": ["hopper-leg-size"], "methods": ["bcq-ft", "ours"], "seeds": [0]}
        ]
    });
    std::fs::write(&grid_path, serde_json::to_vec_pretty(&grid).unwrap()).unwrap();

    let (command, args, working_dir, index_var) = job_container();
    assert!(
        command[0].ends_with("/offdyn"),
        "the Job runs the offdyn binary: {command:?}"
    );
    let grid_in_job = arg_after(&args, "--grid").to_string();
    let runs_in_job = arg_after(&args, "--runs-dir").to_string();
    assert_eq!(
        runs_in_job, working_dir,
        "the runs volume is the working directory"
    );
    let index_ref = format!("$({index_var})");
    assert!(
        args.contains(&index_ref),
        "--index comes from {index_ref}: {args:?}"
    );

    // What the kubelet does for the pod of completion index `i`, with the volumes mapped to
    // local directories.
    let pod = |i: usize| -> Output {
        let local: Vec<String> = args
            .iter()
            .map(|a| {
                if *a == index_ref {
                    i.to_string()
                } else if *a == grid_in_job {
                    grid_path.to_string_lossy().into_owned()
                } else if *a == runs_in_job {
                    runs.to_string_lossy().into_owned()
                } else {
                    a.clone()
                }
            })
            .collect();
        let local: Vec<&str> = local.iter().map(String::as_str).collect();
        offdyn(&local, &runs)
    };

    let mut summaries = Vec::new();
    for i in 0..2 {
        let o = pod(i);
        assert!(o.status.success(), "index {i}: {}", text(&o));
        let list = offdyn(
            &[
                "experiment",
                "list",
                "--grid",
                grid_path.to_str().unwrap(),
                "--runs-dir",
                runs.to_str().unwrap(),
            ],
            root,
        );
        assert!(list.status.success(), "list: {}", text(&list));
        summaries.push(runs.join(match i {
            0 => "hopper-leg-size__bcq-ft__seed0",
            _ => "hopper-leg-size__ours__seed0",
        }));
    }
    for (dir, kind) in summaries.iter().zip(["policy", "diffusion_planner"]) {
        let s: Value =
            serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
        assert_eq!(s["served_kind"], kind, "{}: {s}", dir.display());
        assert!(
            s["episodes_completed"].as_u64().is_some_and(|n| n > 0)
                && s["normalized_score"]["mean"]
                    .as_f64()
                    .is_some_and(f64::is_finite),
            "{}: completed episodes and a normalized score: {s}",
            dir.display()
        );
    }

    // A pod restarted on a finished index (backoffLimitPerIndex) changes nothing.
    let before = std::fs::read(summaries[0].join("summary.json")).unwrap();
    let again = pod(0);
    assert!(again.status.success(), "index 0 again: {}", text(&again));
    assert_eq!(
        before,
        std::fs::read(summaries[0].join("summary.json")).unwrap()
    );

    // An index past the grid is a clear failure, as a bad `completions` would be.
    let past = pod(2);
    assert!(!past.status.success(), "index 2 of 2 must fail");
    assert!(
        text(&past).contains("out of range"),
        "the error says why: {}",
        text(&past)
    );

    // The cluster's report step over the shared directory.
    let out = root.join("results.md");
    let o = offdyn(
        &[
            "report",
            "--runs-dir",
            runs.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--grid",
            grid_path.to_str().unwrap(),
        ],
        root,
    );
    assert!(o.status.success(), "report: {}", text(&o));
    let md = std::fs::read_to_string(&out).unwrap();
    assert!(md.contains("2 run(s) finished"), "{md}");
}
