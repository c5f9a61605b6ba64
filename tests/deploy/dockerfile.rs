//! A Dockerfile parser and the checks of the container build and its `.dockerignore`.

use std::collections::BTreeMap;
use std::collections::BTreeSet;

use super::k8s::{containers, flag, port_of};
use super::kustomize::{Files, Res, int_at, repo_root};

/// Dockerfile instructions: (keyword, arguments), continuation lines joined, comments dropped.
fn instructions(text: &str) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let mut current = String::new();
    for line in text.lines() {
        let t = line.trim();
        if t.starts_with('#') || (t.is_empty() && current.is_empty()) {
            continue;
        }
        if let Some(head) = t.strip_suffix('\\') {
            current.push_str(head);
            current.push(' ');
            continue;
        }
        current.push_str(t);
        let (kw, rest) = current
            .trim()
            .split_once(char::is_whitespace)
            .unwrap_or((current.trim(), ""));
        out.push((kw.to_ascii_uppercase(), rest.trim().to_string()));
        current.clear();
    }
    out
}

fn json_array(origin: &str, text: &str, problems: &mut Vec<String>) -> Vec<String> {
    serde_json::from_str(text).unwrap_or_else(|e| {
        problems.push(format!("{origin} must be a JSON array (exec form): {e}"));
        Vec::new()
    })
}

pub(super) fn check_dockerfile(files: &Files, res: &[Res]) -> Vec<String> {
    let mut problems = Vec::new();
    let Some(text) = files.get("deploy/Dockerfile") else {
        return vec!["deploy/Dockerfile does not exist".into()];
    };
    // Split into stages at FROM.
    let mut stages: Vec<(String, Vec<(String, String)>)> = Vec::new();
    for (kw, rest) in instructions(text) {
        if kw == "FROM" {
            stages.push((rest, Vec::new()));
        } else if let Some(stage) = stages.last_mut() {
            stage.1.push((kw, rest));
        }
    }
    if stages.len() < 2 {
        return vec![format!(
            "deploy/Dockerfile: needs a build and a runtime stage, has {}",
            stages.len()
        )];
    }
    let rust_version = files
        .get("Cargo.toml")
        .and_then(|t| {
            t.lines()
                .find_map(|l| l.trim().strip_prefix("rust-version = "))
        })
        .map(|v| v.trim_matches('"').to_string())
        .unwrap_or_default();
    let (build_from, build) = &stages[0];
    let build_image = format!("rust:{rust_version}-bookworm");
    let build_name = match build_from.split_whitespace().collect::<Vec<_>>()[..] {
        [image, as_, name] if image == build_image && as_.eq_ignore_ascii_case("as") => {
            name.to_string()
        }
        _ => {
            problems.push(format!("Dockerfile: build stage must be `FROM {build_image} AS <name>` (workspace rust-version), is `FROM {build_from}`"));
            String::new()
        }
    };
    let runs: Vec<&str> = build
        .iter()
        .filter(|(k, _)| k == "RUN")
        .map(|(_, r)| r.as_str())
        .collect();
    if !runs
        .iter()
        .any(|r| r.split_whitespace().any(|w| w == "scripts/setup.sh"))
    {
        problems.push("Dockerfile: the build stage must run scripts/setup.sh".into());
    }
    let cargo = runs
        .iter()
        .find(|r| r.contains("cargo build --release --locked"));
    match cargo {
        None => problems.push("Dockerfile: no `cargo build --release --locked`".into()),
        Some(r) => {
            let words: Vec<&str> = r.split_whitespace().collect();
            for pkg in ["offdyn-server", "offdyn-client", "offdyn"] {
                if !words.windows(2).any(|w| w == ["-p", pkg]) {
                    problems.push(format!("Dockerfile: cargo build must build -p {pkg}"));
                }
            }
        }
    }
    if !build.iter().any(|(k, r)| {
        (k == "RUN" || k == "COPY")
            && r.contains("libmujoco.so.3.17.0")
            && r.contains("/opt/offdyn/lib")
    }) {
        problems.push("Dockerfile: libmujoco.so.3.17.0 is not put into /opt/offdyn/lib".into());
    }
    // Scripts the build runs from the context must exist.
    for word in runs.iter().flat_map(|r| r.split_whitespace()) {
        if (word.starts_with("deploy/") || word.starts_with("scripts/")) && !word.ends_with('/') {
            let exists = files.get(word).is_some() || repo_root().join(word).is_file();
            if !exists {
                problems.push(format!("Dockerfile: runs {word}, which does not exist"));
            }
        }
    }
    let config = files.get(".cargo/config.toml").unwrap_or("");
    if !config.contains("$ORIGIN/../lib") {
        problems.push(".cargo/config.toml: no rpath $ORIGIN/../lib, so /opt/offdyn/bin cannot find /opt/offdyn/lib".into());
    }

    let (runtime_from, runtime) = stages.last().expect("two stages");
    if runtime_from.split_whitespace().next() != Some("debian:bookworm-slim") {
        problems.push(format!(
            "Dockerfile: runtime stage must be debian:bookworm-slim, is {runtime_from}"
        ));
    }
    let copies_tree = runtime.iter().any(|(k, r)| {
        let words: Vec<&str> = r.split_whitespace().collect();
        k == "COPY"
            && words.first() == Some(&format!("--from={build_name}").as_str())
            && words.last().is_some_and(|d| {
                d.trim_end_matches('/') == "/opt/offdyn" || d.starts_with("/opt/offdyn/lib")
            })
    });
    if !copies_tree {
        problems.push(format!("Dockerfile: the runtime stage does not COPY --from={build_name} the /opt/offdyn tree (binaries, libmujoco, models)"));
    }
    if !runtime
        .iter()
        .any(|(k, r)| k == "RUN" && r.contains("libhdf5-103-1"))
    {
        problems.push("Dockerfile: the runtime stage must install libhdf5-103-1".into());
    }
    match runtime.iter().rev().find(|(k, _)| k == "USER") {
        None => {
            problems.push("Dockerfile: the runtime stage has no USER (it would run as root)".into())
        }
        Some((_, user)) => match user.split(':').next().and_then(|u| u.parse::<i64>().ok()) {
            Some(uid) if uid > 0 => {
                for r in res {
                    if let Some(pod_uid) = int_at(
                        &r.doc,
                        &["spec", "template", "spec", "securityContext", "runAsUser"],
                    ) && pod_uid != uid
                    {
                        problems.push(format!(
                            "{}: runAsUser {pod_uid} differs from the image's USER {uid}",
                            r.id()
                        ));
                    }
                }
            }
            _ => problems.push(format!(
                "Dockerfile: USER {user} must be a numeric non-zero uid (runAsNonRoot checks it)"
            )),
        },
    }
    let exposed: BTreeSet<i64> = runtime
        .iter()
        .filter(|(k, _)| k == "EXPOSE")
        .flat_map(|(_, r)| {
            r.split_whitespace()
                .filter_map(|p| p.trim_end_matches("/tcp").parse().ok())
                .collect::<Vec<_>>()
        })
        .collect();
    for d in res.iter().filter(|r| r.kind() == "Deployment") {
        for c in containers(d) {
            let ports: BTreeSet<i64> = c.ports.values().copied().collect();
            if ports != exposed {
                problems.push(format!(
                    "Dockerfile: EXPOSE {exposed:?} differs from {}'s ports {ports:?}",
                    c.owner
                ));
            }
        }
    }
    match runtime.iter().rev().find(|(k, _)| k == "ENTRYPOINT") {
        None => problems.push("Dockerfile: no ENTRYPOINT".into()),
        Some((_, e)) => {
            let e = json_array("Dockerfile ENTRYPOINT", e, &mut problems);
            if e.first()
                .is_none_or(|b| b != "/opt/offdyn/bin/offdyn-server")
            {
                problems.push(format!(
                    "Dockerfile: ENTRYPOINT {e:?} must be /opt/offdyn/bin/offdyn-server"
                ));
            }
        }
    }
    if let Some((_, cmd)) = runtime.iter().rev().find(|(k, _)| k == "CMD") {
        let cmd = json_array("Dockerfile CMD", cmd, &mut problems);
        for (f, what) in [("--listen", "gRPC"), ("--metrics-listen", "metrics")] {
            match flag(&cmd, &BTreeMap::new(), f, "").as_deref().map(port_of) {
                Some(Some(p)) if exposed.contains(&p) => {}
                other => problems.push(format!(
                    "Dockerfile: CMD {f} port {other:?} ({what}) is not EXPOSEd"
                )),
            }
        }
    }
    problems
}

/// Minimal .dockerignore matching: `*` within a path segment, `**` across segments.
pub(super) fn glob(pattern: &[u8], path: &[u8]) -> bool {
    match (pattern.first(), path.first()) {
        (None, None) => true,
        (Some(b'*'), _) if pattern.get(1) == Some(&b'*') => {
            let rest = pattern[2..].strip_prefix(b"/").unwrap_or(&pattern[2..]);
            (0..=path.len()).any(|i| glob(rest, &path[i..]))
        }
        (Some(b'*'), _) => (0..=path.len())
            .take_while(|&i| i == 0 || path[i - 1] != b'/')
            .any(|i| glob(&pattern[1..], &path[i..])),
        (Some(a), Some(b)) if a == b => glob(&pattern[1..], &path[1..]),
        _ => false,
    }
}

pub(super) fn check_dockerignore(files: &Files) -> Vec<String> {
    let mut problems = Vec::new();
    let Some(text) = files.get("deploy/Dockerfile.dockerignore") else {
        return vec!["deploy/Dockerfile.dockerignore does not exist".into()];
    };
    let patterns: Vec<&str> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#') && !l.starts_with('!'))
        .map(|l| {
            l.trim_start_matches("./")
                .trim_start_matches('/')
                .trim_end_matches('/')
        })
        .collect();
    let ignored = |path: &str| patterns.iter().any(|p| glob(p.as_bytes(), path.as_bytes()));
    let cargo = files.get("Cargo.toml").unwrap_or("");
    let members: Vec<&str> = cargo
        .lines()
        .find_map(|l| l.trim().strip_prefix("members = ["))
        .map(|m| m.split('"').skip(1).step_by(2).collect())
        .unwrap_or_default();
    if members.is_empty() {
        problems.push("Cargo.toml: no workspace members found".into());
    }
    let needed = [
        "Cargo.toml",
        "Cargo.lock",
        ".cargo",
        ".cargo/config.toml",
        "scripts",
        "scripts/setup.sh",
        "deploy",
        "deploy/collect-bundles.sh",
    ];
    for path in needed.iter().copied().chain(members.iter().copied()) {
        if ignored(path) {
            problems.push(format!(
                "deploy/Dockerfile.dockerignore excludes {path}, which the build needs"
            ));
        }
    }
    for path in ["target", "third_party", ".git"] {
        if !ignored(path) {
            problems.push(format!(
                "deploy/Dockerfile.dockerignore should exclude {path}"
            ));
        }
    }
    problems
}
