"""Make a rig folder from a calibration file and image folders: ``crossview import``.

    crossview import CALIBRATION --images DIR [--masks DIR] --out RIG [--format auto]
                     [--roi=x0,y0,z0,x1,y1,z1] [--category NAME] [--empty-means-no-subject]
                     [--name-pattern PATTERN] [--classes A,B] [--class-map CAT=CLASS] [--dry-run]

CALIBRATION is any format of docs/calibration-formats.md (detected from its name and content
unless --format says). Images are read from ``DIR/<camera>/<frame>.png|jpg`` where <camera> is a
camera name of the calibration and <frame> an integer, or, for a photo collection as COLMAP lays
it out (one image per camera, the camera named by its image's name), from ``DIR/<camera>.png|jpg``
as frame 0.

The masks folder (crossview/masks: the one reader the server uses too) may hold, at any depth,
mask images ``<camera>/<frame>.png|jpg`` or ``<camera>/frame_<frame>.png`` (CVAT's video frame
names, any case) under any folders (a task folder: ``task_1/cam00/frame_000012.png``), or named
by ``--name-pattern '{camera}/frame_{frame}.png'`` ({camera} a camera name, {frame} digits,
everything else literal); beside a photo collection ``<camera>.png|jpg`` or, COLMAP's own
convention, ``<image file name>.png``. PNG: nonzero is subject; JPEG: above mid-grey
(``crossview.formats.rig_folder.mask_from_gray``); palette PNGs (VOC): 0 background, 255 void
(never subject), the subject the class --category names (an index, or a name of the
``labelmap.txt`` beside them; default the only class). It may hold COCO JSON exports
(cocodataset.org's format: RLE or polygons, filled as pycocotools fills them; CVAT's and Label
Studio's "COCO" exports), their images named as the mask images are (an export inside a camera
folder may name them ``frame_000012.PNG``). The subject is the category --category names
(default the only one; with several, an error lists them); a category named void or ignore is
never subject. An image the export lists without annotations is unlabeled (no mask) unless
--empty-means-no-subject says such frames are truly empty. A mask file or labeled image that
maps to no camera of the calibration is refused, naming it; --dry-run lists what each file maps
to, or why it is skipped, and writes nothing.

A rig of several subject classes (``--classes monkey-a,monkey-b``, or a rig.json calibration
that names its ``classes``; docs/labeling.md "Several classes") gets a class map per view (0
background, k the k-th class): each export category and label map name is the class of its
name, or of ``--class-map cat=monkey-a`` (repeatable; ``=void`` ignores its pixels); a category
that is neither is refused, naming it. Where shapes of different classes overlap, the later
shape in the file wins (as the tools draw them); --dry-run lists each view's pixels per class
and the pixels so overlapped. A palette or gray PNG holds class ids (0, 1..K; a palette's 255
void) or values its labelmap.txt names; a 0/255 mask or a JPEG does not say which class and is
refused.

Every image and mask is undistorted once, here (docs/architecture.md), so the written rig.json is
pinhole. The ROI is --roi when given, else the bounding box of the visual hull of the masks of the first frame that has masks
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
    parser.add_argument("--masks", help="folder with <camera>/<frame>.png|jpg (or frame_<frame>.png) masks under "
                        "any folders, palette PNGs, COCO JSON exports, or <camera>.png|jpg / <image file name>.png "
                        "beside a photo collection (PNG: nonzero = subject; JPEG: above 127 = subject)")
    parser.add_argument("--out", required=True, help="rig folder to write (must not exist or be empty)")
    parser.add_argument("--format", default="auto", choices=("auto",) + FORMATS, help="calibration format")
    parser.add_argument("--category", help="the subject's category: a COCO category name, or a palette PNG's "
                        "index or labelmap.txt name (default: the only one)")
    parser.add_argument("--empty-means-no-subject", action="store_true",
                        help="an image an export lists without annotations is an empty mask (default: unlabeled, "
                        "no mask made)")
    parser.add_argument("--name-pattern", help="how mask file names map to views, e.g. '{camera}/frame_{frame}.png' "
                        "(default: <camera>/<frame>.<ext> or <camera>/frame_<frame>.<ext>)")
    parser.add_argument("--classes", help="the rig's subject classes, comma-separated (e.g. monkey-a,monkey-b): "
                        "each mask becomes a class map (default: the calibration's rig.json classes, else one class)")
    parser.add_argument("--class-map", action="append", default=[], metavar="CATEGORY=CLASS",
                        help="a rig of classes: read the export category (or label map name) CATEGORY as class CLASS, "
                        "or void to ignore its pixels; repeatable")
    parser.add_argument("--dry-run", action="store_true",
                        help="list what each mask file maps to (camera/frame) or why it is skipped; write nothing")
    parser.add_argument("--roi", help="world box x0,y0,z0,x1,y1,z1, written --roi=... when it starts with a minus "
                        "sign (default: estimated from the masks)")


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from crossview.importer import MaskOptions, dry_run, import_rig, parse_roi

    try:
        roi = parse_roi(args.roi) if args.roi else None
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    from crossview.masks.class_ids import parse_class_map

    try:
        class_map = parse_class_map(args.class_map, "--class-map")
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    classes = None if args.classes is None else tuple(c.strip() for c in args.classes.split(","))
    options = MaskOptions(args.category, args.empty_means_no_subject, args.name_pattern, class_map)
    if args.dry_run:
        if not args.masks:
            raise UsageError("--dry-run: lists what the --masks folder maps to; give --masks")
        for plan in dry_run(args.calibration, args.images, args.masks, format=args.format, options=options,
                            classes=classes):
            view = f"{plan.camera}/{plan.frame}" if plan.verdict == "mask" else plan.verdict
            if plan.class_pixels is not None:
                view += " [" + ", ".join(f"{name} {n} px" for name, n in plan.class_pixels.items()) + \
                    (f"; {plan.overlaps} px overlapped by a later shape" if plan.overlaps else "") + "]"
            print(f"{plan.file} -> {view}" + (f" ({plan.reason})" if plan.reason else ""))
        print("dry run: nothing written")
        return 0
    # disable=None: no bar when stderr is not a terminal (a log, a pipe).
    with tqdm(unit="camera", desc="import", file=sys.stderr, disable=None) as bar:
        def progress(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)

        out = import_rig(args.calibration, args.images, args.out, masks=args.masks, format=args.format, roi=roi,
                         progress=progress, options=options, classes=classes)
    print(f"wrote {out}")
    return 0
