#!/usr/bin/env python3
"""Collect one learning curve's points: for each update count, the training CPU-seconds then
and the evaluation's normalized score. Writes CELL/points.json.

    scripts/curves/points.py CELL FINAL_UPDATES UPDATES...
"""
import json
import os
import sys


def main():
    cell, final = sys.argv[1], int(sys.argv[2])
    points = []
    for u in map(int, sys.argv[3:]):
        if u == final:
            train = json.load(open(os.path.join(cell, "train", "summary.json")))
        else:
            train = json.load(open(os.path.join(cell, "train", "snapshots", str(u), "snapshot.json")))
        ev = json.load(open(os.path.join(cell, f"eval-{u}", "summary.json")))
        s = ev["normalized_score"]
        points.append({
            "updates": u,
            "train_cpu_s": train.get("process_cpu_s"),
            "resumed_at": train.get("resumed_at", 0),
            "normalized_mean": s["mean"],
            "normalized_std": s["std"],
            "episodes": s["n"],
        })
    cfg = json.load(open(os.path.join(cell, "config.json")))
    out = {"config": cfg, "points": points}
    tmp = os.path.join(cell, "points.json.tmp")
    json.dump(out, open(tmp, "w"), indent=2)
    os.replace(tmp, os.path.join(cell, "points.json"))


if __name__ == "__main__":
    main()
