#!/usr/bin/env bash
# Evaluation-only probe of the dynamics-score context: serve a trained run's bundle and
# evaluate it (scripts/recipe/probe.sh, 30 episodes) with the context [1, DS, 0], where DS is
# the median dynamics score of the run's target windows (train/summary.json's
# context_ranges.target.dynamics_score, quantiles [min, 10%, 50%, 90%, max]) instead of the
# target context's 1. Where the classifier barely tells source from target, no target window
# has a score near 1, and [1, 1, 0] asks for a context the denoiser never saw.
#
#   scripts/recipe/target_ds_probe.sh TRAIN_DIR SETTING OUT [QUANTILE_INDEX]
#
# QUANTILE_INDEX: 0-4 into the quantiles (default 2, the median). Writes OUT/{summary.json,
# episodes.jsonl} and prints the score. Knobs: OFFDYN_BIN (default target/release).
set -euo pipefail
cd "$(dirname "$0")/../.."
[[ $# -ge 3 ]] || { sed -n 2,12p "$0" >&2; exit 2; }
train="$1"; setting="$2"; out="$3"; q="${4:-2}"
ds="$(python3 -c 'import json,sys; print(round(json.load(open(sys.argv[1]))["context_ranges"]["target"]["dynamics_score"][int(sys.argv[2])], 3))' "$train/summary.json" "$q")"
echo "target_ds_probe: $setting, dynamics score $ds (quantile index $q)" >&2
scripts/recipe/probe.sh "$train/bundle" "$setting" "$out" --context "1,$ds,0"
