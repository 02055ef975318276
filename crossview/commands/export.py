"""Export a run's predicted masks for a labeling tool: ``crossview export PREDICTIONS --format F --out FILE``.

PREDICTIONS is a predictions folder (``crossview predict --out``, or ``crossview pull``'s
``predictions/``: ``masks/<camera>/<frame>.png``) or a predictions zip; with ``--run N --server
URL`` the server makes the file instead (``GET /api/runs/N/predictions?format=F``: the same
bytes as from the run's zip, but Label Studio's ``model_version`` names the run). Formats (docs/labeling.md "Labeling with CVAT or Label Studio"):

    png             a zip of masks/<name>.png, 0/255
    coco-rle        COCO, compressed RLE (pycocotools' own)
    coco-polygons   COCO, polygons along the pixel edges, holes kept (0 pixels off through pycocotools)
    cvat            CVAT for images 1.1 XML, <mask> RLE: CVAT's "Upload annotations"
    labelstudio     Label Studio tasks with brush pre-annotations: its "Import" (predictions)

Each view is named as the tool knows its image by ``--name-pattern`` (default
``{camera}/{frame}.png``; ``{frame}`` the six-digit frame, ``{frame:d}`` or ``{frame:04d}`` the
number so formatted), its label ``--category`` (default ``subject``). A view predicted empty
gets no shape, so importing the file back reads it as unlabeled (``crossview import
--empty-means-no-subject`` makes it "labeled, no subject"). The file is written whole or not at
all. Prints the file, or with ``--json`` ``{format, out, bytes, views, annotated}``.

A rig of several classes: the predictions are class maps and their folder or zip names the
classes in ``classes.json`` (or ``--classes a,b`` says them); each class is then a category
(label) of its own name in every format, ``png`` a zip of palette PNGs with their labelmap.txt
(docs/labeling.md "Several classes").
"""
from __future__ import annotations

import argparse
from pathlib import Path

from crossview.commands.remote import add_json_flag, add_server_arguments, client, print_json
from crossview.errors import UsageError

FORMAT_NAMES = ("png", "coco-rle", "coco-polygons", "cvat", "labelstudio")  # crossview/masks/export.py FORMATS
MAX_PIXELS = 40_000_000  # one mask, as the server's CROSSVIEW_MAX_IMAGE_PIXELS default


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter  # the formats' table stays a table
    parser.add_argument("predictions", nargs="?", metavar="PREDICTIONS",
                        help="predictions folder (masks/<camera>/<frame>.png) or zip; leave out with --run")
    parser.add_argument("--format", required=True, choices=FORMAT_NAMES, help="the file to write (above)")
    parser.add_argument("--out", required=True, help="the file to write (replaced when it exists)")
    parser.add_argument("--category", default="subject", help="the label's name in the tool (default: subject)")
    parser.add_argument("--name-pattern", default="{camera}/{frame}.png",
                        help="each view's image name in the tool (default: {camera}/{frame}.png)")
    parser.add_argument("--image-root", default="",
                        help="labelstudio: put before each name in data.image, e.g. '/data/local-files/?d=rig/'")
    parser.add_argument("--classes", help="the predictions are class maps of these classes, comma-separated "
                        "(default: the predictions' classes.json, else one class)")
    parser.add_argument("--run", type=int, help="export run N's predictions from --server instead of a folder")
    add_server_arguments(parser, required=False)
    add_json_flag(parser, "{format, out, bytes, views, annotated}")


def _checked(args: argparse.Namespace) -> None:
    from crossview.masks import bounds
    from crossview.masks.export import check_pattern

    try:
        check_pattern(args.name_pattern, "--name-pattern")
        bounds.category(args.category, "--category", "name")
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if len(args.image_root) > 1000 or not args.image_root.isprintable():
        raise UsageError("--image-root: expected at most 1000 printable characters")
    if (args.run is None) == (args.predictions is None):
        raise UsageError("--run: give either a predictions folder or zip, or --run N with --server, not both")
    if args.run is not None and (args.server is None or args.run < 1):
        raise UsageError("--run: needs --server URL and a run id >= 1")


def _classes(source: str, given: str | None) -> tuple[str, ...]:
    """The classes of the predictions: ``--classes``, else their classes.json, else () (one class)."""
    import zipfile

    from crossview.classes import check_classes
    from crossview.masks.export import read_classes

    if given is not None:
        return check_classes([c.strip() for c in given.split(",")], "--classes")
    path = Path(source)
    if path.is_file() and zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as archive:
            return read_classes(archive)
    return read_classes(path) if path.is_dir() else ()


def _views(source: str, classes: tuple[str, ...] = ()):
    """(camera, frame, mask) of a predictions folder or zip, one at a time (class maps with ``classes``)."""
    import zipfile

    from crossview.masks.export import folder_views, zip_views

    path = Path(source)
    if path.is_dir():
        yield from folder_views(path, MAX_PIXELS, classes)
        return
    if not path.is_file():
        raise FileNotFoundError(f"{source}: no such folder or zip")
    try:
        archive = zipfile.ZipFile(path)
    except zipfile.BadZipFile:
        raise ValueError(f"{source}: neither a folder nor a zip") from None
    with archive:
        yield from zip_views(archive, MAX_PIXELS, what=str(source), classes=classes)


def run(args: argparse.Namespace) -> int:
    from crossview.client.files import write_atomic

    _checked(args)
    out = Path(args.out)
    if not out.parent.is_dir():
        raise FileNotFoundError(f"--out: {out.parent} is not a folder")
    if args.run is not None:
        params = {"format": args.format, "category": args.category, "name_pattern": args.name_pattern,
                  "image_root": args.image_root}
        with client(args, timeout=600) as cv:
            data = cv.request("GET", f"/api/runs/{args.run}/predictions", f"export run {args.run}'s predictions",
                              params=params).content
        views = annotated = None
    else:
        from crossview.masks.export import export_bytes

        counted = {"views": 0, "annotated": 0}
        classes = _classes(args.predictions, args.classes)

        def counting():
            for camera, frame, mask in _views(args.predictions, classes):
                counted["views"] += 1
                counted["annotated"] += bool(mask.any())
                yield camera, frame, mask

        data = export_bytes(counting(), args.format, category=args.category, pattern=args.name_pattern,
                            image_root=args.image_root, classes=classes)
        views, annotated = counted["views"], counted["annotated"]
    size = write_atomic(out, [data])
    if args.json:
        print_json({"format": args.format, "out": str(out), "bytes": size, "views": views, "annotated": annotated})
    else:
        print(out)
    return 0
