#!/usr/bin/env bash
# An evaluation-only probe of a trained bundle: serve it and evaluate 30 episodes (eval seeds
# 0, 1, 2 x 10) with the given offdyn-client eval flags, e.g. --guidance 3, --candidates 8,
# --context 0.8,1,0. With PROBE_INVERSE_ACTION=1 the bundle is copied and served with context
# set r+ds+ia: its first action is then the target inverse model's I(s_0, s_1) of the planned
# states, and the inverse-dynamics context is dropped (as in training's context dropout).
#
#   scripts/recipe/probe.sh BUNDLE SETTING OUT [offdyn-client eval flags...]
#
# Writes OUT/{summary.json,episodes.jsonl} and prints the mean normalized score and its
# standard error. Knobs: OFFDYN_BIN (default target/release).
set -euo pipefail
[[ $# -ge 3 ]] || { sed -n 2,12p "$0" >&2; exit 2; }
b="$1"; setting="$2"; out="$3"; shift 3
bin="${OFFDYN_BIN:-target/release}"
# A pinned binary (scripts/background.sh pin) names its revision; the summary records it.
[[ -f "$bin/REVISION" ]] && export OFFDYN_GIT_REVISION="$(cat "$bin/REVISION")"
if [[ "${PROBE_INVERSE_ACTION:-0}" == 1 ]]; then
  copy="$out.bundle"
  rm -rf "$copy"; cp -r "$b" "$copy"
  sed -i 's/"context_set": "r+ds+id"/"context_set": "r+ds+ia"/' "$copy/manifest.json"
  b="$copy"
fi
mkdir -p "$(dirname "$out")"
source "$(dirname "$0")/../lib/serve.sh"
trap serve_stop EXIT
serve_start "$bin" "$b" "$out.server.log"
"$bin/offdyn-client" eval --server "$SERVE_ADDR" --model m --env "$setting" \
  --episodes 10 --seeds 0,1,2 --concurrency 10 --out "$out" --overwrite --no-progress "$@" >"$out.log" 2>&1
python3 -c "import json; s=json.load(open('$out/summary.json'))['normalized_score']; print('$out', round(s['mean'],1), '+-', round(s['std']/(s['n']-1)**0.5,1))"
