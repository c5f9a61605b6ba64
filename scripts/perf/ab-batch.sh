#!/usr/bin/env bash
# Alternating A/B timing of two builds of models/examples/batch_scaling on an untrained bundle
# of one preset: ROUNDS rounds (default 8), each running A then B with the same sizes, then the
# minimum and the median ms per call of each over the rounds. The minimum is the figure to
# compare on a shared machine: interference only ever adds time. With batch 1 among the
# sizes, it also prints each build's gain at the largest batch within each round.
# Usage: scripts/perf/ab-batch.sh A_BIN B_BIN PRESET SIZES SECS   e.g.
#   scripts/perf/ab-batch.sh /tmp/bs_base target/release/examples/batch_scaling cpu 1,8,32 1
set -euo pipefail
a=${1:?first batch_scaling binary}; b=${2:?second batch_scaling binary}
preset=${3:?preset}; sizes=${4:?sizes}; secs=${5:-1}
rounds=${ROUNDS:-8}
tmp=$(mktemp)
for r in $(seq 1 "$rounds"); do
  for v in a b; do
    bin=$a; [[ $v == b ]] && bin=$b
    "$bin" --untrained "$preset" --sizes "$sizes" --secs "$secs" |
      awk -v v="$v" -v r="$r" '$1 ~ /^[0-9]+$/ && NF >= 4 {print v, r, $1, $3}' >>"$tmp"
  done
done
echo "# $preset, sizes $sizes, $secs s per size, $rounds alternating rounds (RAYON_NUM_THREADS=${RAYON_NUM_THREADS:-all cores})"
echo "# A: $a"
echo "# B: $b"
python3 - "$tmp" <<'PY'
import statistics as st, sys
rows = [l.split() for l in open(sys.argv[1])]
sizes = sorted({int(r[2]) for r in rows})
print("batch  A min ms  B min ms  B/A (min)  A median  B median  B/A (median)")
for s in sizes:
    a = [float(r[3]) for r in rows if r[0] == "a" and int(r[2]) == s]
    b = [float(r[3]) for r in rows if r[0] == "b" and int(r[2]) == s]
    print(f"{s:5d}  {min(a):8.3f}  {min(b):8.3f}  {min(b)/min(a):9.3f}  {st.median(a):8.3f}  {st.median(b):8.3f}  {st.median(b)/st.median(a):12.3f}")
# The batch gain within each round (the largest size's plans/s over batch 1's, both timed in
# that round back to back), so that a slow moment does not pair one build's batch 1 with
# another moment's large batch.
top = sizes[-1]
if sizes[0] == 1 and top > 1:
    print(f"gain at batch {top} over batch 1, per round (batch x ms(1) / ms({top})): min / median / max")
    for v in "ab":
        ms = {(int(r[1]), int(r[2])): float(r[3]) for r in rows if r[0] == v}
        g = sorted(top * ms[(k, 1)] / ms[(k, top)] for k in sorted({k for k, _ in ms}) if (k, 1) in ms and (k, top) in ms)
        if g:
            print(f"  {v.upper()}: {g[0]:.2f} / {st.median(g):.2f} / {g[-1]:.2f} over {len(g)} rounds")
PY
rm -f "$tmp"
