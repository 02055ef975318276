"""The robust transfer (``robust = k``) measured: cover on noisy rigs, tightness on exact ones, time.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/robust_transfer.py [--parts cover,temple,iou,time]
        [--seeds 0,1,2] [--cameras 16,32] [--repeats 15] [--out benchmarks/results/robust_transfer.json]

cover   Synthetic handheld rigs (``make_scene(rig="handheld")``, 1 frame at 160x120, the check's
        working size) with some views made wrong: ``--bad-calib`` cameras as a miscalibrated rig
        file describes them (synth's ``perturb_camera``: turned by ``--sigma`` degrees about a
        random axis, moved by ``--sigma`` percent of their distance to the ROI center) and
        ``--bad-masks`` other cameras whose masks lose the subject beyond a random line (the cut
        of h-realrigs' ``crossview synth --corrupt-masks``: the line at 0.15 of the subject's
        extent from the mask's centroid). Then ``check_rig`` (direct) with robust 0, 1, 2; the
        cover of the GOOD views (own calibration and mask exact) is what issue 11 asks to keep
        >= 0.99. Also the rig as ``make_scene(calib_noise=--sigma)`` writes it (every camera
        perturbed) with the same corrupted masks: there no view's own calibration is right.
temple  ``check_rig`` on the Middlebury temple and dino (160x120, direct) with robust 0, 1, 2.
        The temple ships no list of good silhouettes; good = the views whose own mask docs/
        middlebury.md finds free of backdrop folds.
iou     Exact synthetic rigs (dome, ring, handheld; seed 0): IoU of the robust hull (k = 1, 2)
        with the exact hull (k = 0), (a) as the check forms it, every view the target of all
        others, at 160x120; (b) as the tests and training form it, 64 px crops of a 9-camera rig,
        4 or 8 sources spread in azimuth (crossview.synth.testing), 2 frames x targets 0, 4.
time    Transfer time with k = 1, 2 against k = 0, runs alternated (the machine is shared): a
        training step's 9 transfers of 2 sources (shape_transfer_many, 96 px crops of a 16-camera
        dome, float32 soft maps, forward + backward) with the compiled and with the tensor search,
        and one check hull (15 sources, 160x120 binary masks). Median of ``--repeats`` runs of
        process time (CPU time of the process, one thread), and of wall time.

Prints markdown tables and writes JSON (``--out``).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from crossview.check import check_rig  # noqa: E402
from crossview.geometry.hull import binary_hull  # noqa: E402
from crossview.geometry.transfer import search_mode, shape_transfer_many  # noqa: E402
from crossview.synth import make_scene  # noqa: E402
from crossview.synth.rigs import perturb_camera  # noqa: E402
from crossview.synth.testing import cropped_views, iou, smooth_maps, spread_sources  # noqa: E402

ROBUST = (0, 1, 2)
SIZE = (160, 120)
CORRUPT_CUT = 0.15  # h-realrigs' crossview/synth/make.py
# As tests/conftest.py finds it: CROSSVIEW_SHARED_DATA, else ../shared/data beside the repository.
DATA = Path(os.environ.get("CROSSVIEW_SHARED_DATA", REPO.parent / "shared" / "data")) / "middlebury"
# docs/middlebury.md ("What the temple disagreement looks like"): backdrop folds pass the
# recipe's threshold in these views' masks.
TEMPLE_FOLDS = ("templeSR0001", "templeSR0002", "templeSR0003", "templeSR0004", "templeSR0005", "templeSR0010",
                "templeSR0011", "templeSR0014")


def corrupt(mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The mask without the part of its subject beyond a random line (h-realrigs' cut)."""
    angle = rng.uniform(0, 2 * np.pi)
    ys, xs = np.nonzero(mask)
    cy, cx = ys.mean(), xs.mean()
    extent = max(ys.max() - ys.min(), xs.max() - xs.min()) + 1
    yy, xx = np.mgrid[: mask.shape[0], : mask.shape[1]]
    return mask & ~((xx - cx) * np.cos(angle) + (yy - cy) * np.sin(angle) > CORRUPT_CUT * extent)


def summary(covers: list[float], threshold: float = 0.99) -> dict:
    covers = [c for c in covers if c == c]
    return {"views": len(covers), "min": min(covers), "median": statistics.median(covers),
            "pass": sum(c >= threshold for c in covers)}


# ------------------------------------------------------------------------------ cover
def noisy_rig(cameras: int, seed: int, bad_calib: int, bad_masks: int, sigma: float, everyone: bool):
    """(cameras, masks by name, roi, names of the good views) of a handheld rig with bad views."""
    scene = make_scene(rig="handheld", cameras=cameras, frames=1, size=SIZE, seed=seed,
                       calib_noise=sigma if everyone else 0.0)
    _, masks = scene.render(0)
    rng = np.random.default_rng(10_000 + seed)
    order = rng.permutation(cameras)
    wrong_calib = [] if everyone else [int(i) for i in order[:bad_calib]]
    wrong_mask = [int(i) for i in order[bad_calib:bad_calib + bad_masks]]
    cams = list(scene.written_rig.cameras)
    middle = (scene.rig.roi.min + scene.rig.roi.max) / 2
    for i in wrong_calib:
        cams[i] = perturb_camera(cams[i], sigma, middle, rng)
    by_name = {}
    for i, cam in enumerate(cams):
        by_name[cam.name] = corrupt(masks[i], rng) if i in wrong_mask else masks[i]
    good = [cams[i].name for i in range(cameras) if i not in wrong_calib and i not in wrong_mask]
    return cams, by_name, scene.rig.roi, good


def measure_cover(args) -> list[dict]:
    rows = []
    for everyone in (False, True):
        for cameras in args.cameras:
            for seed in args.seeds:
                cams, masks, roi, good = noisy_rig(cameras, seed, args.bad_calib, args.bad_masks, args.sigma, everyone)
                row = {"rig": "handheld", "cameras": cameras, "seed": seed, "sigma": args.sigma,
                       "calibration": "every camera" if everyone else f"{args.bad_calib} cameras",
                       "bad_masks": args.bad_masks, "good_views": len(good)}
                for k in ROBUST:
                    start = time.perf_counter()
                    results = check_rig(cams, masks, roi, method="direct", robust=k, find_culprits=False)
                    row[f"k{k}"] = summary([r.cover for r in results if r.camera in good])
                    row[f"k{k}_bad"] = summary([r.cover for r in results if r.camera not in good])
                    row[f"k{k}_seconds"] = time.perf_counter() - start
                rows.append(row)
                print(f"cover: {row}", file=sys.stderr, flush=True)
    return rows


def measure_middlebury(args) -> list[dict]:
    from crossview.datasets.middlebury import load_ring

    rows = []
    for ring_name in ("templeSparseRing", "dinoSparseRing"):
        folder = DATA / ring_name
        if not folder.exists():
            print(f"temple: {folder} missing, skipped", file=sys.stderr)
            continue
        ring = load_ring(folder).resized(SIZE)
        good = [c.name for c in ring.cameras if c.name not in TEMPLE_FOLDS] if ring_name.startswith("temple") \
            else list(ring.good)
        row = {"ring": ring_name, "good_views": len(good)}
        for k in ROBUST:
            results = check_rig(ring.cameras, ring.masks, ring.rig.roi, method="direct", robust=k, find_culprits=False)
            row[f"k{k}"] = summary([r.cover for r in results if r.camera in good])
            row[f"k{k}_bad"] = summary([r.cover for r in results if r.camera not in good]) \
                if len(good) < len(results) else None
            row[f"k{k}_excess"] = statistics.median(r.excess for r in results if r.camera in good)
        rows.append(row)
        print(f"middlebury: {row}", file=sys.stderr, flush=True)
    return rows


# ------------------------------------------------------------------------------ iou
def measure_iou(args) -> list[dict]:
    rows = []
    for kind in ("dome", "ring", "handheld"):
        for cameras in args.cameras:  # (a) the check's hulls
            scene = make_scene(rig=kind, cameras=cameras, frames=1, size=SIZE, seed=0)
            _, masks = scene.render(0)
            cams = scene.rig.cameras
            scores = {k: [] for k in ROBUST[1:]}
            for t in range(cameras):
                sources = [c for c in range(cameras) if c != t]
                stack = torch.from_numpy(masks[sources])
                hulls = {k: binary_hull(cams[t], [cams[s] for s in sources], stack, scene.rig.roi,
                                        method="direct", robust=k) for k in ROBUST}
                for k in ROBUST[1:]:
                    scores[k].append(iou(hulls[k], hulls[0]))
            row = {"rig": kind, "setting": f"check, {cameras} cameras, {cameras - 1} sources, 160x120"}
            for k, s in scores.items():
                row[f"k{k}"] = {"mean": float(np.mean(s)), "min": float(np.min(s))}
            rows.append(row)
            print(f"iou: {row}", file=sys.stderr, flush=True)
        scene = make_scene(rig=kind, cameras=9, frames=2, size=SIZE, seed=0)  # (b) crops, few sources
        for count in (4, 8):
            scores = {k: [] for k in ROBUST[1:]}
            for frame in (0, 1):
                cameras_c, masks_c = cropped_views(scene, frame, size=64)
                for t in (0, 4):
                    chosen = spread_sources(scene, t, count)
                    hulls = {k: binary_hull(cameras_c[t], [cameras_c[i] for i in chosen], masks_c[chosen],
                                            scene.rig.roi, method="direct", robust=k) for k in ROBUST}
                    for k in ROBUST[1:]:
                        scores[k].append(iou(hulls[k], hulls[0]))
            row = {"rig": kind, "setting": f"64 px crops, 9 cameras, {count} sources"}
            for k, s in scores.items():
                row[f"k{k}"] = {"mean": float(np.mean(s)), "min": float(np.min(s))}
            rows.append(row)
            print(f"iou: {row}", file=sys.stderr, flush=True)
    return rows


# ------------------------------------------------------------------------------ time
def measure_time(args) -> list[dict]:
    rng = np.random.default_rng(0)
    scene = make_scene(rig="dome", cameras=16, frames=1, size=SIZE, seed=0)
    crops, _ = cropped_views(scene, 0, size=96)
    roi = scene.rig.roi
    steps = []
    for _ in range(args.repeats):  # a step's 3 triplets, 9 transfers of 2 sources
        triplets = [rng.choice(16, size=3, replace=False) for _ in range(3)]
        steps.append(triplets)
    probs = smooth_maps(9, 96, 96, seed=0, dtype=torch.float32).reshape(3, 3, 96, 96)

    def training_step(triplets, k):
        leaf = probs.clone().requires_grad_()
        jobs = []
        for j, triplet in enumerate(triplets):
            for t in range(3):
                src = [s for s in range(3) if s != t]
                jobs.append((crops[triplet[t]], [crops[triplet[s]] for s in src], leaf[j, src]))
        out = shape_transfer_many(jobs, roi, method="direct", robust=k)
        torch.stack(out).sum().backward()

    _, masks = scene.render(0)
    full = scene.rig.cameras
    stack = torch.from_numpy(masks[1:])

    def check_hull(_, k):
        binary_hull(full[0], full[1:], stack, roi, method="direct", robust=k)

    cases = [("training step, compiled", "auto", training_step), ("training step, tensor", "tensor", training_step),
             ("check hull, 15 sources", "auto", check_hull)]
    rows = []
    for name, search, fn in cases:
        with search_mode(search):
            for k in ROBUST:  # warm-up: numba compilation, plan caches
                fn(steps[0], k)
            wall = {k: [] for k in ROBUST}
            cpu = {k: [] for k in ROBUST}
            for r, triplets in enumerate(steps):
                for k in ROBUST[r % 3:] + ROBUST[:r % 3]:  # alternate, rotating the order
                    start, start_cpu = time.perf_counter(), time.process_time()
                    fn(triplets, k)
                    cpu[k].append(time.process_time() - start_cpu)
                    wall[k].append(time.perf_counter() - start)
        # Process time (CPU time of this process, all its threads; one here) is what the call
        # costs; wall time on this shared machine adds however long others held the core.
        row = {"case": name, **{f"k{k}_ms": 1000 * statistics.median(s) for k, s in cpu.items()},
               **{f"k{k}_wall_ms": 1000 * statistics.median(s) for k, s in wall.items()}}
        rows.append(row)
        print(f"time: {row}", file=sys.stderr, flush=True)
    return rows


# ------------------------------------------------------------------------------ tables
def print_tables(result: dict) -> None:
    def cell(s):
        return f"{s['min']:.4f} / {s['median']:.4f} ({s['pass']}/{s['views']})"

    if result.get("cover"):
        print("| calibration wrong | cameras | seed | good views | cover k=0 | k=1 | k=2 | bad views' cover k=0 | k=2 |")
        print("|---|---|---|---|---|---|---|---|---|")
        for r in result["cover"]:
            print(f"| {r['calibration']} | {r['cameras']} | {r['seed']} | {r['good_views']} | {cell(r['k0'])} | "
                  f"{cell(r['k1'])} | {cell(r['k2'])} | {cell(r['k0_bad'])} | {cell(r['k2_bad'])} |")
        print()
    if result.get("middlebury"):
        print("| ring | good views | cover k=0 | k=1 | k=2 | median excess k=0 / 1 / 2 | other views k=0 | k=2 |")
        print("|---|---|---|---|---|---|---|---|")
        for r in result["middlebury"]:
            other = [cell(r[f"k{k}_bad"]) if r[f"k{k}_bad"] else "-" for k in (0, 2)]
            print(f"| {r['ring']} | {r['good_views']} | {cell(r['k0'])} | {cell(r['k1'])} | {cell(r['k2'])} | "
                  f"{r['k0_excess']:.3f} / {r['k1_excess']:.3f} / {r['k2_excess']:.3f} | {other[0]} | {other[1]} |")
        print()
    if result.get("iou"):
        print("| rig | setting | IoU k=1 vs k=0 mean (min) | IoU k=2 vs k=0 mean (min) |")
        print("|---|---|---|---|")
        for r in result["iou"]:
            print(f"| {r['rig']} | {r['setting']} | {r['k1']['mean']:.4f} ({r['k1']['min']:.4f}) | "
                  f"{r['k2']['mean']:.4f} ({r['k2']['min']:.4f}) |")
        print()
    if result.get("time"):
        print("| case | k=0 ms | k=1 ms | k=2 ms | wall k=0 / 1 / 2 ms |")
        print("|---|---|---|---|---|")
        for r in result["time"]:
            print(f"| {r['case']} | {r['k0_ms']:.1f} | {r['k1_ms']:.1f} | {r['k2_ms']:.1f} | "
                  f"{r['k0_wall_ms']:.0f} / {r['k1_wall_ms']:.0f} / {r['k2_wall_ms']:.0f} |")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--parts", default="cover,temple,iou,time")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--cameras", default="16,32")
    p.add_argument("--bad-calib", type=int, default=2)
    p.add_argument("--bad-masks", type=int, default=3)
    p.add_argument("--sigma", type=float, default=1.0)
    p.add_argument("--repeats", type=int, default=15)
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results" / "robust_transfer.json"))
    args = p.parse_args(argv)
    args.seeds = [int(s) for s in args.seeds.split(",")]
    args.cameras = [int(c) for c in args.cameras.split(",")]
    torch.set_num_threads(1)
    parts = args.parts.split(",")
    result = {"args": {k: v for k, v in vars(args).items()}}
    start = time.perf_counter()
    if "cover" in parts:
        result["cover"] = measure_cover(args)
    if "temple" in parts:
        result["middlebury"] = measure_middlebury(args)
    if "iou" in parts:
        result["iou"] = measure_iou(args)
    if "time" in parts:
        result["time"] = measure_time(args)
    result["seconds"] = time.perf_counter() - start
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1))
    print_tables(result)
    print(f"\n{result['seconds']:.0f} s; wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
