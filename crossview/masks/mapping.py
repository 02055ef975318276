"""Which view of the rig each record of a mask upload is, or why it is skipped.

``crossview import --masks`` and the server's ``POST /api/rigs/{rig}/masks`` plan an upload the
same way, before anything is decoded or stored: each export's images (crossview.masks.readers)
and each mask image file get a :class:`Planned` verdict, ``mask`` (its camera and frame, and how
to decode it), ``unlabeled`` (listed by the export with no annotation: no mask is made, see
crossview.masks.render) or ``skipped`` (the reason). A dry run lists the plans; a real upload
refuses any ``skipped`` one, naming it, so nothing is lost silently (``strict``).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace
from typing import Callable, Iterable

from crossview.errors import MaskFormatError
from crossview.masks.naming import NamePattern, view_of
from crossview.masks.class_ids import category_ids, check_class_map, class_pixels, render_classes
from crossview.masks.render import choose_category, render
from crossview.masks.types import LabeledImage, ViewMask
from crossview.names import shown

MASK, UNLABELED, SKIPPED = "mask", "unlabeled", "skipped"
UNLABELED_REASON = "listed with no annotation: unlabeled, no mask made (empty_means_no_subject makes it empty)"


@dataclass(frozen=True)
class Planned:
    """One record of an upload and what becomes of it."""

    file: str  # as errors and the dry run show it: "files[0] (a.json): cam00/000000.png"
    verdict: str  # mask | unlabeled | skipped
    camera: str | None = None
    frame: int | None = None
    height: int | None = None
    width: int | None = None
    reason: str = ""
    source: str = ""  # the format it came from: png, coco, ...
    decode: Callable[[], ViewMask] | None = field(default=None, compare=False, repr=False)
    # A dry run of a rig of several classes (:func:`described`): each class's pixels, and the
    # pixels a later shape of another class painted over.
    class_pixels: dict[str, int] | None = None
    overlaps: int | None = None

    def report(self) -> dict:
        """What a dry run shows of it (a class rig's masks: their classes' pixels and overlaps too)."""
        out = {"file": self.file, "verdict": self.verdict, "camera": self.camera, "frame": self.frame,
               "reason": self.reason}
        if self.class_pixels is not None:
            out.update(class_pixels=self.class_pixels, overlaps=self.overlaps)
        return out


def skip(plan: Planned, reason: str, strict: bool) -> Planned:
    """``plan`` skipped for ``reason``; in a real upload (strict) a MaskFormatError instead."""
    if strict:
        raise MaskFormatError(f"{plan.file}: {reason}")
    return replace(plan, verdict=SKIPPED, reason=reason, decode=None)


def plan_named(plan: Planned, name: str, pattern: NamePattern | None, strict: bool, *, where: str | None = None,
               field: str = "file_name") -> Planned:
    """``plan`` at the view its file ``name`` names (crossview.masks.naming), or skipped with why
    (refused when strict: ``"<where>: <field> '...' ..."``, ``where`` the plan's file by default)."""
    where = plan.file if where is None else where
    try:
        camera, frame = view_of(name, where, pattern, field=field)
    except MaskFormatError as exc:
        if strict:
            raise
        return replace(plan, verdict=SKIPPED, reason=str(exc).removeprefix(f"{where}: "), decode=None)
    return replace(plan, camera=camera, frame=frame)


def _decoder(image: LabeledImage, category: str | None, empty: bool) -> ViewMask:
    view = render(image, category, empty_means_no_subject=empty)
    assert view is not None  # planned as a mask: labeled, or empty means no subject
    return view


def _class_decoder(image: LabeledImage, ids: dict[str, int], empty: bool) -> ViewMask:
    view = render_classes(image, ids, empty_means_no_subject=empty)
    assert view is not None  # planned as a mask: labeled, or empty means no subject
    return view


def check_class_options(classes: tuple[str, ...], category: str | None, class_map: dict[str, str],
                        field: str = "class_map") -> None:
    """The options of an upload fit the rig: ``category`` chooses the one subject of a rig of one
    class, ``class_map`` maps categories to the classes of a rig of several (MaskFormatError)."""
    if classes and category is not None:
        raise MaskFormatError(f"category: {shown(category)!r}: a rig of classes ({', '.join(classes)}) reads every "
                              f"category as the class of its name; map other names with {field}")
    if not classes and class_map:
        raise MaskFormatError(f"{field}: the rig has one class (no classes in its rig.json); choose the subject's "
                              f"category with category")
    if classes:
        check_class_map(class_map, classes, field)


def plan_export(images: list[LabeledImage], what: str, source: str, *, category: str | None = None,
                empty_means_no_subject: bool = False, pattern: NamePattern | None = None,
                prefix: str = "", strict: bool = True, classes: tuple[str, ...] = (),
                class_map: dict[str, str] | None = None) -> list[Planned]:
    """The plans of one export's images. ``prefix`` is put before a file name of one part (an
    export inside a camera folder names its images ``frame_000012.PNG``). A rig of ``classes``:
    each category is the class of its name or of ``class_map`` (crossview/masks/class_ids.py)."""
    if classes:
        ids = category_ids(images, classes, class_map or {}, what)
        decoder = functools.partial(_class_decoder, ids=ids, empty=empty_means_no_subject)
    else:
        chosen = choose_category(images, category, what)
        decoder = functools.partial(_decoder, category=chosen, empty=empty_means_no_subject)
    plans = []
    for image in images:
        shown_as = f"{what}: {image.source}"
        if not image.annotated and not image.shapes and not empty_means_no_subject:
            plans.append(Planned(shown_as, UNLABELED, height=image.height, width=image.width,
                                 reason=UNLABELED_REASON, source=source))
            continue
        name = image.source
        if prefix and "/" not in name.replace("\\", "/"):
            name = f"{prefix}/{name}"
        plan = Planned(shown_as, MASK, height=image.height, width=image.width, source=source,
                       decode=functools.partial(decoder, image))
        plans.append(plan_named(plan, name, pattern, strict, where=f"{what}: {image.where}"))
    return plans


def duplicates(plans: Iterable[Planned], strict: bool) -> list[Planned]:
    """The plans with every second mask of one camera and frame skipped (refused when strict)."""
    seen: dict[tuple[str, int], str] = {}
    out = []
    for plan in plans:
        if plan.verdict == MASK:
            key = (plan.camera, plan.frame)
            if key in seen:
                plan = skip(plan, f"camera {plan.camera!r} frame {plan.frame} is given twice", strict)
            else:
                seen[key] = plan.file
        out.append(plan)
    return out


def described(plans: Iterable[Planned], classes: tuple[str, ...]) -> list[Planned]:
    """A dry run's plans of a rig of several classes, each mask decoded (one at a time) to say
    its classes' pixels and its overlaps; a rig of one class: the plans as they are (nothing
    decoded, as before classes)."""
    if not classes:
        return list(plans)
    out = []
    for plan in plans:
        if plan.verdict == MASK and plan.decode is not None:
            try:
                view = plan.decode()
            except MaskFormatError as exc:  # what the real upload would refuse, said per file
                plan = skip(plan, str(exc).removeprefix(f"{plan.file}: "), strict=False)
            else:
                plan = replace(plan, class_pixels=class_pixels(view.labels, classes), overlaps=view.overlaps)
                del view
        out.append(plan)
    return out
