#!/usr/bin/env python3
"""The reverse process's noise scale, an evaluation-only A/B, from the committed summaries.

    scripts/recipe/noise_scale_table.py [--probes DIR] [--context-budget DIR] [--retrain DIR]
    scripts/recipe/noise_scale_table.py --grid NAME [--probes DIR] [--table1 FILE]

Each DIR/<bundle>/ns<scale>/summary.json is the bundle served with its manifest's
`diffusion.noise_scale` set to <scale> (`scripts/recipe/noise_probe.sh`, 30 episodes: eval
seeds 0, 1, 2 x 10). The same bundle at noise scale 1.0 is its own ns1.0/ when present (served
again, or its grid run's evaluation where the bundle was trained with 1.0), else its probe's evaluation (CONTEXT_BUDGET/<bundle>/eval/, the context-budget probes) or its
grid run's (RETRAIN/<bundle>/eval/, the headline block trained again). Prints one row per
bundle and, per setting, the paired difference to 1.0 (mean and standard error over bundles).

With --grid NAME: one row per setting of the grid NAME's runs of the method, archived as
DIR/NAME-<setting>__ours__seed<k>/ (ns0.0/: the run's own evaluation, its bundle planning at
noise scale 0; ns1.0/: the same bundle served at 1): the mean over seeds at 0 and at 1, beside
Table 1's method and best baseline and the target data's score (TABLE1, docs/results/table1.json).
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
    ap.add_argument("--grid", help="print the grid NAME's per-setting table instead")
    ap.add_argument("--table1", default="docs/results/table1.json")
    a = ap.parse_args()
    if a.grid:
        return grid_table(a)
    scales = sorted({os.path.basename(p)[2:] for p in glob.glob(os.path.join(a.probes, "*", "ns*"))},
                    key=float, reverse=True)
    scales = [s for s in scales if float(s) != 1.0]
    rows, diffs = [], {}
    for d in sorted(glob.glob(os.path.join(a.probes, "*"))):
        name = os.path.basename(d)
        ref = None
        for cand, label in [(os.path.join(d, "ns1.0", "summary.json"), "same bundle"),
                            (os.path.join(a.context_budget, name, "eval", "summary.json"), "context-budget probe"),
                            (os.path.join(a.retrain, name, "eval", "summary.json"), "headline-retrain")]:
            if os.path.exists(cand):
                ref = (load(cand), label)
                break
        with open(glob.glob(os.path.join(d, "ns*", "summary.json"))[0]) as f:
            first = json.load(f)
        setting, cs = first["env"]["name"], first["model"]["context_set"]
        got = {s: load(p) for s in scales if os.path.exists(p := os.path.join(d, f"ns{s}", "summary.json"))}
        if ref is None or not got:
            continue
        rows.append((setting, cs, name, ref, got))
        for s, v in got.items():
            diffs.setdefault((setting, cs, s), []).append(v["mean"] - ref[0]["mean"])
    head = " | ".join(f"noise {s}" for s in scales)
    print(f"| setting | context set | bundle | noise 1.0 | {head} |")
    print("|---|---|---|---:|" + "---:|" * len(scales))
    for setting, cs, name, (ref, label), got in sorted(rows):
        cells = " | ".join(fmt(got.get(s)) for s in scales)
        print(f"| {setting} | {cs} | {name} | {fmt(ref)} ({label}) | {cells} |")
    print()
    print("| setting | context set | noise scale | bundles | paired difference to 1.0 (mean ± sem) | bundles better |")
    print("|---|---|---:|---:|---:|---:|")

    def line(setting, cs, s, xs):
        sem = f"{statistics.stdev(xs) / len(xs) ** 0.5:.1f}" if len(xs) > 1 else "-"
        print(f"| {setting} | {cs} | {s} | {len(xs)} | {statistics.mean(xs):+.1f} ± {sem} | "
              f"{sum(x > 0 for x in xs)} of {len(xs)} |")

    for (setting, cs, s), xs in sorted(diffs.items()):
        line(setting, cs, s, xs)
    pooled = {}
    for (_, cs, s), xs in diffs.items():
        pooled.setdefault(("r+ds+id" if cs == "r+ds+id" else "other", s), []).extend(xs)
    for (cs, s), xs in sorted(pooled.items()):
        line("all", "the method (r+ds+id)" if cs == "r+ds+id" else "r, r+ds", s, xs)


def grid_table(a):
    table1 = json.load(open(a.table1))["settings"]
    cells = {}
    for d in sorted(glob.glob(os.path.join(a.probes, f"{a.grid}-*__ours__seed*"))):
        setting = os.path.basename(d)[len(a.grid) + 1:].split("__")[0]
        got = [os.path.join(d, f"ns{x}", "summary.json") for x in ("0.0", "1.0")]
        if all(os.path.exists(g) for g in got):
            zero, one = (load(g)["mean"] for g in got)
            cells.setdefault(setting, []).append((zero, one))

    def ms(xs, sign=""):
        m = statistics.mean(xs)
        sem = f" ± {statistics.stdev(xs) / len(xs) ** 0.5:.1f}" if len(xs) > 1 else ""
        return f"{m:{sign}.1f}{sem}"

    print("| setting | seeds | ours, noise 0 (per seed) | same bundles, noise 1 | paired difference | "
          "Table 1: ours (noise 1) | best baseline | target data | noise 0 above the best baseline / the data |")
    print("|---|---:|---|---:|---:|---:|---|---:|---|")
    above_b = above_d = 0
    for setting, xs in sorted(cells.items()):
        t = table1.get(setting, {})
        methods = t.get("methods", {})
        best = max(((k, v["mean"]) for k, v in methods.items() if k != "ours"), key=lambda kv: kv[1], default=None)
        zero = [x[0] for x in xs]
        m0 = statistics.mean(zero)
        td = t.get("target_data")
        b = m0 > best[1] if best else None
        dd = m0 >= td if td is not None else None
        above_b += bool(b)
        above_d += bool(dd)
        ours = methods.get("ours", {}).get("mean")
        print(f"| {setting} | {len(xs)} | {ms(zero)} ({', '.join(f'{z:.1f}' for z in zero)}) | "
              f"{ms([x[1] for x in xs])} | {ms([x[0] - x[1] for x in xs], '+')} | "
              f"{f'{ours:.1f}' if ours is not None else '-'} | "
              f"{f'{best[1]:.1f} ({best[0]})' if best else '-'} | {f'{td:.1f}' if td is not None else '-'} | "
              f"{'yes' if b else 'no'} / {'yes' if dd else 'no'} |")
    diffs = [x[0] - x[1] for xs in cells.values() for x in xs]
    print(f"\nNoise 0 above the best baseline in {above_b} of {len(cells)} settings, at or above the "
          f"target data in {above_d} of {len(cells)}. Paired over the {len(diffs)} bundles: "
          f"{ms(diffs, '+')} points ({sum(d > 0 for d in diffs)} of {len(diffs)} better at 0).")


if __name__ == "__main__":
    main()
