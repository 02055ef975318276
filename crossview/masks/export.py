"""Predictions back out to the labeling tools (issue 22, item 4; docs/labeling.md): what
``crossview export`` and ``GET /api/runs/{id}/predictions?format=`` share.

A run's predictions are PNG masks, ``masks/<camera>/<frame>.png`` (0/255), in a folder
(``crossview predict --out``, ``crossview pull``'s ``predictions/``) or in the zip a worker
uploads. Each view is named as the labeling tool knows its image by a pattern
(``--name-pattern``, default ``{camera}/{frame}.png``: ``{camera}`` the camera's name,
``{frame}`` the six-digit frame, ``{frame:d}`` or ``{frame:04d}`` the number formatted so), then
written in one of :data:`FORMATS`:

- ``png``: a zip of ``masks/<name>`` PNGs, 0/255 (the name's suffix made ``.png``);
- ``coco-rle`` / ``coco-polygons``: COCO (crossview/masks/coco_write.py);
- ``cvat``: CVAT for images 1.1 XML with ``<mask>`` RLE (crossview/masks/cvat.py);
- ``labelstudio``: Label Studio tasks with brush-RLE pre-annotations
  (crossview/masks/labelstudio.py), each task's image ``image_root`` + the name.

**A rig of several classes** (issue 25): its predictions are class maps (``masks/<camera>/<frame>.png``
8-bit gray, 0 background, k the k-th class) and the folder or zip names its classes in
``classes.json`` (a JSON list, class id 1 first: :data:`CLASSES_FILE`, :func:`read_classes`);
the server takes them from the run's manifest. Each format then holds one category (label) per
class, named as the class: COCO categories with id k, CVAT labels, Label Studio brush labels, and
``png`` a zip of palette PNGs (the classes' colours, crossview/classes.py) with the
``labelmap.txt`` that names their indices, so ``crossview import`` reads each back by name. A rig
of one class writes the bytes it wrote before classes existed.

Each reads back through crossview/masks' readers to the same masks: bit for bit for RLE, CVAT
masks and brush RLE; within the polygon tolerance of crossview/masks/polygons.py for polygons
(tests/crossview/masks/test_export.py, tests/server/test_prediction_exports.py).
"""
from __future__ import annotations

import io
import string
import struct
import zipfile
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from crossview.masks import bounds
from crossview.masks.pixels import subject_pixels
from crossview.names import check_name, frame_name, parse_frame_name

FORMATS = {"png": ("application/zip", ".zip"), "coco-rle": ("application/json", ".json"),
           "coco-polygons": ("application/json", ".json"), "cvat": ("application/xml", ".xml"),
           "labelstudio": ("application/json", ".json")}
DEFAULT_PATTERN = "{camera}/{frame}.png"
DEFAULT_CATEGORY = "subject"
MAX_PATTERN = 200


def check_pattern(pattern: str, field: str = "name pattern") -> str:
    """A name pattern: 1..200 printable characters, fields only ``{camera}`` and ``{frame}`` (an
    integer format spec allowed on frame), ``{camera}`` and ``{frame}`` both present."""
    if not isinstance(pattern, str) or not 0 < len(pattern) <= MAX_PATTERN or not pattern.isprintable():
        raise ValueError(f"{field}: expected 1 to {MAX_PATTERN} printable characters")
    if ".." in pattern or pattern.startswith("/") or "\\" in pattern:
        raise ValueError(f"{field}: {pattern!r}: a name, not a path out of its folder (no '..', '/' first or '\\')")
    try:
        fields = [(name, spec, conv) for _, name, spec, conv in string.Formatter().parse(pattern) if name is not None]
    except ValueError as exc:
        raise ValueError(f"{field}: {pattern!r}: {exc}") from None
    names = [name for name, _, _ in fields]
    for name, spec, conv in fields:
        if name not in ("camera", "frame") or conv or (name == "camera" and spec):
            raise ValueError(f"{field}: {pattern!r}: only {{camera}} and {{frame}} (or {{frame:04d}}) are known, "
                             f"got {{{name}{'!' + conv if conv else ''}{':' + spec if spec else ''}}}")
        if name == "frame" and spec and (spec[-1] != "d" or len(spec) > 6 or not spec[:-1].isdigit() and spec[:-1]):
            raise ValueError(f"{field}: {pattern!r}: {{frame:{spec}}}: expected an integer spec such as 06d")
    if sorted(set(names)) != ["camera", "frame"] or len(names) != 2:
        raise ValueError(f"{field}: {pattern!r}: expected {{camera}} and {{frame}} once each")
    return pattern


def view_name(pattern: str, camera: str, frame: int) -> str:
    """The name ``pattern`` gives a view (the pattern checked by :func:`check_pattern`)."""
    parts = []
    for literal, name, spec, _ in string.Formatter().parse(pattern):
        parts.append(literal)
        if name == "camera":
            parts.append(camera)
        elif name == "frame":
            parts.append(format(int(frame), spec) if spec else frame_name(frame))
    return "".join(parts)


def png_size(data: bytes, where: str) -> tuple[int, int]:
    """(height, width) from a PNG's header, read before anything is decoded."""
    if len(data) < 24 or data[:8] != b"\x89PNG\r\n\x1a\n" or data[12:16] != b"IHDR":
        raise ValueError(f"{where}: not a PNG")
    width, height = struct.unpack(">II", data[16:24])
    return height, width


def decode_png(data: bytes, where: str, max_pixels: int, classes: tuple[str, ...] = ()) -> np.ndarray:
    """A PNG mask (nonzero = subject) as bool (H, W), its size bounded before it is decoded; with
    ``classes``, a class map: uint8 (H, W) class ids (ValueError naming a value that is none)."""
    import cv2

    height, width = png_size(data, where)
    if not (0 < height <= bounds.MAX_SIDE and 0 < width <= bounds.MAX_SIDE):
        raise ValueError(f"{where}: {width}x{height}: a side outside [1, {bounds.MAX_SIDE}]")
    bounds.image_pixels(height, width, max_pixels, where)
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None or image.shape[:2] != (height, width):
        raise ValueError(f"{where}: could not decode the PNG")
    if classes:
        if image.ndim != 2 or image.dtype != np.uint8:
            raise ValueError(f"{where}: a class map is an 8-bit gray PNG, got {image.dtype} {image.shape}")
        top = int(image.max(initial=0))
        if top > len(classes):
            raise ValueError(f"{where}: value {top} is not a class id (0 background, 1..{len(classes)}: "
                             f"{', '.join(classes)})")
        return image
    return subject_pixels(image)


CLASSES_FILE = "classes.json"
MAX_CLASSES_FILE = 4096


def parse_classes(data: bytes, where: str) -> tuple[str, ...]:
    """The class names of a predictions ``classes.json`` (bounded, checked by crossview/classes.py)."""
    import json

    from crossview.classes import check_classes

    if len(data) > MAX_CLASSES_FILE:
        raise ValueError(f"{where}: {len(data)} bytes, at most {MAX_CLASSES_FILE}")
    try:
        value = json.loads(data)
    except (ValueError, RecursionError):
        raise ValueError(f"{where}: not JSON") from None
    return check_classes(value, where)


def read_classes(source: str | Path | zipfile.ZipFile) -> tuple[str, ...]:
    """The classes a predictions folder or zip names (its ``classes.json``), () for one class."""
    if isinstance(source, zipfile.ZipFile):
        try:
            info = source.getinfo(CLASSES_FILE)
        except KeyError:
            return ()
        if info.file_size > MAX_CLASSES_FILE:
            raise ValueError(f"{CLASSES_FILE}: {info.file_size} bytes, at most {MAX_CLASSES_FILE}")
        return parse_classes(source.read(info), CLASSES_FILE)
    path = Path(source) / CLASSES_FILE
    return parse_classes(path.read_bytes(), str(path)) if path.is_file() else ()


def _view_key(member: str) -> tuple[str, int] | None:
    """(camera, frame) of ``masks/<camera>/<frame>.png``, else None."""
    parts = member.split("/")
    if len(parts) != 3 or parts[0] != "masks" or not parts[2].endswith(".png"):
        return None
    frame = parse_frame_name(parts[2][:-4])
    if frame is None:
        return None
    return check_name(parts[1], "camera"), frame


Views = Iterable[tuple[str, int, np.ndarray]]


def folder_views(folder: str | Path, max_pixels: int, classes: tuple[str, ...] = ()
                 ) -> Iterator[tuple[str, int, np.ndarray]]:
    """(camera, frame, mask) of a predictions folder's ``masks/<camera>/<frame>.png``, by camera
    then frame, one decoded at a time (with ``classes``: class maps)."""
    root = Path(folder)
    if not (root / "masks").is_dir():
        raise FileNotFoundError(f"{root} has no masks/ folder (crossview predict --out, or crossview pull's "
                                "predictions/)")
    keys = []
    for path in sorted((root / "masks").glob("*/*.png")):
        key = _view_key(f"masks/{path.parent.name}/{path.name}")
        if key is not None:
            keys.append((key, path))
    if not keys:
        raise FileNotFoundError(f"{root / 'masks'} holds no <camera>/<frame>.png")
    for (camera, frame), path in sorted(keys):
        yield camera, frame, decode_png(path.read_bytes(), str(path), max_pixels, classes)


def zip_views(archive: zipfile.ZipFile, max_pixels: int, what: str = "predictions.zip",
              classes: tuple[str, ...] = ()) -> Iterator[tuple[str, int, np.ndarray]]:
    """(camera, frame, mask) of a predictions zip's ``masks/<camera>/<frame>.png``, by camera then
    frame, each member's size bounded before it is read."""
    keys = []
    for info in archive.infolist():
        key = _view_key(info.filename)
        if key is not None:
            keys.append((key, info))
    for (camera, frame), info in sorted(keys, key=lambda k: k[0]):
        where = f"{what}: {info.filename}"
        if info.file_size > 64 + 8 * max_pixels:  # a PNG of max_pixels 8-bit pixels, uncompressed, is smaller
            raise ValueError(f"{where}: {info.file_size} bytes, more than a mask of {max_pixels} pixels needs")
        yield camera, frame, decode_png(archive.read(info), where, max_pixels, classes)


def export_bytes(views: Views, fmt: str, *, category: str = DEFAULT_CATEGORY, pattern: str = DEFAULT_PATTERN,
                 image_root: str = "", model_version: str = "crossview", classes: tuple[str, ...] = ()) -> bytes:
    """The file of ``fmt`` (one of :data:`FORMATS`) holding ``views``, each named by ``pattern``.
    ``classes``: the views are class maps of a rig of several classes, one category per class."""
    if fmt not in FORMATS:
        raise ValueError(f"format: {fmt!r} is not one of {', '.join(FORMATS)}")
    check_pattern(pattern)
    bounds.category(category, "category")
    seen: dict[str, tuple[str, int]] = {}

    def named() -> Iterator[tuple[str, np.ndarray]]:
        for camera, frame, mask in views:
            name = view_name(pattern, camera, frame)
            if name in seen:
                raise ValueError(f"name pattern: {pattern!r} names {camera} frame {frame} and {seen[name][0]} frame "
                                 f"{seen[name][1]} alike ({name!r})")
            seen[name] = (camera, frame)
            yield name, mask

    classes = tuple(classes)
    if fmt == "png":
        return _png_zip(named(), classes)
    if fmt in ("coco-rle", "coco-polygons"):
        from crossview.masks.coco_write import write_coco

        return write_coco(named(), category, polygons=fmt == "coco-polygons", classes=classes)
    if fmt == "cvat":
        from crossview.masks.cvat import write_cvat

        return write_cvat(named(), category, classes=classes)
    from crossview.masks.labelstudio import write_predictions

    return write_predictions(named(), category, image_root=image_root, model_version=model_version,
                             classes=classes)


def _png_zip(views: Iterable[tuple[str, np.ndarray]], classes: tuple[str, ...] = ()) -> bytes:
    import cv2

    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_STORED) as archive:
        if classes:
            archive.writestr("masks/labelmap.txt", labelmap_text(classes))
        for name, mask in views:
            if classes:
                png = palette_png(mask, classes)
            else:
                ok, encoded = cv2.imencode(".png", np.asarray(mask, dtype=np.uint8) * 255)
                if not ok:
                    raise ValueError(f"{name}: could not encode a PNG")
                png = encoded.tobytes()
            archive.writestr("masks/" + str(Path(name).with_suffix(".png")), png)
    return out.getvalue()


def labelmap_text(classes: tuple[str, ...]) -> str:
    """Datumaro's / CVAT's ``labelmap.txt`` of a class map's palette: background, then each class
    with its colour, each line's order its index (crossview/masks/png.py reads it back)."""
    from crossview.classes import class_color

    lines = ["# label:color_rgb:parts:actions", "background:0,0,0::"]
    lines += [f"{name}:{','.join(map(str, class_color(k + 1)))}::" for k, name in enumerate(classes)]
    return "\n".join(lines) + "\n"


def palette_png(labels: np.ndarray, classes: tuple[str, ...]) -> bytes:
    """A class map as an 8-bit palette PNG: index k the class id, coloured as the class."""
    from PIL import Image

    from crossview.classes import class_color
    from crossview.masks.class_ids import class_parts

    class_parts(labels, classes)  # every value a class id
    image = Image.fromarray(np.asarray(labels, np.uint8), mode="P")
    palette = [0, 0, 0]
    for k in range(len(classes)):
        palette += list(class_color(k + 1))
    image.putpalette(palette + [0, 0, 0] * (256 - len(palette) // 3))
    out = io.BytesIO()
    image.save(out, format="PNG")
    return out.getvalue()


