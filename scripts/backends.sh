#!/usr/bin/env bash
# The backends other than flex (docs/performance.md "Backends"): a build with
# `--features tch,wgpu`, its test against flex (models/tests/backends.rs: same plans for the
# same seed, same loss and gradients), then the perf report with its "Backends" section.
#
# - tch: LibTorch through burn-tch, linked against the PyTorch in .venv (torch 2.9.0, the one
#   the PyTorch reference uses; installed here if missing) instead of a libtorch download.
# - wgpu: burn's CubeCL wgpu backend (Vulkan). Without a GPU it runs on Mesa's lavapipe, a
#   software Vulkan driver (Debian package mesa-vulkan-drivers, installed here if missing).
#
# Usage: scripts/backends.sh [perf args...]   e.g. scripts/backends.sh --iters 15 --json FILE
#   BACKENDS=flex,tch,wgpu-cpu (default) picks the report's backends; OFFDYN_TEST_GPU=1 adds
#   the GPU devices (tch-cuda:0, wgpu) to the test on a machine that has one.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! .venv/bin/python -c 'import torch' 2>/dev/null; then
  echo "[backends] installing torch 2.9.0 into .venv" >&2
  python3 -m venv .venv
  .venv/bin/pip install --quiet torch==2.9.0
fi
if ! ls /usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null 2>&1; then
  echo "[backends] installing Mesa's Vulkan drivers (lavapipe)" >&2
  sudo_=""
  [ "$(id -u)" -eq 0 ] || sudo_=sudo
  $sudo_ apt-get install -y --no-install-recommends mesa-vulkan-drivers libvulkan1
fi

export LIBTORCH_USE_PYTORCH=1 PATH="$PWD/.venv/bin:$PATH"
torch_lib=$(.venv/bin/python -c 'import os, torch; print(os.path.join(os.path.dirname(torch.__file__), "lib"))')
export LD_LIBRARY_PATH="$torch_lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"

features=tch,wgpu
cargo test --release -p offdyn-models --features "$features" --test backends
cargo build --release -p offdyn-models --features "$features" --example perf
threads=${PERF_THREADS:-2}
RAYON_NUM_THREADS=$threads target/release/examples/perf --threads "$threads" \
  --train-rounds 0 --backends "${BACKENDS:-flex,tch,wgpu-cpu}" "$@"
