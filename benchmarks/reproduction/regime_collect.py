"""Collect finished regime runs of several settings into one table and one results JSON.

    .venv/bin/python benchmarks/reproduction/regime_collect.py runs/regime-default runs/regime-robust1 \
        --out benchmarks/results/regime_tuning_robust.json

Each folder is one ``regime.py --out`` (one setting); every ``<family>-s<seed>/<method>-L<k>/result.json``
in it is a cell. A setting's ``no_aug`` cell is taken from the first folder that has it when its own
has none (the L_S and prior fields leave ``no_aug`` alone: ``regime.py --methods prior,cross``).
Prints, per family and labeled count, each setting's IoU per seed and mean ± sd over seeds.
"""
from __future__ import annotations

import argparse
import json
import re
import statistics
from pathlib import Path


def cells(folder: Path) -> dict:
    out = {}
    for path in sorted(folder.glob("*-s*/*-L*/result.json")):
        unit, run = path.parent.parent.name, path.parent.name
        family, seed = re.fullmatch(r"(.+)-s(\d+)", unit).groups()
        method, k = re.fullmatch(r"(.+)-L(\d+)", run).groups()
        result = json.loads(path.read_text())
        if result.get("cancelled"):
            continue
        spec = json.loads((path.parent / "spec.json").read_text())
        out[(family, int(seed), int(k), method)] = {
            "iou": result["metrics"]["iou"], "iou_full": result["metrics"]["iou_full"],
            "final_losses": result.get("final_losses"), "seconds_per_iteration": result["seconds_per_iteration"],
            "wall_seconds": result.get("wall_seconds"), "labeled_cameras": result["labeled_cameras"],
            "transfer_robust": spec.get("transfer_robust"), "tolerance_px": spec.get("tolerance_px"),
            "lambda_s": spec.get("lambda_s"), "lambda_p": spec.get("lambda_p"),
            "cross_supervision": spec.get("cross_supervision")}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    settings = {folder.name: cells(folder) for folder in args.folders}
    base = next(iter(settings.values()))
    lines = ["| family | labeled | setting | seed | no_aug | prior | cross | cross - no_aug | prior - no_aug |",
             "|---|---|---|---|---|---|---|---|---|"]
    keys = sorted({key[:3] for c in settings.values() for key in c})
    for family, k in sorted({(f, k) for f, _, k in keys}):
        for name, c in settings.items():
            gains = {"cross": [], "prior": []}
            for seed in sorted({s for f, s, kk in keys if (f, kk) == (family, k)}):
                no_aug = c.get((family, seed, k, "no_aug")) or base.get((family, seed, k, "no_aug"))
                row = {m: c.get((family, seed, k, m)) for m in ("prior", "cross")}
                if not any(row.values()):
                    continue
                vals = [f"{no_aug['iou']:.3f}" if no_aug else "-"]
                for m in ("prior", "cross"):
                    vals.append(f"{row[m]['iou']:.3f}" if row[m] else "-")
                diffs = []
                for m in ("cross", "prior"):
                    if row[m] and no_aug:
                        gains[m].append(row[m]["iou"] - no_aug["iou"])
                        diffs.append(f"{row[m]['iou'] - no_aug['iou']:+.3f}")
                    else:
                        diffs.append("-")
                lines.append(f"| {family} | {k} | {name} | {seed} | " + " | ".join(vals + diffs) + " |")
            if len(gains["cross"]) > 1:
                ms = [f"{statistics.mean(g):+.3f} ± {statistics.stdev(g):.3f}" if len(g) > 1 else "-"
                      for g in (gains["cross"], gains["prior"])]
                lines.append(f"| {family} | {k} | {name} | mean ± sd of {len(gains['cross'])} | | | | {ms[0]} | {ms[1]} |")
    print("\n".join(lines))
    args.out.write_text(json.dumps({
        "folders": [str(f) for f in args.folders],
        "cells": {name: [{"family": f, "seed": s, "labeled": k, "method": m, **v} for (f, s, k, m), v in sorted(c.items())]
                  for name, c in settings.items()}}, indent=1))


if __name__ == "__main__":
    main()
