"""Mean IoU of the transferred hull with the true mask as sources go 2 -> 4 -> 8 (paper Fig. overlap).

Analytic dome rigs (the test scene of tests/crossview/test_transfer.py), 9 cameras, every camera
in turn the target and the next k the sources; true masks, threshold 0.5.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/overlap.py
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main() -> None:
    import torch

    torch.set_num_threads(1)
    from crossview.geometry import shape_transfer
    from tests.crossview.test_transfer import ROI_BOX, iou, make_rig, masks_of, render_mask

    rows = []
    for method in ("direct", "rectified"):
        for k in (2, 4, 8):
            scores = []
            for seed in (0, 1):
                cams = make_rig("dome", 9, seed=seed, size=(96, 72))
                for t in range(len(cams)):
                    sources = [cams[(t + 1 + j) % len(cams)] for j in range(k)]
                    out = shape_transfer(cams[t], sources, masks_of(sources), ROI_BOX, method=method)
                    scores.append(iou(out >= 0.5, render_mask(cams[t])))
            rows.append({"method": method, "sources": k, "mean_iou": round(sum(scores) / len(scores), 4),
                         "targets": len(scores)})
    print(f"{'method':>10} {'sources':>7} {'mean IoU':>8} {'targets':>7}")
    for r in rows:
        print(f"{r['method']:>10} {r['sources']:>7} {r['mean_iou']:>8.4f} {r['targets']:>7}")
    out = REPO / "benchmarks" / "results" / "overlap.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rows, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
