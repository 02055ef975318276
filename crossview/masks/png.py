"""Mask images: one camera and frame per file, PNG or JPEG, gray, color or palette (VOC style).

- **Palette (indexed) PNG**, VOC's SegmentationClass and Datumaro's/CVAT's "Segmentation mask"
  layout: each pixel is a class index, 0 background, 255 void. Void pixels are *ignored*
  (``ViewMask.ignore``), never subject; the subject is one class, chosen by index (``category``
  ``"3"``) or by name through a label map (``labelmap.txt`` beside the masks, :func:`read_labelmap`);
  by default the only class (the label map's only one, or without a label map the only index
  the image holds); with several and none chosen, an error that lists them.
- **Color PNG with a label map** (CVAT's "Segmentation mask" export paints each label in its
  labelmap.txt color): the chosen label's color is the subject, a ``void``/``ignore`` label's
  color is ignored.
- **Gray PNG with a label map**: its values are class indices, as a palette PNG's.
- **Any other PNG** (gray, color, 16-bit, with alpha): nonzero in any channel is subject (the
  rule before issue 22; a category chosen does not apply: such a mask has one class). **JPEG**: gray above 127 is subject, so that compression noise is not
  (``crossview.formats.rig_folder.mask_from_gray``).

The type is read from the bytes (signature, then the PNG's IHDR color type), never from the name.
"""
from __future__ import annotations

import io
import struct
from dataclasses import dataclass

import numpy as np

from crossview.errors import MaskFormatError
from crossview.formats.rig_folder import LOSSY_MASK_THRESHOLD
from crossview.masks.render import is_void
from crossview.masks.types import ViewMask
from crossview.masks.pixels import subject_pixels
from crossview.names import shown

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_SIGNATURE = b"\xff\xd8\xff"
PALETTE_COLOR_TYPE = 3
BACKGROUND, VOID = 0, 255  # VOC's palette indices
LABELMAP = "labelmap.txt"
MAX_LABELS = 256


@dataclass(frozen=True)
class Label:
    """One line of a label map: its palette index (the line's order), name and color."""

    index: int
    name: str
    color: tuple[int, int, int] | None


def read_labelmap(text: str, what: str) -> list[Label]:
    """Datumaro's / CVAT's ``labelmap.txt``: ``name:r,g,b:parts:actions`` per line, ``#``
    comments; a label's palette index is its line's order (background first)."""
    labels: list[Label] = []
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        name, _, rest = line.partition(":")
        color_text = rest.partition(":")[0].strip()
        color = None
        if color_text:
            try:
                color = tuple(int(c) for c in color_text.split(","))
            except ValueError:
                color = ()
            if len(color) != 3 or not all(0 <= c <= 255 for c in color):
                raise MaskFormatError(f"{what}: line {number}: color {shown(color_text)!r} is not r,g,b (0 to 255)")
        if not name.strip() or len(name) > 256:
            raise MaskFormatError(f"{what}: line {number}: no label name")
        if len(labels) == MAX_LABELS:
            raise MaskFormatError(f"{what}: more than {MAX_LABELS} labels")
        if any(label.name == name.strip() for label in labels):
            raise MaskFormatError(f"{what}: line {number}: label {shown(name.strip())!r} is listed twice")
        labels.append(Label(len(labels), name.strip(), color))
    return labels


def image_type(data: bytes) -> str | None:
    """``"png"``, ``"jpeg"`` or None, from the signature."""
    if data.startswith(PNG_SIGNATURE):
        return "png"
    if data.startswith(JPEG_SIGNATURE):
        return "jpeg"
    return None


def png_color_type(data: bytes) -> int | None:
    """The IHDR color type of a PNG (3 = palette), None when there is no IHDR."""
    if len(data) < 26 or data[12:16] != b"IHDR":
        return None
    return data[25]


def png_size(data: bytes) -> tuple[int, int] | None:
    """(height, width) of a PNG from its IHDR chunk, None when there is none."""
    if len(data) < 24 or data[12:16] != b"IHDR":
        return None
    width, height = struct.unpack(">II", data[16:24])
    return height, width


def _background(labels: list[Label]) -> set[int]:
    return {label.index for label in labels if label.name.lower() == "background"} | {BACKGROUND}


def _subject_label(labels: list[Label], category: str | None, what: str) -> Label:
    """The label map's label of ``category`` (a name, or an index), or its only class."""
    classes = [label for label in labels if label.index not in _background(labels) and not is_void(label.name)]
    if category is None:
        if len(classes) != 1:
            raise MaskFormatError(f"{what}: the label map has {len(classes)} classes "
                                  f"({', '.join(repr(c.name) for c in classes) or 'none'}); choose the subject's "
                                  f"with category")
        return classes[0]
    for label in classes:
        if category == label.name or (category.isdigit() and int(category) == label.index):
            return label
    raise MaskFormatError(f"{what}: category {shown(category)!r} is not a class of the label map: "
                          f"{', '.join(repr(c.name) for c in classes) or 'none'}")


def _palette_mask(indices: np.ndarray, category: str | None, labels: list[Label] | None, what: str) -> ViewMask:
    void = indices == VOID
    if labels:
        for label in labels:
            if is_void(label.name):
                void |= indices == label.index
        subject_index = _subject_label(labels, category, what).index
    elif category is not None:
        if not (category.isascii() and category.isdigit() and 0 < int(category) < VOID):
            raise MaskFormatError(f"{what}: category {shown(category)!r} is not a class index of the palette PNG "
                                  f"(1 to 254) and there is no {LABELMAP} naming its indices")
        subject_index = int(category)
    else:
        present = [int(i) for i in np.unique(indices) if i not in (BACKGROUND, VOID)]
        if len(present) > 1:
            raise MaskFormatError(f"{what}: the palette PNG holds {len(present)} classes (indices "
                                  f"{', '.join(map(str, present))}); choose the subject's with category")
        subject_index = present[0] if present else None
    subject = (indices == subject_index) & ~void if subject_index is not None else np.zeros(indices.shape, bool)
    return ViewMask(subject, void if void.any() else None)


def _color_mask(image: np.ndarray, category: str | None, labels: list[Label], what: str) -> ViewMask:
    """An RGB(A) PNG painted in the label map's colors (``image`` is OpenCV's BGR order)."""
    rgb = image[:, :, 2::-1] if image.shape[2] >= 3 else np.repeat(image[:, :, :1], 3, axis=2)
    label = _subject_label(labels, category, what)
    if label.color is None:
        raise MaskFormatError(f"{what}: label {label.name!r} has no color in the label map")
    subject = (rgb == np.asarray(label.color, rgb.dtype)).all(axis=2)
    void = np.zeros(subject.shape, bool)
    for other in labels:
        if is_void(other.name) and other.color is not None:
            void |= (rgb == np.asarray(other.color, rgb.dtype)).all(axis=2)
    return ViewMask(subject & ~void, void if void.any() else None)


NOT_NAMED, NOT_A_CLASS = -2, -3  # a value no label names; a label that is not a class of the rig


def _label_ids(labels: list[Label], classes: tuple[str, ...], class_map: dict[str, str],
               what: str) -> tuple[dict[int, int], dict[int, str]]:
    """({label index: class id, 0 background, VOID_ID or NOT_A_CLASS}, {index: why it is not a
    class}) of a label map in a rig of classes: a label that is no class is refused only where a
    pixel has it (a tool's label map lists every label of its task)."""
    from crossview.masks.class_ids import VOID_ID, class_id

    background = _background(labels)
    ids, refusals = {}, {}
    for label in labels:
        if is_void(label.name):
            ids[label.index] = VOID_ID
        elif label.index in background:
            ids[label.index] = 0
        else:
            try:
                ids[label.index] = class_id(label.name, classes, class_map, f"{what}: {LABELMAP}")
            except MaskFormatError as exc:
                ids[label.index], refusals[label.index] = NOT_A_CLASS, str(exc)
    return ids, refusals


def _refuse_unnamed(mapped: np.ndarray, values: np.ndarray, refusals: dict[int, str], named: str, what: str) -> None:
    if (mapped == NOT_A_CLASS).any():
        raise MaskFormatError(refusals[int(values[mapped == NOT_A_CLASS][0])])
    if (mapped == NOT_NAMED).any():
        raise MaskFormatError(f"{what}: value {int(values[mapped == NOT_NAMED][0])} is not {named}; a 0/255 mask "
                              f"does not say which class its subject is")


def _class_map_of_indices(indices: np.ndarray, classes: tuple[str, ...], class_map: dict[str, str],
                          labels: list[Label] | None, palette: bool, what: str) -> ViewMask:
    """A class rig's palette or gray PNG: its values through the label map's names, or without
    one the rig's class ids themselves (0 background, 1..K; 255 void in a palette PNG)."""
    from crossview.masks.class_ids import VOID_ID, labels_view

    lut = np.full(256, NOT_NAMED, np.int16)
    refusals: dict[int, str] = {}
    if labels:
        ids, refusals = _label_ids(labels, classes, class_map, what)
        for index, k in ids.items():
            lut[index] = k
    else:
        lut[:len(classes) + 1] = np.arange(len(classes) + 1)
    if palette and lut[VOID] == NOT_NAMED:
        lut[VOID] = VOID_ID
    mapped = lut[indices]
    named = f"a label of the {LABELMAP}" if labels else f"a class id (0 background, 1..{len(classes)}: " \
        f"{', '.join(classes)}{'; 255 void' if palette else ''})"
    _refuse_unnamed(mapped, indices, refusals, named, what)
    void = mapped == VOID_ID
    return labels_view(np.where(void, 0, mapped).astype(np.uint8), void if void.any() else None)


def _class_map_of_colors(image: np.ndarray, classes: tuple[str, ...], class_map: dict[str, str],
                         labels: list[Label], what: str) -> ViewMask:
    """A class rig's color PNG painted in the label map's colors: each label's color its class."""
    from crossview.masks.class_ids import VOID_ID, labels_view

    rgb = image[:, :, 2::-1] if image.shape[2] >= 3 else np.repeat(image[:, :, :1], 3, axis=2)
    code = (rgb[:, :, 0].astype(np.int32) << 16) | (rgb[:, :, 1].astype(np.int32) << 8) | rgb[:, :, 2]
    ids, refusals = _label_ids(labels, classes, class_map, what)
    out = np.full(code.shape, NOT_NAMED, np.int16)
    index_of = np.full(code.shape, -1, np.int16)
    for label in labels:
        if label.color is not None:
            r, g, b = label.color
            hit = code == (r << 16 | g << 8 | b)
            out[hit], index_of[hit] = ids[label.index], label.index
    if (out == NOT_NAMED).any():
        y, x = (int(v[0]) for v in np.nonzero(out == NOT_NAMED))
        raise MaskFormatError(f"{what}: color {tuple(int(c) for c in rgb[y, x])} at ({x}, {y}) is no label's color "
                              f"in the {LABELMAP}")
    _refuse_unnamed(out, index_of, refusals, "", what)
    void = out == VOID_ID
    return labels_view(np.where(void, 0, out).astype(np.uint8), void if void.any() else None)


def decode_mask(data: bytes, what: str, *, category: str | None = None,
                labels: list[Label] | None = None, classes: tuple[str, ...] = (),
                class_map: dict[str, str] | None = None) -> ViewMask:
    """The ViewMask of one mask file's bytes (a PNG or a JPEG; see the module's rules). A rig of
    several ``classes``: its class map (crossview/masks/class_ids.py), ``labels`` named by class.

    The caller has checked the size (from the header) against the rig and its pixel limit."""
    import cv2

    kind = image_type(data)
    if kind is None:
        raise MaskFormatError(f"{what}: not a PNG or JPEG image (checked by content, not by name)")
    if classes:
        return _decode_class_map(data, kind, what, labels, classes, class_map or {})
    if kind == "png" and png_color_type(data) == PALETTE_COLOR_TYPE:
        from PIL import Image

        try:
            with Image.open(io.BytesIO(data)) as image:
                image.load()
                if image.mode != "P":  # pragma: no cover - Pillow keeps palette PNGs as P
                    raise MaskFormatError(f"{what}: unreadable palette PNG ({image.mode})")
                indices = np.asarray(image)
        except (OSError, ValueError, SyntaxError) as exc:
            raise MaskFormatError(f"{what}: unreadable PNG ({exc})") from None
        return _palette_mask(indices, category, labels, what)
    if kind == "jpeg":
        gray = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            raise MaskFormatError(f"{what}: unreadable JPEG")
        return ViewMask(gray > LOSSY_MASK_THRESHOLD)
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise MaskFormatError(f"{what}: unreadable PNG")
    if labels and image.ndim == 3:
        return _color_mask(image, category, labels, what)
    if labels and image.dtype == np.uint8:  # gray class indices (VOC's "raw" masks) named by the label map
        return _palette_mask(image, category, labels, what)
    # A two-valued mask has one class, the subject: a category chosen for a COCO file beside it
    # does not apply here.
    return ViewMask(subject_pixels(image))


def _palette_indices(data: bytes, what: str) -> np.ndarray:
    from PIL import Image

    try:
        with Image.open(io.BytesIO(data)) as image:
            image.load()
            if image.mode != "P":  # pragma: no cover - Pillow keeps palette PNGs as P
                raise MaskFormatError(f"{what}: unreadable palette PNG ({image.mode})")
            return np.asarray(image)
    except (OSError, ValueError, SyntaxError) as exc:
        raise MaskFormatError(f"{what}: unreadable PNG ({exc})") from None


def _decode_class_map(data: bytes, kind: str, what: str, labels: list[Label] | None, classes: tuple[str, ...],
                      class_map: dict[str, str]) -> ViewMask:
    import cv2

    if kind == "jpeg":
        raise MaskFormatError(f"{what}: a JPEG mask in a rig of classes ({', '.join(classes)}): its compression "
                              f"noise changes class ids; give a palette or gray PNG of class ids")
    if png_color_type(data) == PALETTE_COLOR_TYPE:
        return _class_map_of_indices(_palette_indices(data, what), classes, class_map, labels, True, what)
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise MaskFormatError(f"{what}: unreadable PNG")
    if image.dtype != np.uint8:
        raise MaskFormatError(f"{what}: a {image.dtype} PNG in a rig of classes; a class map is 8-bit gray or "
                              f"palette")
    if image.ndim == 2:
        return _class_map_of_indices(image, classes, class_map, labels, bool(labels), what)
    if not labels:
        raise MaskFormatError(f"{what}: a color PNG in a rig of classes ({', '.join(classes)}) needs a {LABELMAP} "
                              f"naming its colors; or give a palette or gray PNG of class ids")
    return _class_map_of_colors(image, classes, class_map, labels, what)
