"""Make a rig folder from a calibration file and image folders: ``crossview import``.

    crossview import CALIBRATION --images DIR [--masks DIR] --out RIG [--format auto]
                     [--roi=x0,y0,z0,x1,y1,z1]

CALIBRATION is any format of docs/calibration-formats.md (detected from its name and content
unless --format says). Images (and masks) are read from ``DIR/<camera>/<frame>.png|jpg`` where
<camera> is a camera name of the calibration and <frame> an integer, or, for a photo collection
as COLMAP lays it out (one image per camera, the camera named by its image's name), from
``DIR/<camera>.png|jpg`` as frame 0, with masks ``MASKS/<camera>.png|jpg`` or, COLMAP's own
convention, ``MASKS/<image file name>.png``. JPEG masks are thresholded at mid-grey
(``crossview.formats.rig_folder.mask_from_gray``). Every image and mask is
undistorted once, here (docs/architecture.md), so the written rig.json is pinhole. The ROI is --roi when
given, else the bounding box of the visual hull of the masks of the first frame that has masks
in at least two cameras. Output is written to a temporary folder and renamed at the end, so a
failed import leaves nothing half-written.
"""
from __future__ import annotations

import argparse
import sys

from crossview.errors import UsageError
from crossview.formats import FORMATS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("calibration", help="calibration file or folder (docs/calibration-formats.md)")
    parser.add_argument("--images", required=True,
                        help="folder with <camera>/<frame>.png|jpg, or a photo collection: <camera>.png|jpg")
    parser.add_argument("--masks", help="folder with <camera>/<frame>.png|jpg masks, or <camera>.png|jpg / "
                        "<image file name>.png beside a photo collection (PNG: nonzero = subject; "
                        "JPEG: above 127 = subject)")
    parser.add_argument("--out", required=True, help="rig folder to write (must not exist or be empty)")
    parser.add_argument("--format", default="auto", choices=("auto",) + FORMATS, help="calibration format")
    parser.add_argument("--roi", help="world box x0,y0,z0,x1,y1,z1, written --roi=... when it starts with a minus "
                        "sign (default: estimated from the masks)")


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from crossview.importer import import_rig, parse_roi

    try:
        roi = parse_roi(args.roi) if args.roi else None
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    # disable=None: no bar when stderr is not a terminal (a log, a pipe).
    with tqdm(unit="camera", desc="import", file=sys.stderr, disable=None) as bar:
        def progress(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)

        out = import_rig(args.calibration, args.images, args.out, masks=args.masks, format=args.format, roi=roi,
                         progress=progress)
    print(f"wrote {out}")
    return 0
