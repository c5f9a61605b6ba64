#!/usr/bin/env bash
# One cell of the method's recipe A/B: train Algorithm 1 on one setting with one recipe variant
# and one training seed, then evaluate the bundle through offdyn-server with each sampler
# variant on the same episodes.
#
#   scripts/recipe/ab.sh OUT SETTING VARIANT SEED
#
# The config is the cpu budget's (experiments/recipe/base.json, 15,000 denoiser updates or
# 8,000 on hopper) with experiments/recipe/VARIANT.json merged over it ("base" for none).
# Writes OUT/SETTING/VARIANT/seedSEED/{config.json, train/, train.cpu.json (training CPU-s),
# eval-<sampler>/summary.json}.
# Resumable: a finished training or evaluation is skipped, an unfinished training resumes.
# Knobs: OFFDYN_BIN (offdyn, offdyn-server, offdyn-client; default target/release), DATA_DIR
# (runs/datasets), EPISODES (10 per eval seed), EVAL_SEEDS (0,1,2), SAMPLERS (space-separated
# names of the sampler table below).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$root"
[[ $# -eq 4 ]] || { sed -n 2,14p "$0" >&2; exit 2; }
out="$1"; setting="$2"; variant="$3"; seed="$4"
bin="${OFFDYN_BIN:-target/release}"
data="${DATA_DIR:-runs/datasets}"
env_kind="${setting%%-*}"
source_data="$data/$env_kind-medium-expert.hdf5"
target_data="$data/$setting-target.hdf5"
for f in "$source_data" "$target_data"; do
  [[ -f "$f" ]] || { echo "ab: $f is missing (offdyn collect)" >&2; exit 1; }
done
cell="$out/$setting/$variant/seed$seed"
mkdir -p "$cell"

# Sampler variants: name -> offdyn-client eval flags.
declare -A sampler_flags=(
  [ddpm]="--sampler ddpm"
  [ddim]="--sampler ddim --ddim-eta 0"
  [ddim-w0]="--sampler ddim --ddim-eta 0 --guidance 0"
  [ddim-w2]="--sampler ddim --ddim-eta 0 --guidance 2"
  [ddpm-w0]="--sampler ddpm --guidance 0"
  [ddpm-w1.5]="--sampler ddpm --guidance 1.5"
  [ddpm-w3]="--sampler ddpm --guidance 3"
)
samplers="${SAMPLERS:-ddpm ddim ddim-w0}"

if [[ ! -f "$cell/config.json" ]]; then
  "$bin/offdyn" train --env "$setting" --source "$source_data" --target "$target_data" \
    --run-dir "$cell/train" --preset cpu --seed "$seed" --print-config >"$cell/config.base.json"
  python3 - "$cell/config.base.json" experiments/recipe/base.json \
    "experiments/recipe/$variant.json" "$setting" "$cell/config.json" <<'PY'
import json, sys, os
base, common, var, setting, dest = sys.argv[1:]
cfg = json.load(open(base))
def merge(dst, src):
    for k, v in src.items():
        if k == "about":
            continue
        if isinstance(v, dict) and isinstance(dst.get(k), dict):
            merge(dst[k], v)
        else:
            if k not in dst and not isinstance(v, dict):
                sys.exit(f"ab: {k} is not a TrainConfig field")
            dst[k] = v
merge(cfg, json.load(open(common)))
cfg["denoiser"]["steps"] = 8000 if setting.startswith("hopper") else 15000
if os.path.basename(var) != "base.json":
    merge(cfg, json.load(open(var)))
json.dump(cfg, open(dest, "w"), indent=2)
PY
fi
if [[ ! -f "$cell/train/summary.json" ]]; then
  # The training's CPU-seconds (user + system of the process), added up over resumed calls.
  python3 - "$cell" "$bin/offdyn" <<'PY'
import json, os, resource, subprocess, sys
cell, offdyn = sys.argv[1:]
with open(f"{cell}/train.log", "ab") as log:
    rc = subprocess.call([offdyn, "train", "--config", f"{cell}/config.json"], stdout=log, stderr=log)
ru = resource.getrusage(resource.RUSAGE_CHILDREN)
path = f"{cell}/train.cpu.json"
prev = json.load(open(path))["cpu_s"] if os.path.exists(path) else 0.0
json.dump({"cpu_s": prev + ru.ru_utime + ru.ru_stime}, open(path + ".tmp", "w"))
os.replace(path + ".tmp", path)
sys.exit(rc)
PY
fi

port="$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')"
mport="$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')"
server_pid=""
stop() { [[ -n "$server_pid" ]] && { kill -TERM "$server_pid" 2>/dev/null || true; wait "$server_pid" 2>/dev/null || true; }; server_pid=""; }
trap stop EXIT
for s in $samplers; do
  [[ -n "${sampler_flags[$s]+x}" ]] || { echo "ab: unknown sampler variant $s" >&2; exit 2; }
  [[ -f "$cell/eval-$s/summary.json" ]] && continue
  if [[ -z "$server_pid" ]]; then
    "$bin/offdyn-server" --model "m=$cell/train/bundle" --listen "127.0.0.1:$port" \
      --metrics-listen "127.0.0.1:$mport" --log warn >"$cell/server.log" 2>&1 &
    server_pid=$!
    for _ in $(seq 1 240); do
      curl -fsS "http://127.0.0.1:$mport/ready" >/dev/null 2>&1 && break
      kill -0 "$server_pid" 2>/dev/null || { echo "ab: server exited; see $cell/server.log" >&2; exit 1; }
      sleep 0.5
    done
  fi
  # shellcheck disable=SC2086
  "$bin/offdyn-client" eval --server "http://127.0.0.1:$port" --model m --env "$setting" \
    --episodes "${EPISODES:-10}" --seeds "${EVAL_SEEDS:-0,1,2}" --concurrency 10 \
    ${sampler_flags[$s]} --out "$cell/eval-$s" --overwrite --no-progress >"$cell/eval-$s.log" 2>&1
done
stop
echo "ab: $cell done" >&2
