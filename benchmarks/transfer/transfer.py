"""Time and memory of shape transfer (direct, rectified) against voxel carving.

Forward + backward of a sum of the transferred map, at 200x200, with 2 and 4 sources and a
batch of 3 map sets (three frames' beliefs) per call, float32 on CPU. Each measurement runs in
a fresh subprocess; peak memory is that process's peak resident set size (ru_maxrss) minus its
size just before the measured call, so it counts every allocation torch makes on the CPU.
Accuracy: IoU of each method's binary hull (true masks, thresholded at 0.5) with the carving's.
Every call is the first of its process, so it includes building the transfer's geometry (no
plan-cache hit).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/transfer/transfer.py
"""
from __future__ import annotations

import json
import resource
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

SIZE = (200, 200)
BATCH = 3


# ------------------------------------------------------------------------------ the scene
# The analytic scene of crossview.synth.testing (the transfer tests' own): three ellipsoids in
# the box ROI_BOX, n + 1 cameras on a dome of radius 3.5 looking at the origin, the first the
# target. Imported inside the functions: the parent process only spawns and tabulates.
def scene(n_sources: int):
    import numpy as np
    import torch

    from crossview.synth.testing import ROI_BOX, make_rig, render_mask

    cams = make_rig("dome", n_sources + 1, size=SIZE)
    masks = torch.tensor(np.stack([render_mask(c) for c in cams[1:]]), dtype=torch.float32)
    return cams[0], cams[1:], ROI_BOX, masks


def measure(method: str, n_sources: int) -> dict:
    import torch

    torch.set_num_threads(1)
    from crossview.geometry import shape_transfer
    from crossview.geometry.carving import matched_resolution, render_occupancy, voxel_carve
    from crossview.synth.testing import smooth_maps

    target, sources, roi, masks = scene(n_sources)
    probs = torch.stack([smooth_maps(n_sources, SIZE[1], SIZE[0], seed=s, dtype=torch.float32) for s in range(BATCH)])
    probs.requires_grad_()
    res = matched_resolution([target, *sources], roi, footprint_px=1.0)

    def run(p):
        if method == "carving":
            return render_occupancy(voxel_carve(sources, p, roi, res), roi, target)
        return shape_transfer(target, sources, p, roi, method=method)

    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    start = time.perf_counter()
    out = run(probs)
    out.sum().backward()
    seconds = time.perf_counter() - start
    peak_mib = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base) / 1024
    with torch.no_grad():
        hull = run(masks) >= 0.5
    return {"method": method, "sources": n_sources, "seconds": seconds, "peak_mib": peak_mib,
            "hull": hull.flatten().tolist(), "voxels": list(res) if method == "carving" else None}


def main() -> None:
    if len(sys.argv) == 3:
        print(json.dumps(measure(sys.argv[1], int(sys.argv[2]))))
        return
    rows = []
    for n in (2, 4):
        results = {}
        for method in ("direct", "rectified", "carving"):
            done = subprocess.run([sys.executable, __file__, method, str(n)], capture_output=True, text=True, check=True)
            results[method] = json.loads(done.stdout.strip().splitlines()[-1])
        ref = results["carving"]
        for method, r in results.items():
            inter = sum(a and b for a, b in zip(r["hull"], ref["hull"]))
            union = sum(a or b for a, b in zip(r["hull"], ref["hull"]))
            rows.append({"sources": n, "method": method, "seconds": round(r["seconds"], 3),
                         "peak_mib": round(r["peak_mib"], 1), "iou_vs_carving": round(inter / union, 4),
                         "speedup_vs_carving": round(ref["seconds"] / r["seconds"], 2),
                         "memory_ratio_vs_carving": round(r["peak_mib"] / max(ref["peak_mib"], 1e-9), 3),
                         "voxels": ref["voxels"]})
    print(f"{'n':>2} {'method':>10} {'fwd+bwd s':>10} {'peak MiB':>9} {'IoU/carve':>9} {'speedup':>8} {'mem ratio':>9}")
    for r in rows:
        print(f"{r['sources']:>2} {r['method']:>10} {r['seconds']:>10.3f} {r['peak_mib']:>9.1f} "
              f"{r['iou_vs_carving']:>9.4f} {r['speedup_vs_carving']:>8.2f} {r['memory_ratio_vs_carving']:>9.3f}")
    out = REPO / "benchmarks" / "results" / "transfer.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"size": SIZE, "batch": BATCH, "dtype": "float32", "threads": 1, "rows": rows}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
