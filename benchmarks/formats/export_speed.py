"""How long each predictions export takes, and how big it is (issue 22; crossview/masks/export.py).

100 views of 640x480 with one filled ellipse each (a subject's mask, about 12% of the image;
cv2.ellipse, seed 0), exported in every format (the time, the file's size, the peak of Python's
allocations in a second, traced run), and the CVAT and Label Studio files read back by
crossview's readers. One thread.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/formats/export_speed.py
"""
from __future__ import annotations

import sys
import time
import tracemalloc
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))


def main() -> None:
    import cv2
    import numpy as np

    from crossview.masks.cvat import read_cvat
    from crossview.masks.export import FORMATS, export_bytes
    from crossview.masks.labelstudio import read_labelstudio

    rng = np.random.default_rng(0)
    views = []
    for k in range(100):
        m = np.zeros((480, 640), np.uint8)
        centre = (int(rng.integers(200, 440)), int(rng.integers(150, 330)))
        cv2.ellipse(m, centre, (int(rng.integers(80, 140)), int(rng.integers(60, 110))), float(rng.integers(0, 180)),
                    0, 360, 1, -1)
        views.append((f"cam{k % 10:02d}", k // 10, m.astype(bool)))
    print(f"{'format':>14}  {'write s':>7}  {'MB':>6}  {'peak MB':>7}  {'read s':>6}")
    for fmt in FORMATS:
        started = time.perf_counter()
        data = export_bytes(iter(views), fmt)
        wrote = time.perf_counter() - started
        tracemalloc.start()  # a second run for the peak: tracing slows Python's allocations
        export_bytes(iter(views), fmt)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        started = time.perf_counter()
        limits = dict(max_pixels=640 * 480, max_parse_bytes=1 << 30)
        if fmt == "cvat":
            read_cvat(data, fmt, **limits)
        elif fmt == "labelstudio":
            read_labelstudio(data, fmt, **limits)
        read = time.perf_counter() - started if fmt in ("cvat", "labelstudio") else float("nan")
        print(f"{fmt:>14}  {wrote:7.2f}  {len(data) / 1e6:6.2f}  {peak / 1e6:7.1f}  {read:6.2f}")


if __name__ == "__main__":
    main()
