#!/usr/bin/env bash
# One learning curve of the method: train Algorithm 1 on one setting with the cpu preset's
# recipe for UPDATES denoiser updates, writing a bundle after each count of SNAPSHOTS
# (`denoiser.snapshots`), then evaluate every snapshot and the final bundle through
# offdyn-server on the same episodes.
#
#   scripts/curves/ours.sh OUT SETTING SEED
#
# Writes OUT/SETTING/ours/seedSEED/{config.json, train/, eval-<updates>/summary.json,
# points.json}. points.json: one entry per point with the denoiser updates, the training
# CPU-seconds at that point (the process's CPU when the snapshot was written; the context
# models' training and the data preparation included) and the evaluation's summary.
# Resumable: a finished training or evaluation is skipped, an unfinished training resumes (its
# snapshots then record `resumed_at` > 0 and their CPU-seconds cover only the last process).
# Knobs: OFFDYN_BIN (default target/release), DATA_DIR (runs/datasets), UPDATES (60000 on
# halfcheetah, 45000 otherwise), SNAPSHOTS (comma-separated, below UPDATES; empty for none), EPISODES (10 per
# eval seed), EVAL_SEEDS (0,1,2), VARIANT (a JSON file of TrainConfig fields merged over the
# preset's, e.g. experiments/recipe/ema999.json; the curve is then OUT/SETTING/ours-<name>/).
set -euo pipefail
cd "$(dirname "$0")/../.."
[[ $# -eq 3 ]] || { sed -n 2,18p "$0" >&2; exit 2; }
out="$1"; setting="$2"; seed="$3"
bin="${OFFDYN_BIN:-target/release}"
data="${DATA_DIR:-runs/datasets}"
env_kind="${setting%%-*}"
if [[ "$env_kind" == halfcheetah ]]; then
  updates="${UPDATES:-60000}"; snapshots="${SNAPSHOTS-5000,10000,15000,30000,45000}"
else
  updates="${UPDATES:-45000}"; snapshots="${SNAPSHOTS-4000,8000,15000,30000}"
fi
source_data="$data/$env_kind-medium-expert.hdf5"
target_data="$data/$setting-target.hdf5"
for f in "$source_data" "$target_data"; do
  [[ -f "$f" ]] || { echo "curves: $f is missing (offdyn collect)" >&2; exit 1; }
done
method=ours
[[ -n "${VARIANT:-}" ]] && method="ours-$(basename "$VARIANT" .json)"
cell="$out/$setting/$method/seed$seed"
mkdir -p "$cell"

if [[ ! -f "$cell/config.json" ]]; then
  "$bin/offdyn" train --env "$setting" --source "$source_data" --target "$target_data" \
    --run-dir "$cell/train" --preset cpu --seed "$seed" --print-config >"$cell/config.base.json"
  overlay=(); [[ -n "${VARIANT:-}" ]] && overlay=("$VARIANT")
  python3 scripts/lib/merge_config.py "$cell/config.base.json" "$cell/config.json" \
    "${overlay[@]}" --steps "$updates" --snapshots "$snapshots"
fi
if [[ ! -f "$cell/train/summary.json" ]]; then
  "$bin/offdyn" train --config "$cell/config.json" >"$cell/train.log" 2>&1
  # The final point's CPU: the training process's own, as the runner measures it.
fi

source scripts/lib/serve.sh
trap serve_stop EXIT
points=()
for s in ${snapshots//,/ }; do points+=("$s"); done
points+=("$updates")
for p in "${points[@]}"; do
  [[ -f "$cell/eval-$p/summary.json" ]] && continue
  if [[ "$p" == "$updates" ]]; then b="$cell/train/bundle"; else b="$cell/train/snapshots/$p/bundle"; fi
  serve_start "$bin" "$b" "$cell/server.log"
  "$bin/offdyn-client" eval --server "$SERVE_ADDR" --model m --env "$setting" \
    --episodes "${EPISODES:-10}" --seeds "${EVAL_SEEDS:-0,1,2}" --concurrency 10 \
    --out "$cell/eval-$p" --overwrite --no-progress >"$cell/eval-$p.log" 2>&1
  serve_stop
done
python3 scripts/curves/points.py "$cell" "$updates" "${points[@]}"
echo "curves: $cell done" >&2
