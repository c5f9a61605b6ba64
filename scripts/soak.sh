#!/usr/bin/env bash
# Soak test of the planning service (a command, not a CI test; docs/reliability.md).
#
# Starts one offdyn-server on the default bundle (loopback, a free port) and drives it with the
# load client at SOAK_CONCURRENCY controllers (default 64) for SOAK_WINDOWS consecutive windows
# of SOAK_WINDOW (default 10 x 1m = 10 minutes) against the same server process. Each window is
# one `offdyn-client load` run (its own p50/p99 and status counts; the controllers reconnect
# between windows, a gap of milliseconds). The server's RSS is sampled every SOAK_RSS_EVERY
# seconds (default 5) from /proc. At the end it writes, under SOAK_OUT (default
# runs/soak-<time>):
#   window-<i>.json   the load client's report of window i
#   rss.csv           unix time, RSS in KiB
#   soak.json         the summary: per-window throughput, p50/p99, codes; RSS growth; verdicts
# and prints the summary as a Markdown table (pasted into docs/reliability.md by hand would be
# typing numbers: the doc links the committed soak.json instead, see docs/reliability.md).
#
# Criteria: no status other than OK, server RSS growth under 10% from the end of the
# first window to the end, p99 stable (the largest window p99 within 2x the median window p99).
#
# Binaries: SOAK_BIN_DIR (default target/release) must hold offdyn-server and offdyn-client;
# without it they are built (release). Knobs: SOAK_BUNDLE (models/bundles/default).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"

bin="${SOAK_BIN_DIR:-target/release}"
if [[ -z "${SOAK_BIN_DIR:-}" ]]; then
  cargo build --release --locked -q -p offdyn-server -p offdyn-client
fi
conc="${SOAK_CONCURRENCY:-64}"
windows="${SOAK_WINDOWS:-10}"
window="${SOAK_WINDOW:-1m}"
every="${SOAK_RSS_EVERY:-5}"
bundle="${SOAK_BUNDLE:-models/bundles/default}"
out="${SOAK_OUT:-runs/soak-$(date -u +%Y%m%dT%H%M%SZ)}"
mkdir -p "$out"
rev="${OFFDYN_GIT_REVISION:-$(git rev-parse HEAD 2>/dev/null || echo unknown)}"

port="$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')"
mport="$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')"
"$bin/offdyn-server" --model "default=$bundle" --listen "127.0.0.1:$port" \
  --metrics-listen "127.0.0.1:$mport" --log warn >"$out/server.log" 2>&1 &
server_pid=$!
rss_pid=
cleanup() {
  [[ -n "$rss_pid" ]] && kill "$rss_pid" 2>/dev/null || true
  if kill -0 "$server_pid" 2>/dev/null; then
    kill -TERM "$server_pid" 2>/dev/null || true
    wait "$server_pid" 2>/dev/null || true
  fi
}
trap cleanup EXIT
for _ in $(seq 1 120); do
  curl -fsS "http://127.0.0.1:$mport/ready" >/dev/null 2>&1 && break
  kill -0 "$server_pid" 2>/dev/null || { echo "soak: server exited; see $out/server.log" >&2; exit 1; }
  sleep 0.5
done

(
  while kill -0 "$server_pid" 2>/dev/null; do
    kb="$(awk '/^VmRSS:/ {print $2}' "/proc/$server_pid/status" 2>/dev/null || true)"
    [[ -n "$kb" ]] && echo "$(date +%s),$kb" >>"$out/rss.csv"
    sleep "$every"
  done
) &
rss_pid=$!

echo "soak: $conc controllers, $windows x $window, server pid $server_pid, out $out" >&2
for i in $(seq 1 "$windows"); do
  "$bin/offdyn-client" load --server "http://127.0.0.1:$port" --model default \
    --concurrency "$conc" --duration "$window" --seed "$i" \
    --json-out "$out/window-$i.json" >"$out/window-$i.txt" 2>&1 \
    || { echo "soak: window $i failed; see $out/window-$i.txt" >&2; exit 1; }
  echo "$(date +%s),window-end-$i" >>"$out/marks.csv"
  echo "soak: window $i/$windows done" >&2
done
cleanup
trap - EXIT

python3 - "$out" "$conc" "$window" "$bundle" "$rev" "$(nproc)" <<'PY'
import json, sys, statistics, pathlib
out, conc, window, bundle, rev, ncpu = sys.argv[1:]
out = pathlib.Path(out)
wins = []
i = 1
while (out / f"window-{i}.json").exists():
    wins.append(json.loads((out / f"window-{i}.json").read_text()))
    i += 1
rss = [tuple(map(int, l.split(","))) for l in (out / "rss.csv").read_text().split()]
marks = [int(l.split(",")[0]) for l in (out / "marks.csv").read_text().split()]
def rss_at(t):
    best = [kb for (s, kb) in rss if s <= t]
    return best[-1] if best else rss[0][1]
first_end = rss_at(marks[0])
last = rss_at(marks[-1])
growth = (last - first_end) / first_end
p99s = [w["latency_ok"]["p99_ms"] for w in wins]
codes = {}
for w in wins:
    for k, v in w["by_code"].items():
        codes[k] = codes.get(k, 0) + v
non_ok = sum(v for k, v in codes.items() if k != "OK")
med = statistics.median(p99s)
summary = {
    "command": "scripts/soak.sh",
    "git_revision": rev,
    "bundle": bundle,
    "concurrency": int(conc),
    "window": window,
    "windows": len(wins),
    "cpus": int(ncpu),
    "per_window": [
        {
            "window": k + 1,
            "requests": w["requests"],
            "ok_per_s": w["ok_per_s"],
            "p50_ms": w["latency_ok"]["p50_ms"],
            "p99_ms": w["latency_ok"]["p99_ms"],
            "max_ms": w["latency_ok"]["max_ms"],
            "mean_batch": w["mean_batch_size"],
            "by_code": w["by_code"],
            "rss_kib_at_end": rss_at(marks[k]),
        }
        for k, w in enumerate(wins)
    ],
    "rss_kib": {"start": rss[0][1], "end_of_window_1": first_end, "end": last,
                "max": max(kb for _, kb in rss)},
    "rss_growth_after_window_1": growth,
    "codes": codes,
    "verdict": {
        "no_unexpected_errors": non_ok == 0,
        "rss_growth_under_10pct": growth < 0.10,
        "p99_stable_within_2x_of_median": max(p99s) <= 2 * med,
    },
}
(out / "soak.json").write_text(json.dumps(summary, indent=2) + "\n")
print("| window | requests | OK/s | p50 ms | p99 ms | max ms | mean batch | server RSS MiB |")
print("|---:|---:|---:|---:|---:|---:|---:|---:|")
for r in summary["per_window"]:
    print(f"| {r['window']} | {r['requests']} | {r['ok_per_s']:.1f} | {r['p50_ms']:.2f} | "
          f"{r['p99_ms']:.2f} | {r['max_ms']:.2f} | {r['mean_batch']:.1f} | {r['rss_kib_at_end']/1024:.1f} |")
print()
print(f"codes {codes}; RSS {rss[0][1]/1024:.1f} MiB at start, {first_end/1024:.1f} after window 1, "
      f"{last/1024:.1f} at the end ({100*growth:+.2f}%); verdict {summary['verdict']}")
PY
echo "soak: summary $out/soak.json" >&2
