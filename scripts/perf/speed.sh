#!/usr/bin/env bash
# The planner speed benchmark in one run: the speed report (plan latency p50/p99 at batch 1 for
# the cpu and paper presets, training steps/s, ours over the PyTorch reference, the fraction
# of the machine's peak; scripts/perf/run.sh), then the server's Plan bench for each preset at
# 1 and 32 concurrent clients through a real server on loopback (throughput, the gain at 32,
# and the model's own batch-32 gain as its ceiling). Untrained weights of hopper's sizes
# throughout: speed does not depend on the weights.
#
# Usage: scripts/perf/speed.sh [perf args...]   e.g. scripts/perf/speed.sh --iters 15
#   PERF_THREADS (default 2) sizes both burn's rayon pool and PyTorch's; BENCH_SECS (default
#   3) is the server bench's window per point; BENCH_ROUNDS (default 5) its alternating rounds
#   of 1 and 32 clients, whose per-round gains it prints (min / median / max).
set -euo pipefail
cd "$(dirname "$0")/../.."
echo "# Planner speed benchmark ($(git rev-parse --short HEAD)$(git diff --quiet HEAD || echo +dirty), $(date -u +%Y-%m-%dT%H:%MZ))"
echo
scripts/perf/run.sh "$@"
cargo bench -p offdyn-server --bench plan_latency --no-run 2>/dev/null
for preset in cpu paper; do
  echo
  echo "## Through the server: $preset preset, 1 and 32 concurrent clients"
  echo
  echo '```'
  OFFDYN_BENCH_PRESET=$preset OFFDYN_BENCH_SECS=${BENCH_SECS:-3} OFFDYN_BENCH_CLIENTS=1,32 \
    OFFDYN_BENCH_ROUNDS=${BENCH_ROUNDS:-5} \
    cargo bench -q -p offdyn-server --bench plan_latency 2>/dev/null
  echo '```'
done
