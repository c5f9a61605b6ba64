#!/usr/bin/env python3
"""The classifier's budget set by AUC against the fixed budget, from the committed summaries.

    scripts/recipe/auc_budget_table.py [--probes DIR] [--grid DIR]

Each probe directory DIR/<setting>-<arm>-s<seed>/ is one `scripts/recipe/train-probe.sh` run
(context set r-ds-id, the cpu preset): arm `auc` with PATCH
'{"classifier": {"until_auc": {"auc": 0.99, "check_every": 1000, "max_steps": 30000}}}', arm
`preset` without a patch. Each holds train/summary.json, eval/summary.json (the bundle's noise
scale, 1) and eval-ns0/summary.json (`probe.sh ... --noise-scale 0`). The fixed-budget
reference of a seed is its `preset` probe where there is one, otherwise the grid's cell
GRID/<setting>__ours__seed<k>/ (the method-noise0 grid: the preset's config), its bundle
evaluated at noise 1 and 0 by the noise-scale probes NOISE/method-noise0-<setting>__ours__seed<k>/
ns1.0/ and ns0.0/, trained by the revision its summary names. Prints one row per setting, arm and seed (the classifier's updates and
AUC, the median target window's dynamics score, the scores at noise 1 and 0), then per
setting the paired differences of the AUC arm to its fixed-budget reference.
"""
import argparse
import glob
import json
import os
import re
import statistics


def score(path):
    if not os.path.exists(path):
        return None
    return json.load(open(path))["normalized_score"]["mean"]


def mean_sem(xs):
    m = statistics.mean(xs)
    return m, (statistics.stdev(xs) / len(xs) ** 0.5 if len(xs) > 1 else None)


def fmt(x, p=1):
    return "-" if x is None else f"{x:.{p}f}"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--probes", default="docs/results/runs/probe/auc")
    ap.add_argument("--grid", default="docs/results/runs/method-noise0")
    ap.add_argument("--noise", default="docs/results/runs/probe/noise-scale")
    a = ap.parse_args()
    rows = {}
    for d in sorted(glob.glob(os.path.join(a.probes, "*"))):
        m = re.fullmatch(r"(.+)-(auc|preset)-s(\d+)", os.path.basename(d))
        tr = os.path.join(d, "train", "summary.json")
        if not m or not os.path.exists(tr):
            continue
        t = json.load(open(tr))
        cm = t["context_models"]
        rows[(m.group(1), m.group(2), int(m.group(3)))] = dict(
            steps=cm.get("classifier_steps"), auc=cm["classifier_auc"],
            ds=t["context_stats"].get("target_dynamics_score"),
            n1=score(os.path.join(d, "eval", "summary.json")),
            n0=score(os.path.join(d, "eval-ns0", "summary.json")),
            rev=t["git_revision"][:7], src="probe")
    for setting, arm, seed in list(rows):
        if arm != "auc" or (setting, "preset", seed) in rows:
            continue
        cell = os.path.join(a.grid, f"{setting}__ours__seed{seed}")
        tr = os.path.join(cell, "train", "summary.json")
        if not os.path.exists(tr):
            continue
        t = json.load(open(tr))
        cm = t["context_models"]
        probe = os.path.join(a.noise, f"method-noise0-{setting}__ours__seed{seed}")
        rows[(setting, "preset", seed)] = dict(
            steps=cm.get("classifier_steps", 3000), auc=cm["classifier_auc"],
            ds=t["context_stats"].get("target_dynamics_score"),
            n1=score(os.path.join(probe, "ns1.0", "summary.json")),
            n0=score(os.path.join(probe, "ns0.0", "summary.json")),
            rev=t["git_revision"][:7], src="grid")
    print("| setting | classifier budget | seed | classifier updates | AUC | median target DS | noise 1 | noise 0 | trained by | run |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---|---|")
    for k in sorted(rows):
        r = rows[k]
        label = "until AUC 0.99 (at most 30,000)" if k[1] == "auc" else "3,000 (preset)"
        print(f"| {k[0]} | {label} | {k[2]} | {r['steps']:,} | {r['auc']:.3f} | {fmt(r['ds'], 2)} | "
              f"{fmt(r['n1'])} | {fmt(r['n0'])} | {r['rev']} | {r['src']} |")
    print("\n| setting | seeds | AUC arm, noise 1 | fixed budget, noise 1 | paired difference | AUC arm, noise 0 | fixed budget, noise 0 | paired difference |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for setting in sorted({k[0] for k in rows}):
        seeds = sorted(k[2] for k in rows if k[0] == setting and k[1] == "auc"
                       and (setting, "preset", k[2]) in rows)
        if not seeds:
            continue
        cells = []
        for noise in ("n1", "n0"):
            pairs = [(rows[(setting, "auc", s)][noise], rows[(setting, "preset", s)][noise]) for s in seeds]
            pairs = [p for p in pairs if None not in p]
            if not pairs:
                cells += ["-", "-", "-"]
                continue
            ma, ea = mean_sem([p[0] for p in pairs])
            mb, eb = mean_sem([p[1] for p in pairs])
            md, ed = mean_sem([p[0] - p[1] for p in pairs])
            pm = lambda m, e: f"{m:.1f}" + (f" ± {e:.1f}" if e is not None else "")
            cells += [pm(ma, ea), pm(mb, eb), f"{md:+.1f}" + (f" ± {ed:.1f}" if ed is not None else "")]
        print(f"| {setting} | {len(seeds)} | " + " | ".join(cells) + " |")
    print("\n30 episodes per cell (eval seeds 0, 1, 2 x 10); mean ± standard error over training seeds.")


if __name__ == "__main__":
    main()
