#!/usr/bin/env bash
# The README's main job, on the embedded default model (models/bundles/default, trained by our
# own pipeline; its provenance is in models/bundles/default/provenance.json):
#   1. set up a fresh machine (Debian packages, MuJoCo from the PyPI wheel),
#   2. build the server and client (release),
#   3. start offdyn-server on the default bundle (loopback, a free port),
#   4. run a short closed-loop evaluation on the bundle's target env through the service,
#   5. print the score and where the logs are, then stop the server (SIGTERM, drained).
# Environment knobs: DEMO_EPISODES (per seed, default 10), DEMO_SEEDS (0,1,2: 30 episodes, the
# provenance's protocol), DEMO_MAX_STEPS (1000), DEMO_CONCURRENCY (16), DEMO_OUT
# (runs/demo-<time>).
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
  --env "$env_name" --episodes "${DEMO_EPISODES:-10}" --seeds "${DEMO_SEEDS:-0,1,2}" \
  --concurrency "${DEMO_CONCURRENCY:-16}" --max-steps "${DEMO_MAX_STEPS:-1000}" \
  --out "$out/eval" --overwrite

cleanup
trap - EXIT
# The score beside the two references it should beat: the target data's own score (from the
# bundle's provenance.json) and the best baseline on the same setting (docs/results/table1.json).
python3 - "$out/eval/summary.json" "$bundle/provenance.json" docs/results/table1.json "$env_name" <<'PY'
import json, math, os, sys
summary, provenance, table, env = sys.argv[1:]
s = json.load(open(summary))["normalized_score"]
sem = s["std"] / math.sqrt(max(s["n"], 1))
line = f"demo: normalized score {s['mean']:.1f} +- {sem:.1f} (standard error) over {s['n']} episodes"
ev = json.load(open(provenance)).get("evaluation", {})
if ev.get("target_data") is not None:
    line += f"; target data {ev['target_data']:.1f}"
if ev.get("normalized_mean") is not None:
    line += f"; this bundle over {ev['episodes']} episodes at its provenance: {ev['normalized_mean']:.1f}"
if os.path.exists(table):
    methods = json.load(open(table))["settings"].get(env, {}).get("methods", {})
    base = {m: v for m, v in methods.items() if m != "ours"}
    if base:
        m, v = max(base.items(), key=lambda kv: kv[1]["mean"])
        line += f"; best baseline {m} {v['mean']:.1f} ({v['seeds']} seeds, {table})"
print(line, file=sys.stderr)
PY
echo "demo: summary      $out/eval/summary.json"
echo "demo: episodes     $out/eval/episodes.jsonl"
echo "demo: server log   $out/server.log"
echo "demo: bundle       $bundle (provenance: manifest.json, provenance.json)"
