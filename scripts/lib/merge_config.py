#!/usr/bin/env python3
"""Write a TrainConfig: BASE (offdyn train --print-config) with each OVERLAY's fields merged
over it (nested objects merge; `about` is ignored; a field BASE lacks is an error), then
`--steps` and `--snapshots` set on the denoiser.

    scripts/lib/merge_config.py BASE DEST [OVERLAY.json ...] [--steps N] [--snapshots a,b,c]
"""
import argparse
import json
import sys


def merge(dst, src, where=""):
    for k, v in src.items():
        if k == "about":
            continue
        if isinstance(v, dict) and isinstance(dst.get(k), dict):
            merge(dst[k], v, f"{where}{k}.")
        else:
            if k not in dst and not isinstance(v, dict):
                sys.exit(f"merge_config: {where}{k} is not a TrainConfig field")
            dst[k] = v


def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("base")
    p.add_argument("dest")
    p.add_argument("overlays", nargs="*")
    p.add_argument("--steps", type=int)
    p.add_argument("--snapshots")
    a = p.parse_args()
    cfg = json.load(open(a.base))
    for o in a.overlays:
        merge(cfg, json.load(open(o)))
    if a.steps is not None:
        cfg["denoiser"]["steps"] = a.steps
    if a.snapshots is not None:
        cfg["denoiser"]["snapshots"] = [int(s) for s in a.snapshots.split(",") if s]
    with open(a.dest, "w") as f:
        json.dump(cfg, f, indent=2)


if __name__ == "__main__":
    main()
