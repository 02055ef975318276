"""Each unit's k under ``prior_robust: "auto"`` (candidate P2 of docs/regimes.md), geometry only:
no training. A unit whose every frame gets k = 0 trains P0's prior bit for bit under P2, so the
sweep of P2 trains only the units this prints with k > 0.

    .venv/bin/python benchmarks/reproduction/prior_auto_k.py runs/prior-p0/*/prior-L5/spec.json \
        [--out benchmarks/results/prior_auto_k.json]

Each argument is a run's spec.json (regime.py and reproduce.py write one per run); the data is
loaded as `crossview train` loads it (crossview/train/offline.py), the k computed by
crossview.train.prior.auto_prior_k on each frame with labeled views, with the spec's transfer.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def unit_k(spec_path: Path) -> dict:
    from crossview.train.data import load_rig_data
    from crossview.train.method import Transfer
    from crossview.train.prior import auto_prior_k
    from crossview.train.spec import load_spec

    spec = load_spec(spec_path)
    started = time.perf_counter()
    data, _ = load_rig_data(spec.rig, spec.labeled_cameras, size=spec.input_size, frames=spec.frames,
                            crop_margin=spec.crop_margin, crop_mode=spec.crop_mode)
    transfer = Transfer.of(spec, data)
    frames = [f for f in range(data.labeled.shape[0]) if int(data.labeled[f].sum()) >= 2]
    ks = {f: auto_prior_k(data, f, transfer) for f in frames}
    return {"spec": str(spec_path), "rig": spec.rig, "labeled": list(spec.labeled_cameras),
            "k_per_frame": ks, "k_max": max(ks.values(), default=0), "seconds": time.perf_counter() - started}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("specs", nargs="+", type=Path)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    rows = []
    for path in args.specs:
        row = unit_k(path)
        rows.append(row)
        print(f"{path}: k per frame {row['k_per_frame']} (max {row['k_max']}), {row['seconds']:.1f} s", flush=True)
    if args.out:
        args.out.write_text(json.dumps({"units": rows}, indent=1, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
