#!/usr/bin/env bash
# The README's test command: set up a fresh machine if needed, then run every test of the
# workspace (unit, integration and end-to-end: real MuJoCo, real files, a real gRPC server on
# loopback). Extra arguments go to `cargo test`.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
scripts/setup.sh
cargo test --workspace --locked "$@"
