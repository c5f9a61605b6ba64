//! `deploy/` in memory, and a kustomize renderer over it: each root's kustomizations resolved into
//! the resources they name.

use std::collections::BTreeMap;
use std::collections::BTreeSet;
use std::path::Component;
use std::path::Path;
use std::path::PathBuf;

use serde::Deserialize;
use serde_yaml_ng::Value;

/// Kustomization roots that users apply, each checked as one set of resources.
pub(super) const ROOTS: &[&[&str]] = &[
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
pub(super) struct Files(pub(super) BTreeMap<String, String>);

pub(super) fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent folder")
        .to_path_buf()
}

impl Files {
    /// Everything below `deploy/`, plus the root Cargo.toml and .cargo/config.toml.
    pub(super) fn load() -> Files {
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

    pub(super) fn get(&self, path: &str) -> Option<&str> {
        self.0.get(path).map(String::as_str)
    }

    pub(super) fn is_dir(&self, path: &str) -> bool {
        let prefix = format!("{path}/");
        self.0.keys().any(|k| k.starts_with(&prefix))
    }

    /// A copy with `from` (which must occur exactly once in `path`) replaced by `to`.
    pub(super) fn with_edit(&self, path: &str, from: &str, to: &str) -> Files {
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

    pub(super) fn without(&self, path: &str) -> Files {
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
pub(super) fn join(dir: &str, rel: &str) -> String {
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
pub(super) struct Res {
    pub(super) file: String,
    pub(super) doc: Value,
}

impl Res {
    pub(super) fn kind(&self) -> &str {
        str_at(&self.doc, &["kind"]).unwrap_or("")
    }
    pub(super) fn name(&self) -> &str {
        str_at(&self.doc, &["metadata", "name"]).unwrap_or("")
    }
    pub(super) fn namespace(&self) -> Option<&str> {
        str_at(&self.doc, &["metadata", "namespace"])
    }
    pub(super) fn id(&self) -> String {
        format!("{} {} ({})", self.kind(), self.name(), self.file)
    }
}

pub(super) fn at<'a>(v: &'a Value, path: &[&str]) -> Option<&'a Value> {
    path.iter().try_fold(v, |v, k| v.get(*k))
}

pub(super) fn str_at<'a>(v: &'a Value, path: &[&str]) -> Option<&'a str> {
    at(v, path).and_then(Value::as_str)
}

pub(super) fn int_at(v: &Value, path: &[&str]) -> Option<i64> {
    at(v, path).and_then(Value::as_i64)
}

pub(super) fn seq_at<'a>(v: &'a Value, path: &[&str]) -> &'a [Value] {
    at(v, path)
        .and_then(Value::as_sequence)
        .map(Vec::as_slice)
        .unwrap_or(&[])
}

/// A string-to-string mapping (labels, selectors); values that are not strings are skipped.
pub(super) fn labels_at(v: &Value, path: &[&str]) -> BTreeMap<String, String> {
    at(v, path)
        .and_then(Value::as_mapping)
        .map(|m| {
            m.iter()
                .filter_map(|(k, v)| Some((k.as_str()?.to_string(), v.as_str()?.to_string())))
                .collect()
        })
        .unwrap_or_default()
}

pub(super) fn is_subset(small: &BTreeMap<String, String>, big: &BTreeMap<String, String>) -> bool {
    small.iter().all(|(k, v)| big.get(k) == Some(v))
}

/// Every document in a YAML file (empty documents skipped).
pub(super) fn parse_docs(file: &str, text: &str) -> Result<Vec<Value>, String> {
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
pub(super) struct Build {
    pub(super) resources: Vec<Res>,
    /// Every file a kustomization referred to, the kustomization files included.
    pub(super) referenced: BTreeSet<String>,
    pub(super) problems: Vec<String>,
}

pub(super) fn build(files: &Files, dir: &str, out: &mut Build) {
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
pub(super) fn build_roots(files: &Files, roots: &[&str]) -> Build {
    let mut out = Build::default();
    for root in roots {
        build(files, root, &mut out);
    }
    out
}
