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

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Component, Path, PathBuf};
use std::process::Command;

use serde::Deserialize;
use serde_yaml_ng::Value;

/// The gRPC service whose health the readiness and startup probes ask for.
const PLANNER_SERVICE: &str = "offdyn.planner.v1.Planner";
/// Where the image puts model bundles; the model config must point below it.
const BUNDLE_ROOT: &str = "/opt/offdyn/models/";
/// The annotation the Job controller sets to a pod's completion index.
const COMPLETION_INDEX_FIELD: &str =
    "metadata.annotations['batch.kubernetes.io/job-completion-index']";
/// Kustomization roots that users apply, each checked as one set of resources.
const ROOTS: &[&[&str]] = &[
    &["deploy/k8s/overlays/dev"],
    &["deploy/k8s/overlays/prod"],
    // The report Job reads the experiment's volume: check the two together.
    &["deploy/k8s/experiment", "deploy/k8s/experiment-report"],
];

// ---------------------------------------------------------------------------------------------
// Files: deploy/ plus the few repository files the checks read, held in memory so that a test
// can break one of them.

/// Text files by path relative to the repository root (with `/` separators).
#[derive(Clone)]
struct Files(BTreeMap<String, String>);

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent folder")
        .to_path_buf()
}

impl Files {
    /// Everything below `deploy/`, plus the root Cargo.toml and .cargo/config.toml.
    fn load() -> Files {
        let root = repo_root();
        let mut files = BTreeMap::new();
        let mut stack = vec![root.join("deploy")];
        while let Some(dir) = stack.pop() {
            let entries = std::fs::read_dir(&dir)
                .unwrap_or_else(|e| panic!("cannot list {}: {e}", dir.display()));
            for entry in entries {
                let path = entry.expect("directory entry").path();
                if path.is_dir() {
                    stack.push(path);
                } else {
                    let rel = rel_name(&root, &path);
                    let text = std::fs::read_to_string(&path)
                        .unwrap_or_else(|e| panic!("cannot read {rel}: {e}"));
                    files.insert(rel, text);
                }
            }
        }
        for rel in ["Cargo.toml", ".cargo/config.toml"] {
            let text = std::fs::read_to_string(root.join(rel))
                .unwrap_or_else(|e| panic!("cannot read {rel}: {e}"));
            files.insert(rel.to_string(), text);
        }
        Files(files)
    }

    fn get(&self, path: &str) -> Option<&str> {
        self.0.get(path).map(String::as_str)
    }

    fn is_dir(&self, path: &str) -> bool {
        let prefix = format!("{path}/");
        self.0.keys().any(|k| k.starts_with(&prefix))
    }

    /// A copy with `from` (which must occur exactly once in `path`) replaced by `to`.
    fn with_edit(&self, path: &str, from: &str, to: &str) -> Files {
        let text = self.get(path).unwrap_or_else(|| panic!("no file {path}"));
        assert_eq!(
            text.matches(from).count(),
            1,
            "{path} must contain {from:?} exactly once"
        );
        let mut copy = self.clone();
        copy.0.insert(path.to_string(), text.replacen(from, to, 1));
        copy
    }

    fn without(&self, path: &str) -> Files {
        let mut copy = self.clone();
        assert!(copy.0.remove(path).is_some(), "no file {path}");
        copy
    }
}

fn rel_name(root: &Path, path: &Path) -> String {
    let rel = path
        .strip_prefix(root)
        .expect("path below the repository root");
    rel.components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect::<Vec<_>>()
        .join("/")
}

/// `dir/rel` with `.` and `..` resolved, as a repository-relative path.
fn join(dir: &str, rel: &str) -> String {
    let mut parts: Vec<String> = Vec::new();
    for c in Path::new(dir).join(rel).components() {
        match c {
            Component::ParentDir => {
                parts.pop();
            }
            Component::Normal(s) => parts.push(s.to_string_lossy().into_owned()),
            _ => {}
        }
    }
    parts.join("/")
}

// ---------------------------------------------------------------------------------------------
// YAML helpers.

/// One Kubernetes object and the file it came from.
#[derive(Clone, Debug)]
struct Res {
    file: String,
    doc: Value,
}

impl Res {
    fn kind(&self) -> &str {
        str_at(&self.doc, &["kind"]).unwrap_or("")
    }
    fn name(&self) -> &str {
        str_at(&self.doc, &["metadata", "name"]).unwrap_or("")
    }
    fn namespace(&self) -> Option<&str> {
        str_at(&self.doc, &["metadata", "namespace"])
    }
    fn id(&self) -> String {
        format!("{} {} ({})", self.kind(), self.name(), self.file)
    }
}

fn at<'a>(v: &'a Value, path: &[&str]) -> Option<&'a Value> {
    path.iter().try_fold(v, |v, k| v.get(*k))
}
fn str_at<'a>(v: &'a Value, path: &[&str]) -> Option<&'a str> {
    at(v, path).and_then(Value::as_str)
}
fn int_at(v: &Value, path: &[&str]) -> Option<i64> {
    at(v, path).and_then(Value::as_i64)
}
fn seq_at<'a>(v: &'a Value, path: &[&str]) -> &'a [Value] {
    at(v, path)
        .and_then(Value::as_sequence)
        .map(Vec::as_slice)
        .unwrap_or(&[])
}
/// A string-to-string mapping (labels, selectors); values that are not strings are skipped.
fn labels_at(v: &Value, path: &[&str]) -> BTreeMap<String, String> {
    at(v, path)
        .and_then(Value::as_mapping)
        .map(|m| {
            m.iter()
                .filter_map(|(k, v)| Some((k.as_str()?.to_string(), v.as_str()?.to_string())))
                .collect()
        })
        .unwrap_or_default()
}
fn is_subset(small: &BTreeMap<String, String>, big: &BTreeMap<String, String>) -> bool {
    small.iter().all(|(k, v)| big.get(k) == Some(v))
}

/// Every document in a YAML file (empty documents skipped).
fn parse_docs(file: &str, text: &str) -> Result<Vec<Value>, String> {
    let mut docs = Vec::new();
    for de in serde_yaml_ng::Deserializer::from_str(text) {
        let v = Value::deserialize(de).map_err(|e| format!("{file}: YAML does not parse: {e}"))?;
        if !v.is_null() {
            docs.push(v);
        }
    }
    Ok(docs)
}

// ---------------------------------------------------------------------------------------------
// A small kustomize: resources, configMapGenerator and namespace are applied; patches are only
// checked (their files exist and they name an object and container that exist), since the
// rendered check with kubectl covers their effect.

#[derive(Default)]
struct Build {
    resources: Vec<Res>,
    /// Every file a kustomization referred to, the kustomization files included.
    referenced: BTreeSet<String>,
    problems: Vec<String>,
}

fn build(files: &Files, dir: &str, out: &mut Build) {
    let kpath = format!("{dir}/kustomization.yaml");
    let Some(text) = files.get(&kpath) else {
        out.problems.push(format!("{dir}: no kustomization.yaml"));
        return;
    };
    out.referenced.insert(kpath.clone());
    let k = match parse_docs(&kpath, text) {
        Ok(mut d) if d.len() == 1 => d.remove(0),
        Ok(_) => {
            out.problems
                .push(format!("{kpath}: must hold exactly one document"));
            return;
        }
        Err(e) => {
            out.problems.push(e);
            return;
        }
    };
    if str_at(&k, &["kind"]) != Some("Kustomization") {
        out.problems
            .push(format!("{kpath}: kind must be Kustomization"));
    }
    let start = out.resources.len();
    for r in seq_at(&k, &["resources"]) {
        let Some(r) = r.as_str() else {
            out.problems
                .push(format!("{kpath}: a resources entry is not a string"));
            continue;
        };
        let path = join(dir, r);
        if let Some(text) = files.get(&path) {
            out.referenced.insert(path.clone());
            match parse_docs(&path, text) {
                Ok(docs) => out.resources.extend(docs.into_iter().map(|doc| Res {
                    file: path.clone(),
                    doc,
                })),
                Err(e) => out.problems.push(e),
            }
        } else if files.is_dir(&path) {
            build(files, &path, out);
        } else {
            out.problems
                .push(format!("{kpath}: resource {r} ({path}) does not exist"));
        }
    }
    for g in seq_at(&k, &["configMapGenerator"]) {
        let Some(name) = str_at(g, &["name"]) else {
            out.problems
                .push(format!("{kpath}: a configMapGenerator has no name"));
            continue;
        };
        let mut data = serde_yaml_ng::Mapping::new();
        for f in seq_at(g, &["files"]) {
            let spec = f.as_str().unwrap_or("");
            let (key, rel) = spec
                .split_once('=')
                .unwrap_or((spec.rsplit('/').next().unwrap_or(spec), spec));
            let path = join(dir, rel);
            match files.get(&path) {
                Some(text) => {
                    out.referenced.insert(path);
                    data.insert(Value::from(key), Value::from(text));
                }
                None => out.problems.push(format!(
                    "{kpath}: configMapGenerator {name} file {rel} does not exist"
                )),
            }
        }
        let mut meta = serde_yaml_ng::Mapping::new();
        meta.insert("name".into(), name.into());
        let mut cm = serde_yaml_ng::Mapping::new();
        cm.insert("apiVersion".into(), "v1".into());
        cm.insert("kind".into(), "ConfigMap".into());
        cm.insert("metadata".into(), Value::Mapping(meta));
        cm.insert("data".into(), Value::Mapping(data));
        out.resources.push(Res {
            file: kpath.clone(),
            doc: Value::Mapping(cm),
        });
    }
    for p in seq_at(&k, &["patches"]) {
        let Some(rel) = str_at(p, &["path"]) else {
            out.problems.push(format!(
                "{kpath}: only file patches (`path:`) are used here"
            ));
            continue;
        };
        let path = join(dir, rel);
        let Some(text) = files.get(&path) else {
            out.problems
                .push(format!("{kpath}: patch {rel} does not exist"));
            continue;
        };
        out.referenced.insert(path.clone());
        let docs = match parse_docs(&path, text) {
            Ok(d) => d,
            Err(e) => {
                out.problems.push(e);
                continue;
            }
        };
        for patch in docs {
            let patch = Res {
                file: path.clone(),
                doc: patch,
            };
            let target = out.resources[start..]
                .iter()
                .find(|r| r.kind() == patch.kind() && r.name() == patch.name());
            let Some(target) = target else {
                out.problems.push(format!(
                    "{}: patches no resource of this kustomization",
                    patch.id()
                ));
                continue;
            };
            let have: BTreeSet<&str> =
                seq_at(&target.doc, &["spec", "template", "spec", "containers"])
                    .iter()
                    .filter_map(|c| str_at(c, &["name"]))
                    .collect();
            for c in seq_at(&patch.doc, &["spec", "template", "spec", "containers"]) {
                let name = str_at(c, &["name"]).unwrap_or("");
                if !have.contains(name) {
                    out.problems.push(format!(
                        "{}: patches container {name:?}, which {} lacks",
                        patch.id(),
                        target.id()
                    ));
                }
            }
        }
    }
    if let Some(ns) = str_at(&k, &["namespace"]) {
        for r in &mut out.resources[start..] {
            if r.kind() != "Namespace"
                && let Some(meta) = r.doc.get_mut("metadata").and_then(Value::as_mapping_mut)
            {
                meta.insert("namespace".into(), ns.into());
            }
        }
    }
}

/// Builds the given kustomization roots into one set of resources.
fn build_roots(files: &Files, roots: &[&str]) -> Build {
    let mut out = Build::default();
    for root in roots {
        build(files, root, &mut out);
    }
    out
}

// ---------------------------------------------------------------------------------------------
// Checks on a set of resources.

/// The server's model config (`--config`), mirrored from `ConfigFile` in server/src/config.rs
/// with the same strictness (`deny_unknown_fields`): {"models": {"NAME": "BUNDLE_DIR", ...}}.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ServerConfig {
    models: Entries,
}

/// The models map in file order, repeated names kept (a map type would keep only the last).
struct Entries(Vec<(String, String)>);

impl<'de> Deserialize<'de> for Entries {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = Entries;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a map of model name to bundle directory")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                mut map: A,
            ) -> Result<Entries, A::Error> {
                let mut out = Vec::new();
                while let Some(entry) = map.next_entry::<String, String>()? {
                    out.push(entry);
                }
                Ok(Entries(out))
            }
        }
        d.deserialize_map(V)
    }
}

fn check_model_config(origin: &str, text: &str, problems: &mut Vec<String>) {
    let config: ServerConfig = match serde_json::from_str(text) {
        Ok(c) => c,
        Err(e) => {
            problems.push(format!(
                "{origin}: model config is not the server's shape: {e}"
            ));
            return;
        }
    };
    if config.models.0.is_empty() {
        problems.push(format!("{origin}: model config names no model"));
    }
    let mut names = BTreeSet::new();
    for (name, bundle) in &config.models.0 {
        // The server's rule for model names (ServerConfig::validate).
        let valid = !name.is_empty()
            && name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c));
        if !valid || !names.insert(name.as_str()) {
            problems.push(format!(
                "{origin}: model name {name:?} is invalid or repeated"
            ));
        }
        // Absolute: a relative path would resolve against the ConfigMap mount, not the image.
        if !bundle.starts_with(BUNDLE_ROOT) || bundle.contains("..") {
            problems.push(format!(
                "{origin}: bundle {bundle:?} of model {name} is not below {BUNDLE_ROOT}"
            ));
        }
    }
}

/// Value of `--flag=value` or `--flag value` in `args`, else of the env var in `env`.
fn flag(args: &[String], env: &BTreeMap<String, String>, flag: &str, var: &str) -> Option<String> {
    let eq = format!("{flag}=");
    for (i, a) in args.iter().enumerate() {
        if let Some(v) = a.strip_prefix(&eq) {
            return Some(v.to_string());
        }
        if a == flag {
            return args.get(i + 1).cloned();
        }
    }
    env.get(var).cloned()
}

fn port_of(addr: &str) -> Option<i64> {
    addr.rsplit_once(':').and_then(|(_, p)| p.parse().ok())
}

/// One container of a pod template and what the checks need from it.
struct Container<'a> {
    owner: String,
    pod: &'a Value,
    c: &'a Value,
    ports: BTreeMap<String, i64>,
    args: Vec<String>,
    env: BTreeMap<String, String>,
}

fn containers(r: &Res) -> Vec<Container<'_>> {
    let Some(pod) = at(&r.doc, &["spec", "template", "spec"]) else {
        return Vec::new();
    };
    seq_at(pod, &["containers"])
        .iter()
        .map(|c| {
            let ports = seq_at(c, &["ports"])
                .iter()
                .filter_map(|p| {
                    Some((
                        str_at(p, &["name"]).unwrap_or("").to_string(),
                        int_at(p, &["containerPort"])?,
                    ))
                })
                .collect();
            let strings = |key: &str| -> Vec<String> {
                seq_at(c, &[key])
                    .iter()
                    .filter_map(|a| a.as_str().map(str::to_string))
                    .collect()
            };
            let mut args = strings("command");
            args.extend(strings("args"));
            let env = seq_at(c, &["env"])
                .iter()
                .filter_map(|e| {
                    Some((
                        str_at(e, &["name"])?.to_string(),
                        str_at(e, &["value"]).unwrap_or("").to_string(),
                    ))
                })
                .collect();
            Container {
                owner: format!(
                    "{} container {}",
                    r.id(),
                    str_at(c, &["name"]).unwrap_or("?")
                ),
                pod,
                c,
                ports,
                args,
                env,
            }
        })
        .collect()
}

/// Resolves a port reference (a number or a container port name) against a container.
fn resolve_port(c: &Container<'_>, port: &Value) -> Option<i64> {
    match (port.as_i64(), port.as_str()) {
        (Some(n), _) => c.ports.values().any(|&p| p == n).then_some(n),
        (_, Some(name)) => c.ports.get(name).copied(),
        _ => None,
    }
}

/// The volume mounted at the longest mount path that is a prefix of `path`.
fn volume_for<'a>(c: &Container<'a>, path: &str) -> Option<(&'a Value, String)> {
    let mount = seq_at(c.c, &["volumeMounts"])
        .iter()
        .filter_map(|m| Some((str_at(m, &["mountPath"])?, str_at(m, &["name"])?)))
        .filter(|(mp, _)| {
            path == *mp || path.starts_with(&format!("{}/", mp.trim_end_matches('/')))
        })
        .max_by_key(|(mp, _)| mp.len())?;
    let rest = path[mount.0.len()..].trim_start_matches('/').to_string();
    let vol = seq_at(c.pod, &["volumes"])
        .iter()
        .find(|v| str_at(v, &["name"]) == Some(mount.1))?;
    Some((vol, rest))
}

fn check_pod_security(c: &Container<'_>, problems: &mut Vec<String>) {
    let pod_sc = at(c.pod, &["securityContext"]);
    let c_sc = at(c.c, &["securityContext"]);
    let get = |key: &str| {
        c_sc.and_then(|s| s.get(key))
            .or_else(|| pod_sc.and_then(|s| s.get(key)))
    };
    if get("runAsNonRoot").and_then(Value::as_bool) != Some(true) {
        problems.push(format!("{}: runAsNonRoot must be true", c.owner));
    }
    match get("runAsUser").and_then(Value::as_i64) {
        Some(uid) if uid > 0 => {}
        _ => problems.push(format!("{}: runAsUser must be a non-zero uid", c.owner)),
    }
    let seccomp = c_sc
        .and_then(|s| str_at(s, &["seccompProfile", "type"]))
        .or_else(|| pod_sc.and_then(|s| str_at(s, &["seccompProfile", "type"])));
    if seccomp != Some("RuntimeDefault") {
        problems.push(format!(
            "{}: seccompProfile must be RuntimeDefault",
            c.owner
        ));
    }
    let c_bool = |key: &str| c_sc.and_then(|s| s.get(key)).and_then(Value::as_bool);
    if c_bool("readOnlyRootFilesystem") != Some(true) {
        problems.push(format!("{}: readOnlyRootFilesystem must be true", c.owner));
    }
    if c_bool("allowPrivilegeEscalation") != Some(false) {
        problems.push(format!(
            "{}: allowPrivilegeEscalation must be false",
            c.owner
        ));
    }
    let drops_all = c_sc
        .map(|s| {
            seq_at(s, &["capabilities", "drop"])
                .iter()
                .any(|d| d.as_str() == Some("ALL"))
        })
        .unwrap_or(false);
    if !drops_all {
        problems.push(format!("{}: capabilities must drop ALL", c.owner));
    }
    for key in ["cpu", "memory"] {
        if at(c.c, &["resources", "requests", key]).is_none() {
            problems.push(format!("{}: no resources.requests.{key}", c.owner));
        }
    }
    if at(c.c, &["resources", "limits", "memory"]).is_none() {
        problems.push(format!("{}: no resources.limits.memory", c.owner));
    }
    for m in seq_at(c.c, &["volumeMounts"]) {
        let name = str_at(m, &["name"]).unwrap_or("");
        if !seq_at(c.pod, &["volumes"])
            .iter()
            .any(|v| str_at(v, &["name"]) == Some(name))
        {
            problems.push(format!(
                "{}: mounts volume {name:?}, which the pod lacks",
                c.owner
            ));
        }
    }
}

fn find<'a>(res: &'a [Res], kind: &str, name: &str) -> Option<&'a Res> {
    res.iter().find(|r| r.kind() == kind && r.name() == name)
}

fn check_deployment(res: &[Res], d: &Res, problems: &mut Vec<String>) {
    let selector = labels_at(&d.doc, &["spec", "selector", "matchLabels"]);
    let pod_labels = labels_at(&d.doc, &["spec", "template", "metadata", "labels"]);
    if selector.is_empty() || !is_subset(&selector, &pod_labels) {
        problems.push(format!(
            "{}: selector {selector:?} does not match pod labels {pod_labels:?}",
            d.id()
        ));
    }
    let hpa = res.iter().any(|r| {
        r.kind() == "HorizontalPodAutoscaler"
            && str_at(&r.doc, &["spec", "scaleTargetRef", "kind"]) == Some("Deployment")
            && str_at(&r.doc, &["spec", "scaleTargetRef", "name"]) == Some(d.name())
    });
    if hpa && at(&d.doc, &["spec", "replicas"]).is_some() {
        problems.push(format!(
            "{}: sets replicas although an HPA scales it (re-applying would reset the count)",
            d.id()
        ));
    }
    if let Some(sa) = str_at(&d.doc, &["spec", "template", "spec", "serviceAccountName"])
        && find(res, "ServiceAccount", sa).is_none()
    {
        problems.push(format!("{}: service account {sa} is not defined", d.id()));
    }
    let mut spread = BTreeSet::new();
    for t in seq_at(
        &d.doc,
        &["spec", "template", "spec", "topologySpreadConstraints"],
    ) {
        let key = (
            str_at(t, &["topologyKey"]).unwrap_or(""),
            str_at(t, &["whenUnsatisfiable"]).unwrap_or(""),
        );
        if !spread.insert(key) {
            problems.push(format!(
                "{}: topology spread constraint {key:?} repeated",
                d.id()
            ));
        }
        if !is_subset(
            &labels_at(t, &["labelSelector", "matchLabels"]),
            &pod_labels,
        ) {
            problems.push(format!(
                "{}: topology spread selector does not match the pod labels",
                d.id()
            ));
        }
    }
    let cs = containers(d);
    if cs.is_empty() {
        problems.push(format!("{}: no containers", d.id()));
    }
    for c in &cs {
        check_pod_security(c, problems);
        let Some(&grpc) = c.ports.get("grpc") else {
            problems.push(format!("{}: no container port named grpc", c.owner));
            continue;
        };
        let Some(&metrics) = c.ports.get("metrics") else {
            problems.push(format!("{}: no container port named metrics", c.owner));
            continue;
        };
        match flag(&c.args, &c.env, "--listen", "OFFDYN_LISTEN")
            .as_deref()
            .map(|a| (a, port_of(a)))
        {
            Some((a, Some(p))) if p == grpc && !a.starts_with("127.") => {}
            other => problems.push(format!(
                "{}: --listen {other:?} must bind all interfaces on the grpc port {grpc}",
                c.owner
            )),
        }
        match flag(&c.args, &c.env, "--metrics-listen", "OFFDYN_METRICS_LISTEN")
            .as_deref()
            .map(port_of)
        {
            Some(Some(p)) if p == metrics => {}
            other => problems.push(format!(
                "{}: --metrics-listen port {other:?} is not the metrics port {metrics}",
                c.owner
            )),
        }
        for (probe, service) in [
            ("startupProbe", Some(PLANNER_SERVICE)),
            ("readinessProbe", Some(PLANNER_SERVICE)),
            ("livenessProbe", None),
        ] {
            let Some(p) = at(c.c, &[probe]) else {
                problems.push(format!("{}: no {probe}", c.owner));
                continue;
            };
            let Some(g) = p.get("grpc") else {
                problems.push(format!("{}: {probe} is not a gRPC health probe", c.owner));
                continue;
            };
            if int_at(g, &["port"]) != Some(grpc) {
                problems.push(format!(
                    "{}: {probe} port {:?} is not the grpc port {grpc}",
                    c.owner,
                    g.get("port")
                ));
            }
            if let Some(want) = service
                && str_at(g, &["service"]) != Some(want)
            {
                problems.push(format!("{}: {probe} must ask for service {want}", c.owner));
            }
        }
        // The startup probe must allow model loading: at least a minute of failures.
        let p = at(c.c, &["startupProbe"]);
        let budget = p.map(|p| {
            int_at(p, &["periodSeconds"]).unwrap_or(10)
                * int_at(p, &["failureThreshold"]).unwrap_or(3)
        });
        if budget.is_some_and(|b| b < 60) {
            problems.push(format!(
                "{}: startup probe allows only {budget:?} s for model loading",
                c.owner
            ));
        }
        // SIGTERM comes after the preStop pause; the drain must end before the kubelet kills.
        let grace = int_at(c.pod, &["terminationGracePeriodSeconds"]).unwrap_or(30);
        let drain = flag(
            &c.args,
            &c.env,
            "--shutdown-grace-s",
            "OFFDYN_SHUTDOWN_GRACE_S",
        )
        .and_then(|v| v.parse::<i64>().ok())
        .unwrap_or(30);
        let pause = match seq_at(c.c, &["lifecycle", "preStop", "exec", "command"]) {
            [.., cmd, n] if cmd.as_str().is_some_and(|c| c.ends_with("sleep")) => {
                n.as_str().and_then(|n| n.parse::<i64>().ok()).unwrap_or(0)
            }
            _ => int_at(c.c, &["lifecycle", "preStop", "sleep", "seconds"]).unwrap_or(0),
        };
        if pause + drain > grace {
            problems.push(format!(
                "{}: terminationGracePeriodSeconds {grace} < preStop pause {pause} + --shutdown-grace-s {drain}: in-flight plans would be killed",
                c.owner
            ));
        }
        match flag(&c.args, &c.env, "--config", "OFFDYN_CONFIG") {
            None => problems.push(format!("{}: no --config", c.owner)),
            Some(path) => match volume_for(c, &path) {
                None => problems.push(format!(
                    "{}: --config {path} is on no mounted volume",
                    c.owner
                )),
                Some((vol, key)) => match str_at(vol, &["configMap", "name"]) {
                    None => problems.push(format!(
                        "{}: --config {path} is not on a ConfigMap volume",
                        c.owner
                    )),
                    Some(cm) => match find(res, "ConfigMap", cm) {
                        None => {
                            problems.push(format!("{}: ConfigMap {cm} is not defined", c.owner))
                        }
                        Some(cm) => match str_at(&cm.doc, &["data", key.as_str()]) {
                            None => {
                                problems.push(format!("{}: {} has no key {key}", c.owner, cm.id()))
                            }
                            Some(text) => check_model_config(
                                &format!("{} key {key}", cm.id()),
                                text,
                                problems,
                            ),
                        },
                    },
                },
            },
        }
    }
}

fn check_service(res: &[Res], s: &Res, problems: &mut Vec<String>) {
    let selector = labels_at(&s.doc, &["spec", "selector"]);
    let pods: Vec<&Res> = res
        .iter()
        .filter(|r| r.kind() == "Deployment")
        .filter(|r| {
            !selector.is_empty()
                && is_subset(
                    &selector,
                    &labels_at(&r.doc, &["spec", "template", "metadata", "labels"]),
                )
        })
        .collect();
    if pods.is_empty() {
        problems.push(format!("{}: selector {selector:?} selects no pod", s.id()));
    }
    for p in seq_at(&s.doc, &["spec", "ports"]) {
        let target = p
            .get("targetPort")
            .or_else(|| p.get("port"))
            .cloned()
            .unwrap_or(Value::Null);
        for d in &pods {
            if !containers(d)
                .iter()
                .any(|c| resolve_port(c, &target).is_some())
            {
                problems.push(format!(
                    "{}: targetPort {target:?} is no container port of {}",
                    s.id(),
                    d.id()
                ));
            }
        }
    }
}

fn check_hpa(res: &[Res], h: &Res, problems: &mut Vec<String>) {
    let kind = str_at(&h.doc, &["spec", "scaleTargetRef", "kind"]).unwrap_or("");
    let api = str_at(&h.doc, &["spec", "scaleTargetRef", "apiVersion"]).unwrap_or("");
    let name = str_at(&h.doc, &["spec", "scaleTargetRef", "name"]).unwrap_or("");
    let Some(d) =
        find(res, "Deployment", name).filter(|_| kind == "Deployment" && api == "apps/v1")
    else {
        problems.push(format!(
            "{}: targets {api} {kind} {name}, which is no Deployment here",
            h.id()
        ));
        return;
    };
    let (min, max) = (
        int_at(&h.doc, &["spec", "minReplicas"]).unwrap_or(1),
        int_at(&h.doc, &["spec", "maxReplicas"]).unwrap_or(0),
    );
    if min < 1 || max < min {
        problems.push(format!(
            "{}: needs 1 <= minReplicas ({min}) <= maxReplicas ({max})",
            h.id()
        ));
    }
    let cpu = seq_at(&h.doc, &["spec", "metrics"]).iter().any(|m| {
        str_at(m, &["type"]) == Some("Resource") && str_at(m, &["resource", "name"]) == Some("cpu")
    });
    if !cpu {
        problems.push(format!("{}: no CPU resource metric", h.id()));
    }
    for c in containers(d) {
        if at(c.c, &["resources", "requests", "cpu"]).is_none() {
            problems.push(format!(
                "{}: CPU utilisation needs a CPU request on {}",
                h.id(),
                c.owner
            ));
        }
    }
}

fn check_pdb(res: &[Res], p: &Res, problems: &mut Vec<String>) {
    let selector = labels_at(&p.doc, &["spec", "selector", "matchLabels"]);
    let target = res
        .iter()
        .filter(|r| r.kind() == "Deployment")
        .find(|d| labels_at(&d.doc, &["spec", "selector", "matchLabels"]) == selector);
    let Some(d) = target else {
        problems.push(format!(
            "{}: selector {selector:?} is no Deployment's selector",
            p.id()
        ));
        return;
    };
    let min_available = at(&p.doc, &["spec", "minAvailable"]);
    let max_unavailable = at(&p.doc, &["spec", "maxUnavailable"]);
    if min_available.is_some() == max_unavailable.is_some() {
        problems.push(format!(
            "{}: set exactly one of minAvailable and maxUnavailable",
            p.id()
        ));
    }
    let hpa_min = res
        .iter()
        .filter(|r| {
            r.kind() == "HorizontalPodAutoscaler"
                && str_at(&r.doc, &["spec", "scaleTargetRef", "name"]) == Some(d.name())
        })
        .filter_map(|h| int_at(&h.doc, &["spec", "minReplicas"]))
        .min();
    if let (Some(n), Some(min)) = (min_available.and_then(Value::as_i64), hpa_min)
        && n >= min
    {
        problems.push(format!(
            "{}: minAvailable {n} would block every drain at {min} replicas",
            p.id()
        ));
    }
}

/// The claim behind `path` in container `c`, if that path is on a PVC volume.
fn claim_for<'a>(c: &Container<'a>, path: &str) -> Option<&'a str> {
    volume_for(c, path).and_then(|(v, _)| str_at(v, &["persistentVolumeClaim", "claimName"]))
}

fn check_job(res: &[Res], j: &Res, problems: &mut Vec<String>) {
    let cs = containers(j);
    if cs.is_empty() {
        problems.push(format!("{}: no containers", j.id()));
    }
    let restart = str_at(&j.doc, &["spec", "template", "spec", "restartPolicy"]);
    if !matches!(restart, Some("Never" | "OnFailure")) {
        problems.push(format!(
            "{}: restartPolicy must be Never or OnFailure",
            j.id()
        ));
    }
    for c in &cs {
        check_pod_security(c, problems);
        // Shell command lines (`sh -c "..."`) count word by word.
        let words: Vec<String> = c
            .args
            .iter()
            .flat_map(|a| a.split_whitespace().map(str::to_string))
            .collect();
        let Some(runs_dir) = flag(&words, &BTreeMap::new(), "--runs-dir", "") else {
            problems.push(format!("{}: no --runs-dir", c.owner));
            continue;
        };
        match claim_for(c, &runs_dir) {
            None => problems.push(format!(
                "{}: --runs-dir {runs_dir} is not on a PersistentVolumeClaim volume",
                c.owner
            )),
            Some(claim) => match find(res, "PersistentVolumeClaim", claim) {
                None => problems.push(format!("{}: claim {claim} is not defined", c.owner)),
                Some(pvc) => {
                    let rwx = seq_at(&pvc.doc, &["spec", "accessModes"])
                        .iter()
                        .any(|m| m.as_str() == Some("ReadWriteMany"));
                    if !rwx {
                        problems.push(format!(
                            "{}: pods on many nodes share it, so it must be ReadWriteMany",
                            pvc.id()
                        ));
                    }
                    if pvc.namespace() != j.namespace() {
                        problems.push(format!(
                            "{}: claim {claim} is in namespace {:?}, the Job in {:?}",
                            c.owner,
                            pvc.namespace(),
                            j.namespace()
                        ));
                    }
                }
            },
        }
        if words.windows(2).any(|w| w == ["experiment", "run-index"]) {
            check_grid_job(j, c, problems);
        } else if !words
            .windows(3)
            .any(|w| w == ["report", "--runs-dir", runs_dir.as_str()])
        {
            problems.push(format!(
                "{}: runs neither `experiment run-index` nor `report --runs-dir {runs_dir}`",
                c.owner
            ));
        }
    }
}

fn check_grid_job(j: &Res, c: &Container<'_>, problems: &mut Vec<String>) {
    if str_at(&j.doc, &["spec", "completionMode"]) != Some("Indexed") {
        problems.push(format!(
            "{}: completionMode must be Indexed (one index per grid run)",
            j.id()
        ));
    }
    let completions = int_at(&j.doc, &["spec", "completions"]).unwrap_or(0);
    let parallelism = int_at(&j.doc, &["spec", "parallelism"]).unwrap_or(1);
    if completions < 1 || parallelism < 1 || parallelism > completions {
        problems.push(format!(
            "{}: needs 1 <= parallelism ({parallelism}) <= completions ({completions})",
            j.id()
        ));
    }
    if at(&j.doc, &["spec", "backoffLimitPerIndex"]).is_some()
        && str_at(&j.doc, &["spec", "template", "spec", "restartPolicy"]) != Some("Never")
    {
        problems.push(format!(
            "{}: backoffLimitPerIndex needs restartPolicy Never",
            j.id()
        ));
    }
    // --index $(VAR): VAR is JOB_COMPLETION_INDEX (set by the Job controller) or declared from
    // the completion-index annotation through the downward API.
    match flag(&c.args, &BTreeMap::new(), "--index", "") {
        None => problems.push(format!("{}: no --index", c.owner)),
        Some(v) => {
            let var = v.strip_prefix("$(").and_then(|v| v.strip_suffix(')'));
            let declared = |var: &str| {
                seq_at(c.c, &["env"]).iter().any(|e| {
                    str_at(e, &["name"]) == Some(var)
                        && str_at(e, &["valueFrom", "fieldRef", "fieldPath"])
                            == Some(COMPLETION_INDEX_FIELD)
                })
            };
            if !var.is_some_and(|var| var == "JOB_COMPLETION_INDEX" || declared(var)) {
                problems.push(format!(
                    "{}: --index {v} is not the pod's completion index",
                    c.owner
                ));
            }
        }
    }
    match flag(&c.args, &BTreeMap::new(), "--grid", "") {
        None => problems.push(format!("{}: no --grid", c.owner)),
        Some(path) => {
            if volume_for(c, &path)
                .and_then(|(v, _)| str_at(v, &["configMap", "name"]))
                .is_none()
            {
                problems.push(format!(
                    "{}: --grid {path} is not on a ConfigMap volume",
                    c.owner
                ));
            }
        }
    }
}

/// All checks on one set of resources (one or more kustomization roots, raw or rendered).
fn check_resources(res: &[Res]) -> Vec<String> {
    let mut problems = Vec::new();
    let mut seen = BTreeSet::new();
    for r in res {
        if str_at(&r.doc, &["apiVersion"]).is_none() || r.kind().is_empty() || r.name().is_empty() {
            problems.push(format!(
                "{}: needs apiVersion, kind and metadata.name",
                r.id()
            ));
        }
        if !seen.insert((
            r.kind().to_string(),
            r.namespace().map(str::to_string),
            r.name().to_string(),
        )) {
            problems.push(format!("{}: defined twice", r.id()));
        }
        match r.kind() {
            "Deployment" => check_deployment(res, r, &mut problems),
            "Service" => check_service(res, r, &mut problems),
            "HorizontalPodAutoscaler" => check_hpa(res, r, &mut problems),
            "PodDisruptionBudget" => check_pdb(res, r, &mut problems),
            "Job" => check_job(res, r, &mut problems),
            _ => {}
        }
    }
    let deployments = res.iter().filter(|r| r.kind() == "Deployment").count();
    if deployments > 0 {
        let services: Vec<&Res> = res.iter().filter(|r| r.kind() == "Service").collect();
        let headless_grpc = services.iter().any(|s| {
            str_at(&s.doc, &["spec", "clusterIP"]) == Some("None")
                && seq_at(&s.doc, &["spec", "ports"])
                    .iter()
                    .any(|p| str_at(p, &["targetPort"]) == Some("grpc"))
        });
        if !headless_grpc {
            problems.push("no headless Service (clusterIP: None) for the grpc port: clients cannot balance over pods".into());
        }
        let metrics = services.iter().any(|s| {
            str_at(&s.doc, &["spec", "clusterIP"]) != Some("None")
                && seq_at(&s.doc, &["spec", "ports"])
                    .iter()
                    .any(|p| str_at(p, &["targetPort"]) == Some("metrics"))
        });
        if !metrics {
            problems.push("no ClusterIP Service for the metrics port".into());
        }
        for kind in [
            "HorizontalPodAutoscaler",
            "PodDisruptionBudget",
            "ConfigMap",
        ] {
            if !res.iter().any(|r| r.kind() == kind) {
                problems.push(format!("the planner has no {kind}"));
            }
        }
    }
    problems
}

// ---------------------------------------------------------------------------------------------
// The container build.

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

fn check_dockerfile(files: &Files, res: &[Res]) -> Vec<String> {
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
fn glob(pattern: &[u8], path: &[u8]) -> bool {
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

fn check_dockerignore(files: &Files) -> Vec<String> {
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

// ---------------------------------------------------------------------------------------------
// The whole of deploy/.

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
