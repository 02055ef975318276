"""How much a JPEG-saved mask gains when read as ``> 0`` and when thresholded (issue 11, point 6).

The six 96x72 masks of ``make_scene(rig="dome", cameras=6, frames=1, size=(96, 72), seed=4)``,
written by OpenCV as JPEG at several qualities and read back both ways; printed as the share of
the true masks' pixel count that each reading adds or gets wrong.

    .venv/bin/python benchmarks/formats/jpeg_masks.py
"""
from __future__ import annotations

import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))


def main() -> None:
    import cv2
    import numpy as np

    from crossview.formats.rig_folder import mask_from_gray
    from crossview.synth import make_scene

    _, masks = make_scene(rig="dome", cameras=6, frames=1, size=(96, 72), seed=4).render(0)
    total = int(masks.sum())
    print(f"{'quality':>7}  {'> 0 extra':>9}  {'> 0 wrong':>9}  {'thresholded wrong':>17}")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "mask.jpg"
        for quality in (40, 75, 95):
            extra = wrong_naive = wrong = 0
            for truth in masks:
                cv2.imwrite(str(path), truth.astype(np.uint8) * 255, [cv2.IMWRITE_JPEG_QUALITY, quality])
                gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
                extra += int(((gray > 0) & ~truth).sum())
                wrong_naive += int(((gray > 0) != truth).sum())
                wrong += int((mask_from_gray(gray, path) != truth).sum())
            print(f"{quality:>7}  {extra / total:>9.3f}  {wrong_naive / total:>9.3f}  {wrong / total:>17.4f}")


if __name__ == "__main__":
    main()
