#!/usr/bin/env bash
# Evaluation-only arms of a grid's trained method bundles, laid out for
# scripts/recipe/paired_arms.py: for every finished cell GRID_RUNS/<setting>__ours__seed<S>,
# OUT/<setting>-s<S>/ gets the cell's config.json, summary.json (with the runner's training
# CPU of that run alone, `compute.train`), eval/ (its evaluation at the configured
# guidance), w0/ (its evaluation at w = 0, where the grid ran one), train/summary.json, and
# one arm ARM/ per ARM=FLAGS argument: scripts/recipe/probe.sh on the cell's bundle with
# FLAGS (offdyn-client eval flags, the same 30 episodes). An arm already there is kept.
#
#   scripts/recipe/grid_probe.sh GRID_RUNS OUT ARM=FLAGS [ARM=FLAGS ...]
#   e.g. scripts/recipe/grid_probe.sh runs/experiments/halfcheetah-u32 OUT w0.9='--guidance 0.9'
#
# Knobs: OFFDYN_BIN (default target/release), passed to probe.sh.
set -euo pipefail
[[ $# -ge 3 ]] || { sed -n 2,12p "$0" >&2; exit 2; }
runs="$1"; out="$2"; shift 2
here="$(dirname "$0")"
for cell in "$runs"/*__ours__seed*; do
  [[ -f "$cell/summary.json" && -d "$cell/train/bundle" ]] || continue
  name="$(basename "$cell")"
  setting="${name%%__ours__seed*}"; seed="${name##*__ours__seed}"
  d="$out/$setting-s$seed"
  mkdir -p "$d/train"
  cp "$cell/train/config.json" "$d/config.json"
  cp "$cell/summary.json" "$d/summary.json"
  cp "$cell/train/summary.json" "$d/train/summary.json"
  rm -rf "$d/eval"; cp -r "$cell/eval" "$d/eval"
  if [[ -d "$cell/eval-w0" ]]; then rm -rf "$d/w0"; cp -r "$cell/eval-w0" "$d/w0"; fi
  for arm in "$@"; do
    label="${arm%%=*}"; flags="${arm#*=}"
    [[ -f "$d/$label/summary.json" ]] && continue
    # shellcheck disable=SC2086 # FLAGS are words for offdyn-client eval
    "$here/probe.sh" "$cell/train/bundle" "$setting" "$d/$label" $flags
    rm -f "$d/$label.log" "$d/$label.server.log"
  done
done
