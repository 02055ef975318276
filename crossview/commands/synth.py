"""Write a synthetic multiview rig folder: rig.json, images/<camera>/<frame>.png and
masks/<camera>/<frame>.png for every view (docs/synthetic-data.md)."""
from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from crossview.errors import UsageError
from crossview.synth.limits import MAX_CALIB_NOISE, MAX_SIDE, MAX_SUBJECTS, MAX_ZOOM, MIN_SIDE, MIN_ZOOM, RIG_KINDS


def _number(text: str, kind: type, expected: str):
    """``kind(text)``, or the argparse error "expected <expected>, got <text>"."""
    try:
        return kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None


def _positive_int(text: str) -> int:
    value = _number(text, int, "a positive integer")
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _seed(text: str) -> int:
    value = _number(text, int, "a non-negative integer")
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _size(text: str) -> tuple[int, int]:
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.isdigit() for p in parts):
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, e.g. 320x240, got {text!r}")
    width, height = int(parts[0]), int(parts[1])
    if not (MIN_SIDE <= width <= MAX_SIDE and MIN_SIDE <= height <= MAX_SIDE):
        raise argparse.ArgumentTypeError(f"width and height must be in [{MIN_SIDE}, {MAX_SIDE}], got {text!r}")
    return width, height


def _finite_in(text: str, low: float, high: float) -> float:
    """A finite number in [low, high], or the argparse error saying which."""
    value = _number(text, float, "a number")
    if not math.isfinite(value) or not low <= value <= high:
        raise argparse.ArgumentTypeError(f"must be in [{low:g}, {high:g}], got {text!r}")
    return value


def _calib_noise(text: str) -> float:
    return _finite_in(text, 0, MAX_CALIB_NOISE)


def _zoom(text: str) -> float:
    return _finite_in(text, MIN_ZOOM, MAX_ZOOM)


def _subjects(text: str) -> int:
    value = _number(text, int, "an integer")
    if not 1 <= value <= MAX_SUBJECTS:
        raise argparse.ArgumentTypeError(f"must be 1 to {MAX_SUBJECTS}, got {value}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rig", choices=RIG_KINDS, default="dome",
                        help="camera layout: dome (ceiling hemisphere), ring (three layers), handheld (irregular)")
    parser.add_argument("--cameras", type=_positive_int, default=8, help="number of cameras (default 8)")
    parser.add_argument("--frames", type=_positive_int, default=4, help="number of frames (default 4)")
    parser.add_argument("--size", type=_size, default=(160, 120), metavar="WxH", help="image size (default 160x120)")
    parser.add_argument("--seed", type=_seed, default=0, help="random seed; same seed, same files (default 0)")
    parser.add_argument("--calib-noise", type=_calib_noise, default=0.0, metavar="SIGMA",
                        help="perturb the WRITTEN calibration: rotate each camera by SIGMA degrees and move it "
                             "by SIGMA percent of its distance to the ROI center (images use the exact cameras)")
    parser.add_argument("--zoom", type=_zoom, default=1.0,
                        help="focal lengths times the one that fits the ROI in each image (default 1); above 1 "
                             "the subject fills the view and touches or leaves its border")
    parser.add_argument("--corrupt-masks", type=int, default=0, metavar="K",
                        help="corrupt the WRITTEN masks of K cameras (drawn by the seed): each loses the part of "
                             "its subject beyond a random line (default 0)")
    parser.add_argument("--subjects", type=_subjects, default=1, metavar="N",
                        help="animals in the scene, 1 to 3 (default 1); with 2 or 3 each is a class of its own "
                             "(rig.json classes animal1..), they occlude each other, and the masks are class maps")
    parser.add_argument("--out", required=True, help="output rig folder (must be empty or absent)")
    parser.add_argument("--force", action="store_true", help="replace a non-empty --out folder")


def run(args: argparse.Namespace) -> int:
    from crossview.synth.make import make_scene

    if args.cameras > 999:
        raise UsageError(f"--cameras: at most 999, got {args.cameras}")
    out = Path(args.out)
    # Checked here as well as in write() so that the message names the flag, before any rendering.
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out: {out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not args.force:
        raise UsageError(f"--out: {out} is not empty (pass --force to replace it)")
    start = time.perf_counter()
    scene = make_scene(rig=args.rig, cameras=args.cameras, frames=args.frames, size=args.size,
                       seed=args.seed, calib_noise=args.calib_noise, zoom=args.zoom,
                       corrupt_masks=args.corrupt_masks, subjects=args.subjects)
    width, height = args.size
    print(f"synth: {args.rig} rig, {args.cameras} cameras, {args.frames} frames at {width}x{height}, "
          f"seed {args.seed}, calib noise {args.calib_noise:g}, zoom {args.zoom:g} -> {args.out}", flush=True)
    if scene.classes:
        print(f"synth: {len(scene.classes)} subjects, classes {', '.join(scene.classes)}", flush=True)
    if scene.corrupted:
        print(f"synth: corrupted masks of {', '.join(scene.corrupted)}", flush=True)
    out = scene.write(args.out, force=args.force, progress=lambda line: print(f"synth: {line}", flush=True))
    print(f"synth: wrote {out} in {time.perf_counter() - start:.1f} s", flush=True)
    return 0
