#!/usr/bin/env bash
# Closed-loop score against planning speed for the samplers (DDPM, DDIM, warm
# starts, k actions per plan), on one trained bundle.
#
#   scripts/perf/sampler-curve.sh ENV BUNDLE_DIR [OUT_JSON]
#
# Starts offdyn-server on BUNDLE_DIR (one model thread, RAYON_NUM_THREADS=1, nice 10), then for
# every setting below runs `offdyn-client eval` in ENV with SEEDS x EPISODES episodes,
# CONCURRENCY at once, and collects each run's summary.json into OUT_JSON (default
# docs/perf/sampler-curve-ENV.json). Binaries: $BIN (default target/release), built with
# `cargo build --release -p offdyn-server -p offdyn-client`. Env knobs: SEEDS (0,1,2),
# EPISODES (6), CONCURRENCY (6), MAX_STEPS (1000), PORT (50461), SETTINGS (names, see below).
#
# Scores do not depend on the machine (every plan's noise is seeded from its episode and
# step), but speed does: on a shared machine, run the timing pass afterwards with
# SPEED_ONLY=1 (SPEED_REPS rounds of SPEED_STEPS-step episodes per setting, rotated order,
# background jobs paused); it adds median speeds to OUT_JSON.
set -euo pipefail
cd "$(dirname "$0")/../.."
ENV_NAME=${1:?usage: sampler-curve.sh ENV BUNDLE_DIR [OUT_JSON]}
BUNDLE=${2:?usage: sampler-curve.sh ENV BUNDLE_DIR [OUT_JSON]}
OUT=${3:-docs/perf/sampler-curve-$ENV_NAME.json}
BIN=${BIN:-target/release}
SEEDS=${SEEDS:-0,1,2}
EPISODES=${EPISODES:-6}
CONCURRENCY=${CONCURRENCY:-6}
MAX_STEPS=${MAX_STEPS:-1000}
PORT=${PORT:-50461}
RUNS=${RUNS:-runs/h1/curve-$ENV_NAME}
# name|client flags
ALL_SETTINGS=(
  "ddpm20|--sampler ddpm --denoising-steps 20"
  "ddim10|--sampler ddim --ddim-eta 0 --denoising-steps 10"
  "ddim5|--sampler ddim --ddim-eta 0 --denoising-steps 5"
  "ddim3|--sampler ddim --ddim-eta 0 --denoising-steps 3"
  "warm10-ddpm|--sampler ddpm --denoising-steps 20 --warm-start-steps 10"
  "warm5-ddpm|--sampler ddpm --denoising-steps 20 --warm-start-steps 5"
  "warm5-ddim|--sampler ddim --ddim-eta 0 --denoising-steps 20 --warm-start-steps 5"
  "warm3-ddim|--sampler ddim --ddim-eta 0 --denoising-steps 20 --warm-start-steps 3"
  "warm2-ddim|--sampler ddim --ddim-eta 0 --denoising-steps 20 --warm-start-steps 2"
  "ddpm20-k2|--sampler ddpm --denoising-steps 20 --actions-per-plan 2"
  "ddpm20-k4|--sampler ddpm --denoising-steps 20 --actions-per-plan 4"
  "ddim5-k2|--sampler ddim --ddim-eta 0 --denoising-steps 5 --actions-per-plan 2"
  "warm3-ddim-k2|--sampler ddim --ddim-eta 0 --denoising-steps 20 --warm-start-steps 3 --actions-per-plan 2"
  # The baseline again, last: how far the machine's load moved during the run.
  "ddpm20-again|--sampler ddpm --denoising-steps 20"
)
SETTINGS=${SETTINGS:-$(printf '%s\n' "${ALL_SETTINGS[@]}" | cut -d'|' -f1 | paste -sd,)}
mkdir -p "$RUNS" "$(dirname "$OUT")"
REV=${OFFDYN_GIT_REVISION:-$(git rev-parse HEAD)}

RAYON_NUM_THREADS=1 nice -n 10 "$BIN/offdyn-server" --model "m=$BUNDLE" \
  --listen "127.0.0.1:$PORT" --no-metrics --log warn > "$RUNS/server.log" 2>&1 &
SERVER=$!
trap 'kill $SERVER 2>/dev/null || true' EXIT
for _ in $(seq 120); do
  (echo > "/dev/tcp/127.0.0.1/$PORT") 2>/dev/null && break
  kill -0 $SERVER 2>/dev/null || { cat "$RUNS/server.log"; exit 1; }
  sleep 1
done

if [[ "${SPEED_ONLY:-0}" == 1 ]]; then
  # Timing pass: the closed-loop speed of every setting, SPEED_REPS rounds in rotated order,
  # SPEED_STEPS steps of seed 0 x CONCURRENCY episodes each, with the machine's background jobs
  # paused (runs/bg-pause; resumed on exit). Writes speed.* into OUT_JSON's rows.
  REPS=${SPEED_REPS:-3}
  trap 'kill $SERVER 2>/dev/null || true; [[ -x runs/bg-resume ]] && runs/bg-resume' EXIT
  [[ -x runs/bg-pause ]] && runs/bg-pause
  names=()
  for entry in "${ALL_SETTINGS[@]}"; do
    name=${entry%%|*}; [[ ",$SETTINGS," == *",$name,"* ]] && names+=("$name")
  done
  for rep in $(seq 0 $((REPS - 1))); do
    for i in $(seq 0 $((${#names[@]} - 1))); do
      name=${names[$(((i + rep) % ${#names[@]}))]}
      for entry in "${ALL_SETTINGS[@]}"; do [[ ${entry%%|*} == "$name" ]] && flags=${entry#*|}; done
      # shellcheck disable=SC2086
      RAYON_NUM_THREADS=1 "$BIN/offdyn-client" eval --server "127.0.0.1:$PORT" \
        --model m --env "$ENV_NAME" --seeds 0 --episodes "$CONCURRENCY" \
        --concurrency "$CONCURRENCY" --max-steps "${SPEED_STEPS:-200}" --no-progress --overwrite \
        --out "$RUNS/speed/$name-$rep" $flags 2>/dev/null | grep throughput || true
    done
  done
  python3 - "$OUT" "$RUNS/speed" "$REPS" "$(uptime)" <<'PY'
import json, os, statistics, sys, tempfile
out, d, reps, load = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
doc = json.load(open(out))
for row in doc["rows"]:
    runs = []
    for r in range(reps):
        p = os.path.join(d, f"{row['setting']}-{r}", "summary.json")
        if os.path.exists(p):
            t = json.load(open(p))["throughput"]
            runs.append({"plans_per_s": t["plans_per_s"], "env_steps_per_s": t["env_steps_per_s"]})
    if runs:
        row["speed"] = {
            "median_plans_per_s": statistics.median(x["plans_per_s"] for x in runs),
            "median_env_steps_per_s": statistics.median(x["env_steps_per_s"] for x in runs),
            "runs": runs,
        }
doc["speed_pass"] = {"reps": reps, "background_jobs": "paused (runs/bg-pause)",
                     "load_after": load.strip()}
fd, tmp = tempfile.mkstemp(dir=os.path.dirname(out) or ".", prefix=".tmp-")
with os.fdopen(fd, "w") as f:
    json.dump(doc, f, indent=2)
os.replace(tmp, out)
print(f"added the timing pass to {out}")
PY
  exit 0
fi

for entry in "${ALL_SETTINGS[@]}"; do
  name=${entry%%|*}; flags=${entry#*|}
  [[ ",$SETTINGS," == *",$name,"* ]] || continue
  echo "== $ENV_NAME $name: $flags"
  # shellcheck disable=SC2086
  RAYON_NUM_THREADS=1 nice -n 10 "$BIN/offdyn-client" eval --server "127.0.0.1:$PORT" \
    --model m --env "$ENV_NAME" --seeds "$SEEDS" --episodes "$EPISODES" \
    --concurrency "$CONCURRENCY" --max-steps "$MAX_STEPS" --no-progress --overwrite \
    --out "$RUNS/$name" $flags | tail -4 || echo "(eval $name exited non-zero; see $RUNS/$name)"
done

python3 - "$OUT" "$ENV_NAME" "$BUNDLE" "$REV" "$RUNS" "$SETTINGS" "$SEEDS" "$EPISODES" \
  "$CONCURRENCY" "$MAX_STEPS" "$(uptime)" <<'PY'
import json, os, sys, tempfile
out, env, bundle, rev, runs, settings, seeds, episodes, conc, max_steps, load = sys.argv[1:]
rows = []
for name in settings.split(","):
    p = os.path.join(runs, name, "summary.json")
    if not os.path.exists(p):
        continue
    s = json.load(open(p))
    o = s["config"]["overrides"]
    rows.append({
        "setting": name,
        "sampler": o.get("sampler"), "ddim_eta": o.get("ddim_eta"),
        "denoising_steps": o.get("steps"), "warm_start_steps": o.get("warm_start_steps"),
        "actions_per_plan": s["config"]["actions_per_plan"],
        "normalized_score": s["normalized_score"],
        "normalized_score_over_seeds": s["normalized_score_over_seeds"],
        "episodes_completed": s["episodes"]["completed"], "episodes_failed": s["episodes"]["failed"],
        "plans_per_s": s["throughput"]["plans_per_s"],
        "env_steps_per_s": s["throughput"]["env_steps_per_s"],
        "mean_batch_size": s["throughput"]["mean_batch_size"],
        "plan_latency": s["plan_latency"], "wall_s": s["wall_s"],
        "client_command": s["command"], "git_revision_client": s["git_revision"],
    })
doc = {"env": env, "bundle": bundle, "git_revision": rev, "seeds": seeds,
       "episodes_per_seed": int(episodes), "concurrency": int(conc), "max_steps": int(max_steps),
       "load_after": load.strip(),
       "command": f"scripts/perf/sampler-curve.sh {env} {bundle}", "rows": rows}
d = os.path.dirname(out) or "."
fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp-")
with os.fdopen(fd, "w") as f:
    json.dump(doc, f, indent=2)
os.replace(tmp, out)
print(f"wrote {out} ({len(rows)} settings)")
PY
