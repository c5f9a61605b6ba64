#!/usr/bin/env bash
# The README's main job, on the embedded default model (models/bundles/default, trained by our
# own pipeline; its provenance is in models/bundles/default/provenance.json):
#   1. set up a fresh machine (Debian packages, MuJoCo from the PyPI wheel),
#   2. build the server and client (release),
#   3. start offdyn-server on the default bundle (loopback, a free port),
#   4. run a short closed-loop evaluation on the bundle's target env through the service,
#   5. print the score and where the logs are, then stop the server (SIGTERM, drained).
# Environment knobs: DEMO_EPISODES (default 4), DEMO_SEEDS (0), DEMO_MAX_STEPS (1000),
# DEMO_CONCURRENCY (4), DEMO_OUT (runs/demo-<time>).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
scripts/setup.sh

echo "demo: building offdyn-server and offdyn-client (release)" >&2
cargo build --release --locked -q -p offdyn-server -p offdyn-client

bundle="models/bundles/default"
[[ -f "$bundle/manifest.json" ]] || { echo "demo: $bundle/manifest.json is missing" >&2; exit 1; }
env_name="$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["env"])' "$bundle/manifest.json")"
out="${DEMO_OUT:-runs/demo-$(date -u +%Y%m%dT%H%M%SZ)}"
mkdir -p "$out"
port="$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')"
mport="$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')"

echo "demo: starting offdyn-server on 127.0.0.1:$port with $bundle ($env_name)" >&2
target/release/offdyn-server --model "default=$bundle" --listen "127.0.0.1:$port" \
  --metrics-listen "127.0.0.1:$mport" --log-format json --log info >"$out/server.log" 2>&1 &
server_pid=$!
cleanup() {
  if kill -0 "$server_pid" 2>/dev/null; then
    kill -TERM "$server_pid" 2>/dev/null || true
    wait "$server_pid" 2>/dev/null || true
  fi
}
trap cleanup EXIT

# The client waits for the server itself (connect timeout); give model loading + warm-up time.
for _ in $(seq 1 120); do
  if curl -fsS "http://127.0.0.1:$mport/ready" >/dev/null 2>&1; then break; fi
  kill -0 "$server_pid" 2>/dev/null || { echo "demo: server exited; see $out/server.log" >&2; tail -20 "$out/server.log" >&2; exit 1; }
  sleep 0.5
done

echo "demo: evaluating on $env_name through the service" >&2
target/release/offdyn-client eval --server "http://127.0.0.1:$port" --model default \
  --env "$env_name" --episodes "${DEMO_EPISODES:-4}" --seeds "${DEMO_SEEDS:-0}" \
  --concurrency "${DEMO_CONCURRENCY:-4}" --max-steps "${DEMO_MAX_STEPS:-1000}" \
  --out "$out/eval" --overwrite

cleanup
trap - EXIT
echo "demo: summary      $out/eval/summary.json"
echo "demo: episodes     $out/eval/episodes.jsonl"
echo "demo: server log   $out/server.log"
echo "demo: bundle       $bundle (provenance: manifest.json, provenance.json)"
