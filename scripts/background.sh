#!/usr/bin/env bash
# Long runs on one core from a pinned binary, so rebuilding or refactoring the working tree
# does not disturb them and every file they write names the revision they were built from.
#
#   scripts/background.sh pin NAME               build the release binaries of a clean,
#                                                 committed tree and copy them to
#                                                 runs/bin/NAME with REVISION (its commit)
#   scripts/background.sh grid NAME GRID [LOG]   start `offdyn experiment run --grid GRID`
#                                                 from runs/bin/NAME in the background
#                                                 (RAYON_NUM_THREADS=1, nice 5,
#                                                 OFFDYN_GIT_REVISION=REVISION); log to LOG
#                                                 (default runs/logs/grid-NAME-<time>.log)
#
# Two runners may share a grid: each run holds a lock, and a second runner skips the run the
# first holds. Stop one between runs' training phases (kill); it resumes from checkpoints.
set -euo pipefail
cd "$(dirname "$0")/.."
usage() { sed -n 2,15p "$0" >&2; exit 2; }
[[ $# -ge 2 ]] || usage
cmd="$1"; name="$2"
[[ "$name" =~ ^[A-Za-z0-9._-]+$ ]] || { echo "background: NAME must be [A-Za-z0-9._-]+" >&2; exit 2; }
dir="runs/bin/$name"
case "$cmd" in
  pin)
    if [[ -n "$(git status --porcelain --untracked-files=no)" ]]; then
      echo "background: the tree has uncommitted changes; commit them first" >&2; exit 1
    fi
    [[ ! -e "$dir" ]] || { echo "background: $dir exists; choose another NAME" >&2; exit 1; }
    cargo build --release --bin offdyn --bin offdyn-server --bin offdyn-client
    mkdir -p "$dir"
    cp target/release/offdyn target/release/offdyn-server target/release/offdyn-client "$dir/"
    git rev-parse HEAD > "$dir/REVISION"
    echo "background: $dir at $(cat "$dir/REVISION")"
    ;;
  grid)
    [[ $# -ge 3 ]] || usage
    grid="$3"
    [[ -f "$dir/REVISION" && -x "$dir/offdyn" ]] || { echo "background: no pinned binary in $dir (run: $0 pin $name)" >&2; exit 1; }
    [[ -f "$grid" ]] || { echo "background: no grid file $grid" >&2; exit 1; }
    mkdir -p runs/logs
    log="${4:-runs/logs/grid-$name-$(date -u +%Y%m%dT%H%M%S).log}"
    OFFDYN_GIT_REVISION="$(cat "$dir/REVISION")" RAYON_NUM_THREADS=1 \
      nohup nice -n 5 "$dir/offdyn" experiment run --grid "$grid" > "$log" 2>&1 &
    echo "background: runner pid $! from $dir ($(cat "$dir/REVISION")), log $log"
    ;;
  *) usage ;;
esac
