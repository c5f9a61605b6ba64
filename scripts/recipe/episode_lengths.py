#!/usr/bin/env python3
"""Episode lengths and returns of evaluations (episodes.jsonl of offdyn-client eval) and of
datasets (D4RL-layout HDF5; needs h5py): where the episodes end, to tell a planner that falls
from one that walks.

    scripts/recipe/episode_lengths.py runs/curves/hopper-foot-friction/ours/seed1/eval-30000 \
        runs/datasets/hopper-medium-expert.hdf5

Prints, per input: episodes, how many ended before 500 steps, the median length and return of
those, and of the rest.
"""
import json
import os
import statistics
import sys


def episodes_of(path):
    if os.path.isdir(path):
        path = os.path.join(path, "episodes.jsonl")
    if path.endswith(".jsonl"):
        eps = [json.loads(l) for l in open(path) if l.strip()]
        return [(e["length"], e["return"]) for e in eps if e.get("status") == "ok"]
    import h5py  # only for datasets
    import numpy as np

    with h5py.File(path, "r") as f:
        t, to, r = (np.asarray(f[k]) for k in ("terminals", "timeouts", "rewards"))
    ends = np.where((t > 0) | (to > 0))[0]
    starts = np.concatenate([[0], ends[:-1] + 1])
    return [(int(e - s + 1), float(r[s : e + 1].sum())) for s, e in zip(starts, ends)]


def describe(name, eps, cut=500):
    short = [e for e in eps if e[0] < cut]
    long_ = [e for e in eps if e[0] >= cut]
    med = lambda xs, i: statistics.median(x[i] for x in xs) if xs else float("nan")
    print(
        f"{name}: {len(eps)} episodes; {len(short)} end before {cut} steps "
        f"(median length {med(short, 0):.0f}, return {med(short, 1):.0f}); "
        f"{len(long_)} reach {cut} or more (median length {med(long_, 0):.0f}, return {med(long_, 1):.0f})"
    )


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    for p in sys.argv[1:]:
        describe(p, episodes_of(p))
