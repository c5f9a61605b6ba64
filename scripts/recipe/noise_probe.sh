#!/usr/bin/env bash
# An evaluation-only probe of the reverse process's noise scale: copy a trained bundle, set its
# manifest's `diffusion.noise_scale` (the factor on every reverse step's added noise; the
# initial noise is never scaled: 1 is the DDPM process, 0 steps to the posterior mean) and
# evaluate the copy on 30 episodes through the service (scripts/recipe/probe.sh).
#
#   scripts/recipe/noise_probe.sh BUNDLE SETTING OUT SCALE [offdyn-client eval flags...]
#
# Writes the copy to OUT.bundle and the evaluation to OUT. Knobs: OFFDYN_BIN (as probe.sh).
# Serving a copy works with binaries from before the per-request option; with a current binary
# `scripts/recipe/probe.sh BUNDLE SETTING OUT --noise-scale SCALE` asks for the same per request.
set -euo pipefail
[[ $# -ge 4 ]] || { sed -n 2,11p "$0" >&2; exit 2; }
b="$1"; setting="$2"; out="$3"; scale="$4"; shift 4
copy="$out.bundle"
rm -rf "$copy"; cp -r "$b" "$copy"
python3 - "$copy/manifest.json" "$scale" <<'PY'
import json, sys
path, scale = sys.argv[1], float(sys.argv[2])
if not scale >= 0:
    sys.exit(f"noise_probe: SCALE must be >= 0, got {sys.argv[2]}")
m = json.load(open(path))
m["diffusion"]["noise_scale"] = scale
json.dump(m, open(path, "w"), indent=2)
PY
"$(dirname "$0")/probe.sh" "$copy" "$setting" "$out" "$@"
