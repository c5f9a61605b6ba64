#!/usr/bin/env bash
# Closed-loop score and speed of the default model served by two offdyn-server binaries, with
# the same client, episodes and seeds (10 episodes x seeds 0,1,2, 16 at once, as
# scripts/default-bundle.sh measures the bundle). Usage:
#   scripts/perf/compare-servers.sh OLD_SERVER_BIN NEW_SERVER_BIN [CLIENT_BIN]
# Writes each evaluation to runs/compare-servers/{old,new}/ and prints its score and throughput.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
old=${1:?old offdyn-server binary}; new=${2:?new offdyn-server binary}
client=${3:-target/release/offdyn-client}
bundle=models/bundles/default
env_name="$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["env"])' "$bundle/manifest.json")"
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
for v in old new; do
  bin=$old; [[ $v == new ]] && bin=$new
  port=$(free_port); mport=$(free_port)
  out=runs/compare-servers/$v; mkdir -p "$out"
  "$bin" --model "default=$bundle" --listen "127.0.0.1:$port" --metrics-listen "127.0.0.1:$mport" \
    --log warn >"$out/server.log" 2>&1 &
  pid=$!
  for _ in $(seq 1 240); do
    curl -fsS "http://127.0.0.1:$mport/ready" >/dev/null 2>&1 && break
    kill -0 "$pid" 2>/dev/null || { echo "compare-servers: $bin exited; see $out/server.log" >&2; exit 1; }
    sleep 0.5
  done
  echo "== $v: $bin"
  "$client" eval --server "http://127.0.0.1:$port" --model default --env "$env_name" \
    --episodes 10 --seeds 0,1,2 --concurrency 16 --out "$out/eval" --overwrite --no-progress 2>&1 |
    grep -E "normalized|throughput"
  kill -TERM "$pid"; wait "$pid" || true
done
