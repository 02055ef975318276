"""A run's predictions in a labeling tool's format: ``GET /api/runs/{id}/predictions?format=``
beyond today's zip and COCO (issue 22; docs/labeling.md).

The stored predictions zip (``masks/<camera>/<frame>.png``, 0/255) is read one mask at a time,
each member's size and each PNG's pixel count bounded before it is decoded
(``CROSSVIEW_MAX_IMAGE_PIXELS``), and written by the library's exporters
(crossview/masks/export.py), the same bytes ``crossview export`` writes from a folder. Refusals
are :class:`Invalid` naming the query field (``name_pattern: ...``) or the zip member.
"""
from __future__ import annotations

import zipfile
from pathlib import Path

from crossview.masks.export import FORMATS, check_pattern, export_bytes, zip_views
from crossview.server.core.domain import Invalid

EXPORTS = tuple(f for f in FORMATS if f != "png")  # png is the stored zip itself


def checked_options(category: str, name_pattern: str, image_root: str) -> None:
    """Refuse (Invalid, naming the query field) options the exporters would not take."""
    from crossview.masks import bounds

    try:
        check_pattern(name_pattern, "name_pattern")
        bounds.category(category, "category", "name")
    except ValueError as exc:
        raise Invalid(str(exc)) from None
    if not image_root.isprintable():
        raise Invalid("image_root: expected printable characters")


def export_predictions(archive_path: Path, fmt: str, *, max_pixels: int, category: str, name_pattern: str,
                       image_root: str, run: int, classes: tuple[str, ...] = ()) -> bytes:
    """The file of ``fmt`` holding the zip's masks; ``classes``: the run's rig's (its manifest's,
    never the zip's word), the masks then class maps with a category per class."""
    if fmt not in EXPORTS:
        raise Invalid(f"format: {fmt!r} is not one of {', '.join(EXPORTS)}")
    checked_options(category, name_pattern, image_root)
    try:
        with zipfile.ZipFile(archive_path) as archive:
            return export_bytes(zip_views(archive, max_pixels, what=f"run {run}'s predictions.zip",
                                          classes=classes), fmt,
                                category=category, pattern=name_pattern, image_root=image_root,
                                model_version=f"crossview run {run}", classes=classes)
    except zipfile.BadZipFile:
        raise Invalid(f"run {run}'s predictions are not a zip") from None
    except ValueError as exc:
        raise Invalid(str(exc)) from None
