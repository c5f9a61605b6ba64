#!/usr/bin/env python3
"""Evaluation-only arms of trained bundles against the bundles as trained, from the committed summaries.

    scripts/recipe/paired_arms.py --probes DIR --arm NAME [--arm NAME ...]

Each probe directory DIR/<setting>-s<seed>/ is one `scripts/recipe/train-probe.sh` run of the
method (context set r-ds-id, the cpu preset) whose bundle is evaluated as trained (eval/: its
configured guidance, one candidate) and again, with the same 30 episodes, in the arm
directories beside it: `scripts/recipe/candidate_probe.sh BUNDLE SETTING OUT RULE K` (e.g.
mean8, the mean of 8 candidates) or `scripts/recipe/probe.sh BUNDLE SETTING OUT --guidance W`
(e.g. w1.5). Prints one row per setting and seed (the scores with their standard errors over
the 30 episodes and the paired differences), then per setting and arm the paired differences'
mean and standard error over training seeds, then per environment (every bundle of its
settings) and over every bundle.
"""
import argparse
import glob
import json
import os
import re
import statistics


def cell(path):
    p = os.path.join(path, "summary.json")
    if not os.path.exists(p):
        return None
    s = json.load(open(p))["normalized_score"]
    return s["mean"], s["std"] / max(s["n"] - 1, 1) ** 0.5


def mean_sem(xs):
    m = statistics.mean(xs)
    return m, (statistics.stdev(xs) / len(xs) ** 0.5 if len(xs) > 1 else None)


def fmt(x):
    return "-" if x is None else f"{x:+.1f}" if isinstance(x, float) else str(x)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--probes", required=True)
    ap.add_argument("--arm", action="append", required=True, help="arm directory name (repeatable)")
    a = ap.parse_args()
    arms = a.arm
    rows = []
    for d in sorted(glob.glob(os.path.join(a.probes, "*-s*"))):
        m = re.fullmatch(r"(.+)-s(\d+)", os.path.basename(d))
        base = cell(os.path.join(d, "eval"))
        if not m or base is None:
            continue
        rev = json.load(open(os.path.join(d, "train", "summary.json")))["git_revision"][:7]
        rows.append((m.group(1), int(m.group(2)), base, {k: cell(os.path.join(d, k)) for k in arms}, rev))
    print("| setting | seed | as trained | " + " | ".join(arms) + " | paired difference | trained by |")
    print("|---|---:|---:|" + "---:|" * len(arms) + "---|---|")
    diffs = {}
    for setting, seed, base, got, rev in rows:
        cells = []
        ds = []
        for k in arms:
            g = got[k]
            cells.append("-" if g is None else f"{g[0]:.1f} ± {g[1]:.1f}")
            if g is not None:
                d = g[0] - base[0]
                diffs.setdefault((setting, k), []).append(d)
                diffs.setdefault((setting.split("-")[0] + " (every setting)", k), []).append(d)
                diffs.setdefault(("all", k), []).append(d)
                ds.append(f"{k} {d:+.1f}")
        print(f"| {setting} | {seed} | {base[0]:.1f} ± {base[1]:.1f} | " + " | ".join(cells)
              + f" | {', '.join(ds) or '-'} | {rev} |")
    print()
    print("| setting | arm | bundles | paired difference (mean ± sem) | bundles better |")
    print("|---|---|---:|---:|---:|")
    order = lambda kv: (kv[0][0] == "all", "(" in kv[0][0], kv[0])  # settings, envs, all
    for (setting, k), xs in sorted(diffs.items(), key=order):
        m, s = mean_sem(xs)
        better = sum(x > 0 for x in xs)
        print(f"| {setting} | {k} | {len(xs)} | {m:+.1f} ± {'-' if s is None else f'{s:.1f}'} | {better} of {len(xs)} |")


if __name__ == "__main__":
    main()
