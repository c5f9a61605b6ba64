//! `offdyn collect --variants FILE`: a user's variant collected end to end in real MuJoCo by
//! the committed policies, and a bad variants file refused before anything is written.

mod common;

use std::path::PathBuf;

use common::{offdyn, repo_root, text};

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
