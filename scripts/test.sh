#!/usr/bin/env bash
# The README's test command: set up a fresh machine if needed, then run every test of the
# workspace (unit, integration and end-to-end: real MuJoCo, real files, a real gRPC server on
# loopback). Extra arguments go to `cargo test`.
#
# The end-to-end tests in tests/ run the real offdyn-server and offdyn-client binaries. They are
# built here once, with the profile the tests use, and handed to the tests through
# OFFDYN_SERVER_BIN / OFFDYN_CLIENT_BIN, so no test runs a nested `cargo build` of its own.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
scripts/setup.sh

# The profile `cargo test "$@"` will use: dev (target/debug) unless --release or --profile P.
profile=dev
dir=debug
prev=
for arg in "$@"; do
  [[ "$arg" == "--" ]] && break
  case "$arg" in
    --release|-r) profile=release ;;
    --profile=*) profile="${arg#--profile=}" ;;
  esac
  [[ "$prev" == "--profile" ]] && profile="$arg"
  prev="$arg"
done
case "$profile" in
  dev|test) dir=debug ;;
  release|bench) dir=release ;;
  *) dir="$profile" ;;
esac
[[ "$profile" == test ]] && profile=dev
[[ "$profile" == bench ]] && profile=release

cargo build --locked -p offdyn-server -p offdyn-client --bins --profile "$profile"
target="${CARGO_TARGET_DIR:-$root/target}"
[[ "$target" == /* ]] || target="$root/$target"   # the tests run in their package folders
export OFFDYN_SERVER_BIN="$target/$dir/offdyn-server"
export OFFDYN_CLIENT_BIN="$target/$dir/offdyn-client"
# tests/deploy/ renders the Kubernetes overlays with kubectl's kustomize (kubectl >= 1.21;
# Debian's kubernetes-client 1.20 is too old for them). Without it that check is skipped, and
# said so here, never passed silently.
skipped=()
if ! kubectl version --client >/dev/null 2>&1; then
  export OFFDYN_ALLOW_NO_KUBECTL=1
  skipped+=("tests/deploy/main.rs rendered_overlays_are_consistent: kubectl not installed")
fi
# --no-fail-fast: one failing test binary does not hide the results of the others.
cargo test --workspace --locked --no-fail-fast "$@"

# The Python client (clients/python): built from proto/ into a virtual environment, its pytest
# suite run against the server binary built above (a real server on loopback, Gymnasium's
# HalfCheetah-v4 with MuJoCo from PyPI).
venv="$root/.venv-client"
[[ -x "$venv/bin/python" ]] || python3 -m venv "$venv"
"$venv/bin/pip" install --quiet --disable-pip-version-check "./clients/python[gym,test]"
"$venv/bin/pip" install --quiet --disable-pip-version-check --force-reinstall --no-deps ./clients/python
OFFDYN_REQUIRE_GYM=1 "$venv/bin/python" -m pytest -q -p no:cacheprovider -W ignore::DeprecationWarning clients/python/tests
for s in "${skipped[@]}"; do echo "test: SKIPPED $s" >&2; done
