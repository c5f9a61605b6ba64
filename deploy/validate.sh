#!/usr/bin/env bash
# Schema check of the Kubernetes manifests, with no cluster: render every kustomization root
# with `kubectl kustomize` and validate each object with the PyPI package kubernetes-validate
# (Kubernetes' own OpenAPI schemas, strict: unknown fields are errors) for the oldest supported
# Kubernetes version (1.29: backoffLimitPerIndex) and a current one.
# Needs kubectl (any recent client: kustomize is built in) and python3; installs
# kubernetes-validate into a throw-away virtual environment. Not part of `cargo test`
# (tests/deploy/ checks consistency; this checks field names and types).
#
#   deploy/validate.sh [K8S_VERSION...]     default: 1.29.0 1.37.0
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
versions=("$@")
((${#versions[@]})) || versions=(1.29.0 1.37.0)
command -v kubectl >/dev/null || { echo "validate: kubectl not found" >&2; exit 1; }

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
python3 -m venv "$work/venv"
"$work/venv/bin/pip" install --quiet --disable-pip-version-check "kubernetes-validate==1.37.0"

for dir in overlays/dev overlays/prod experiment experiment-report; do
  kubectl kustomize "$root/deploy/k8s/$dir" >"$work/${dir//\//-}.yaml"
done
status=0
for v in "${versions[@]}"; do
  echo "validate: Kubernetes $v" >&2
  if ! "$work/venv/bin/kubernetes-validate" --strict --quiet -k "$v" "$work"/*.yaml; then
    status=1
  fi
done
if ((status)); then
  echo "validate: FAILED" >&2
else
  echo "validate: every rendered object matches the schemas of Kubernetes ${versions[*]}" >&2
fi
exit "$status"
