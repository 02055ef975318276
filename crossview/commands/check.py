"""Check a rig's calibration against its masks: is every view's mask inside the others' hull?

For each camera with a mask in the frame, the other cameras' masks are transferred into it
(shape transfer of binary masks: the visual hull seen from that view, paper Eq. sfs). With a
right calibration and right masks, the hull contains the view's own mask; so

* cover  = share of the view's mask, eroded by one pixel (edge pixels are resampling noise),
  that falls inside the others' hull. Low cover means this view, or a view that carves it,
  has a bad mask or a bad calibration.
* excess = share of the hull outside the view's mask: how loose the bound is (few views, or
  views that see the subject alike, leave a fat hull).

For a view with low cover the check also names its culprit: the source whose removal (its map
set to "not carved") raises the cover the most, with the cover then reached.

``--robust views`` checks under the per-view rule (crossview.check.flag_views): the views that
carve the others' masks are flagged and left out as sources; the table marks them, its last line
names them, the JSON lists them as ``left_out``.

Exit status: 0 when every checked view has cover >= --threshold, 1 when some view does not,
2 on bad arguments or an unreadable rig folder (a verdict's 0/1, trouble 2, as grep and diff:
``FAILURE_STATUS``). The table goes to stdout, progress to stderr.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

# Light at import: crossview.check defers numpy and torch to the functions that use them.
from crossview.check import DEFAULT_LONG_SIDE, DEFAULT_THRESHOLD, METHODS, VIEWS_RULE
from crossview.errors import UsageError

# 1 is the check's verdict (some view fails), so a check that could not run exits 2, not the
# command line's failure status 1 (crossview/cli.py main).
FAILURE_STATUS = 2

if TYPE_CHECKING:
    from crossview.geometry.camera import Camera


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size: expected WxH, e.g. 160x120, got {text!r}") from None
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"--size: width and height must be positive, got {text!r}")
    return w, h


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("rigdir", type=Path, help="rig folder (rig.json, images/, masks/)")
    parser.add_argument("--frame", type=int, default=None,
                        help="frame to check (default: the first frame with masks of two or more cameras)")
    parser.add_argument("--size", type=parse_size, default=None,
                        help=f"working resolution WxH for every view (default: each view scaled so that its "
                             f"longer side is {DEFAULT_LONG_SIDE} px; needs all masked cameras of one size)")
    parser.add_argument("--method", choices=METHODS, default="rectified", help="shape-transfer method")
    parser.add_argument("--tolerance", type=float, default=0.0,
                        help="calibration tolerance in source pixels (at the working resolution)")
    parser.add_argument("--threshold", type=float, default=DEFAULT_THRESHOLD,
                        help="cover a view needs to pass (default 0.99)")
    parser.add_argument("--crops", type=int, default=None, metavar="SIZE",
                        help="check in the training crops (the ROI's crop box at SIZE px, crop_mode clipped, "
                             "as crossview train makes them) instead of whole images at --size")
    parser.add_argument("--json", type=Path, nargs="?", const=Path("-"), default=None, metavar="PATH",
                        help="also write the results as JSON to PATH; --json alone (or --json -) prints them on "
                             "stdout instead of the table, as one JSON document")
    parser.add_argument("--robust", type=parse_robust, default=0, metavar="K|views",
                        help="robust hull: K, a point is carved only where more than K of the other views say "
                             "background, so K bad views are tolerated; 'views', the per-view rule: the views "
                             "that carve the others' masks are found and left out as sources, the others carve "
                             "as in the exact hull (default 0: the exact hull)")
    parser.add_argument("--budget", type=int, default=None, metavar="N",
                        help="with --robust views: flag at most N views (default: a third of the masked views)")


def parse_robust(text: str) -> int | str:
    if text == VIEWS_RULE:
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of views or {VIEWS_RULE!r}, "
                                         f"got {text!r}") from None


def working_size(cameras: Sequence[Camera], size: tuple[int, int] | None) -> tuple[int, int]:
    if size is not None:
        return size
    sizes = {c.size for c in cameras}
    if len(sizes) != 1:
        raise ValueError(f"--size: the masked cameras have several sizes ({sorted(sizes)}); pass --size WxH")
    (w, h), = sizes
    scale = min(1.0, DEFAULT_LONG_SIDE / max(w, h))
    return max(1, round(w * scale)), max(1, round(h * scale))


def run(args: argparse.Namespace) -> int:
    from crossview.check import first_frame_with_two_masks, working_views
    from crossview.formats.rig_folder import RigFolder

    if not 0.0 <= args.threshold <= 1.0:
        raise UsageError(f"--threshold: expected a share in [0, 1], got {args.threshold}")
    robust = args.robust
    if robust != VIEWS_RULE and robust < 0:
        raise UsageError(f"--robust: expected a number of views >= 0 or {VIEWS_RULE!r}, got {robust}")
    if args.budget is not None and (robust != VIEWS_RULE or args.budget < 0):
        raise UsageError(f"--budget: expected a number of views >= 0, with --robust {VIEWS_RULE}")
    if not (math.isfinite(args.tolerance) and args.tolerance >= 0):
        raise UsageError(f"--tolerance: expected a number >= 0, got {args.tolerance}")
    folder = RigFolder.open(args.rigdir)
    rig = folder.rig
    if rig.roi is None:
        raise ValueError(f"{args.rigdir}: rig.json has no roi; the transfer needs the subject's box")
    mask_frames = (f for c in rig.cameras for f in folder.mask_paths(c.name))
    frame = args.frame if args.frame is not None else first_frame_with_two_masks(mask_frames, str(folder.root))
    full = {c.name: folder.read_mask(c.name, frame) for c in rig.cameras}
    masked = [c for c in rig.cameras if full[c.name] is not None]
    ignore = {c.name: folder.read_ignore(c.name, frame, full[c.name].shape) for c in masked}
    if len(masked) < 2:
        raise ValueError(f"--frame: frame {frame} has masks for {len(masked)} camera(s); need two or more")
    if getattr(args, "crops", None) is not None:
        cameras, masks, in_image, where = training_crop_views(args.rigdir, [c.name for c in masked], frame,
                                                              args.crops)
        size = (args.crops, args.crops)
        return _report(args, rig, frame, size, cameras, masks, in_image, where)
    size = working_size(masked, args.size)
    # Undistorted as the trainer undistorts at load, undistortion fill no evidence: one rule for
    # this command, training and the service's check (crossview.check.working_views).
    cameras, masks, in_image = working_views(masked, full, size, ignore)
    return _report(args, rig, frame, size, cameras, masks, in_image, f"at {size[0]}x{size[1]}")


def training_crop_views(rigdir, names: Sequence[str], frame: int, size: int):
    """The views ``names`` of ``frame`` as training sees them: cropped cameras, crop masks and
    their image pixels (``crossview.train.data.load_rig_data``, crop_mode clipped).

    Returns (cameras, masks by name, in_image by name, a phrase saying where the check runs).
    """
    from crossview.train.data import load_rig_data

    data, _ = load_rig_data(rigdir, list(names), size=size, frames=[frame])
    cameras, masks, in_image = [], {}, {}
    for c, name in enumerate(data.camera_names):
        if data.labeled[0, c]:
            cameras.append(data.cameras[c])
            masks[name] = data.label_masks[0, c].numpy()
            in_image[name] = data.in_image[c].numpy()
    return cameras, masks, in_image, f"in {size} px training crops"


def _report(args, rig, frame, size, cameras, masks, in_image, where: str) -> int:
    """Run the check on the prepared views, print its table, write --json; the exit status."""
    from crossview.check import check_rig, format_table

    robust = args.robust
    print(f"checking {len(cameras)} views of {rig.name!r}, frame {frame}, {where}, "
          f"method {args.method}, tolerance {args.tolerance:g} px, robust {robust}", file=sys.stderr)
    results = check_rig(cameras, masks, rig.roi, method=args.method, tolerance_px=args.tolerance,
                        threshold=args.threshold, robust=robust, in_image=in_image or None, budget=args.budget,
                        progress=lambda msg: print(msg, file=sys.stderr, flush=True))
    to_stdout = args.json is not None and str(args.json) == "-"
    # Under --json alone stdout holds the JSON document only; the table goes to stderr.
    print(format_table(results, args.threshold, robust), file=sys.stderr if to_stdout else sys.stdout)
    passed = all(r.passed for r in results)
    if args.json is not None:
        document = json.dumps({
            "rig": rig.name, "frame": frame, "size": list(size), "method": args.method,
            "tolerance_px": args.tolerance, "robust": robust, "threshold": args.threshold, "passed": passed,
            "left_out": [r.camera for r in results if r.left_out],
            "views": [dict(asdict(r), cover=None if math.isnan(r.cover) else r.cover, verdict=r.verdict)
                      for r in results]}, indent=1)
        if to_stdout:
            print(document)
        else:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(document)
    return 0 if passed else 1
