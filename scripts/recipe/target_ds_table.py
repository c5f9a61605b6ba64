#!/usr/bin/env python3
"""The dynamics-score probe against the target context's 1, from the committed summaries.

    scripts/recipe/target_ds_table.py [--probes DIR] [--runs DIR...] [--curves DIR]

For each probe under DIR/<name>/summary.json (scripts/recipe/target_ds_probe.sh on the
bundle of training seed N, where <name> ends in -seedN; seed 0 otherwise) prints the context
it sent, its score and standard error, and the same bundle's score at [1, 1, 0]: the grid's
run (RUNS/<setting>__ours__seedN/summary.json, from the first of the RUNS directories that
holds it: by default the grid cells the probes served, kept under headline-cls3k/ where the
grid trained them again with the classifier's AUC budget) or, where the grid's bundle is not kept, the
learning curve's final point of the same weights
(CURVES/<setting>/ours-long/seedN/eval-<updates>/summary.json, the last one). Then the
paired mean difference per setting over its seeds.
"""
import argparse
import glob
import json
import os
import re
import statistics


def score(summary):
    ns = summary["normalized_score"]
    return ns["mean"], ns["std"] / max(ns["n"], 1) ** 0.5


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--probes", default="docs/results/runs/probe/target-ds")
    ap.add_argument("--runs", nargs="+",
                    default=["docs/results/runs/headline-cls3k", "docs/results/runs/headline"])
    ap.add_argument("--curves", default="docs/results/runs/curves")
    a = ap.parse_args()
    print("| setting | probe | seed | context sent | score ± sem | at [1, 1, 0] (same bundle) | difference |")
    print("|---|---|---:|---|---:|---:|---:|")
    diffs = {}
    for p in sorted(glob.glob(os.path.join(a.probes, "*", "summary.json"))):
        name = os.path.basename(os.path.dirname(p))
        s = json.load(open(p))
        setting = s["config"]["env"]
        m, e = score(s)
        hit = re.search(r"-seed(\d+)$", name)
        seed = int(hit.group(1)) if hit else 0
        refs = [os.path.join(r, f"{setting}__ours__seed{seed}", "summary.json") for r in a.runs]
        ref = next((r for r in refs if os.path.exists(r)), None)
        if ref:
            rm, re_ = score(json.load(open(ref)))
            where = "grid"
        else:
            evals = sorted(
                glob.glob(os.path.join(a.curves, setting, "ours-long", f"seed{seed}", "eval-*", "summary.json")),
                key=lambda q: int(q.split("eval-")[-1].split("/")[0]),
            )
            if not evals:
                print(f"| {setting} | {name} | {seed} | {s['config']['context']} | {m:.1f} ± {e:.1f} | - | - |")
                continue
            rm, re_ = score(json.load(open(evals[-1])))
            where = "curve"
        ctx = ", ".join(f"{x:g}" for x in s["config"]["context"])
        print(f"| {setting} | {name} | {seed} | [{ctx}] | {m:.1f} ± {e:.1f} | {rm:.1f} ± {re_:.1f} ({where}) | {m - rm:+.1f} |")
        if not name.endswith("-max"):
            diffs.setdefault(setting, []).append(m - rm)
    print()
    print("| setting | seeds | paired difference (mean ± sem) |")
    print("|---|---:|---:|")
    for setting, d in sorted(diffs.items()):
        sem = f"{statistics.stdev(d) / len(d) ** 0.5:.1f}" if len(d) > 1 else "-"
        print(f"| {setting} | {len(d)} | {statistics.mean(d):+.1f} ± {sem} |")


if __name__ == "__main__":
    main()
