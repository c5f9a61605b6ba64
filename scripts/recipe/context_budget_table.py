#!/usr/bin/env python3
"""The context models' training budget A/B, from the committed summaries.

    scripts/recipe/context_budget_table.py [--probes DIR] [--runs DIR...] [--retrain DIR]

Each probe directory DIR/<name>/ (scripts/recipe/train-probe.sh with TRAIN_ARGS
"--context-steps N", named <setting>-ctx<N/1000>k-s<seed>; or with PATCH setting only the
inverse model's or only the classifier's steps to N, named <setting>-inv<N/1000>k-s<seed> and
<setting>-cls<N/1000>k-s<seed>; with `-rank` before the budget, also
PATCH '{"denoiser": {"dynamics_reference": "rank"}}') holds train/summary.json and eval/summary.json. Prints per setting and budget the classifier's AUC, the target inverse
model's MSE, the median target window's dynamics score, the training CPU and the score of
each seed at [1, 1, 0], then the mean and standard error over seeds, beside the headline
grid's runs of the method at the preset's 3,000 updates (RUNS/<setting>__ours__seed<k>/, each
seed from the first RUNS directory that holds it: by default headline-cls3k/, where the cells
the grid trained again with the classifier's AUC budget keep their fixed-budget runs) and
the same cells trained again by the probes' binary (RETRAIN/, the headline block's seed 0).
Where a probe also holds eval-id-median/ (scripts/recipe/probe.sh with --context
1,1,<the median target window's inverse context>), a second table gives those scores.
"""
import argparse
import glob
import json
import os
import re
import statistics


def score(summary):
    ns = summary["normalized_score"]
    return ns["mean"]


def mean_sem(xs):
    m = statistics.mean(xs)
    return m, (statistics.stdev(xs) / len(xs) ** 0.5 if len(xs) > 1 else None)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--probes", default="docs/results/runs/probe/context-budget")
    ap.add_argument("--runs", nargs="+",
                    default=["docs/results/runs/headline-cls3k", "docs/results/runs/headline"])
    ap.add_argument("--retrain", default="docs/results/runs/headline-retrain")
    a = ap.parse_args()
    rows = {}
    for d in sorted(glob.glob(os.path.join(a.probes, "*"))):
        m = re.fullmatch(r"(.+?)-(rank-)?(ctx|inv|cls)(\d+)k-s(\d+)", os.path.basename(d))
        ev, tr = os.path.join(d, "eval", "summary.json"), os.path.join(d, "train", "summary.json")
        if not m or not (os.path.exists(ev) and os.path.exists(tr)):
            continue
        setting, n, seed = m.group(1), int(m.group(4)) * 1000, int(m.group(5))
        kind, rank = m.group(3), m.group(2) is not None
        k = (["ctx", "inv", "cls"].index(kind) + 3 * rank, n, {"ctx": f"{n:,}",
             "inv": f"inverse {n:,}, classifier 3,000",
             "cls": f"classifier {n:,}, inverse 3,000"}[kind] + (", the rank form of the score" if rank else ""))
        t = json.load(open(tr))
        rows.setdefault(setting, {}).setdefault(k, []).append(
            (seed, score(json.load(open(ev))), t["context_models"]["classifier_auc"],
             t["context_models"]["inverse_mse_target"],
             t["context_stats"].get("target_dynamics_score"), t["process_cpu_s"],
             t["git_revision"][:7],
             score(json.load(open(idm))) if os.path.exists(idm := os.path.join(d, "eval-id-median", "summary.json")) else None,
             t["context_ranges"]["target"]["inverse_context"][2]))
    print("| setting | context-model updates | seeds | classifier AUC | target inverse MSE | median target DS | train CPU-s | score per seed | mean ± sem |")
    print("|---|---:|---|---|---|---|---|---|---:|")
    for setting in sorted(rows):
        for label, runs_dirs in ((f"3,000 (headline grid)", a.runs),
                                 (f"3,000 (headline-retrain, the probes' binary)", [a.retrain])):
            grid = []
            cells = {}
            for runs_dir in runs_dirs:
                for f in glob.glob(os.path.join(runs_dir, f"{setting}__ours__seed*", "summary.json")):
                    cells.setdefault(os.path.basename(os.path.dirname(f)), f)
            for f in sorted(cells.values(), key=lambda f: os.path.basename(os.path.dirname(f))):
                seed = int(re.search(r"seed(\d+)", f).group(1))
                t = json.load(open(os.path.join(os.path.dirname(f), "train", "summary.json")))
                run = json.load(open(f))
                # The grid trains in its runner's process: the run's own training CPU is the
                # run summary's, not the training summary's process total.
                grid.append((seed, score(run), t["context_models"]["classifier_auc"],
                             t["context_models"]["inverse_mse_target"],
                             t["context_stats"].get("target_dynamics_score"),
                             run["compute"]["train"]["cpu_s"]))
            if grid:
                m, e = mean_sem([g[1] for g in grid])
                fmt = lambda i, p: ", ".join(f"{x[i]:.{p}f}" if x[i] is not None else "-" for x in grid)
                print(f"| {setting} | {label} | {', '.join(str(g[0]) for g in grid)} | "
                      f"{fmt(2, 3)} | {fmt(3, 3)} | {fmt(4, 2)} | {fmt(5, 0)} | "
                      f"{fmt(1, 1)} | {m:.1f}{f' ± {e:.1f}' if e is not None else ''} |")
        for k in sorted(rows[setting]):
            r = sorted(rows[setting][k])
            fmt = lambda i, p: ", ".join(f"{x[i]:.{p}f}" for x in r)
            m, e = mean_sem([x[1] for x in r])
            print(f"| {setting} | {k[2]} | {', '.join(str(x[0]) for x in r)} | {fmt(2, 3)} | {fmt(3, 3)} | "
                  f"{fmt(4, 2)} | {fmt(5, 0)} | {fmt(1, 1)} | {m:.1f}{f' ± {e:.1f}' if e is not None else ''} |")
    idm = [(st, k, x) for st in sorted(rows) for k in sorted(rows[st]) for x in sorted(rows[st][k]) if x[7] is not None]
    if idm:
        print("\n| setting | context-model updates | seed | median target inverse context | at [1, 1, 0] | at [1, 1, median] |")
        print("|---|---:|---:|---:|---:|---:|")
        for st, k, x in idm:
            print(f"| {st} | {k[2]} | {x[0]} | {x[8]:.3f} | {x[1]:.1f} | {x[7]:.1f} |")
    revs = sorted({x[6] for s in rows.values() for v in s.values() for x in v})
    print(f"\nTrained by revision(s) {', '.join(revs)}; 30 episodes per seed (eval seeds 0, 1, 2 x 10).")


if __name__ == "__main__":
    main()
