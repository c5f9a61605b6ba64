#!/usr/bin/env bash
# Rebuild the embedded default model (models/bundles/default) from scratch with our own
# pipeline, and write its provenance.json:
#   1. collect the halfcheetah medium-expert source data and the halfcheetah-total-mass target
#      data with the committed SAC policies in policies/ (`offdyn collect`),
#   2. train the method on them with the cpu preset and the default recipe (`offdyn train`,
#      Algorithm 1),
#   3. serve the new bundle (`offdyn-server`) and measure it through the service on its target
#      env, 10 episodes x seeds 0,1,2 (`offdyn-client eval`),
#   4. install the bundle into models/bundles/default (staged, then renamed) with
#      provenance.json = the pipeline's commands, the training provenance (config, dataset
#      hashes, steps, seed, revision), the training summary and the measured score.
# Takes about 10-15 minutes on 2 cores. Knobs: OFFDYN_BIN (directory of offdyn, offdyn-server
# and offdyn-client; default: build them into target/release), DATA_DIR (runs/datasets),
# RUN_DIR (runs/default/halfcheetah-total-mass-cpu; must not exist unless RESUME=1),
# RECIPE (experiments/recipe/default-model.json), DENOISER_STEPS (the recipe's).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"

env_name="halfcheetah-total-mass"
# The default model's recipe: the cpu preset with the fields of RECIPE merged over it
# (experiments/recipe/default-model.json: 45,000 denoiser updates, no EMA, as the committed
# bundle was trained); DENOISER_STEPS overrides its update count.
recipe="${RECIPE:-experiments/recipe/default-model.json}"
denoiser_steps="${DENOISER_STEPS:-}"
data="${DATA_DIR:-runs/datasets}"
run="${RUN_DIR:-runs/default/$env_name-cpu}"
bundle="models/bundles/default"
if [[ -z "${OFFDYN_BIN:-}" ]]; then
  cargo build --release --locked -q -p offdyn -p offdyn-server -p offdyn-client
  bin="target/release"
else
  bin="$OFFDYN_BIN"
fi
for b in offdyn offdyn-server offdyn-client; do
  [[ -x "$bin/$b" ]] || { echo "default-bundle: $bin/$b is missing" >&2; exit 1; }
done
if [[ -e "$run" && "${RESUME:-0}" != 1 ]]; then
  echo "default-bundle: $run exists; move it away or set RESUME=1 to resume it" >&2
  exit 1
fi

source_data="$data/halfcheetah-medium-expert.hdf5"
target_data="$data/$env_name-target.hdf5"
pipeline=()
step() { echo "default-bundle: $*" >&2; pipeline+=("$*"); "$@"; }

# Collecting is deterministic (same policies and seed, same bytes) and takes seconds.
step "$bin/offdyn" collect --source halfcheetah --data-dir "$data"
step "$bin/offdyn" collect --target "$env_name" --data-dir "$data"
mkdir -p "$run"
"$bin/offdyn" train --env "$env_name" --source "$source_data" --target "$target_data" \
  --run-dir "$run" --preset cpu --print-config >"$run/preset-config.json"
python3 scripts/lib/merge_config.py "$run/preset-config.json" "$run/train-config.json" "$recipe" \
  ${denoiser_steps:+--steps "$denoiser_steps"}
step "$bin/offdyn" train --config "$run/train-config.json"

port="$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')"
mport="$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')"
eval_dir="$run/eval-default-30ep"
pipeline+=("$bin/offdyn-server --model default=$run/bundle --listen 127.0.0.1:$port")
"$bin/offdyn-server" --model "default=$run/bundle" --listen "127.0.0.1:$port" \
  --metrics-listen "127.0.0.1:$mport" --log-format json --log info >"$run/server.log" 2>&1 &
server_pid=$!
trap 'kill -TERM $server_pid 2>/dev/null || true; wait $server_pid 2>/dev/null || true' EXIT
for _ in $(seq 1 240); do
  curl -fsS "http://127.0.0.1:$mport/ready" >/dev/null 2>&1 && break
  kill -0 "$server_pid" 2>/dev/null || { echo "default-bundle: server exited; see $run/server.log" >&2; exit 1; }
  sleep 0.5
done
step "$bin/offdyn-client" eval --server "http://127.0.0.1:$port" --model default --env "$env_name" \
  --episodes 10 --seeds 0,1,2 --concurrency 16 --out "$eval_dir" --overwrite --no-progress
kill -TERM "$server_pid"; wait "$server_pid" || true; trap - EXIT
# The target data's own score: the normalized score of its complete episodes.
step "$bin/offdyn" datasets --data-dir "$data" >"$run/datasets.md"

# Stage the new bundle beside the old one, then swap it in with renames.
stage="$bundle.new"; rm -rf "$stage"; cp -r "$run/bundle" "$stage"
python3 - "$stage" "$run" "$eval_dir" "$env_name" "${pipeline[@]}" <<'EOF'
import json, sys
stage, run, eval_dir, env_name, *pipeline = sys.argv[1:]
target_data = None
for line in open(f"{run}/datasets.md"):
    cells = [c.strip() for c in line.strip().strip("|").split("|")]
    if cells and cells[0] == f"{env_name}-target.hdf5":
        target_data = float(cells[7])
if target_data is None:
    sys.exit(f"default-bundle: no {env_name}-target.hdf5 row in {run}/datasets.md")
measured = json.load(open(f"{eval_dir}/summary.json"))
manifest = json.load(open(f"{stage}/manifest.json"))
provenance = {
    "about": "Provenance of the embedded default model (models/bundles/default): trained by "
    "`offdyn train` (Algorithm 1) on datasets collected by `offdyn collect` with the committed "
    "SAC policies in policies/, evaluated through offdyn-server by `offdyn-client eval`; "
    "rebuilt end to end by scripts/default-bundle.sh.",
    "pipeline": pipeline,
    "training": manifest["provenance"],
    "training_summary": json.load(open(f"{run}/summary.json")),
    "measured_score": measured,
    "evaluation": {
        "normalized_mean": measured["normalized_score"]["mean"],
        "normalized_std": measured["normalized_score"]["std"],
        "episodes": measured["normalized_score"]["n"],
        "target_data": target_data,
    },
}
with open(f"{stage}/provenance.json", "w") as f:
    json.dump(provenance, f, indent=1)
    f.write("\n")
s = provenance["measured_score"]["normalized_score"]
print(f"default-bundle: measured {s['mean']:.2f} +- {s['std']:.2f} normalized over {s['n']} episodes (target data {target_data:.1f})", file=sys.stderr)
EOF
rm -rf "$bundle.old"
[[ -d "$bundle" ]] && mv "$bundle" "$bundle.old"
mv "$stage" "$bundle" && rm -rf "$bundle.old"
echo "default-bundle: installed $bundle (provenance.json beside it)" >&2
# The pinned plan of the committed bundle (models/tests/bundle.rs) follows the new weights.
OFFDYN_BLESS=1 cargo test -q -p offdyn-models --test bundle committed_default >&2
echo "default-bundle: models/tests/fixtures/default_plan.json rewritten for the new weights" >&2
