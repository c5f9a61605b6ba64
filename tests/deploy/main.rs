//! Validation of `deploy/`: the container build and the Kubernetes manifests.
//!
//! No container engine and no cluster are available where these tests run, so they check what
//! can be checked from the files: every YAML document parses; every kustomization names files
//! that exist and every manifest belongs to one; ports, names and labels agree across the
//! Deployment, its probes and flags, the Services, the HPA, the PDB and the Jobs; the model
//! config parses with the server's shape; the experiment Job is Indexed and writes to the shared
//! runs volume; the Dockerfile builds what the manifests run (non-root user, libmujoco, ports).
//! When `kubectl` is on PATH the overlays are also rendered with its built-in kustomize and the
//! rendered output goes through the same checks.
//!
//! Each check returns a list of problems; the `catches_*` tests break one thing in an in-memory
//! copy of `deploy/` and assert that the check names it, so the checks can fail.

mod dockerfile;
mod k8s;
mod kustomize;

use crate::dockerfile::{check_dockerfile, check_dockerignore, glob};
use crate::k8s::{check_resources, containers};
use crate::kustomize::{Files, ROOTS, Res, build_roots, int_at, parse_docs, repo_root, str_at};
use std::collections::BTreeSet;
use std::process::Command;

fn check_all(files: &Files) -> Vec<String> {
    let mut problems = Vec::new();
    // Every YAML file parses, and every one under deploy/k8s belongs to a kustomization.
    let mut referenced = BTreeSet::new();
    let mut kustomizations = Vec::new();
    for (path, text) in &files.0 {
        if !(path.starts_with("deploy/") && (path.ends_with(".yaml") || path.ends_with(".yml"))) {
            continue;
        }
        if let Err(e) = parse_docs(path, text) {
            problems.push(e);
        }
        if let Some(dir) = path.strip_suffix("/kustomization.yaml") {
            kustomizations.push(dir.to_string());
        }
    }
    for dir in &kustomizations {
        let b = build_roots(files, &[dir]);
        referenced.extend(b.referenced);
    }
    for path in files.0.keys().filter(|p| p.starts_with("deploy/k8s/")) {
        if !referenced.contains(path) {
            problems.push(format!("{path} belongs to no kustomization"));
        }
    }
    for roots in ROOTS {
        let b = build_roots(files, roots);
        problems.extend(b.problems);
        problems.extend(check_resources(&b.resources));
    }
    let planner = build_roots(files, &["deploy/k8s/base"]);
    let experiment = build_roots(
        files,
        &["deploy/k8s/experiment", "deploy/k8s/experiment-report"],
    );
    let all: Vec<Res> = planner
        .resources
        .into_iter()
        .chain(experiment.resources)
        .collect();
    problems.extend(check_dockerfile(files, &all));
    problems.extend(check_dockerignore(files));
    problems
}

#[test]
fn deploy_manifests_and_container_build_are_consistent() {
    let problems = check_all(&Files::load());
    assert!(
        problems.is_empty(),
        "problems in deploy/:\n  {}",
        problems.join("\n  ")
    );
}

#[test]
fn each_root_builds_the_expected_objects() {
    let files = Files::load();
    let kinds = |roots: &[&str]| -> BTreeSet<String> {
        build_roots(&files, roots)
            .resources
            .iter()
            .map(|r| format!("{}/{}", r.kind(), r.name()))
            .collect()
    };
    let planner = kinds(&["deploy/k8s/overlays/prod"]);
    for want in [
        "Namespace/offdyn",
        "ServiceAccount/offdyn-planner",
        "Deployment/offdyn-planner",
        "Service/offdyn-planner",
        "Service/offdyn-planner-metrics",
        "ConfigMap/offdyn-models",
        "HorizontalPodAutoscaler/offdyn-planner",
        "PodDisruptionBudget/offdyn-planner",
    ] {
        assert!(
            planner.contains(want),
            "prod overlay lacks {want}: {planner:?}"
        );
    }
    let experiment = kinds(&["deploy/k8s/experiment", "deploy/k8s/experiment-report"]);
    for want in [
        "Namespace/offdyn-experiments",
        "PersistentVolumeClaim/offdyn-runs",
        "Job/offdyn-experiment",
        "Job/offdyn-report",
    ] {
        assert!(
            experiment.contains(want),
            "experiment lacks {want}: {experiment:?}"
        );
    }
}

/// Asserts that `check_all` on `files` reports a problem containing `expect`.
fn assert_caught(files: &Files, expect: &str) {
    let problems = check_all(files);
    assert!(
        problems.iter().any(|p| p.contains(expect)),
        "expected a problem containing {expect:?}, got:\n  {}",
        problems.join("\n  ")
    );
}

const DEPLOYMENT: &str = "deploy/k8s/base/deployment.yaml";

/// Asserts that each edit `(file, from, to, expect)` of `files` on its own makes `check_all`
/// report a problem containing `expect`.
fn assert_each_caught(files: &Files, edits: &[(&str, &str, &str, &str)]) {
    for &(file, from, to, expect) in edits {
        assert_caught(&files.with_edit(file, from, to), expect);
    }
}

#[test]
fn catches_mismatched_ports() {
    let files = Files::load();
    // The container port moves, the probes, flags and EXPOSE do not.
    let moved = files.with_edit(DEPLOYMENT, "containerPort: 50051", "containerPort: 50052");
    for expect in ["startupProbe port", "--listen", "EXPOSE"] {
        assert_caught(&moved, expect);
    }
    let probe = "          livenessProbe:\n            grpc:\n              port: ";
    assert_each_caught(
        &files,
        &[
            // A probe on another port.
            (
                DEPLOYMENT,
                &format!("{probe}50051"),
                &format!("{probe}50052"),
                "livenessProbe port",
            ),
            // A Service whose targetPort names no container port.
            (
                "deploy/k8s/base/service-metrics.yaml",
                "targetPort: metrics",
                "targetPort: prometheus",
                "targetPort",
            ),
            // The metrics server on a port the Services do not reach.
            (
                DEPLOYMENT,
                "--metrics-listen=0.0.0.0:9090",
                "--metrics-listen=0.0.0.0:9091",
                "--metrics-listen port",
            ),
            // The drain outlasts the grace period.
            (
                DEPLOYMENT,
                "--shutdown-grace-s=20",
                "--shutdown-grace-s=30",
                "in-flight plans would be killed",
            ),
            // Loopback only: unreachable from other pods.
            (
                DEPLOYMENT,
                "--listen=0.0.0.0:50051",
                "--listen=127.0.0.1:50051",
                "must bind all interfaces",
            ),
        ],
    );
}

#[test]
fn catches_mismatched_names_and_labels() {
    assert_each_caught(
        &Files::load(),
        &[
            (
                "deploy/k8s/base/service-grpc.yaml",
                "    app.kubernetes.io/component: planner\n  ports:",
                "    app.kubernetes.io/component: planer\n  ports:",
                "selects no pod",
            ),
            (
                "deploy/k8s/base/hpa.yaml",
                "    name: offdyn-planner\n  minReplicas",
                "    name: offdyn-planer\n  minReplicas",
                "which is no Deployment here",
            ),
            (
                "deploy/k8s/base/pdb.yaml",
                "      app.kubernetes.io/component: planner",
                "      app.kubernetes.io/component: server",
                "is no Deployment's selector",
            ),
            (
                DEPLOYMENT,
                "name: offdyn-models",
                "name: offdyn-model",
                "ConfigMap offdyn-model is not defined",
            ),
            (
                "deploy/k8s/overlays/dev/deployment.yaml",
                "- name: planner",
                "- name: server",
                "patches container \"server\"",
            ),
            (
                DEPLOYMENT,
                "spec:\n  revisionHistoryLimit",
                "spec:\n  replicas: 3\n  revisionHistoryLimit",
                "sets replicas although an HPA scales it",
            ),
        ],
    );
}

#[test]
fn catches_bad_model_config() {
    let path = "deploy/k8s/base/models.json";
    let hls = "\"hopper-leg-size\"";
    let bundle = "\"/opt/offdyn/models/hopper-leg-size\"";
    assert_each_caught(
        &Files::load(),
        &[
            (path, "\"models\": {", "\"model_list\": {", "unknown field"),
            (
                path,
                &format!("{hls}: {bundle}"),
                &format!("{hls}: {{\"bundle\": {bundle}}}"),
                "not the server's shape",
            ),
            (path, bundle, hls, "is not below /opt/offdyn/models/"),
            (
                path,
                &format!("{hls}:"),
                "\"hopper-foot-friction\":",
                "invalid or repeated",
            ),
            (
                path,
                &format!("{hls}:"),
                "\"hopper leg size\":",
                "invalid or repeated",
            ),
            (
                path,
                "\"models\": {",
                "\"models\": {{",
                "not the server's shape",
            ),
        ],
    );
}

#[test]
fn catches_broken_experiment_job() {
    let job = "deploy/k8s/experiment/experiment-job.yaml";
    let report = "deploy/k8s/experiment-report/report-job.yaml";
    assert_each_caught(
        &Files::load(),
        &[
            (
                job,
                "completionMode: Indexed",
                "completionMode: NonIndexed",
                "completionMode must be Indexed",
            ),
            (
                job,
                "            - name: runs\n              mountPath: /runs\n",
                "",
                "--runs-dir /runs is not on a PersistentVolumeClaim",
            ),
            (
                job,
                "- $(GRID_INDEX)",
                "- \"0\"",
                "is not the pod's completion index",
            ),
            (
                job,
                "parallelism: 8",
                "parallelism: 500",
                "parallelism (500) <= completions",
            ),
            (
                "deploy/k8s/experiment/runs-pvc.yaml",
                "- ReadWriteMany",
                "- ReadWriteOnce",
                "must be ReadWriteMany",
            ),
            (
                report,
                "claimName: offdyn-runs",
                "claimName: offdyn-run",
                "claim offdyn-run is not defined",
            ),
            (
                report,
                "offdyn report --runs-dir /runs 2>&1",
                "offdyn report 2>&1",
                "no --runs-dir",
            ),
            (
                report,
                "readOnlyRootFilesystem: true",
                "readOnlyRootFilesystem: false",
                "readOnlyRootFilesystem must be true",
            ),
        ],
    );
}

#[test]
fn catches_broken_kustomizations() {
    let files = Files::load();
    let k = "deploy/k8s/base/kustomization.yaml";
    assert_each_caught(
        &files,
        &[
            (
                k,
                "  - pdb.yaml\n",
                "  - pdb.yaml\n  - networkpolicy.yaml\n",
                "resource networkpolicy.yaml",
            ),
            (
                k,
                "  - pdb.yaml\n",
                "",
                "deploy/k8s/base/pdb.yaml belongs to no kustomization",
            ),
            (
                "deploy/k8s/overlays/prod/hpa.yaml",
                "name: offdyn-planner",
                "name: offdyn",
                "patches no resource",
            ),
            (
                "deploy/k8s/base/pdb.yaml",
                "maxUnavailable: 1",
                "maxUnavailable: [1",
                "YAML does not parse",
            ),
        ],
    );
    assert_caught(
        &files.without("deploy/k8s/overlays/prod/hpa.yaml"),
        "patch hpa.yaml does not exist",
    );
}

#[test]
fn catches_broken_container_build() {
    let df = "deploy/Dockerfile";
    let user = "USER 10001:10001";
    let ignore = "deploy/Dockerfile.dockerignore";
    let mujoco = " && install -m 0644 third_party/mujoco/lib/libmujoco.so.3.17.0 \
                  /out/opt/offdyn/lib/ \\\n";
    assert_each_caught(
        &Files::load(),
        &[
            (df, user, "", "has no USER"),
            (df, user, "USER offdyn", "must be a numeric non-zero uid"),
            (
                df,
                user,
                "USER 10002",
                "differs from the image's USER 10002",
            ),
            (df, "EXPOSE 50051 9090", "EXPOSE 50051", "EXPOSE"),
            (
                df,
                mujoco,
                "",
                "libmujoco.so.3.17.0 is not put into /opt/offdyn/lib",
            ),
            (
                df,
                "COPY --from=build /out/opt/offdyn/ /opt/offdyn/",
                "",
                "does not COPY --from=build",
            ),
            (
                df,
                "FROM debian:bookworm-slim AS runtime",
                "FROM debian:bookworm AS runtime",
                "must be debian:bookworm-slim",
            ),
            (df, "-p offdyn-client ", "", "must build -p offdyn-client"),
            (
                df,
                "RUN scripts/setup.sh",
                "RUN true",
                "must run scripts/setup.sh",
            ),
            (
                df,
                "libhdf5-103-1 \\",
                "libhdf5-dev \\",
                "must install libhdf5-103-1",
            ),
            (ignore, "runs/\n", "runs/\nscripts/\n", "excludes scripts"),
            (ignore, "runs/\n", "runs/\n*.lock\n", "excludes Cargo.lock"),
            (ignore, "target/\n", "", "should exclude target"),
        ],
    );
}

#[test]
fn dockerignore_glob_matches_like_docker() {
    for (pattern, path, want) in [
        ("target", "target", true),
        ("*.lock", "Cargo.lock", true),
        ("*.lock", "sub/Cargo.lock", false),
        ("**/*.lock", "sub/Cargo.lock", true),
        ("**/__pycache__", "__pycache__", true),
        ("third_party", "third_party_x", false),
        ("t*", "tests", true),
    ] {
        assert_eq!(
            glob(pattern.as_bytes(), path.as_bytes()),
            want,
            "{pattern} vs {path}"
        );
    }
}

/// Renders every root with `kubectl kustomize` (kubectl required; see below) and checks the
/// rendered objects: this covers what the small kustomize above only checks, the patches.
#[test]
fn rendered_overlays_are_consistent() {
    let root = repo_root();
    let kubectl = Command::new("kubectl")
        .arg("version")
        .arg("--client")
        .output();
    if !kubectl.is_ok_and(|o| o.status.success()) {
        // Never a silent pass: without kubectl this fails unless the caller opted out, and
        // scripts/test.sh, which opts out when kubectl is missing, prints the skip.
        assert!(
            std::env::var("OFFDYN_ALLOW_NO_KUBECTL").as_deref() == Ok("1"),
            "kubectl (>= 1.21, with its built-in kustomize) is not on PATH: install it, or set \
             OFFDYN_ALLOW_NO_KUBECTL=1 to skip this check (scripts/test.sh reports the skip)"
        );
        eprintln!(
            "SKIPPED: kubectl not on PATH (OFFDYN_ALLOW_NO_KUBECTL=1): rendered check not run"
        );
        return;
    }
    let mut problems = Vec::new();
    for roots in ROOTS {
        let mut resources = Vec::new();
        for dir in roots.iter() {
            let out = Command::new("kubectl")
                .arg("kustomize")
                .arg(root.join(dir))
                .output()
                .expect("run kubectl kustomize");
            assert!(
                out.status.success(),
                "kubectl kustomize {dir} failed: {}",
                String::from_utf8_lossy(&out.stderr)
            );
            let text = String::from_utf8(out.stdout).expect("kustomize output is UTF-8");
            let docs = parse_docs(dir, &text).unwrap_or_else(|e| panic!("{e}"));
            resources.extend(docs.into_iter().map(|doc| Res {
                file: format!("{dir} (rendered)"),
                doc,
            }));
        }
        for r in &resources {
            if r.kind() != "Namespace" && r.namespace().is_none() {
                problems.push(format!("{}: rendered without a namespace", r.id()));
            }
        }
        problems.extend(check_resources(&resources));
        if roots[0].contains("overlays/prod") {
            let d = resources
                .iter()
                .find(|r| r.kind() == "Deployment")
                .expect("prod has a Deployment");
            let image = containers(d)
                .first()
                .and_then(|c| str_at(c.c, &["image"]))
                .unwrap_or("")
                .to_string();
            assert_eq!(image, "ghcr.io/offdyn/offdyn:0.1.0", "prod overlay's image");
            let hpa = resources
                .iter()
                .find(|r| r.kind() == "HorizontalPodAutoscaler")
                .expect("prod has an HPA");
            assert_eq!(
                int_at(&hpa.doc, &["spec", "minReplicas"]),
                Some(3),
                "prod overlay's minReplicas"
            );
        }
    }
    assert!(
        problems.is_empty(),
        "problems in rendered manifests:\n  {}",
        problems.join("\n  ")
    );
}
