#!/usr/bin/env bash
# Figure 3 (the paper's Section V-D): the halfcheetah total-mass sweep. Serves the method's
# bundle and the best baseline's policy of halfcheetah-total-mass (target mass 7 kg, source
# 14 kg) through one offdyn-server and runs `offdyn-client sweep` over the paper's masses
# 3..14 kg, the method's context interpolated from the target context [1, 1, 0] at 7 kg to the
# source context [1, -1, IC] at 14 kg, where IC is the median inverse context of the source
# windows (read from the method's train/summary.json). Writes OUT/{points.json, sweep.png},
# which `offdyn report` finds under its runs directory.
#
#   scripts/results/figure3.sh OURS_TRAIN_DIR BASELINE_LABEL BASELINE_DIR OUT
#
# OURS_TRAIN_DIR: a run's train/ directory (bundle/ and summary.json); BASELINE_DIR: a served
# policy directory (policy.json). Knobs: OFFDYN_BIN (default target/release), EPISODES (10 per
# seed and mass), SEEDS (0).
set -euo pipefail
cd "$(dirname "$0")/../.."
[[ $# -eq 4 ]] || { sed -n 2,15p "$0" >&2; exit 2; }
ours="$1"; base_label="$2"; base="$3"; out="$4"
bin="${OFFDYN_BIN:-target/release}"
for f in "$ours/bundle/manifest.json" "$ours/summary.json" "$base/policy.json"; do
  [[ -f "$f" ]] || { echo "figure3: $f is missing" >&2; exit 1; }
done
ic="$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["context_ranges"]["source"]["inverse_context"][2])' "$ours/summary.json")"
source scripts/lib/serve.sh
mkdir -p "$out"
trap serve_stop EXIT
serve_start "$bin" "ours=$ours/bundle,$base_label=$base" "$out/server.log"
"$bin/offdyn-client" sweep --server "$SERVE_ADDR" --model ours --model "$base_label" \
  --source-context "1,-1,$ic" --episodes "${EPISODES:-10}" --seeds "${SEEDS:-0}" \
  --out "$out" --overwrite --no-progress
