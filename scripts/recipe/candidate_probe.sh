#!/usr/bin/env bash
# An evaluation-only probe of how a request's candidates become its plan: copy a trained
# bundle, set its manifest's `guidance.candidate_rule` (best_dynamics_score: the candidate
# with the highest Eq. 4 score; mean: the mean of the candidates in normalized units) and
# evaluate the copy with K candidates per request on 30 episodes through the service
# (scripts/recipe/probe.sh).
#
#   scripts/recipe/candidate_probe.sh BUNDLE SETTING OUT RULE K [offdyn-client eval flags...]
#
# Writes the copy to OUT.bundle and the evaluation to OUT. Knobs: OFFDYN_BIN (as probe.sh).
set -euo pipefail
[[ $# -ge 5 ]] || { sed -n 2,10p "$0" >&2; exit 2; }
b="$1"; setting="$2"; out="$3"; rule="$4"; k="$5"; shift 5
case "$rule" in best_dynamics_score|mean) ;; *)
  echo "candidate_probe: RULE must be best_dynamics_score or mean, got $rule" >&2; exit 2;; esac
[[ "$k" =~ ^[1-9][0-9]*$ ]] || { echo "candidate_probe: K must be a positive integer, got $k" >&2; exit 2; }
copy="$out.bundle"
rm -rf "$copy"; cp -r "$b" "$copy"
python3 - "$copy/manifest.json" "$rule" <<'PY'
import json, sys
path, rule = sys.argv[1], sys.argv[2]
m = json.load(open(path))
m["guidance"]["candidate_rule"] = rule
json.dump(m, open(path, "w"), indent=2)
PY
"$(dirname "$0")/probe.sh" "$copy" "$setting" "$out" --candidates "$k" "$@"
