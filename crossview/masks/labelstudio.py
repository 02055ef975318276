"""Label Studio JSON: read a project's export, write pre-annotations (issue 22; docs/labeling.md
"Labeling with CVAT or Label Studio").

The export ("JSON" in Label Studio's export dialog) is a list of tasks. Per task:

- the image is ``data.image`` (or the only text value of ``data``); the name reported
  (``LabeledImage.source``) is the file name as it was given to Label Studio: an upload's
  ``/data/upload/<project>/<8 hex>-<name>`` gives ``<name>``, a local-storage
  ``/data/local-files/?d=<path>`` gives ``<path>``, any other URL its path;
- the annotation read is the one not cancelled (``was_cancelled``), the one marked
  ``ground_truth`` when several are, else the last;
- its ``result[]`` items of type ``brushlabels`` (``value.rle``: Label Studio's brush RLE over
  the whole image, :mod:`crossview.masks.brush_rle`), ``bitmasklabels`` (``value.imageDataURL``:
  a ``data:image/png;base64,`` PNG of the whole image, painted pixels opaque on a transparent
  background: the mask is where alpha is not 0) and ``polygonlabels`` (``value.points``, in
  percent of ``original_width`` / ``original_height``) are shapes, one per label they name;
  other types (rectangles, keypoints, choices) carry no mask and are skipped;
- a task without such a shape (none annotated, all cancelled, an empty result) is *not*
  annotated. Label Studio gives an image's size only in results, so such a task reads with
  height and width 0: its size is unknown, and it never becomes a labeled mask.

A task without an ``annotations`` field is a pre-annotation file's (:func:`write_predictions`,
``crossview export --format labelstudio``): its ``predictions`` are read in the same way, so an
export reads back; Label Studio's own exports always carry ``annotations``, and their
predictions (a model's, not a person's) are never read as labels.

Hostile files are normal: the file is at most ``max_parse_bytes``, a document nested past json's recursion
limit is refused,
every number is bounded where it is read, a brush RLE's pixel count and a bitmask PNG's IHDR size
are checked against the image before either is decoded, and decoded bitmaps are budgeted (:mod:`crossview.masks.bounds`). Errors
name the task and the item: ``export.json: tasks[2] (id 17) result[1] (brushlabels): rle: ...``.
"""
from __future__ import annotations

import base64
import binascii
import json
import re
from typing import Iterable
from urllib.parse import parse_qs, unquote, urlsplit

import numpy as np

from crossview.masks import bounds, brush_rle
from crossview.masks.types import LabeledImage, Shape


_UPLOAD = re.compile(r"^/data/upload/\d+/[0-9a-f]{8}-(?P<name>.+)$")


def image_name(url: str) -> str:
    """The file name a Label Studio image URL stands for (module docstring)."""
    parts = urlsplit(url)
    path = unquote(parts.path)
    if path.startswith("/data/local-files") and parts.query:
        local = parse_qs(parts.query).get("d")
        if local:
            return local[0]
    upload = _UPLOAD.match(path)
    if upload:
        return upload.group("name")
    return path.lstrip("/") if parts.scheme or parts.netloc else path


def _image(task: dict, where: str) -> str:
    data = task.get("data")
    if not isinstance(data, dict):
        raise ValueError(f"{where}: data: expected an object holding the image's URL (Label Studio's 'JSON' "
                         "export; 'JSON-MIN' and 'CSV' drop it)")
    url = data.get("image")
    if url is None:
        texts = [v for v in data.values() if isinstance(v, str)]
        if len(texts) != 1:
            raise ValueError(f"{where}: data: no 'image' key, and not one text value to take for it "
                             f"(keys: {', '.join(sorted(map(str, data))[:10])})")
        url = texts[0]
    if not isinstance(url, str) or not url or len(url) > 2000 or not url.isprintable():
        raise ValueError(f"{where}: data.image: expected a URL of 1 to 2000 printable characters")
    name = image_name(url)
    if not name:
        raise ValueError(f"{where}: data.image: {url[:80]!r} names no file")
    return name


def _chosen(task: dict, where: str) -> tuple[dict | None, str]:
    """The annotation (or, in a pre-annotation file, prediction) to read, and where it is."""
    key = "annotations" if "annotations" in task else "predictions"
    entries = task.get(key, [])
    if not isinstance(entries, list):
        raise ValueError(f"{where}: {key}: expected a list")
    kept = []
    for index, entry in enumerate(entries):
        if not isinstance(entry, dict):
            raise ValueError(f"{where}: {key}[{index}]: expected an object")
        if entry.get("was_cancelled") is True:
            continue
        kept.append((index, entry))
    if not kept:
        return None, where
    marked = [(i, e) for i, e in kept if e.get("ground_truth") is True]
    index, entry = marked[-1] if len(marked) == 1 else kept[-1]
    return entry, f"{where} {key}[{index}]"


def _size(item: dict, at: str, max_pixels: int) -> tuple[int, int]:
    width = bounds.image_side(item.get("original_width"), at, "original_width")
    height = bounds.image_side(item.get("original_height"), at, "original_height")
    bounds.image_pixels(height, width, max_pixels, at)
    return height, width


def _labels(value: dict, key: str, at: str) -> list[str]:
    labels = value.get(key)
    if not isinstance(labels, list) or not labels or len(labels) > 100:
        raise ValueError(f"{at}: value.{key}: expected a list of 1 to 100 label names")
    return [bounds.category(label, at, f"value.{key}") for label in labels]


def _brush(value: dict, at: str, height: int, width: int, budget: bounds.Budget, max_bytes: int):
    if value.get("format", "rle") != "rle":
        raise ValueError(f"{at}: value.format: {str(value.get('format'))[:20]!r}, only 'rle' is read")
    data = brush_rle.rle_bytes(value.get("rle"), at, max_bytes=max_bytes)
    mask = brush_rle.decode_alpha(data, height, width, at)  # one image's RGBA at a time, then its box
    return _boxed(mask, at, budget)


DATA_URL_PNG = "data:image/png;base64,"


def _bitmask_alpha(value: dict, at: str, height: int, width: int) -> np.ndarray:
    """bool (height, width): where a BitmaskLabels region's PNG is not transparent."""
    from crossview.masks.png import image_type, png_size

    field = f"{at}: value.imageDataURL"
    url = value.get("imageDataURL")
    if not isinstance(url, str) or not url.startswith(DATA_URL_PNG):
        raise ValueError(f"{field}: expected a {DATA_URL_PNG!r} URL (Label Studio's bitmask export)")
    try:  # the URL is part of the file, so it is already within max_parse_bytes
        data = base64.b64decode(url[len(DATA_URL_PNG):], validate=True)
    except (binascii.Error, ValueError):
        raise ValueError(f"{field}: not base64") from None
    if image_type(data) != "png":
        raise ValueError(f"{field}: not a PNG (checked by its signature)")
    size = png_size(data)
    if size is None:
        raise ValueError(f"{field}: unreadable PNG (no IHDR)")
    if size != (height, width):  # before decoding: the header bounds what decoding allocates
        raise ValueError(f"{field}: a {size[1]}x{size[0]} PNG, the result's original size is {width}x{height}")
    import cv2

    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None or image.shape[:2] != (height, width):
        raise ValueError(f"{field}: unreadable PNG")
    if image.ndim != 3 or image.shape[2] != 4:
        # Painted pixels are black on transparent: without alpha there is no telling them apart.
        raise ValueError(f"{field}: a PNG without alpha; a bitmask is opaque where painted, transparent elsewhere")
    return image[..., 3] > 0


def _bitmask(value: dict, at: str, height: int, width: int, budget: bounds.Budget):
    return _boxed(_bitmask_alpha(value, at, height, width), at, budget)


def _boxed(mask: np.ndarray, at: str, budget: bounds.Budget):
    """(the mask cut to its box, left, top), its box taken from the budget; (None, 0, 0) when empty."""
    ys, xs = np.nonzero(mask)
    if not len(xs):
        return None, 0, 0  # painted and erased: no shape
    top, left, bottom, right = int(ys.min()), int(xs.min()), int(ys.max()) + 1, int(xs.max()) + 1
    budget.take((bottom - top) * (right - left), at)
    return mask[top:bottom, left:right].copy(), left, top


def _polygon(value: dict, at: str, height: int, width: int) -> tuple[float, ...]:
    points = value.get("points")
    if not isinstance(points, list) or not 3 <= len(points) <= bounds.MAX_POINTS:
        raise ValueError(f"{at}: value.points: expected a list of 3 to {bounds.MAX_POINTS} [x, y] points")
    flat = []
    for k, point in enumerate(points):
        if not isinstance(point, list) or len(point) != 2:
            raise ValueError(f"{at}: value.points[{k}]: expected [x, y] in percent of the image")
        x = bounds.number(point[0], at, f"value.points[{k}][0]", -1.0, 101.0)
        y = bounds.number(point[1], at, f"value.points[{k}][1]", -1.0, 101.0)
        flat += [x * width / 100.0, y * height / 100.0]
    return tuple(flat)


def read_labelstudio(data: bytes, what: str, *, max_pixels: int, max_parse_bytes: int,
                     max_decoded_pixels: int | None = None) -> list[LabeledImage]:
    """Every task of a Label Studio JSON export, in file order; ValueError naming the file
    (``what``), the task and the item on anything malformed or out of bounds."""
    bounds.check_size(data, what, max_parse_bytes)
    try:
        tasks = json.loads(data)
    except RecursionError:
        raise ValueError(f"{what}: nests deeper than json reads (its recursion limit)") from None
    except ValueError as exc:
        raise ValueError(f"{what}: not JSON: {exc}") from None
    if isinstance(tasks, dict) and "data" in tasks:
        tasks = [tasks]  # one task exported alone
    if not isinstance(tasks, list):
        raise ValueError(f"{what}: expected a list of tasks (Label Studio's JSON export)")
    budget = bounds.Budget(what, max_pixels, max_parse_bytes, max_decoded_pixels)
    images: list[LabeledImage] = []
    seen: dict[str, str] = {}
    for t, task in enumerate(tasks):
        if not isinstance(task, dict):
            raise ValueError(f"{what}: tasks[{t}]: expected an object")
        ident = task.get("id")
        where = f"tasks[{t}]" + (f" (id {ident})" if type(ident) is int else "")
        name = _image(task, f"{what}: {where}")
        if name in seen:
            raise ValueError(f"{what}: {where}: image {name!r} is also {seen[name]}")
        seen[name] = where
        entry, at_entry = _chosen(task, f"{what}: {where}")
        results = [] if entry is None else entry.get("result", [])
        if not isinstance(results, list):
            raise ValueError(f"{at_entry}: result: expected a list")
        size = None
        shapes = []
        for r, item in enumerate(results):
            at = f"{at_entry} result[{r}]"
            if not isinstance(item, dict):
                raise ValueError(f"{at}: expected an object")
            kind = item.get("type")
            if kind not in ("brushlabels", "bitmasklabels", "polygonlabels"):
                continue
            at = f"{at} ({kind})"
            value = item.get("value")
            if not isinstance(value, dict):
                raise ValueError(f"{at}: value: expected an object")
            if item.get("image_rotation", 0) not in (0, 0.0):
                raise ValueError(f"{at}: image_rotation: {str(item.get('image_rotation'))[:20]}, only unrotated "
                                 "images are read")
            here = _size(item, at, max_pixels)
            if size is not None and here != size:
                raise ValueError(f"{at}: original size {here[1]}x{here[0]}, an earlier result says "
                                 f"{size[1]}x{size[0]}")
            size = here
            labels = _labels(value, kind, at)
            if kind in ("brushlabels", "bitmasklabels"):
                bitmap, left, top = (_brush(value, at, *size, budget, max_parse_bytes) if kind == "brushlabels"
                                     else _bitmask(value, at, *size, budget))
                if bitmap is not None:
                    shapes += [Shape(label, "bitmap", bitmap, left=left, top=top) for label in labels]
            else:
                polygon = _polygon(value, at, *size)
                shapes += [Shape(label, "polygon", polygon) for label in labels]
        height, width = size or (0, 0)
        images.append(LabeledImage(source=name, height=height, width=width, shapes=tuple(shapes),
                                   annotated=bool(shapes), where=where))
    return images


def write_predictions(views: Iterable[tuple[str, np.ndarray]], category: str, *, model_version: str = "crossview",
                      image_root: str = "", from_name: str = "tag", to_name: str = "image",
                      data_key: str = "image", classes: tuple[str, ...] = ()) -> bytes:
    """Label Studio tasks with pre-annotations: one task per view (``data.<data_key>`` =
    ``image_root`` + its name), one prediction holding the mask as a brush RLE labeled
    ``category``. ``from_name`` / ``to_name`` must be the project's ``<BrushLabels name>`` and
    ``<Image name>`` (Label Studio's semantic segmentation template: ``tag`` and ``image``). An
    empty prediction has an empty result, so it reads back as unlabeled. With ``classes`` (a rig
    of several), each view is a uint8 class map and each class a brush result of its label."""
    from crossview.masks.class_ids import class_parts

    for name in classes or (category,):
        bounds.category(name, "category")
    tasks = []  # each task as JSON text once made: all views' RLE lists are never held as objects
    for index, (name, mask) in enumerate(views):
        height, width = np.shape(mask)
        result = []
        parts = class_parts(mask, classes) if classes else [(category, np.asarray(mask, dtype=bool))]
        for k, (label, part) in enumerate(parts):
            if not part.any():
                continue
            # The id from the view's place, not random: the same masks make the same file.
            rid = f"cv{index:06d}" if not classes else f"cv{index:06d}-{label}"
            result.append({"id": rid, "type": "brushlabels", "from_name": from_name,
                           "to_name": to_name, "original_width": int(width), "original_height": int(height),
                           "image_rotation": 0,
                           "value": {"format": "rle", "rle": brush_rle.encode_mask(part), "brushlabels": [label]}})
        tasks.append(json.dumps({"data": {data_key: image_root + name},
                                 "predictions": [{"model_version": model_version, "result": result}]},
                                separators=(",", ":")))
    return ("[" + ",".join(tasks) + "]").encode("utf-8")
