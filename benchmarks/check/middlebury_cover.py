"""Per-view cover of the Middlebury rings' recipe masks by the hull of the other 15 views.

For every view t of dinoSparseRing and templeSparseRing and both transfer methods: transfer the
other 15 views' masks into t (binary hull, paper Eq. sfs) and measure

    cover  = share of t's mask, eroded by one pixel, inside the hull (acceptance: >= 0.99 for
             every good dino view, both methods),
    excess = share of the hull outside t's mask.

Prints one table per ring, writes benchmarks/results/middlebury_cover.json, and with --figure a
montage per ring (benchmarks/results/<ring>_cover.png): white = mask inside the hull, red = mask
the other views carve away (the disagreement), blue = hull outside the mask.

    .venv/bin/python benchmarks/check/middlebury_cover.py [--size 160x120] [--rings ...] [--methods ...]
        [--culprits] [--figure] [--out JSON]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from crossview.check import DEFAULT_THRESHOLD, cover_and_excess, find_culprit
from crossview.commands.check import parse_size
from crossview.datasets.middlebury import load_ring
from crossview.geometry.hull import binary_hull

REPO = Path(__file__).resolve().parents[2]
DATA = REPO.parent / "shared" / "data" / "middlebury"
RINGS = ("dinoSparseRing", "templeSparseRing")
METHODS = ("rectified", "direct")


def measure(ring, method: str, culprits: bool) -> tuple[list[dict], dict[str, np.ndarray]]:
    rows, hulls = [], {}
    for target in ring.cameras:
        sources = [c for c in ring.cameras if c.name != target.name]
        stack = torch.from_numpy(np.stack([ring.masks[c.name] for c in sources]))
        start = time.perf_counter()
        hull = binary_hull(target, sources, stack, ring.rig.roi, method=method).numpy()
        seconds = time.perf_counter() - start
        mask = ring.masks[target.name]
        cover, excess = cover_and_excess(mask, hull)
        row = {"camera": target.name, "good": target.name in ring.good, "mask_pixels": int(mask.sum()),
               "cover": cover, "excess": excess, "seconds": seconds}
        if culprits and cover < DEFAULT_THRESHOLD:
            row["culprit"], row["cover_without_culprit"] = find_culprit(
                target, sources, stack, mask, ring.rig.roi, method, 0.0)
        rows.append(row)
        hulls[target.name] = hull
        print(f"  {ring.name} {method} {target.name}: cover {cover:.4f} ({seconds:.1f} s)", file=sys.stderr)
    return rows, hulls


def montage(ring, hulls: dict[str, np.ndarray], path: Path) -> None:
    import cv2

    tiles = []
    for cam in ring.cameras:
        mask, hull = ring.masks[cam.name], hulls[cam.name]
        tile = np.zeros(mask.shape + (3,), np.uint8)
        tile[mask & hull] = (255, 255, 255)
        tile[mask & ~hull] = (255, 0, 0)
        tile[~mask & hull] = (0, 0, 255)
        tile = cv2.resize(tile, (mask.shape[1] * 2, mask.shape[0] * 2), interpolation=cv2.INTER_NEAREST)
        cv2.putText(tile, cam.name[-4:], (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 255, 0), 1)
        tiles.append(tile)
    rows = [np.concatenate(tiles[i:i + 4], axis=1) for i in range(0, len(tiles), 4)]
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.concatenate(rows, axis=0)[:, :, ::-1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", type=parse_size, default=(160, 120))
    parser.add_argument("--data", type=Path, default=DATA)
    parser.add_argument("--rings", nargs="+", choices=RINGS, default=list(RINGS))
    parser.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
    parser.add_argument("--culprits", action="store_true", help="name the culprit of each low view (slow)")
    parser.add_argument("--figure", action="store_true", help="write a mask-vs-hull montage per ring")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "middlebury_cover.json")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    report = {"size": list(args.size), "threshold": DEFAULT_THRESHOLD, "rings": {}}
    for name in args.rings:
        ring = load_ring(args.data / name).resized(args.size)
        per_method = {}
        for method in args.methods:
            rows, hulls = measure(ring, method, args.culprits)
            per_method[method] = rows
            if args.figure and method == "rectified":
                montage(ring, hulls, args.out.parent / f"{name}_cover.png")
        good = [r for rows in per_method.values() for r in rows if r["good"]]
        report["rings"][ring.name] = {
            "roi": ring.rig.roi.to_dict(), "good": list(ring.good), "methods": per_method,
            "min_good_cover": {m: min(r["cover"] for r in rows if r["good"]) for m, rows in per_method.items()},
            "all_good_pass": all(r["cover"] >= DEFAULT_THRESHOLD for r in good)}
        print_table(ring.name, per_method, args.size)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1))
    print(f"wrote {args.out}")
    return 0


def print_table(name: str, per_method: dict[str, list[dict]], size) -> None:
    print(f"\n{name} at {size[0]}x{size[1]}: cover (excess) from the other 15 views")
    methods = list(per_method)
    print(f"{'view':<13} {'good':<5} " + " ".join(f"{m:>17}" for m in methods)
          + f"  culprit ({' / '.join(methods)})")
    for i, row in enumerate(per_method[methods[0]]):
        cells = [per_method[m][i] for m in methods]
        text = "  ".join(f"{c['cover']:.4f} ({c['excess']:.3f})" for c in cells)
        culprit = " / ".join(f"{c['culprit']}->{c['cover_without_culprit']:.3f}" if "culprit" in c else "-"
                             for c in cells)
        flag = "" if all(c["cover"] >= DEFAULT_THRESHOLD for c in cells) else "  LOW"
        print(f"{row['camera']:<13} {'yes' if row['good'] else 'no':<5}   {text}  {culprit}{flag}")


if __name__ == "__main__":
    sys.exit(main())
