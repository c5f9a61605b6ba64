#!/usr/bin/env bash
# Closed-loop score and speed of the default model served by two offdyn-server binaries, with
# the same client, episodes and seeds, 16 episodes at once. Usage:
#   scripts/perf/compare-servers.sh OLD_SERVER_BIN NEW_SERVER_BIN [CLIENT_BIN]
# COMPARE_SEEDS (default "0 1 2") and COMPARE_EPISODES (default 10 per seed) set the episodes;
# the two servers take turns seed by seed, so slow drifts of the machine hit both alike.
# Writes each evaluation to runs/compare-servers/{old,new}/seed-S/ and prints each one's score
# and throughput, then both servers' mean normalized score over all their episodes with the
# standard error of the difference.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
old=${1:?old offdyn-server binary}; new=${2:?new offdyn-server binary}
client=${3:-target/release/offdyn-client}
seeds=${COMPARE_SEEDS:-0 1 2}
episodes=${COMPARE_EPISODES:-10}
bundle=models/bundles/default
env_name="$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["env"])' "$bundle/manifest.json")"
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
for seed in $seeds; do
  for v in old new; do
    bin=$old; [[ $v == new ]] && bin=$new
    port=$(free_port); mport=$(free_port)
    out=runs/compare-servers/$v/seed-$seed; mkdir -p "$out"
    "$bin" --model "default=$bundle" --listen "127.0.0.1:$port" --metrics-listen "127.0.0.1:$mport" \
      --log warn >"$out/server.log" 2>&1 &
    pid=$!
    for _ in $(seq 1 240); do
      curl -fsS "http://127.0.0.1:$mport/ready" >/dev/null 2>&1 && break
      kill -0 "$pid" 2>/dev/null || { echo "compare-servers: $bin exited; see $out/server.log" >&2; exit 1; }
      sleep 0.5
    done
    echo "== $v seed $seed: $bin"
    "$client" eval --server "http://127.0.0.1:$port" --model default --env "$env_name" \
      --episodes "$episodes" --seeds "$seed" --concurrency 16 --out "$out/eval" --overwrite \
      --no-progress 2>&1 | grep -E "normalized|throughput"
    kill -TERM "$pid"; wait "$pid" || true
  done
done
python3 - "$seeds" <<'PY'
import json, math, statistics as st, sys
scores = {}
for v in ("old", "new"):
    scores[v] = [json.loads(l)["normalized_score"]
                 for s in sys.argv[1].split()
                 for l in open(f"runs/compare-servers/{v}/seed-{s}/eval/episodes.jsonl")]
for v, x in scores.items():
    print(f"{v}: {st.mean(x):.2f} normalized over {len(x)} episodes (std {st.stdev(x):.2f})")
o, n = scores["old"], scores["new"]
se = math.sqrt(st.variance(o) / len(o) + st.variance(n) / len(n))
print(f"new - old: {st.mean(n) - st.mean(o):+.2f}, standard error of the difference {se:.2f}")
PY
