"""COCO instance annotations as :class:`~crossview.masks.types.LabeledImage` records.

The format is COCO's own (cocodataset.org "Data format", object detection): ``images`` (id,
file_name, width, height), ``annotations`` (image_id, category_id, segmentation: RLE, compressed
string or uncompressed counts, column-major as in pycocotools, or polygons) and ``categories``
(id, name). CVAT's "COCO 1.0" export and Label Studio's "COCO" export (polygons and rectangles
only; its brush masks are its own JSON) write it.

Reading checks every field where it is parsed, before any use (issue 20 point 7;
docs/security/bounds.md), and a refusal names it (``annotations[3].image_id: [1] is not an id
...``): ids are integers from 0 to 2**63 - 1 (never a list or an object, which made the id table
raise TypeError), RLE counts are lists of integers from 0 to the image's pixels (never
``Infinity``, which made ``int()`` raise) and no longer than the image can need, as is a
compressed RLE string, and polygon coordinates are finite numbers that fit an int32. Before the
JSON is parsed at all, what parsing it would cost is estimated from its count of objects,
arrays and values and bounded (docs/security/memory.md).

Nothing is decoded: the records hold the annotations as the file has them, so the caller maps
images to cameras and checks their sizes before it allocates a mask, then decodes one image at a
time (crossview.masks.render). Categories are kept by name on every shape, never merged; an
image without annotations is listed with ``annotated=False`` (CVAT lists every image of a task).
"""
from __future__ import annotations

import json
import math
import sys

from crossview.errors import MaskFormatError
from crossview.masks.rle import string_to_counts
from crossview.masks.types import LabeledImage, Shape
from crossview.names import shown

MAX_FILE_NAME = 65536  # characters; past it a file_name is refused unread
MAX_COCO_ID = 2**63 - 1  # ids are matched, never stored: int64, as pycocotools and the exporters have them
COCO_ID_RULE = f"an integer from 0 to {MAX_COCO_ID}"
MAX_CATEGORY_NAME = 256  # characters
MAX_COORDINATE = 2**31 - 1  # a polygon's points are C ints once scaled in pycocotools' fill
RLE_CHARS_PER_RUN = 7  # a run of at most 2**31 pixels, or its difference, in 5-bit groups with a sign
# The category of annotations that name none, in a file that declares none (older crossview
# uploads, hand-written files): one unnamed category, so the choice of "the only one" holds.
UNNAMED = ""

# At most what json.loads makes of one token (CPython, 64-bit): an object with its keys table, a
# list, any other value (a float, or a str's header) with its slot in its container; and the
# document decoded to str, with the strings' contents copied out of it.
OBJECT_BYTES, ARRAY_BYTES, VALUE_BYTES, TEXT_COPIES = 232, 64, 48, 2


def _shown(value: object) -> str:
    """A JSON value as the file has it (``[1]``, ``Infinity``, ``true``), at most 64 characters."""
    try:
        text = json.dumps(value)
    except (TypeError, ValueError):
        text = repr(value)
    return shown(text)


def _coco_id(value: object, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_COCO_ID:
        raise MaskFormatError(f"{where}: {_shown(value)} is not an id ({COCO_ID_RULE})")
    return value


def check_rle(rle: dict, height: int, width: int, where: str) -> None:
    """An RLE's size is the image's, its counts run lengths from 0 to the image's pixels that
    cover it exactly; a compressed string is decoded to check it (and dropped: the mask is
    decoded later, one image at a time)."""
    size, counts, pixels = rle.get("size"), rle.get("counts"), height * width
    if not (isinstance(size, list) and size == [height, width]):
        raise MaskFormatError(f"{where}.segmentation.size: {_shown(size)} is not the image's [height, width] = "
                              f"[{height}, {width}]")
    field = f"{where}.segmentation.counts"
    if isinstance(counts, str):
        limit = RLE_CHARS_PER_RUN * (pixels + 1)
        if len(counts) > limit:
            raise MaskFormatError(f"{field}: a compressed RLE string of {len(counts)} characters; the image's "
                                  f"{pixels} pixels need at most {limit}")
        try:
            runs = string_to_counts(counts)
        except ValueError as exc:
            raise MaskFormatError(f"{field}: not compressed RLE ({exc})") from None
        run_field = lambda i: f"{field} (run {i} of the compressed string)"  # noqa: E731
    elif isinstance(counts, list):
        if len(counts) > pixels + 1:
            raise MaskFormatError(f"{field}: {len(counts)} run lengths; the image's {pixels} pixels have at most "
                                  f"{pixels + 1}")
        runs = counts
        run_field = lambda i: f"{field}[{i}]"  # noqa: E731
    else:
        raise MaskFormatError(f"{field}: {_shown(counts)} is not RLE counts (a list of run lengths or a compressed "
                              f"RLE string)")
    for i, run in enumerate(runs):
        if isinstance(run, bool) or not isinstance(run, int) or not 0 <= run <= pixels:
            raise MaskFormatError(f"{run_field(i)}: {_shown(run)} is not a run length (an integer from 0 to "
                                  f"{pixels}, the image's pixels)")
    if sum(runs) != pixels:
        raise MaskFormatError(f"{where}: RLE counts cover {sum(runs)} pixels, the image has {pixels}")


def check_polygons(polygons: list, where: str) -> None:
    """Each polygon a flat list of at least 3 x, y pairs of finite numbers that fit an int32."""
    for k, polygon in enumerate(polygons):
        if not isinstance(polygon, list) or len(polygon) < 6 or len(polygon) % 2:
            raise MaskFormatError(f"{where}.segmentation[{k}]: {_shown(polygon)} is not a polygon (a flat list of "
                                  f"at least 3 x, y pairs)")
        for j, value in enumerate(polygon):
            # abs() first: math.isfinite of an int past a float's range raises OverflowError.
            if isinstance(value, bool) or not isinstance(value, (int, float)) or abs(value) > MAX_COORDINATE \
                    or not math.isfinite(value):
                raise MaskFormatError(f"{where}.segmentation[{k}][{j}]: {_shown(value)} is not a coordinate (a "
                                      f"finite number, at most {MAX_COORDINATE} in size)")


def check_parse_cost(data: bytes, what: str, limit: int) -> None:
    """Refuse JSON whose parsed form could take more than ``limit`` bytes, before parsing it:
    10 million ``{}`` (29 MiB) parse into 750 MiB of dicts."""
    objects, arrays = data.count(b"{"), data.count(b"[")
    values = data.count(b",") + data.count(b":")
    cost = objects * OBJECT_BYTES + arrays * ARRAY_BYTES + values * VALUE_BYTES + TEXT_COPIES * len(data)
    if cost > limit:
        raise MaskFormatError(f"{what}: parsing this JSON would take about {cost // 2**20} MiB ({objects} objects, "
                              f"{arrays} arrays, {values} values), over the limit of {limit} bytes "
                              f"(CROSSVIEW_MAX_COCO_PARSE_BYTES)")


def load_json(data: bytes, what: str, max_parse_bytes: int) -> object:
    """``json.loads`` of an export, bounded first (:func:`check_parse_cost`); every way it can
    fail answered as a MaskFormatError naming the file."""
    check_parse_cost(data, what, max_parse_bytes)
    try:
        return json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MaskFormatError(f"{what}: not valid JSON ({exc})") from None
    except ValueError:  # an integer of more digits than int() reads (no JSONDecodeError)
        raise MaskFormatError(f"{what}: not valid JSON (a number of more than {sys.get_int_max_str_digits()} "
                              f"digits)") from None
    except RecursionError:
        raise MaskFormatError(f"{what}: not valid JSON (nested too deeply)") from None


def _categories(doc: dict, what: str) -> dict[int, str] | None:
    """COCO's ``categories``: id -> name, each id and name once (two categories of one name
    would be merged by anyone who chooses by name); None when the file has no such list."""
    if "categories" not in doc:
        return None
    entries = doc["categories"]
    if not isinstance(entries, list):
        raise MaskFormatError(f"{what}: categories: {_shown(entries)} is not a list of {{id, name}} objects")
    names: dict[int, str] = {}
    index_of: dict[str, int] = {}
    for k, entry in enumerate(entries):
        where = f"{what}: categories[{k}]"
        if not isinstance(entry, dict) or not {"id", "name"} <= set(entry):
            raise MaskFormatError(f"{where}: needs id and name")
        category_id = _coco_id(entry["id"], f"{where}.id")
        name = entry["name"]
        if not isinstance(name, str) or not 0 < len(name) <= MAX_CATEGORY_NAME:
            raise MaskFormatError(f"{where}.name: {_shown(name)} is not a category name (1 to {MAX_CATEGORY_NAME} "
                                  f"characters)")
        if category_id in names:
            raise MaskFormatError(f"{where}.id: {category_id} is the id of categories[{list(names).index(category_id)}]"
                                  f" too")
        if name in index_of:
            raise MaskFormatError(f"{where}.name: {shown(name)!r} is the name of categories[{index_of[name]}] too")
        names[category_id], index_of[name] = name, k
    return names


def _category_of(ann: dict, categories: dict[int, str] | None, where: str) -> str:
    if "category_id" not in ann:
        if categories:
            raise MaskFormatError(f"{where}: no category_id (the file declares categories: "
                                  f"{', '.join(sorted(categories.values()))})")
        return UNNAMED
    category_id = _coco_id(ann["category_id"], f"{where}.category_id")
    if categories is None:
        return str(category_id)  # a file without a categories list: the id is all the name there is
    if category_id not in categories:
        raise MaskFormatError(f"{where}.category_id: {category_id} names no category of the file")
    return categories[category_id]


def read_coco(data: bytes, what: str, *, max_pixels: int, max_parse_bytes: int) -> list[LabeledImage]:
    """The file's images with their annotations, checked but not decoded (no mask is allocated).

    ``what`` names the file in errors (``files[0] (a.json)``). Raises MaskFormatError.
    """
    doc = load_json(data, what, max_parse_bytes)
    if not isinstance(doc, dict) or not isinstance(doc.get("images"), list) \
            or not isinstance(doc.get("annotations"), list):
        raise MaskFormatError(f"{what}: not COCO JSON (needs 'images' and 'annotations' lists)")
    categories = _categories(doc, what)
    images: dict[int, tuple] = {}
    index_of: dict[int, int] = {}
    for k, image in enumerate(doc["images"]):
        where = f"{what}: images[{k}]"
        if not isinstance(image, dict) or not {"id", "file_name", "width", "height"} <= set(image):
            raise MaskFormatError(f"{where}: needs id, file_name, width and height")
        image_id = _coco_id(image["id"], f"{where}.id")
        if image_id in images:
            raise MaskFormatError(f"{where}.id: {image_id} is the id of images[{index_of[image_id]}] too")
        name = image["file_name"]
        if not isinstance(name, str) or len(name) > MAX_FILE_NAME:
            raise MaskFormatError(f"{where}: file_name {shown(str(name))!r} is not <camera>/<frame>.<ext>")
        width, height = image["width"], image["height"]
        if not all(isinstance(n, int) and not isinstance(n, bool) and n > 0 for n in (width, height)):
            raise MaskFormatError(f"{where}: width and height must be positive integers")
        if width * height > max_pixels:
            raise MaskFormatError(f"{where}: {width}x{height} is over the limit of {max_pixels} pixels "
                                  f"(CROSSVIEW_MAX_IMAGE_PIXELS)")
        images[image_id], index_of[image_id] = (name, height, width, [], f"images[{k}]", [False]), k
    for k, ann in enumerate(doc["annotations"]):
        where = f"{what}: annotations[{k}]"
        if not isinstance(ann, dict):
            raise MaskFormatError(f"{where}: {_shown(ann)} is not an annotation (an object with image_id and "
                                  f"segmentation)")
        if "id" in ann:
            _coco_id(ann["id"], f"{where}.id")
        image_id = _coco_id(ann.get("image_id"), f"{where}.image_id")
        if image_id not in images:
            raise MaskFormatError(f"{where}.image_id: {image_id} names no image of the file")
        category = _category_of(ann, categories, where)
        seg = ann.get("segmentation")
        _, height, width, shapes, _, annotated = images[image_id]
        annotated[0] = True  # an annotation, even one of no pixels, says someone labeled the image
        if isinstance(seg, dict):
            check_rle(seg, height, width, where)
            shapes.append(Shape(category, "rle", seg["counts"]))
        elif isinstance(seg, list):
            check_polygons(seg, where)
            shapes.extend(Shape(category, "polygon", polygon) for polygon in seg)
        else:
            raise MaskFormatError(f"{where}: segmentation must be RLE (an object) or polygons (a list)")
    declared = tuple(categories.values()) if categories is not None else ()
    return [LabeledImage(name, height, width, tuple(shapes), annotated=annotated[0], where=where,
                         categories=declared)
            for name, height, width, shapes, where, annotated in images.values()]
