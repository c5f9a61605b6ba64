#!/usr/bin/env bash
# Train the method with one context set on one setting and training seed at the cpu preset
# (`offdyn train`, one thread), then evaluate its bundle on 30 episodes through the service
# (scripts/recipe/probe.sh, eval seeds 0, 1, 2 x 10), with the given probe flags.
#
#   scripts/recipe/train-probe.sh OUT SETTING CONTEXT_SET SEED [offdyn-client eval flags...]
#
# CONTEXT_SET as `offdyn train --context-set` (r, r-oh, r-ds, r-ds-id, r-ds-ia). Writes the
# run to OUT/train and the evaluation to OUT/eval; a finished training is resumed (so skipped).
# With SOURCE=target the target dataset is also the source (a planner of the target data
# alone). TRAIN_ARGS adds flags to `offdyn train` (e.g. "--context-steps 30000"); PATCH, a
# JSON object, is merged into the resolved config (e.g. '{"inverse": {"hidden": [256, 256]}}'),
# which is then trained with --config.
# Knobs: OFFDYN_BIN (default target/release; a pinned binary's REVISION is recorded),
# DATA_DIR (runs/datasets).
set -euo pipefail
[[ $# -ge 4 ]] || { sed -n 2,15p "$0" >&2; exit 2; }
out="$1"; setting="$2"; cs="$3"; seed="$4"; shift 4
bin="${OFFDYN_BIN:-target/release}"
# A pinned binary (scripts/background.sh pin) names the revision it was built from.
[[ -f "$bin/REVISION" ]] && export OFFDYN_GIT_REVISION="$(cat "$bin/REVISION")"
data="${DATA_DIR:-runs/datasets}"
env_kind="${setting%%-*}"
source_data="$data/$env_kind-medium-expert.hdf5"
target_data="$data/$setting-target.hdf5"
[[ "${SOURCE:-}" == target ]] && source_data="$target_data"
for f in "$source_data" "$target_data"; do
  [[ -f "$f" ]] || { echo "train-probe: $f is missing (offdyn collect)" >&2; exit 1; }
done
mkdir -p "$out"
flags=(--env "$setting" --source "$source_data" --target "$target_data" --run-dir "$out/train"
  --preset cpu --context-set "$cs" --seed "$seed" ${TRAIN_ARGS:-})
if [[ -n "${PATCH:-}" ]]; then
  "$bin/offdyn" train "${flags[@]}" --print-config | PATCH="$PATCH" python3 -c '
import json, os, sys
def merge(a, b):
    for k, v in b.items():
        a[k] = merge(a[k], v) if isinstance(v, dict) and isinstance(a.get(k), dict) else v
    return a
json.dump(merge(json.load(sys.stdin), json.loads(os.environ["PATCH"])), sys.stdout, indent=2)
' >"$out/config.json"
  flags=(--config "$out/config.json")
fi
RAYON_NUM_THREADS=1 "$bin/offdyn" train "${flags[@]}" >"$out/train.log" 2>&1
RAYON_NUM_THREADS=1 OFFDYN_BIN="$bin" "$(dirname "$0")/probe.sh" "$out/train/bundle" "$setting" \
  "$out/eval" "$@"
