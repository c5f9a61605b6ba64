#!/usr/bin/env bash
# One-time set-up of a fresh Debian machine for offdyn, idempotent:
#   - Debian packages: libhdf5-dev (HDF5 1.10, for the D4RL dataset format), pkg-config, and
#     python3-venv / python3-pip where missing (the Python client's tests);
#   - MuJoCo 3.17.0 from the PyPI wheel into third_party/mujoco/lib (scripts/setup-mujoco.sh).
# Nothing here needs to be re-run by hand: scripts/test.sh and scripts/demo.sh call it.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"

need_pkgs=()
[[ -d /usr/include/hdf5/serial || -f /usr/include/hdf5.h ]] || need_pkgs+=(libhdf5-dev)
command -v pkg-config >/dev/null 2>&1 || need_pkgs+=(pkg-config)
# The Python client's tests run in a virtual environment (scripts/test.sh); Debian ships venv
# and pip apart from python3.
python3 -c 'import ensurepip, venv' >/dev/null 2>&1 || need_pkgs+=(python3-venv)
python3 -m pip --version >/dev/null 2>&1 || need_pkgs+=(python3-pip)
if ((${#need_pkgs[@]})); then
  sudo=""
  if [[ $(id -u) -ne 0 ]]; then sudo="sudo"; fi
  echo "setup: installing Debian packages: ${need_pkgs[*]}" >&2
  $sudo apt-get update -qq >/dev/null
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${need_pkgs[@]}" >/dev/null
fi

"$root/scripts/setup-mujoco.sh"
command -v cargo >/dev/null 2>&1 || { echo "setup: cargo not found (install Rust >= 1.95)" >&2; exit 1; }
