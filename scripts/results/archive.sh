#!/usr/bin/env bash
# Copy the run summaries the report and the recipe table read (never checkpoints or weights)
# from the run directories into docs/results/runs/, so both can be regenerated on a fresh clone
# and no finished run is lost with a machine:
#   - experiment runs (offdyn experiment): run.json, summary.json, train/summary.json and the
#     evaluation's episodes.jsonl, from runs/experiments/<grid>/ to docs/results/runs/<grid>/;
#   - mass sweeps (offdyn-client sweep, scripts/results/figure3.sh) under a grid's directory:
#     points.json, sweep.png and each model's mass-*/{summary.json,episodes.jsonl};
#   - recipe A/B cells (scripts/recipe/ab.sh): config.json, train/summary.json and each
#     eval-*/{summary.json,episodes.jsonl}, from runs/recipe/ to docs/results/runs/recipe/;
#   - learning curves (scripts/curves/ours.sh): points.json, config.json, train/summary.json,
#     each snapshot's snapshot.json and each eval-*/{summary.json,episodes.jsonl}, from
#     runs/curves/ to docs/results/runs/curves/.
#   scripts/results/archive.sh [GRID...]   (default: headline)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$root"
dest=docs/results/runs
grids=("$@"); ((${#grids[@]})) || grids=(headline)
copy() { mkdir -p "$(dirname "$2")"; cp "$1" "$2"; }
for g in "${grids[@]}"; do
  src="runs/experiments/$g"
  [[ -d "$src" ]] || { echo "archive: $src is missing" >&2; continue; }
  for run in "$src"/*/; do
    name="$(basename "$run")"
    [[ -f "$run/summary.json" ]] || continue
    for f in run.json summary.json train/summary.json; do
      [[ -f "$run/$f" ]] && copy "$run/$f" "$dest/$g/$name/$f"
    done
    find "$run" -maxdepth 2 -name episodes.jsonl -path "*eval*" | while read -r e; do
      copy "$e" "$dest/$g/$name/${e#"$run"}"
    done
  done
done
for g in "${grids[@]}"; do
  src="runs/experiments/$g"
  [[ -d "$src" ]] || continue
  find "$src" -maxdepth 2 -name points.json | while read -r p; do
    sweep="$(dirname "$p")"; rel="${sweep#"$src"/}"
    [[ -f "$sweep/sweep.png" ]] || continue
    copy "$p" "$dest/$g/$rel/points.json"
    copy "$sweep/sweep.png" "$dest/$g/$rel/sweep.png"
    find "$sweep" -mindepth 3 -maxdepth 3 -path "*/mass-*/*" \( -name summary.json -o -name episodes.jsonl \) | while read -r e; do
      copy "$e" "$dest/$g/$rel/${e#"$sweep/"}"
    done
  done
done
if [[ -d runs/recipe ]]; then
  find runs/recipe -path "*/eval-*/summary.json" | while read -r s; do
    cell="$(dirname "$(dirname "$s")")"; rel="${cell#runs/recipe/}"
    copy "$s" "$dest/recipe/$rel/$(basename "$(dirname "$s")")/summary.json"
    copy "$(dirname "$s")/episodes.jsonl" "$dest/recipe/$rel/$(basename "$(dirname "$s")")/episodes.jsonl"
    [[ -f "$cell/config.json" ]] && copy "$cell/config.json" "$dest/recipe/$rel/config.json"
    [[ -f "$cell/train/summary.json" ]] && copy "$cell/train/summary.json" "$dest/recipe/$rel/train/summary.json"
  done
fi
if [[ -d runs/curves ]]; then
  find runs/curves -name points.json | while read -r p; do
    cell="$(dirname "$p")"; rel="${cell#runs/curves/}"
    for f in points.json config.json train/summary.json; do
      [[ -f "$cell/$f" ]] && copy "$cell/$f" "$dest/curves/$rel/$f"
    done
    [[ -d "$cell/train/snapshots" ]] && find "$cell/train/snapshots" -name snapshot.json | while read -r s; do
      copy "$s" "$dest/curves/$rel/${s#"$cell/"}"
    done
    find "$cell" -maxdepth 2 -path "*/eval-*" \( -name summary.json -o -name episodes.jsonl \) | while read -r e; do
      copy "$e" "$dest/curves/$rel/${e#"$cell/"}"
    done
  done
fi
echo "archive: $(find "$dest" -type f | wc -l) files under $dest ($(du -sh "$dest" | cut -f1))" >&2
