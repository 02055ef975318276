"""COCO instance annotations (what CVAT and Label Studio export) as per-view masks.

Each COCO image is mapped to a camera and frame by its ``file_name``: its last two parts,
``<camera>/<frame>.<ext>`` (the rig folder's layout). Every annotation of an image is added to
its mask: RLE (compressed string or uncompressed counts, column-major as in pycocotools) or
polygons (filled).

Parsing matches every image to a camera and frame and checks its annotations' shapes, but
allocates no mask: the caller matches the images to the rig first, then decodes them one at a
time with :func:`coco_mask` (docs/security/memory.md). Before the JSON is parsed at all, what
parsing it would cost is estimated from its count of objects, arrays and values and bounded.

Every field is checked where it is parsed, before any use (issue 20 point 7;
docs/security/bounds.md), and a refusal names it (``annotations[3].image_id: [1] is not an id
...``): ids are integers from 0 to 2**63 - 1 (never a list or an object, which made the id table
raise TypeError), RLE counts are lists of integers from 0 to the image's pixels (never
``Infinity``, which made ``int()`` raise) and no longer than the image can need, as is a
compressed RLE string, and polygon coordinates are finite numbers that fit an int32.
"""
from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass

import numpy as np

from crossview.formats.coco_rle import counts_to_mask, string_to_counts
from crossview.names import FRAME_NAME_RULE, name_error, parse_frame_name, shown

from crossview.server.core.domain import Invalid

MAX_FILE_NAME = 65536  # characters; past it a file_name is refused unread
MAX_COCO_ID = 2**63 - 1  # ids are matched, never stored: int64, as pycocotools and the exporters have them
COCO_ID_RULE = f"an integer from 0 to {MAX_COCO_ID}"
MAX_COORDINATE = 2**31 - 1  # a polygon's points are rounded to int32 to be filled
RLE_CHARS_PER_RUN = 7  # a run of at most 2**31 pixels, or its difference, in 5-bit groups with a sign


# At most what json.loads makes of one token (CPython, 64-bit): an object with its keys table, a
# list, any other value (a float, or a str's header) with its slot in its container; and the
# document decoded to str, with the strings' contents copied out of it.
OBJECT_BYTES, ARRAY_BYTES, VALUE_BYTES, TEXT_COPIES = 232, 64, 48, 2


@dataclass(frozen=True)
class CocoImage:
    """A COCO image mapped to its camera and frame, with its annotations, not decoded yet."""

    file_name: str
    camera: str
    frame: int
    height: int
    width: int
    annotations: tuple  # (where, segmentation) per annotation, in file order


def rle_to_mask(rle: dict, height: int, width: int, what: str) -> np.ndarray:
    size = rle.get("size")
    if not (isinstance(size, list) and len(size) == 2 and size == [height, width]):
        raise Invalid(f"{what}: RLE size {size!r} is not the image's [height, width] = [{height}, {width}]")
    counts = rle.get("counts")
    try:
        runs = string_to_counts(counts) if isinstance(counts, str) else [int(c) for c in counts]
    except (TypeError, ValueError) as exc:
        raise Invalid(f"{what}: bad RLE counts ({exc})") from None
    if any(r < 0 for r in runs) or sum(runs) != height * width:
        raise Invalid(f"{what}: RLE counts cover {sum(runs)} pixels, the image has {height * width}")
    return counts_to_mask(runs, height, width)


def polygons_to_mask(polygons: list, height: int, width: int, what: str) -> np.ndarray:
    import cv2

    canvas = np.zeros((height, width), np.uint8)
    for k, poly in enumerate(polygons):
        try:
            points = np.asarray(poly, dtype=np.float64).reshape(-1, 2)
        except (TypeError, ValueError):
            raise Invalid(f"{what}: polygon {k} is not a flat list of x, y numbers") from None
        if len(points) < 3 or not np.all(np.isfinite(points)):
            raise Invalid(f"{what}: polygon {k} needs at least 3 finite points")
        cv2.fillPoly(canvas, [np.round(points).astype(np.int32)], 1)
    return canvas > 0


def _shown(value: object) -> str:
    """A JSON value as the file has it (``[1]``, ``Infinity``, ``true``), at most 64 characters."""
    try:
        text = json.dumps(value)
    except (TypeError, ValueError):
        text = repr(value)
    return shown(text)


def _coco_id(value: object, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_COCO_ID:
        raise Invalid(f"{where}: {_shown(value)} is not an id ({COCO_ID_RULE})")
    return value


def check_rle(rle: dict, height: int, width: int, where: str) -> None:
    """An RLE's size is the image's, its counts run lengths from 0 to the image's pixels that
    cover it exactly; a compressed string is decoded to check it (and dropped: the mask is
    decoded later, one image at a time)."""
    size, counts, pixels = rle.get("size"), rle.get("counts"), height * width
    if not (isinstance(size, list) and size == [height, width]):
        raise Invalid(f"{where}.segmentation.size: {_shown(size)} is not the image's [height, width] = "
                      f"[{height}, {width}]")
    field = f"{where}.segmentation.counts"
    if isinstance(counts, str):
        limit = RLE_CHARS_PER_RUN * (pixels + 1)
        if len(counts) > limit:
            raise Invalid(f"{field}: a compressed RLE string of {len(counts)} characters; the image's {pixels} "
                          f"pixels need at most {limit}")
        try:
            runs = string_to_counts(counts)
        except ValueError as exc:
            raise Invalid(f"{field}: not compressed RLE ({exc})") from None
        run_field = lambda i: f"{field} (run {i} of the compressed string)"  # noqa: E731
    elif isinstance(counts, list):
        if len(counts) > pixels + 1:
            raise Invalid(f"{field}: {len(counts)} run lengths; the image's {pixels} pixels have at most "
                          f"{pixels + 1}")
        runs = counts
        run_field = lambda i: f"{field}[{i}]"  # noqa: E731
    else:
        raise Invalid(f"{field}: {_shown(counts)} is not RLE counts (a list of run lengths or a compressed RLE "
                      f"string)")
    for i, run in enumerate(runs):
        if isinstance(run, bool) or not isinstance(run, int) or not 0 <= run <= pixels:
            raise Invalid(f"{run_field(i)}: {_shown(run)} is not a run length (an integer from 0 to {pixels}, the "
                          f"image's pixels)")
    if sum(runs) != pixels:
        raise Invalid(f"{where}: RLE counts cover {sum(runs)} pixels, the image has {pixels}")


def check_polygons(polygons: list, where: str) -> None:
    """Each polygon a flat list of at least 3 x, y pairs of finite numbers that fit an int32."""
    for k, polygon in enumerate(polygons):
        if not isinstance(polygon, list) or len(polygon) < 6 or len(polygon) % 2:
            raise Invalid(f"{where}.segmentation[{k}]: {_shown(polygon)} is not a polygon (a flat list of at "
                          f"least 3 x, y pairs)")
        for j, value in enumerate(polygon):
            # abs() first: math.isfinite of an int past a float's range raises OverflowError.
            if isinstance(value, bool) or not isinstance(value, (int, float)) or abs(value) > MAX_COORDINATE \
                    or not math.isfinite(value):
                raise Invalid(f"{where}.segmentation[{k}][{j}]: {_shown(value)} is not a coordinate (a finite "
                              f"number, at most {MAX_COORDINATE} in size)")


def check_parse_cost(data: bytes, what: str, limit: int) -> None:
    """Refuse JSON whose parsed form could take more than ``limit`` bytes, before parsing it:
    10 million ``{}`` (29 MiB) parse into 750 MiB of dicts."""
    objects, arrays = data.count(b"{"), data.count(b"[")
    values = data.count(b",") + data.count(b":")
    cost = objects * OBJECT_BYTES + arrays * ARRAY_BYTES + values * VALUE_BYTES + TEXT_COPIES * len(data)
    if cost > limit:
        raise Invalid(f"{what}: parsing this JSON would take about {cost // 2**20} MiB ({objects} objects, "
                      f"{arrays} arrays, {values} values), over the limit of {limit} bytes "
                      f"(CROSSVIEW_MAX_COCO_PARSE_BYTES)")


def camera_frame_of(file_name: object, where: str) -> tuple[str, int]:
    """The camera and frame a COCO image's ``file_name`` names: its last two parts,
    ``<camera>/<frame>.<ext>``, a camera name and a frame name by the library's rule
    (crossview.names); Invalid naming the file_name otherwise."""
    if not isinstance(file_name, str) or len(file_name) > MAX_FILE_NAME:
        raise Invalid(f"{where}: file_name {shown(str(file_name))!r} is not <camera>/<frame>.<ext>")
    layout = Invalid(f"{where}: file_name {shown(file_name)!r} is not <camera>/<frame>.<ext>")
    parts = file_name.replace("\\", "/").split("/")
    stem, dot, extension = parts[-1].rpartition(".")
    if len(parts) < 2 or ".." in parts or not dot or not (extension.isascii() and extension.isalnum()):
        raise layout
    camera_error = name_error(parts[-2])
    if camera_error is not None:
        raise Invalid(f"{where}: file_name {shown(file_name)!r}: camera {camera_error}")
    frame = parse_frame_name(stem)
    if frame is None:
        raise Invalid(f"{where}: file_name {shown(file_name)!r}: frame {shown(stem)!r} is not a frame name "
                      f"({FRAME_NAME_RULE})")
    return parts[-2], frame


def parse_coco(data: bytes, what: str, max_pixels: int, max_parse_bytes: int) -> list[CocoImage]:
    """The file's images with their annotations, checked but not decoded (no mask is allocated)."""
    check_parse_cost(data, what, max_parse_bytes)
    try:
        doc = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise Invalid(f"{what}: not valid JSON ({exc})") from None
    except ValueError:  # an integer of more digits than int() reads (no JSONDecodeError)
        raise Invalid(f"{what}: not valid JSON (a number of more than {sys.get_int_max_str_digits()} "
                      f"digits)") from None
    except RecursionError:
        raise Invalid(f"{what}: not valid JSON (nested too deeply)") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("images"), list) \
            or not isinstance(doc.get("annotations"), list):
        raise Invalid(f"{what}: not COCO JSON (needs 'images' and 'annotations' lists)")
    images, index_of = {}, {}
    for k, image in enumerate(doc["images"]):
        where = f"{what}: images[{k}]"
        if not isinstance(image, dict) or not {"id", "file_name", "width", "height"} <= set(image):
            raise Invalid(f"{where}: needs id, file_name, width and height")
        image_id = _coco_id(image["id"], f"{where}.id")
        if image_id in images:
            raise Invalid(f"{where}.id: {image_id} is the id of images[{index_of[image_id]}] too")
        name = image["file_name"]
        camera, frame = camera_frame_of(name, where)
        width, height = image["width"], image["height"]
        if not all(isinstance(n, int) and not isinstance(n, bool) and n > 0 for n in (width, height)):
            raise Invalid(f"{where}: width and height must be positive integers")
        if width * height > max_pixels:
            raise Invalid(f"{where}: {width}x{height} is over the limit of {max_pixels} pixels "
                          f"(CROSSVIEW_MAX_IMAGE_PIXELS)")
        images[image_id], index_of[image_id] = (name, camera, frame, height, width, []), k
    for k, ann in enumerate(doc["annotations"]):
        where = f"{what}: annotations[{k}]"
        if not isinstance(ann, dict):
            raise Invalid(f"{where}: {_shown(ann)} is not an annotation (an object with image_id and segmentation)")
        if "id" in ann:
            _coco_id(ann["id"], f"{where}.id")
        image_id = _coco_id(ann.get("image_id"), f"{where}.image_id")
        if image_id not in images:
            raise Invalid(f"{where}.image_id: {image_id} names no image of the file")
        seg = ann.get("segmentation")
        height, width = images[image_id][3], images[image_id][4]
        if isinstance(seg, dict):
            check_rle(seg, height, width, where)
        elif isinstance(seg, list):
            check_polygons(seg, where)
        else:
            raise Invalid(f"{where}: segmentation must be RLE (an object) or polygons (a list)")
        images[image_id][5].append((where, seg))
    return [CocoImage(name, camera, frame, height, width, tuple(annotations))
            for name, camera, frame, height, width, annotations in images.values()]


def coco_mask(image: CocoImage) -> np.ndarray:
    """bool (H, W): every annotation of the image added, decoded now (one image at a time)."""
    mask = np.zeros((image.height, image.width), dtype=bool)
    for where, seg in image.annotations:
        if isinstance(seg, dict):
            mask |= rle_to_mask(seg, image.height, image.width, where)
        else:
            mask |= polygons_to_mask(seg, image.height, image.width, where)
    return mask
