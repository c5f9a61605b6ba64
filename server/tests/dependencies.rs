//! The server is built from inference code only: its normal dependency tree holds none of the
//! training crates and none of what they link (MuJoCo, HDF5, plotting, progress bars).

use std::path::Path;
use std::process::Command;

/// Packages that must never be normal dependencies of the server, by name or name prefix.
const FORBIDDEN: &[&str] = &[
    "mujoco-rs",
    "hdf5",
    "plotters",
    "indicatif",
    "offdyn-models",
    "offdyn-agents",
    "offdyn-data",
    "offdyn-envs",
];

/// The package names in `cargo tree -p offdyn-server -e normal --prefix none`.
fn server_dependencies() -> Vec<String> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the server crate sits in the workspace");
    let out = Command::new(env!("CARGO"))
        .current_dir(root)
        .args([
            "tree",
            "--offline",
            "--locked",
            "-p",
            "offdyn-server",
            "-e",
            "normal",
            "--prefix",
            "none",
        ])
        .output()
        .expect("runs cargo tree");
    assert!(
        out.status.success(),
        "cargo tree failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).expect("utf-8");
    text.lines()
        .filter_map(|l| l.split_whitespace().next())
        .map(str::to_string)
        .collect()
}

#[test]
fn the_server_depends_on_no_training_code() {
    let deps = server_dependencies();
    assert!(
        deps.iter().any(|d| d == "offdyn-planner") && deps.iter().any(|d| d == "offdyn-proto"),
        "the tree lists the inference and API crates: {deps:?}"
    );
    let found: Vec<&String> = deps
        .iter()
        .filter(|d| {
            FORBIDDEN
                .iter()
                .any(|f| d.as_str() == *f || d.starts_with(&format!("{f}-")))
        })
        .collect();
    assert!(
        found.is_empty(),
        "the server's normal dependencies include training code or what it links: {found:?}"
    );
}
