"""Masks of a rig of several classes (issue 25): an export's categories and a label map's labels
become the rig's class ids, by name, and each view a *class map* (crossview/classes.py).

- **By name.** A category (COCO's, CVAT's label, Label Studio's label, a ``labelmap.txt`` line)
  is the class of the rig of the same name. A category that is not a class and not void is
  refused, naming it and the rig's classes, unless the upload maps it (``--class-map
  cat=monkey-a``, the form field ``class_map``): a mapping's target is a class of the rig or a
  void name (its pixels are then ignored). Nothing is merged or dropped silently; a category a
  tool declares and nothing is drawn with (CVAT lists every label of its task) loses nothing and
  is not refused.
- **Void** categories (``void``/``ignore``, crossview.masks.render.is_void) are ignored pixels,
  as for one class: never a class, 0 in the class map and set in ``ViewMask.ignore``.
- **Overlaps**: shapes are painted in the file's order and *the later shape wins* where shapes
  of different classes cover a pixel, as the labeling tools draw them (CVAT's z-order is its
  export order; COCO and Label Studio list annotations in the order they were drawn). The
  pixels so overwritten are counted (``ViewMask.overlaps``) and shown by the dry run.
- A mask *image* of a class rig: a palette or gray PNG whose values are class ids (0
  background, 1..K the rig's classes as written by crossview, 255 void in a palette PNG), or
  with a ``labelmap.txt`` beside it whose names are mapped as above. A two-valued 0/255 mask or a
  JPEG does not say which class its subject is and is refused (crossview/masks/png.py).

A rig of one class never comes here: its masks follow crossview.masks.render exactly as before.
"""
from __future__ import annotations

from typing import Iterable, Mapping, Sequence

import numpy as np

from crossview.errors import MaskFormatError
from crossview.masks.render import is_void, shape_pixels
from crossview.masks.types import LabeledImage, ViewMask
from crossview.names import shown

# Where the list is parsed (a CLI flag, a form field): more mappings than a rig has classes, by a
# margin, but bounded.
MAX_CLASS_MAP = 64
MAX_CATEGORY = 256
VOID_ID = -1  # a category whose pixels are ignored


def parse_class_map(items: Iterable[str], field: str = "class_map") -> dict[str, str]:
    """``["cat=monkey-a", ...]`` (each item may hold several, comma-separated) as {category: target}.

    ValueError naming ``field`` and the item when an item is not ``category=target``, a side is
    empty or longer than 256 characters or not printable, a category is mapped twice, or there are
    more than :data:`MAX_CLASS_MAP` mappings. Targets are checked against the rig by
    :func:`category_ids`."""
    out: dict[str, str] = {}
    for k, item in enumerate(items):
        if not isinstance(item, str):
            raise ValueError(f"{field}[{k}]: expected text 'category=class'")
        for part in item.split(","):
            category, sep, target = part.partition("=")
            category, target = category.strip(), target.strip()
            if not sep or not category or not target:
                raise ValueError(f"{field}[{k}]: {shown(part)!r}: expected category=class (e.g. cat=monkey-a)")
            if len(category) > MAX_CATEGORY or len(target) > MAX_CATEGORY or not (category + target).isprintable():
                raise ValueError(f"{field}[{k}]: {shown(part)!r}: each side at most {MAX_CATEGORY} printable "
                                 f"characters")
            if category in out:
                raise ValueError(f"{field}[{k}]: category {shown(category)!r} is mapped twice")
            if len(out) == MAX_CLASS_MAP:
                raise ValueError(f"{field}: more than {MAX_CLASS_MAP} mappings")
            out[category] = target
    return out


def check_class_map(class_map: Mapping[str, str], classes: Sequence[str], field: str = "class_map") -> None:
    """Every target of ``class_map`` a class of the rig or a void name (MaskFormatError naming it)."""
    for category, target in class_map.items():
        if target not in classes and not is_void(target):
            raise MaskFormatError(f"{field}: {shown(category)}={shown(target)}: {shown(target)!r} is not a class of "
                                  f"the rig (classes: {', '.join(classes)}; or void)")


def class_id(category: str, classes: Sequence[str], class_map: Mapping[str, str], what: str) -> int:
    """The class id (1..K) of ``category``, or :data:`VOID_ID`; MaskFormatError naming ``what`` and
    the category when it is neither a class, nor mapped, nor void."""
    target = class_map.get(category, category)
    if is_void(target):
        return VOID_ID
    if target in classes:
        return list(classes).index(target) + 1
    if category in class_map:
        check_class_map({category: target}, classes)
    raise MaskFormatError(f"{what}: category {shown(category)!r} is not a class of the rig (classes: "
                          f"{', '.join(classes)}); map it with class_map, e.g. {shown(category)}={classes[0]}, "
                          f"or void to ignore its pixels")


def category_ids(images: Iterable[LabeledImage], classes: Sequence[str], class_map: Mapping[str, str],
                 what: str) -> dict[str, int]:
    """{category: class id or VOID_ID} of every category a shape of the export uses. A category a
    tool declares and no shape uses is left out (CVAT lists every label of its task): nothing of
    it is lost."""
    used: dict[str, None] = {}
    for image in images:
        for shape in image.shapes:
            used.setdefault(shape.category, None)
    return {name: class_id(name, classes, class_map, what) for name in used}


def render_classes(image: LabeledImage, ids: Mapping[str, int], *,
                   empty_means_no_subject: bool = False) -> ViewMask | None:
    """The image's class map, decoded now (shapes in file order, the later wins); None when the
    image is unlabeled (as crossview.masks.render.render)."""
    if not image.annotated and not image.shapes and not empty_means_no_subject:
        return None
    labels = np.zeros((image.height, image.width), np.uint8)
    ignore = None
    overlaps = 0
    for shape in image.shapes:
        pixels = shape_pixels(shape, image.height, image.width, image.where)
        k = ids[shape.category]
        if k == VOID_ID:
            ignore = pixels if ignore is None else ignore | pixels
            continue
        overlaps += int(np.count_nonzero(pixels & (labels != 0) & (labels != k)))
        labels[pixels] = k
    if ignore is not None:
        labels[ignore] = 0  # void is never a class, whatever was drawn after it
    return ViewMask(labels > 0, ignore, labels=labels, overlaps=overlaps)


def labels_view(labels: np.ndarray, ignore: np.ndarray | None) -> ViewMask:
    """A ViewMask of a decoded class map and its ignored pixels (a mask image's)."""
    if ignore is not None:
        labels = np.where(ignore, 0, labels).astype(np.uint8)
    return ViewMask(labels > 0, ignore if ignore is not None and ignore.any() else None, labels=labels)


def class_pixels(labels: np.ndarray, classes: Sequence[str]) -> dict[str, int]:
    """{class name: its pixel count} of a class map (the dry run's summary of a view)."""
    counts = np.bincount(labels.ravel(), minlength=len(classes) + 1)
    return {name: int(counts[k + 1]) for k, name in enumerate(classes)}


def class_parts(labels: np.ndarray, classes: Sequence[str]) -> list[tuple[str, np.ndarray]]:
    """[(class name, bool (H, W) its pixels)] of a class map, class id order, every class (an
    exporter skips the empty ones). ValueError when a value is not a class id."""
    labels = np.asarray(labels)
    if labels.dtype != np.uint8 or labels.ndim != 2:
        raise ValueError(f"a class map is uint8 (H, W), got {labels.dtype} {labels.shape}")
    top = int(labels.max(initial=0))
    if top > len(classes):
        raise ValueError(f"class map: value {top} is not a class id (1..{len(classes)}: {', '.join(classes)})")
    return [(name, labels == k + 1) for k, name in enumerate(classes)]
