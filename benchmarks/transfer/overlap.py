"""Mean IoU of the transferred hull with the true mask as sources go 2 -> 4 -> 8 (paper Fig. overlap).

The project's synthetic rigs (crossview.synth.make_scene, 9 cameras, exact calibration, seed 0),
every view cropped to the square box around the rig's ROI (crop_camera, margin 0.1) at network
resolution, masks rendered exactly at crop resolution (tests/crossview/test_transfer.py:
cropped_views). Every camera in turn is the target, in every frame; its k sources are spread
evenly in azimuth around it (spread_sources). True masks, float64, hull = transfer >= 0.5.
Coverage is the fraction of the target's true foreground with transferred belief >= 0.5.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/transfer/overlap.py [--size 80] [--frames 2]
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

KINDS = ("dome", "ring", "handheld")
METHODS = ("direct", "rectified")
SOURCE_COUNTS = (2, 4, 8)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=80, help="crop side in pixels")
    parser.add_argument("--frames", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    import numpy as np
    import torch

    torch.set_num_threads(1)
    from crossview.geometry import shape_transfer
    from crossview.synth import make_scene
    from crossview.synth.testing import RIG_CAMERAS, coverage, cropped_views, iou, spread_sources

    start = time.perf_counter()
    rows = []
    for kind in KINDS:
        scene = make_scene(rig=kind, cameras=RIG_CAMERAS, frames=args.frames, size=(160, 120), seed=args.seed)
        scores = {(m, k): ([], []) for m in METHODS for k in SOURCE_COUNTS}
        for frame in range(args.frames):
            cameras, masks = cropped_views(scene, frame, size=args.size)
            for target in range(len(cameras)):
                truth = masks[target].bool()
                for k in SOURCE_COUNTS:
                    chosen = spread_sources(scene, target, k)
                    sources = [cameras[i] for i in chosen]
                    for method in METHODS:
                        out = shape_transfer(cameras[target], sources, masks[chosen], scene.rig.roi, method=method)
                        ious, covers = scores[(method, k)]
                        ious.append(iou(out >= 0.5, truth))
                        covers.append(coverage(out, truth))
        for (method, k), (ious, covers) in scores.items():
            rows.append({"rig": kind, "method": method, "sources": k, "mean_iou": round(float(np.mean(ious)), 4),
                         "mean_coverage": round(float(np.mean(covers)), 4),
                         "min_coverage": round(float(np.min(covers)), 4), "targets": len(ious)})
    seconds = time.perf_counter() - start

    print(f"{'rig':>9} {'method':>10} {'sources':>7} {'mean IoU':>8} {'mean cov':>8} {'min cov':>8} {'targets':>7}")
    for r in rows:
        print(f"{r['rig']:>9} {r['method']:>10} {r['sources']:>7} {r['mean_iou']:>8.4f} "
              f"{r['mean_coverage']:>8.4f} {r['min_coverage']:>8.4f} {r['targets']:>7}")
    print(f"{seconds:.0f} s")
    result = {"setup": {"scene": "crossview.synth.make_scene", "cameras": RIG_CAMERAS, "frames": args.frames,
                        "seed": args.seed, "render_size": [160, 120], "crop_px": args.size, "calib_noise": 0.0,
                        "sources": "spread evenly in azimuth around the target (spread_sources)",
                        "dtype": "float64", "threshold": 0.5},
              "machine": {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
                          "torch": torch.__version__, "threads": 1},
              "seconds": round(seconds, 1), "rows": rows}
    out = REPO / "benchmarks" / "results" / "overlap.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
