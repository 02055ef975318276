"""The robust transfer measured: cover on noisy rigs, tightness on exact ones, time.

Two rules: ``robust = k`` (pointwise: at every point the k smallest factors are left out) and
``"views"`` (the per-view rule: ``crossview.check.flag_views`` flags the views that carve the
others' masks, and they are left out as sources; every other source carves exactly).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/robust_transfer.py [--parts cover,temple,iou,flags,time]
        [--seeds 0,1,2] [--cameras 16,32] [--repeats 15] [--out benchmarks/results/robust_transfer.json]

cover   Synthetic handheld rigs (``make_scene(rig="handheld")``, 1 frame at 160x120, the check's
        working size) with some views made wrong: ``--bad-calib`` cameras as a miscalibrated rig
        file describes them (synth's ``perturb_camera``: turned by ``--sigma`` degrees about a
        random axis, moved by ``--sigma`` percent of their distance to the ROI center) and
        ``--bad-masks`` other cameras whose masks lose the subject beyond a random line (the cut
        of h-realrigs' ``crossview synth --corrupt-masks``: the line at 0.15 of the subject's
        extent from the mask's centroid). Then ``check_rig`` (direct) with robust 0, 1, 2 and
        "views"; the cover of the GOOD views (own calibration and mask exact) is what issue 11
        asks to keep >= 0.99. For "views" also which views were flagged, how many of them are
        bad, and the seconds the flagging and check took. Also the rig as ``make_scene(calib_noise=--sigma)`` writes it (every camera
        perturbed) with the same corrupted masks: there no view's own calibration is right.
temple  ``check_rig`` on the Middlebury temple and dino (160x120, direct) with robust 0, 1, 2, views.
        The temple ships no list of good silhouettes; good = the views whose own mask docs/
        middlebury.md finds free of backdrop folds.
iou     Exact synthetic rigs (dome, ring, handheld; seed 0): IoU of the robust hull (k = 1, 2,
        views) with the exact hull (k = 0), (a) as the check forms it, every view the target of
        all others, at 160x120; (b) as the tests and training form it, 64 px crops of a 9-camera
        rig, 4 or 8 sources spread in azimuth (crossview.synth.testing), 2 frames x targets 0, 4
        (views: flag_views on the target and its sources).
flags   views only, over ``--seeds`` and ``--cameras``: what flag_views flags on exact rigs of
        every kind (on an exact rig it should flag nothing), and its time.
time    Transfer time with k = 1, 2 against k = 0, runs alternated (the machine is shared): a
        training step's 9 transfers of 2 sources (shape_transfer_many, 96 px crops of a 16-camera
        dome, float32 soft maps, forward + backward) with the compiled and with the tensor search,
        and one check hull (15 sources, 160x120 binary masks). Median of ``--repeats`` runs of
        process time (CPU time of the process, one thread), and of wall time.

Prints markdown tables and writes JSON (``--out``); a run of some ``--parts`` keeps the other
parts already in that file.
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

from crossview.check import check_rig, flag_views  # noqa: E402
from crossview.geometry.transfer import leave_out_sources  # noqa: E402
from crossview.geometry.hull import binary_hull  # noqa: E402
from crossview.geometry.transfer import search_mode, shape_transfer_many  # noqa: E402
from crossview.synth import make_scene  # noqa: E402
from crossview.synth.rigs import perturb_camera  # noqa: E402
from crossview.synth.testing import cropped_views, iou, smooth_maps, spread_sources  # noqa: E402

ROBUST = (0, 1, 2, "views")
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


def key(k) -> str:
    return f"k{k}" if isinstance(k, int) else k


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
                    row[key(k)] = summary([r.cover for r in results if r.camera in good])
                    row[f"{key(k)}_bad"] = summary([r.cover for r in results if r.camera not in good])
                    row[f"{key(k)}_seconds"] = time.perf_counter() - start
                    row[f"{key(k)}_excess"] = statistics.median(r.excess for r in results if r.camera in good)
                row["flagged"] = [r.camera for r in results if r.left_out]
                row["flagged_good"] = [name for name in row["flagged"] if name in good]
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
            row[key(k)] = summary([r.cover for r in results if r.camera in good])
            row[f"{key(k)}_bad"] = summary([r.cover for r in results if r.camera not in good]) \
                if len(good) < len(results) else None
            row[f"{key(k)}_excess"] = statistics.median(r.excess for r in results if r.camera in good)
        row["flagged"] = [r.camera for r in results if r.left_out]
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
            flagged = flag_views(cams, {c.name: masks[i] for i, c in enumerate(cams)}, scene.rig.roi,
                                 method="direct")
            scores = {k: [] for k in ROBUST[1:]}
            for t in range(cameras):
                sources = [c for c in range(cameras) if c != t]
                stack = torch.from_numpy(masks[sources])
                hulls = {k: hull_under(k, cams[t], [cams[s] for s in sources], stack, scene.rig.roi, flagged)
                         for k in ROBUST}
                for k in ROBUST[1:]:
                    scores[k].append(iou(hulls[k], hulls[0]))
            row = {"rig": kind, "setting": f"check, {cameras} cameras, {cameras - 1} sources, 160x120",
                   "flagged": list(flagged)}
            for k, s in scores.items():
                row[key(k)] = {"mean": float(np.mean(s)), "min": float(np.min(s))}
            rows.append(row)
            print(f"iou: {row}", file=sys.stderr, flush=True)
        scene = make_scene(rig=kind, cameras=9, frames=2, size=SIZE, seed=0)  # (b) crops, few sources
        for count in (4, 8):
            scores = {k: [] for k in ROBUST[1:]}
            flags = 0
            for frame in (0, 1):
                cameras_c, masks_c = cropped_views(scene, frame, size=64)
                for t in (0, 4):
                    chosen = spread_sources(scene, t, count)
                    views = [t, *chosen]
                    flagged = flag_views([cameras_c[i] for i in views],
                                         {cameras_c[i].name: masks_c[i].numpy() > 0.5 for i in views},
                                         scene.rig.roi, method="direct")
                    flags += len(flagged)
                    hulls = {k: hull_under(k, cameras_c[t], [cameras_c[i] for i in chosen], masks_c[chosen],
                                           scene.rig.roi, flagged) for k in ROBUST}
                    for k in ROBUST[1:]:
                        scores[k].append(iou(hulls[k], hulls[0]))
            row = {"rig": kind, "setting": f"64 px crops, 9 cameras, {count} sources", "flagged_count": flags}
            for k, s in scores.items():
                row[key(k)] = {"mean": float(np.mean(s)), "min": float(np.min(s))}
            rows.append(row)
            print(f"iou: {row}", file=sys.stderr, flush=True)
    return rows


def hull_under(k, target, sources, stack, roi, flagged):
    """The binary hull under rule k: robust k, or "views" (the ``flagged`` sources left out)."""
    if k == "views":
        stack = leave_out_sources(stack, [c.name in flagged for c in sources])
        k = 0
    return binary_hull(target, sources, stack, roi, method="direct", robust=k)


def measure_exact_flags(args) -> list[dict]:
    """flag_views on exact rigs of every kind, over seeds and camera counts: what it flags."""
    rows = []
    for kind in ("dome", "ring", "handheld"):
        for cameras in args.cameras:
            for seed in args.seeds:
                scene = make_scene(rig=kind, cameras=cameras, frames=1, size=SIZE, seed=seed)
                _, masks = scene.render(0)
                cams = scene.rig.cameras
                start = time.perf_counter()
                flagged = flag_views(cams, {c.name: masks[i] for i, c in enumerate(cams)}, scene.rig.roi,
                                     method="direct")
                rows.append({"rig": kind, "cameras": cameras, "seed": seed, "flagged": list(flagged),
                             "seconds": time.perf_counter() - start})
                print(f"exact flags: {rows[-1]}", file=sys.stderr, flush=True)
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

    ints = tuple(k for k in ROBUST if isinstance(k, int))  # the per-view rule adds no cost per transfer
    cases = [("training step, compiled", "auto", training_step), ("training step, tensor", "tensor", training_step),
             ("check hull, 15 sources", "auto", check_hull)]
    rows = []
    for name, search, fn in cases:
        with search_mode(search):
            for k in ints:  # warm-up: numba compilation, plan caches
                fn(steps[0], k)
            wall = {k: [] for k in ints}
            cpu = {k: [] for k in ints}
            for r, triplets in enumerate(steps):
                for k in ints[r % 3:] + ints[:r % 3]:  # alternate, rotating the order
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
def markdown_table(header: str, rows, gap: bool = True) -> None:
    """Print a Markdown table: its header row, the rule under it, its rows and (``gap``) a blank line."""
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    for row in rows:
        print(row)
    if gap:
        print()


def print_tables(result: dict) -> None:
    def cell(s):
        return f"{s['min']:.4f} / {s['median']:.4f} ({s['pass']}/{s['views']})" if s else "-"

    if result.get("cover"):
        markdown_table(
            "| calibration wrong | cameras | seed | good views | good: k=0 | k=1 | k=2 | views | flagged (good among them) "
            "| bad views: k=0 | k=2 | views | median excess k=0 / views | views s |",
            [f"| {r['calibration']} | {r['cameras']} | {r['seed']} | {r['good_views']} | {cell(r['k0'])} | "
             f"{cell(r['k1'])} | {cell(r['k2'])} | **{cell(r['views'])}** | {len(r['flagged'])} "
             f"({len(r['flagged_good'])}) | {cell(r['k0_bad'])} | {cell(r['k2_bad'])} | {cell(r['views_bad'])} | "
             f"{r['k0_excess']:.3f} / {r['views_excess']:.3f} | {r['views_seconds']:.0f} |" for r in result["cover"]])
    if result.get("middlebury"):
        rows = []
        for r in result["middlebury"]:
            other = [cell(r[f"{key(k)}_bad"]) if r[f"{key(k)}_bad"] else "-" for k in (0, 2, "views")]
            rows.append(f"| {r['ring']} | {r['good_views']} | {cell(r['k0'])} | {cell(r['k1'])} | {cell(r['k2'])} | "
                        f"{cell(r['views'])} | {', '.join(r['flagged']) or 'none'} | {r['k0_excess']:.3f} / "
                        f"{r['k1_excess']:.3f} / {r['k2_excess']:.3f} / {r['views_excess']:.3f} | {other[0]} | "
                        f"{other[1]} | {other[2]} |")
        markdown_table("| ring | good views | cover k=0 | k=1 | k=2 | views | flagged | median excess k=0 / 1 / 2 / views "
                       "| other views k=0 | k=2 | views |", rows)
    if result.get("iou"):
        markdown_table(
            "| rig | setting | IoU k=1 vs k=0 mean (min) | k=2 vs k=0 | views vs k=0 | views flagged |",
            [f"| {r['rig']} | {r['setting']} | {r['k1']['mean']:.4f} ({r['k1']['min']:.4f}) | "
             f"{r['k2']['mean']:.4f} ({r['k2']['min']:.4f}) | {r['views']['mean']:.4f} ({r['views']['min']:.4f}) "
             f"| {len(r['flagged']) if 'flagged' in r else r['flagged_count']} |" for r in result["iou"]])
    if result.get("exact_flags"):
        groups: dict = {}
        for r in result["exact_flags"]:
            groups.setdefault((r["rig"], r["cameras"]), []).append(r)
        markdown_table(
            "| rig | cameras | seeds | views flagged by flag_views | seconds (max) |",
            [f"| {rig} | {cameras} | {','.join(str(r['seed']) for r in rows)} | "
             f"{sum(len(r['flagged']) for r in rows)} | {max(r['seconds'] for r in rows):.1f} |"
             for (rig, cameras), rows in groups.items()])
    if result.get("time"):
        markdown_table(
            "| case | k=0 ms | k=1 ms | k=2 ms | wall k=0 / 1 / 2 ms |",
            [f"| {r['case']} | {r['k0_ms']:.1f} | {r['k1_ms']:.1f} | {r['k2_ms']:.1f} | "
             f"{r['k0_wall_ms']:.0f} / {r['k1_wall_ms']:.0f} / {r['k2_wall_ms']:.0f} |" for r in result["time"]],
            gap=False)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--parts", default="cover,temple,iou,flags,time")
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
    out = Path(args.out)
    # A run of some parts keeps the others' results already in the file (with their own args).
    result = json.loads(out.read_text()) if out.exists() else {}
    measures = {"cover": ("cover", measure_cover), "temple": ("middlebury", measure_middlebury),
                "iou": ("iou", measure_iou), "flags": ("exact_flags", measure_exact_flags),
                "time": ("time", measure_time)}
    unknown = sorted(set(parts) - set(measures))
    if unknown:
        p.error(f"--parts: unknown {unknown}; expected some of {sorted(measures)}")
    start = time.perf_counter()
    for part in parts:
        name, measure = measures[part]
        part_start = time.perf_counter()
        result[name] = measure(args)
        result.setdefault("part_args", {})[name] = dict(vars(args), seconds=time.perf_counter() - part_start)
    result["args"] = vars(args)
    result["seconds"] = time.perf_counter() - start
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1))
    print_tables(result)
    print(f"\n{result['seconds']:.0f} s; wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
