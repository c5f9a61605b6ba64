#!/usr/bin/env bash
# Run the planner speed report (models/examples/perf.rs) with the background training job,
# if any, paused for the duration and resumed on any exit. The job's pid file is
# $PERF_PAUSE_PIDFILE (default runs/train-walker2d.pid); nothing else is touched.
# Threads: PERF_THREADS (default 2) sizes both burn's rayon pool and PyTorch's.
# Usage: scripts/perf/run.sh [perf args...]   e.g. scripts/perf/run.sh --json runs/perf.json
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo build --release -p offdyn-models --example perf
paused=()
resume() { for p in "${paused[@]+"${paused[@]}"}"; do kill -CONT "$p" 2>/dev/null || true; done; }
trap resume EXIT
f=${PERF_PAUSE_PIDFILE:-runs/train-walker2d.pid}
if [ -e "$f" ]; then
  p=$(cat "$f")
  if kill -STOP "$p" 2>/dev/null; then paused+=("$p"); echo "[perf] paused pid $p ($f)" >&2; fi
fi
threads=${PERF_THREADS:-2}
RAYON_NUM_THREADS=$threads target/release/examples/perf --threads "$threads" "$@"
