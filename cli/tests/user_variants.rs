//! `--variants FILE`: a user's variant collected end to end in real MuJoCo by the committed
//! policies (`offdyn collect`), trained on (`offdyn train`) and run as a grid's setting
//! (`offdyn experiment`: trained, served and evaluated in the variant); a bad variants file
//! refused before anything is written.

mod common;

use std::path::{Path, PathBuf};

use common::{collect_tiny_hopper_sets, offdyn, repo_root, text};

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("offdyn-cli-variants-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn collect_writes_a_dataset_of_a_user_variant() {
    let dir = scratch("ok");
    let data = dir.join("data");
    let file = repo_root().join("envs/examples/odrl-shifts.json");
    let policies = repo_root().join("policies");
    for name in [
        "hopper-odrl-gravity-0.5",
        "hopper-odrl-friction-2.0",
        "hopper-odrl-thigh-range",
    ] {
        let o = offdyn(
            &[
                "collect",
                "--variants",
                file.to_str().unwrap(),
                "--target",
                name,
                "--size",
                "200",
                "--policies-dir",
                policies.to_str().unwrap(),
                "--data-dir",
                data.to_str().unwrap(),
            ],
            &dir,
        );
        assert!(o.status.success(), "collect {name}: {}", text(&o));
        let out = data.join(format!("{name}-target.hdf5"));
        assert!(out.is_file(), "{}: {}", out.display(), text(&o));
        let ds = offdyn_data::read_hdf5(&out).unwrap();
        assert_eq!(ds.len(), 200, "{name}");
    }
    // The same name without the file is unknown, and nothing is written.
    let o = offdyn(
        &[
            "collect",
            "--target",
            "hopper-odrl-gravity-0.5",
            "--size",
            "200",
            "--policies-dir",
            policies.to_str().unwrap(),
            "--data-dir",
            dir.join("none").to_str().unwrap(),
        ],
        &dir,
    );
    assert!(!o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("hopper-odrl-gravity-0.5"), "{}", text(&o));
    assert!(!dir.join("none").exists());
}

#[test]
fn a_bad_variants_file_is_refused_before_anything_is_written() {
    let dir = scratch("bad");
    let file = dir.join("bad.json");
    std::fs::write(
        &file,
        r#"{"variants": [{"name": "hopper-low-g", "base": "hopper",
            "edits": [{"edit": "gravity", "scale": -1}]}]}"#,
    )
    .unwrap();
    let data = dir.join("data");
    let o = offdyn(
        &[
            "collect",
            "--variants",
            file.to_str().unwrap(),
            "--target",
            "hopper-low-g",
            "--size",
            "200",
            "--policies-dir",
            repo_root().join("policies").to_str().unwrap(),
            "--data-dir",
            data.to_str().unwrap(),
        ],
        &dir,
    );
    assert!(!o.status.success(), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    for want in [file.to_str().unwrap(), "hopper-low-g", "gravity.scale"] {
        assert!(err.contains(want), "wanted {want:?} in: {err}");
    }
    assert!(!data.exists(), "the data dir was created");
}

/// A source set and a target set of `hopper-odrl-gravity-0.5` (a variant of the example
/// file), collected by the committed policies; returns the variants file.
fn collect_user_variant(data: &Path, cwd: &Path) -> PathBuf {
    let file = repo_root().join("envs/examples/odrl-shifts.json");
    collect_tiny_hopper_sets(data, cwd, "hopper-odrl-gravity-0.5", Some(&file));
    file
}

/// A variants file whose one variant is wrong in `field` (or, `None`, a name that does not
/// start with its base env).
fn bad_variants(dir: &Path, field: Option<&str>) -> PathBuf {
    let file = dir.join("bad.json");
    let text = match field {
        Some(_) => {
            r#"{"variants": [{"name": "hopper-low-g", "base": "hopper",
                "edits": [{"edit": "gravity", "scale": -1}]}]}"#
        }
        None => {
            r#"{"variants": [{"name": "low-g", "base": "hopper",
                "edits": [{"edit": "gravity", "scale": 0.5}]}]}"#
        }
    };
    std::fs::write(&file, text).unwrap();
    file
}

fn train_args<'a>(env: &'a str, data: &'a Path, run_dir: &'a Path) -> Vec<String> {
    [
        "train",
        "--env",
        env,
        "--source",
        data.join("hopper-medium-expert.hdf5").to_str().unwrap(),
        "--target",
        data.join(format!("{env}-target.hdf5")).to_str().unwrap(),
        "--run-dir",
        run_dir.to_str().unwrap(),
        "--preset",
        "tiny",
        "--denoiser-steps",
        "3",
        "--context-steps",
        "3",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

#[test]
fn train_takes_a_user_variant_and_refuses_a_bad_file_before_writing() {
    let dir = scratch("train");
    let data = dir.join("data");
    let file = collect_user_variant(&data, &dir);
    let env = "hopper-odrl-gravity-0.5";

    let run_dir = dir.join("run");
    let mut args = train_args(env, &data, &run_dir);
    args.extend(["--variants".into(), file.to_str().unwrap().into()]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let o = offdyn(&args, &dir);
    assert!(o.status.success(), "train: {}", text(&o));
    assert!(
        run_dir.join("bundle/manifest.json").is_file(),
        "{}",
        text(&o)
    );
    let manifest: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(run_dir.join("bundle/manifest.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(manifest["env"], env, "{manifest}");

    // A name the file does not define is refused, listing the file's names.
    let none = dir.join("none");
    let mut args = train_args("hopper-odrl-nothing", &data, &none);
    args.extend(["--variants".into(), file.to_str().unwrap().into()]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let o = offdyn(&args, &dir);
    assert!(!o.status.success(), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("hopper-odrl-nothing") && err.contains(env),
        "{err}"
    );
    assert!(!none.exists());

    // An invalid file, and a variant whose name hides its base env: the error names the file,
    // the variant and the field, and the run directory is never created.
    for (field, variant, want) in [
        (Some("gravity"), "hopper-low-g", "gravity.scale"),
        (None, "low-g", "name"),
    ] {
        let bad = bad_variants(&dir, field);
        let mut args = train_args(variant, &data, &none);
        args.extend(["--variants".into(), bad.to_str().unwrap().into()]);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = offdyn(&args, &dir);
        assert!(!o.status.success(), "{}", text(&o));
        let err = String::from_utf8_lossy(&o.stderr);
        for w in [bad.to_str().unwrap(), variant, want] {
            assert!(err.contains(w), "wanted {w:?} in: {err}");
        }
        assert!(!none.exists(), "the run directory was created");
    }
}

#[test]
fn a_grid_trains_and_evaluates_in_its_variants_file() {
    let dir = scratch("grid");
    let data = dir.join("data");
    let file = collect_user_variant(&data, &dir);
    let env = "hopper-odrl-gravity-0.5";
    // The grid names the file relative to itself.
    let grids = dir.join("grids");
    std::fs::create_dir_all(&grids).unwrap();
    std::fs::copy(&file, grids.join("shifts.json")).unwrap();
    let grid = |variants: &str| {
        serde_json::json!({
            "name": "user", "budget": "tiny", "datasets_dir": data, "variants": variants,
            "blocks": [{"settings": [env, "hopper-leg-size"], "methods": ["bc-target"], "seeds": [0]}]
        })
        .to_string()
    };
    let g = grids.join("user.json");
    std::fs::write(&g, grid("shifts.json")).unwrap();
    let runs = dir.join("runs");
    let o = offdyn(
        &[
            "experiment",
            "run-index",
            "--grid",
            g.to_str().unwrap(),
            "--index",
            "0",
            "--runs-dir",
        ]
        .into_iter()
        .chain([runs.to_str().unwrap()])
        .collect::<Vec<_>>(),
        &dir,
    );
    assert!(o.status.success(), "run-index: {}", text(&o));
    let run = runs.join(format!("{env}__bc-target__seed0"));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["episodes_completed"], 1, "{summary}");
    // Evaluated in the variant: the client's own record names the env and the file.
    let eval: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("eval/summary.json")).unwrap())
            .unwrap();
    assert_eq!(eval["config"]["env"], env, "{eval}");
    let recorded = eval["config"]["variants"].as_str().unwrap_or_default();
    assert!(recorded.ends_with("grids/shifts.json"), "{eval}");
    let spec: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("run.json")).unwrap()).unwrap();
    assert_eq!(spec["spec"]["variants"], recorded, "{spec}");
    let list = offdyn(
        &[
            "experiment",
            "list",
            "--grid",
            g.to_str().unwrap(),
            "--runs-dir",
            runs.to_str().unwrap(),
        ],
        &dir,
    );
    assert!(list.status.success(), "{}", text(&list));
    let out = String::from_utf8_lossy(&list.stdout);
    assert!(out.contains("done: score"), "{out}");
    // A Table 1 setting of the same grid: no variants recorded (its run.json is as before).
    assert!(out.contains("hopper-leg-size__bc-target__seed0"), "{out}");

    // An invalid file: refused naming the file, the variant and the field; nothing written.
    let bad = bad_variants(&grids, Some("gravity"));
    std::fs::write(&g, grid("bad.json")).unwrap();
    let fresh = dir.join("fresh");
    for cmd in ["run", "list"] {
        let o = offdyn(
            &[
                "experiment",
                cmd,
                "--grid",
                g.to_str().unwrap(),
                "--runs-dir",
                fresh.to_str().unwrap(),
            ],
            &dir,
        );
        assert!(!o.status.success(), "{cmd}: {}", text(&o));
        let err = String::from_utf8_lossy(&o.stderr);
        for w in [bad.to_str().unwrap(), "hopper-low-g", "gravity.scale"] {
            assert!(err.contains(w), "{cmd}: wanted {w:?} in: {err}");
        }
    }
    assert!(!fresh.exists(), "the runs directory was created");
}
