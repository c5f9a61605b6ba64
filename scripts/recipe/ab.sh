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
  steps=15000; [[ "$setting" == hopper-* ]] && steps=8000
  python3 scripts/lib/merge_config.py "$cell/config.base.json" "$cell/config.common.json" \
    experiments/recipe/base.json --steps "$steps"
  overlay=(); [[ "$variant" != base ]] && overlay=("experiments/recipe/$variant.json")
  python3 scripts/lib/merge_config.py "$cell/config.common.json" "$cell/config.json" "${overlay[@]}"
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

source scripts/lib/serve.sh
trap serve_stop EXIT
for s in $samplers; do
  [[ -n "${sampler_flags[$s]+x}" ]] || { echo "ab: unknown sampler variant $s" >&2; exit 2; }
  [[ -f "$cell/eval-$s/summary.json" ]] && continue
  [[ -n "$SERVE_PID" ]] || serve_start "$bin" "$cell/train/bundle" "$cell/server.log"
  # shellcheck disable=SC2086
  "$bin/offdyn-client" eval --server "$SERVE_ADDR" --model m --env "$setting" \
    --episodes "${EPISODES:-10}" --seeds "${EVAL_SEEDS:-0,1,2}" --concurrency 10 \
    ${sampler_flags[$s]} --out "$cell/eval-$s" --overwrite --no-progress >"$cell/eval-$s.log" 2>&1
done
serve_stop
echo "ab: $cell done" >&2
