//! Checks of the rendered Kubernetes resources: the Deployment, its probes and flags, the Services,
//! the HPA, the PDB, the Jobs and the model config.

use std::collections::BTreeMap;
use std::collections::BTreeSet;

use serde::Deserialize;
use serde_yaml_ng::Value;

use super::kustomize::{Res, at, int_at, is_subset, labels_at, seq_at, str_at};

/// The gRPC service whose health the readiness and startup probes ask for.
const PLANNER_SERVICE: &str = "offdyn.planner.v1.Planner";

/// Where the image puts model bundles; the model config must point below it.
const BUNDLE_ROOT: &str = "/opt/offdyn/models/";

/// The annotation the Job controller sets to a pod's completion index.
const COMPLETION_INDEX_FIELD: &str =
    "metadata.annotations['batch.kubernetes.io/job-completion-index']";

/// The server's model config (`--config`), mirrored from `ConfigFile` in server/src/config.rs
/// with the same strictness (`deny_unknown_fields`): {"models": {"NAME": "BUNDLE_DIR", ...}}.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ServerConfig {
    pub(super) models: Entries,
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
pub(super) fn flag(
    args: &[String],
    env: &BTreeMap<String, String>,
    flag: &str,
    var: &str,
) -> Option<String> {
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

pub(super) fn port_of(addr: &str) -> Option<i64> {
    addr.rsplit_once(':').and_then(|(_, p)| p.parse().ok())
}

/// One container of a pod template and what the checks need from it.
pub(super) struct Container<'a> {
    pub(super) owner: String,
    pub(super) pod: &'a Value,
    pub(super) c: &'a Value,
    pub(super) ports: BTreeMap<String, i64>,
    pub(super) args: Vec<String>,
    pub(super) env: BTreeMap<String, String>,
}

pub(super) fn containers(r: &Res) -> Vec<Container<'_>> {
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

pub(super) fn find<'a>(res: &'a [Res], kind: &str, name: &str) -> Option<&'a Res> {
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
pub(super) fn check_resources(res: &[Res]) -> Vec<String> {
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
