#!/usr/bin/env python3
"""A recipe variant's bundles against the method's, per setting, from the committed summaries.

    scripts/recipe/arm_table.py --arm DIR [--arm-eval NAME] [--grid-runs DIR ...] [--retrain DIR] [--label NAME]

`--arm DIR`: one `scripts/recipe/train-probe.sh` run per DIR/<setting>-s<seed>/ (the variant,
trained and evaluated on 30 episodes; `--arm-eval NAME` reads the evaluation DIR/<setting>-s<seed>/NAME
instead of eval/, e.g. w0.9 of `scripts/recipe/grid_probe.sh`). The method's bundles at the preset are its headline grid
cells (`--grid-runs`, default docs/results/runs/headline: <setting>__ours__seed<N>/; given more
than once, each seed's cell comes from the first directory that holds it) and any
train-probe runs of the preset itself (`--retrain`, default
docs/results/runs/probe/candidates: <setting>-s<seed>/eval, the one-plan evaluations). Each
bundle's score is its 30 episodes' mean; a cell's spread is over bundles (training seeds and
training revisions, whose float rounding makes a retrained seed another draw). Prints one row
per setting (the variant's bundles, the method's, their means with the standard error over
bundles, the difference and its combined standard error) and the same over every setting.
Each bundle names the revision that trained it and its training CPU-seconds (the runner's
process CPU; machines differ, so compare CPU within one revision's machine).
"""
import argparse
import glob
import json
import os
import re
import statistics


def score(path):
    p = os.path.join(path, "summary.json")
    if not os.path.exists(p):
        return None
    s = json.load(open(p))
    return s["normalized_score"]["mean"], s["git_revision"][:7]


def train_cpu(path):
    """Training CPU-seconds of a grid cell (its summary's compute.train, the runner's measure of
    that run alone) or of a train-probe run (train/summary.json, one process per run)."""
    p = os.path.join(path, "summary.json")
    if os.path.exists(p):
        got = json.load(open(p)).get("compute", {}).get("train", {}).get("cpu_s")
        if got is not None:
            return got
    p = os.path.join(path, "train", "summary.json")
    if os.path.exists(p):
        return json.load(open(p)).get("process_cpu_s")
    return None


def mean_sem(xs):
    m = statistics.mean(xs)
    return m, (statistics.stdev(xs) / len(xs) ** 0.5 if len(xs) > 1 else 0.0)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arm", required=True)
    ap.add_argument("--arm-eval", default="eval")
    ap.add_argument("--label", default="variant")
    ap.add_argument("--grid-runs", action="append")
    ap.add_argument("--retrain", default="docs/results/runs/probe/candidates")
    a = ap.parse_args()
    grid_runs = a.grid_runs or ["docs/results/runs/headline"]
    arm, base = {}, {}
    for d in sorted(glob.glob(os.path.join(a.arm, "*-s*"))):
        m = re.fullmatch(r"(.+)-s(\d+)", os.path.basename(d))
        got = score(os.path.join(d, a.arm_eval))
        if m and got:
            arm.setdefault(m.group(1), []).append((int(m.group(2)), *got, train_cpu(d)))
    for setting in arm:
        seen = set()
        for runs in grid_runs:
            for d in sorted(glob.glob(os.path.join(runs, f"{setting}__ours__seed*"))):
                seed, got = int(d.rsplit("seed", 1)[1]), score(d)
                if got and seed not in seen:
                    seen.add(seed)
                    base.setdefault(setting, []).append((seed, *got, train_cpu(d)))
        for d in sorted(glob.glob(os.path.join(a.retrain, f"{setting}-s*"))):
            got = score(os.path.join(d, "eval"))
            if got:
                base.setdefault(setting, []).append((int(d.rsplit("-s", 1)[1]), *got, train_cpu(d)))
    print(f"| setting | {a.label}: seed score (revision, train CPU) | mean ± sem | the method: "
          "seed score (revision, train CPU) | mean ± sem | difference ± se |")
    print("|---|---|---:|---|---:|---:|")
    diffs = []
    for setting in sorted(arm):
        xs, ys = arm[setting], base.get(setting, [])
        if not ys:
            continue
        (ma, sa), (mb, sb) = mean_sem([x[1] for x in xs]), mean_sem([y[1] for y in ys])
        d, se = ma - mb, (sa**2 + sb**2) ** 0.5
        diffs.append(d)
        cells = lambda rs: ", ".join(
            f"{s} {v:.1f} ({r}{'' if c is None else f', {c:.0f} s'})" for s, v, r, c in rs)
        print(f"| {setting} | {cells(xs)} | {ma:.1f} ± {sa:.1f} | {cells(ys)} | {mb:.1f} ± {sb:.1f} "
              f"| {d:+.1f} ± {se:.1f} |")
    if diffs:
        m, s = mean_sem(diffs)
        print(f"\nOver {len(diffs)} settings: difference {m:+.1f} ± {s:.1f} (mean ± sem over "
              f"settings), {sum(x > 0 for x in diffs)} of {len(diffs)} higher.")


if __name__ == "__main__":
    main()
