//! Helpers shared by the `offdyn` binary's integration tests.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The `offdyn` binary cargo built for these tests.
pub const OFFDYN: &str = env!("CARGO_BIN_EXE_offdyn");

/// The repository root (the committed policies and deploy manifests live there).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("cli/ has a parent")
        .to_path_buf()
}

/// A finished command's status and output, for assertion messages.
pub fn text(o: &Output) -> String {
    format!(
        "status {:?}\n--- stdout\n{}\n--- stderr\n{}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// `offdyn ARGS` in `cwd`, one thread, warnings only.
pub fn command(args: &[&str], cwd: &Path) -> Command {
    let mut c = Command::new(OFFDYN);
    c.args(args)
        .current_dir(cwd)
        .env("OFFDYN_LOG", "warn")
        .env("RAYON_NUM_THREADS", "1");
    c
}

/// Runs `offdyn ARGS` in `cwd` to completion.
pub fn offdyn(args: &[&str], cwd: &Path) -> Output {
    command(args, cwd).output().expect("the offdyn binary runs")
}

/// Tiny hopper datasets under `data`, collected in real MuJoCo by the committed policies:
/// `hopper-medium-expert.hdf5` (1,500 transitions) and `hopper-leg-size-target.hdf5` (300).
pub fn collect_tiny_hopper(data: &Path, cwd: &Path) {
    collect_tiny_hopper_sets(data, cwd, "hopper-leg-size", None);
}

/// Tiny hopper datasets under `data`: the source set (1,500 transitions) and 300 transitions
/// of the `target` variant, which may be one of a `variants` file (`--variants`).
pub fn collect_tiny_hopper_sets(data: &Path, cwd: &Path, target: &str, variants: Option<&Path>) {
    let policies = repo_root().join("policies");
    for (what, name, size) in [("--source", "hopper", "1500"), ("--target", target, "300")] {
        let mut args = vec!["collect"];
        if let Some(file) = variants {
            args.extend(["--variants", file.to_str().unwrap()]);
        }
        args.extend([
            what,
            name,
            "--size",
            size,
            "--policies-dir",
            policies.to_str().unwrap(),
            "--data-dir",
            data.to_str().unwrap(),
        ]);
        let o = offdyn(&args, cwd);
        assert!(o.status.success(), "collect {name}: {}", text(&o));
    }
}
