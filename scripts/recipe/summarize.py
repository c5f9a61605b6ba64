#!/usr/bin/env python3
"""Summarize the recipe A/B cells written by scripts/recipe/ab.sh.

    scripts/recipe/summarize.py OUT [--json FILE] [--target-data FILE]
                                    [--grid-runs DIR [--grid-recipe NAME]]

For each setting, recipe variant and sampler variant: the mean D4RL-normalized score over
training seeds (the mean of the seed means), its standard error (over the seed means with
several seeds, over the episodes with one), the per-seed means, and the target dataset's complete-episode score when `offdyn datasets` output
is given with --target-data FILE (a JSON map setting -> score).
"""
import glob, json, math, os, sys

def main():
    args = sys.argv[1:]
    if not args:
        sys.exit(__doc__)
    out = args[0]
    json_out = None
    target = {}
    if "--json" in args:
        json_out = args[args.index("--json") + 1]
    if "--target-data" in args:
        target = json.load(open(args[args.index("--target-data") + 1]))
    rows = {}
    # Runs of `offdyn experiment` (--grid-runs DIR): the method (`ours`) at its configured
    # guidance (DDPM, w = 0.9) and at w = 0, as the recipe variant named by --grid-recipe.
    if "--grid-runs" in args:
        grid = args[args.index("--grid-runs") + 1]
        recipe = args[args.index("--grid-recipe") + 1] if "--grid-recipe" in args else "grid"
        for run in sorted(glob.glob(f"{grid}/*__ours__seed*")):
            setting, _, seed = os.path.basename(run).split("__")
            for ev, sampler in (("eval", "ddpm"), ("eval-w0", "ddpm-w0")):
                path = os.path.join(run, ev, "episodes.jsonl")
                if os.path.exists(os.path.join(run, "summary.json")) and os.path.exists(path):
                    eps = [json.loads(l) for l in open(path)]
                    scores = [e["normalized_score"] for e in eps if e.get("status") == "ok"]
                    rows.setdefault((setting, recipe, sampler), {})[seed] = scores
    for summ in sorted(glob.glob(f"{out}/*/*/seed*/eval-*/summary.json")):
        parts = summ.split(os.sep)
        setting, variant, seed, ev = parts[-5], parts[-4], parts[-3], parts[-2]
        s = json.load(open(summ))
        eps = [json.loads(l) for l in open(os.path.join(os.path.dirname(summ), "episodes.jsonl"))]
        scores = [e["normalized_score"] for e in eps if e.get("status") == "ok"]
        key = (setting, variant, ev[len("eval-"):])
        rows.setdefault(key, {})[seed] = scores
    table = []
    for (setting, variant, sampler), seeds in sorted(rows.items()):
        pooled = [x for v in seeds.values() for x in v]
        n = len(pooled)
        m = sum(pooled) / n if n else float("nan")
        var = sum((x - m) ** 2 for x in pooled) / (n - 1) if n > 1 else 0.0
        per_seed = {k: sum(v) / len(v) for k, v in sorted(seeds.items()) if v}
        # With several training seeds, seed-to-seed variation dominates: the standard error is
        # that of the seed means; with one, that of its episodes.
        k = len(per_seed)
        if k >= 2:
            sm = list(per_seed.values())
            mm = sum(sm) / k
            sem = math.sqrt(sum((x - mm) ** 2 for x in sm) / (k - 1) / k)
            m = mm
        else:
            sem = math.sqrt(var / n) if n else float("nan")
        table.append({
            "setting": setting, "recipe": variant, "sampler": sampler,
            "mean": m, "sem": sem,
            "episodes": n, "seeds": len(seeds), "per_seed": per_seed,
            "target_data": target.get(setting),
        })
    print("| setting | recipe | sampler | seeds | episodes | normalized mean | sem | per seed | target data |")
    print("|---|---|---|---:|---:|---:|---:|---|---:|")
    for r in table:
        ps = ", ".join(f"{v:.1f}" for v in r["per_seed"].values())
        td = "" if r["target_data"] is None else f"{r['target_data']:.1f}"
        print(f"| {r['setting']} | {r['recipe']} | {r['sampler']} | {r['seeds']} | {r['episodes']} | {r['mean']:.1f} | {r['sem']:.1f} | {ps} | {td} |")
    if json_out:
        with open(json_out + ".tmp", "w") as f:
            json.dump(table, f, indent=1)
        os.replace(json_out + ".tmp", json_out)

if __name__ == "__main__":
    main()
