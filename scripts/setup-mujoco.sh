#!/usr/bin/env bash
# Fetch libmujoco.so.3.17.0 from the PyPI `mujoco==3.17.0` wheel into third_party/mujoco/lib.
# Idempotent: does nothing when the library is already there. No system-wide changes.
set -euo pipefail
MUJOCO_VERSION=3.17.0
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
dest="$root/third_party/mujoco/lib"
lib="$dest/libmujoco.so.$MUJOCO_VERSION"
if [[ -f "$lib" && -L "$dest/libmujoco.so" ]]; then
  exit 0
fi
mkdir -p "$dest"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
echo "setup-mujoco: downloading the mujoco==$MUJOCO_VERSION wheel from PyPI" >&2
python3 -m pip download --quiet --no-deps --only-binary=:all: \
  --dest "$tmp" "mujoco==$MUJOCO_VERSION"
wheel="$(ls "$tmp"/mujoco-*.whl)"
python3 - "$wheel" "$tmp/out" <<'PY'
import sys, zipfile
wheel, out = sys.argv[1], sys.argv[2]
with zipfile.ZipFile(wheel) as z:
    name = next(n for n in z.namelist() if n.endswith("libmujoco.so.3.17.0"))
    z.extract(name, out)
    print(f"{out}/{name}")
PY
src="$(find "$tmp/out" -name "libmujoco.so.$MUJOCO_VERSION" | head -n1)"
cp "$src" "$lib.partial"
mv "$lib.partial" "$lib"
ln -sfn "libmujoco.so.$MUJOCO_VERSION" "$dest/libmujoco.so"
echo "setup-mujoco: installed $lib" >&2
