#!/usr/bin/env python3
"""The reverse process's noise scale, an evaluation-only A/B, from the committed summaries.

    scripts/recipe/noise_scale_table.py [--probes DIR] [--context-budget DIR] [--retrain DIR]

Each DIR/<bundle>/ns<scale>/summary.json is the bundle served with its manifest's
`diffusion.noise_scale` set to <scale> (`scripts/recipe/noise_probe.sh`, 30 episodes: eval
seeds 0, 1, 2 x 10). The same bundle at the trained default 1.0 is its own ns1.0/ when present,
else its probe's evaluation (CONTEXT_BUDGET/<bundle>/eval/, the context-budget probes) or its
grid run's (RETRAIN/<bundle>/eval/, the headline block trained again). Prints one row per
bundle and, per setting, the paired difference to 1.0 (mean and standard error over bundles).
"""
import argparse
import glob
import json
import os
import statistics


def load(path):
    with open(path) as f:
        return json.load(f)["normalized_score"]


def fmt(s):
    return f"{s['mean']:.1f} ± {s['std'] / (s['n'] - 1) ** 0.5:.1f}" if s else "-"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--probes", default="docs/results/runs/probe/noise-scale")
    ap.add_argument("--context-budget", default="docs/results/runs/probe/context-budget")
    ap.add_argument("--retrain", default="docs/results/runs/headline-retrain")
    a = ap.parse_args()
    scales = sorted({os.path.basename(p)[2:] for p in glob.glob(os.path.join(a.probes, "*", "ns*"))},
                    key=float, reverse=True)
    scales = [s for s in scales if float(s) != 1.0]
    rows, diffs = [], {}
    for d in sorted(glob.glob(os.path.join(a.probes, "*"))):
        name = os.path.basename(d)
        ref = None
        for cand, label in [(os.path.join(d, "ns1.0", "summary.json"), "served again"),
                            (os.path.join(a.context_budget, name, "eval", "summary.json"), "context-budget probe"),
                            (os.path.join(a.retrain, name, "eval", "summary.json"), "headline-retrain")]:
            if os.path.exists(cand):
                ref = (load(cand), label)
                break
        with open(glob.glob(os.path.join(d, "ns*", "summary.json"))[0]) as f:
            setting = json.load(f)["env"]["name"]
        got = {s: load(p) for s in scales if os.path.exists(p := os.path.join(d, f"ns{s}", "summary.json"))}
        if ref is None or not got:
            continue
        rows.append((setting, name, ref, got))
        for s, v in got.items():
            diffs.setdefault((setting, s), []).append(v["mean"] - ref[0]["mean"])
    head = " | ".join(f"noise {s}" for s in scales)
    print(f"| setting | bundle | noise 1.0 (trained default) | {head} |")
    print("|---|---|---:|" + "---:|" * len(scales))
    for setting, name, (ref, label), got in rows:
        cells = " | ".join(fmt(got.get(s)) for s in scales)
        print(f"| {setting} | {name} | {fmt(ref)} ({label}) | {cells} |")
    print()
    print("| setting | noise scale | bundles | paired difference to 1.0 (mean ± sem) | bundles better |")
    print("|---|---:|---:|---:|---:|")
    for (setting, s), xs in sorted(diffs.items()):
        sem = f"{statistics.stdev(xs) / len(xs) ** 0.5:.1f}" if len(xs) > 1 else "-"
        better = sum(x > 0 for x in xs)
        print(f"| {setting} | {s} | {len(xs)} | {statistics.mean(xs):+.1f} ± {sem} | {better} of {len(xs)} |")
    allx = {}
    for (setting, s), xs in diffs.items():
        allx.setdefault(s, []).extend(xs)
    for s, xs in sorted(allx.items(), key=lambda kv: -float(kv[0])):
        print(f"| all | {s} | {len(xs)} | {statistics.mean(xs):+.1f} ± "
              f"{statistics.stdev(xs) / len(xs) ** 0.5:.1f} | {sum(x > 0 for x in xs)} of {len(xs)} |")


if __name__ == "__main__":
    main()
