"""CVAT for images XML 1.1: read a task's or project's annotations, write predictions back
(issue 22; docs/labeling.md "Labeling with CVAT or Label Studio").

What is read, per ``<image id= name= width= height=>``:

- ``<polygon label= points="x,y;x,y;...">``: a polygon shape, pixel coordinates as CVAT keeps
  them (COCO's convention: (0, 0) is the top-left corner of the top-left pixel);
- ``<mask label= rle= left= top= width= height=>``: CVAT's own mask RLE, decoded here: run
  lengths separated by commas, row-major inside the ``width`` x ``height`` box at
  (``left``, ``top``), the first run background; they must cover the box exactly and the box
  must lie inside the image (CVAT writes ``width = right - left + 1``);
- in a *project's* export (images with a ``task_id``), the image's name is prefixed with its
  task's name from ``<meta>``: ``cam00/frame_000012.PNG`` when the task of camera cam00 is named
  ``cam00`` (a video task per camera names every camera's frames alike);
- every other shape (``box``, ``polyline``, ``points``, ``ellipse``, ``cuboid``, ``skeleton``,
  ``tag``) carries no mask and is skipped: an image whose only shapes are those is *not*
  annotated (``annotated=False``), as is an image with no shapes at all. CVAT lists every image
  of a task whether anyone labeled it or not; an unlabeled image must never become "labeled, no
  subject".

A CVAT *for video* export (``<track>``) is refused: export the task as "CVAT for images 1.1".

Hostile files are normal: a DOCTYPE (so any entity: billion laughs, external entities) is
refused before parsing, the file is at most ``max_parse_bytes``, elements nest at most 16 deep,
every number is bounded where parsed, and a mask's box is checked against the image before it
is decoded. Errors name the element: ``cvat.xml: <image id="4"> <polygon #2>: points: ...``.

The writer (:func:`write_cvat`) makes one ``<image>`` per view, with a ``<mask>`` (CVAT's RLE
of the mask's bounding box, what CVAT itself writes) or, with ``polygons=True``, polygons
(:mod:`crossview.masks.polygons`: holes kept by a zero-width cut, tolerance documented there).
An empty prediction is an image without shapes, so it reads back as unlabeled.
"""
from __future__ import annotations

import re
from typing import Iterable
from xml.etree import ElementTree as ET
from xml.sax.saxutils import quoteattr

import numpy as np

from crossview.masks import bounds
from crossview.masks.types import LabeledImage, Shape

MAX_DEPTH = 16
MASK_SHAPES = ("polygon", "mask")
OTHER_SHAPES = ("box", "polyline", "points", "ellipse", "cuboid", "skeleton", "tag")
_DECLARATION = re.compile(rb"<!\s*(DOCTYPE|ENTITY|ELEMENT|ATTLIST)", re.IGNORECASE)
_ENCODING = re.compile(rb"^\s*<\?xml[^>]*encoding\s*=\s*[\"']([^\"']{0,40})[\"']", re.IGNORECASE)


def _refuse_declarations(data: bytes, what: str) -> None:
    """No DOCTYPE (so no entity can expand), in a file that is UTF-8, so that the search for one
    sees what expat will (a UTF-16 file would hide it from a byte search)."""
    declared = _ENCODING.match(data)
    if b"\x00" in data or (declared and declared.group(1).lower() not in (b"utf-8", b"utf8", b"us-ascii", b"ascii")):
        raise ValueError(f"{what}: not UTF-8; CVAT writes UTF-8 (<?xml version=\"1.0\" encoding=\"utf-8\"?>)")
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{what}: not UTF-8 (byte {exc.start}); CVAT writes UTF-8") from None
    if _DECLARATION.search(data):
        raise ValueError(f"{what}: a DOCTYPE or entity declaration; CVAT writes none, and none is read "
                         "(entities can expand without bound)")


def _parse(data: bytes, what: str):
    """Yield each ``<image>`` element, whole, then free it; the root's version checked."""
    _refuse_declarations(data, what)
    parser = ET.XMLPullParser(events=("start", "end"))
    depth = 0
    root = None
    version_seen = False
    step = 1 << 16
    try:
        for offset in range(0, max(len(data), 1), step):
            parser.feed(data[offset:offset + step])
            for event, elem in parser.read_events():
                if event == "start":
                    depth += 1
                    if depth > MAX_DEPTH:
                        raise ValueError(f"{what}: <{elem.tag[:40]}>: elements nest deeper than {MAX_DEPTH}")
                    if depth == 1:
                        root = elem
                        if elem.tag != "annotations":
                            raise ValueError(f"{what}: the root is <{elem.tag[:40]}>, CVAT for images 1.1 writes "
                                             "<annotations>")
                    elif depth == 2 and elem.tag == "track":
                        raise ValueError(f"{what}: <track>: a CVAT for video export; export the task as "
                                         "'CVAT for images 1.1'")
                    continue
                depth -= 1
                if depth == 1 and elem.tag == "version":
                    version_seen = True
                    if (elem.text or "").strip() != "1.1":
                        raise ValueError(f"{what}: <version>: {(elem.text or '').strip()[:20]!r}, this reader "
                                         "reads CVAT for images 1.1")
                elif depth == 1 and elem.tag in ("image", "meta"):
                    yield elem  # whole: its end seen
                    root.remove(elem)
                elif depth == 1:
                    root.remove(elem)  # <version> checked above; anything else is not needed, not kept
        parser.close()
    except ET.ParseError as exc:
        raise ValueError(f"{what}: not well-formed XML: {exc}") from None
    if root is None:
        raise ValueError(f"{what}: no <annotations> element")
    if not version_seen:
        raise ValueError(f"{what}: no <version>; CVAT for images 1.1 writes <version>1.1</version>")


def _task_names(meta, what: str) -> dict[str, str]:
    """Task id -> task name of a project export's ``<meta><project><tasks><task>`` (or a task's)."""
    names = {}
    for task in meta.iter("task"):
        ident, name = (task.findtext("id") or "").strip(), (task.findtext("name") or "").strip()
        if ident and name:
            if not (len(name) <= 200 and name.isprintable()):
                raise ValueError(f"{what}: <meta> <task id={ident[:20]}>: name: expected 1 to 200 printable characters")
            names[ident] = name
    return names


def _attr(elem, name: str, where: str) -> str:
    value = elem.get(name)
    if value is None:
        raise ValueError(f"{where}: no {name} attribute")
    return value


def _points(text: str, where: str, height: int, width: int) -> tuple[float, ...]:
    pairs = text.strip().split(";")
    if len(pairs) < 3:
        raise ValueError(f"{where}: points: a polygon has at least 3 points, got {len(pairs)}")
    if len(pairs) > bounds.MAX_POINTS:
        raise ValueError(f"{where}: points: {len(pairs)} points, at most {bounds.MAX_POINTS}")
    flat = []
    for k, pair in enumerate(pairs):
        xy = pair.split(",")
        if len(xy) != 2:
            raise ValueError(f"{where}: points: point {k + 1} is {pair[:40]!r}, expected x,y")
        flat.append(bounds.number(xy[0], where, f"points: point {k + 1}: x", -1.0, width + 1.0))
        flat.append(bounds.number(xy[1], where, f"points: point {k + 1}: y", -1.0, height + 1.0))
    return tuple(flat)


def _mask(elem, where: str, height: int, width: int, budget: bounds.Budget) -> tuple[np.ndarray, int, int]:
    left = bounds.integer(_attr(elem, "left", where), where, "left", 0, width - 1)
    top = bounds.integer(_attr(elem, "top", where), where, "top", 0, height - 1)
    w = bounds.image_side(_attr(elem, "width", where), where, "width")
    h = bounds.image_side(_attr(elem, "height", where), where, "height")
    if left + w > width or top + h > height:
        raise ValueError(f"{where}: the mask's box {w}x{h} at ({left}, {top}) runs past the {width}x{height} image")
    text = _attr(elem, "rle", where)
    if len(text) > 12 * (w * h + 1):
        raise ValueError(f"{where}: rle: longer than any RLE of a {w}x{h} box")
    parts = text.split(",")
    try:
        runs = np.array([int(p) if 0 < len(p.strip()) <= 10 else -1 for p in parts], dtype=np.int64)
    except ValueError:
        raise ValueError(f"{where}: rle: expected comma-separated run lengths, got {text[:40]!r}") from None
    if (runs < 0).any():
        raise ValueError(f"{where}: rle: expected comma-separated run lengths (integers >= 0), got {text[:40]!r}")
    covered = int(runs.sum())
    if covered != w * h:
        raise ValueError(f"{where}: rle: the runs cover {covered} pixels, the mask's {w}x{h} box has {w * h} "
                         f"(an RLE past the box is refused)")
    budget.take(w * h, where)
    values = np.arange(runs.size) % 2 == 1  # background first
    return np.repeat(values, runs).reshape(h, w), left, top


def read_cvat(data: bytes, what: str, *, max_pixels: int, max_parse_bytes: int,
              max_decoded_pixels: int | None = None) -> list[LabeledImage]:
    """Every ``<image>`` of a CVAT for images 1.1 XML export, in file order; ValueError naming the
    file (``what``) and the element on anything malformed or out of bounds."""
    bounds.check_size(data, what, max_parse_bytes)
    budget = bounds.Budget(what, max_pixels, max_parse_bytes, max_decoded_pixels)
    images: list[LabeledImage] = []
    seen: dict[str, str] = {}
    tasks: dict[str, str] = {}
    for elem in _parse(bytes(data), what):
        if elem.tag == "meta":
            tasks = _task_names(elem, what)
            continue
        ident = (elem.get("id") or "")[:20]
        where = f'<image id="{ident}">' if ident else f"<image #{len(images) + 1}>"
        name = _attr(elem, "name", f"{what}: {where}")
        if not name or len(name) > 1000 or not name.isprintable():
            raise ValueError(f"{what}: {where}: name: expected 1 to 1000 printable characters")
        task = elem.get("task_id")
        if task is not None:
            # A project's export: frames of several tasks (one per camera, often) share names
            # such as frame_000000.PNG; the task's name tells them apart, as a folder would.
            if task not in tasks:
                raise ValueError(f"{what}: {where}: task_id {task[:20]!r} is no task of <meta>")
            name = f"{tasks[task]}/{name}"
        if name in seen:
            raise ValueError(f"{what}: {where}: name {name!r} is listed twice (also {seen[name]})")
        seen[name] = where
        width = bounds.image_side(_attr(elem, "width", f"{what}: {where}"), f"{what}: {where}", "width")
        height = bounds.image_side(_attr(elem, "height", f"{what}: {where}"), f"{what}: {where}", "height")
        bounds.image_pixels(height, width, max_pixels, f"{what}: {where}")
        shapes = []
        counts = {"polygon": 0, "mask": 0}
        for child in elem:
            if child.tag in counts:
                counts[child.tag] += 1
                at = f"{what}: {where} <{child.tag} #{counts[child.tag]}>"
                label = bounds.category(_attr(child, "label", at), at)
                if child.tag == "polygon":
                    shapes.append(Shape(label, "polygon", _points(_attr(child, "points", at), at, height, width)))
                else:
                    bitmap, left, top = _mask(child, at, height, width, budget)
                    if bitmap.any():  # an all-background mask is no shape
                        shapes.append(Shape(label, "bitmap", bitmap, left=left, top=top))
            elif child.tag not in OTHER_SHAPES:
                raise ValueError(f"{what}: {where} <{child.tag[:40]}>: not an element of CVAT for images 1.1")
        images.append(LabeledImage(source=name, height=height, width=width, shapes=tuple(shapes),
                                   annotated=bool(shapes), where=where))
    return images


def mask_rle(mask: np.ndarray) -> tuple[str, int, int, int, int] | None:
    """CVAT's RLE of a bool mask's bounding box: (rle, left, top, width, height), or None if empty."""
    ys, xs = np.nonzero(mask)
    if not len(xs):
        return None
    left, top, right, bottom = int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max())
    flat = np.asarray(mask[top:bottom + 1, left:right + 1], dtype=bool).reshape(-1)
    change = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    runs = np.diff(np.concatenate([[0], change, [flat.size]])).tolist()
    if flat[0]:
        runs = [0] + runs
    return ", ".join(str(r) for r in runs), left, top, right - left + 1, bottom - top + 1


def write_cvat(views: Iterable[tuple[str, np.ndarray]], category: str, *, polygons: bool = False,
               classes: tuple[str, ...] = ()) -> bytes:
    """CVAT for images 1.1 XML of predicted masks: ``views`` are (image name as the task knows it,
    bool (H, W) mask). One label, ``category``; masks as CVAT RLE, or polygons when asked. With
    ``classes`` (a rig of several), each view is a uint8 class map and each class is a label of its
    name, one shape per class a view holds (the class maps do not overlap: the order is moot)."""
    from crossview.masks.class_ids import class_parts
    from crossview.masks.polygons import mask_polygons

    names = classes or (category,)
    for name in names:
        bounds.category(name, "category")
    out = ['<?xml version="1.0" encoding="utf-8"?>', "<annotations>", "  <version>1.1</version>",
           "  <meta>", "    <task>", "      <labels>"]
    for name in names:
        out += ["        <label>", f"          <name>{_text(name)}</name>", "          <type>any</type>",
                "          <attributes></attributes>", "        </label>"]
    out += ["      </labels>", "    </task>", "  </meta>"]
    for index, (name, mask) in enumerate(views):
        height, width = np.shape(mask)
        out.append(f'  <image id="{index}" name={quoteattr(name)} width="{width}" height="{height}">')
        parts = class_parts(mask, classes) if classes else [(category, np.asarray(mask, dtype=bool))]
        for class_name, part in parts:
            label = quoteattr(class_name)
            if polygons:
                for polygon in mask_polygons(part):
                    points = ";".join(f"{x:.2f},{y:.2f}" for x, y in zip(polygon[0::2], polygon[1::2]))
                    out.append(f'    <polygon label={label} source="auto" occluded="0" points="{points}" '
                               f'z_order="0"></polygon>')
            else:
                encoded = mask_rle(part)
                if encoded is not None:
                    rle, left, top, w, h = encoded
                    out.append(f'    <mask label={label} source="auto" occluded="0" rle="{rle}" left="{left}" '
                               f'top="{top}" width="{w}" height="{h}" z_order="0"></mask>')
        out.append("  </image>")
    out.append("</annotations>")
    return ("\n".join(out) + "\n").encode("utf-8")


def _text(value: str) -> str:
    return value.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
