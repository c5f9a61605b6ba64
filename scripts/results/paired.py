#!/usr/bin/env python3
"""Paired A/B table of recipe variants against a reference arm, over training seeds.

Each arm names where its cells' evaluation episodes are (archived run summaries, see
scripts/results/archive.sh):

  NAME=grid:METHOD:EVAL_DIR   experiment-grid runs, GRID_RUNS/<setting>__METHOD__seed<k>/EVAL_DIR
  NAME=grid@DIR:METHOD:EVAL_DIR   the same under DIR where it has the setting's cells (an
                              archived grid, e.g. an earlier preset's), else under GRID_RUNS
  NAME=curves:METHOD          learning-curve cells at --updates,
                              CURVES/<setting>/METHOD/seed<k>/eval-<updates>
  NAME=curves:METHOD@UPDATES  the same at UPDATES (e.g. a long run's later snapshot)
  NAME=probe:DIR              scripts/recipe/train-probe.sh runs, DIR/<setting>-s<k>/eval

A seed's score is the mean normalized score of its episodes (episodes.jsonl). The first arm is
the reference: every other arm's difference is paired over the training seeds both arms have
(mean of the per-seed differences, ± its standard error over seeds), and called resolved when
it exceeds twice that standard error.

    scripts/results/paired.py --grid-runs docs/results/runs/headline \\
        --curves docs/results/runs/curves --updates 30000 \\
        --arm preset=grid:ours:eval --arm cosine=curves:ours-cosine
"""
import argparse
import json
import math
import os
import sys


def seed_mean(path):
    """Mean normalized score over an evaluation's episodes, or None when absent."""
    f = os.path.join(path, "episodes.jsonl")
    if not os.path.isfile(f):
        return None
    scores = [json.loads(line)["normalized_score"] for line in open(f) if line.strip()]
    return (sum(scores) / len(scores), len(scores)) if scores else None


def cells(arm, setting, a):
    """{seed: (mean, episodes)} of one arm on one setting."""
    kind, *rest = arm.split(":")
    kind, _, grid_dir = kind.partition("@")
    out = {}
    if kind == "grid":
        method, eval_dir = rest
        prefix = f"{setting}__{method}__seed"
        root = a.grid_runs
        if grid_dir and any(n.startswith(prefix) for n in os.listdir(grid_dir)):
            root = grid_dir
        for name in sorted(os.listdir(root)):
            if name.startswith(prefix):
                r = seed_mean(os.path.join(root, name, eval_dir))
                if r:
                    out[int(name[len(prefix):])] = r
    elif kind == "curves":
        (method,) = rest
        method, _, at = method.partition("@")
        updates = int(at) if at else a.updates
        base = os.path.join(a.curves, setting, method)
        if os.path.isdir(base):
            for name in sorted(os.listdir(base)):
                if name.startswith("seed"):
                    r = seed_mean(os.path.join(base, name, f"eval-{updates}"))
                    if r:
                        out[int(name[4:])] = r
    elif kind == "probe":
        (base,) = rest
        prefix = f"{setting}-s"
        if os.path.isdir(base):
            for name in sorted(os.listdir(base)):
                if name.startswith(prefix) and name[len(prefix):].isdigit():
                    r = seed_mean(os.path.join(base, name, "eval"))
                    if r:
                        out[int(name[len(prefix):])] = r
    else:
        sys.exit(f"paired: unknown arm kind {kind!r} in {arm!r}")
    return out


def mean_sem(xs):
    m = sum(xs) / len(xs)
    if len(xs) < 2:
        return m, float("nan")
    var = sum((x - m) ** 2 for x in xs) / (len(xs) - 1)
    return m, math.sqrt(var / len(xs))


def fmt(x):
    return "-" if math.isnan(x) else f"{x:.1f}"


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--grid-runs", required=True)
    p.add_argument("--curves", required=True)
    p.add_argument("--updates", type=int, required=True)
    p.add_argument("--arm", action="append", required=True, help="NAME=SPEC (the first is the reference)")
    p.add_argument("--settings", default="halfcheetah-total-mass,hopper-foot-friction,walker2d-foot-length")
    a = p.parse_args()
    arms = [x.split("=", 1) for x in a.arm]
    print("| setting | arm | seeds | per seed | mean ± sem | paired difference to "
          f"{arms[0][0]} | resolved |")
    print("|---|---|---:|---|---:|---:|---|")
    for setting in a.settings.split(","):
        ref = cells(arms[0][1], setting, a)
        for name, spec in arms:
            c = cells(spec, setting, a)
            if not c:
                continue
            seeds = sorted(c)
            m, s = mean_sem([c[k][0] for k in seeds])
            per = ", ".join(f"{c[k][0]:.1f}" for k in seeds)
            diff, res = "", ""
            if name != arms[0][0]:
                both = [k for k in seeds if k in ref]
                if both:
                    dm, ds = mean_sem([c[k][0] - ref[k][0] for k in both])
                    diff = f"{dm:+.1f} ± {fmt(ds)} ({len(both)} seeds)"
                    res = "yes" if not math.isnan(ds) and abs(dm) > 2 * ds else "no"
            print(f"| {setting} | {name} | {len(seeds)} | {per} | {m:.1f} ± {fmt(s)} | {diff} | {res} |")


if __name__ == "__main__":
    main()
