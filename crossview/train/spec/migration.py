"""Specs written before ``cross_supervision``: their five old L_S fields, folded into it on load.

Old spec files, the specs stored in checkpoints and finished runs' spec.json used
``triplet_min_labeled``, ``triplet_labeled_belief``, ``source_push``, ``unlabeled_bound`` and
``unlabeled_target_weight`` (docs/spec.md, "Specs written before cross_supervision"). A new spec
read from such a mapping keeps their meaning (:func:`upgrade_old_cross_fields`); an old field set
on a spec that exists is an error naming its replacement (:func:`reject_old_cross_fields`).
"""
from __future__ import annotations

from typing import Any, Iterable

from pydantic import ValidationError

from crossview.train.spec.cross_supervision import CrossSupervision
from crossview.train.spec.errors import CrossFieldError, SpecError

# Spec fields of crossview before CrossSupervision, each now one part of it (or gone).
OLD_CROSS_FIELDS = {
    "triplet_min_labeled": "cross_supervision.labeled_per_triplet",
    "triplet_labeled_belief": "cross_supervision.labeled_belief",
    "source_push": "cross_supervision.unlabeled_bound",
    "unlabeled_bound": "cross_supervision.unlabeled_bound",
    "unlabeled_target_weight": None,  # measured and rejected (docs/tuning.md): every term counts alike
}

# (source_push, unlabeled_bound) of the old fields -> CrossSupervision.unlabeled_bound.
_OLD_BOUNDS = {("all", "soft"): "soft_raises_sources", ("labeled", "soft"): "soft", ("labeled", "binary"): "binary"}
_OLD_VALUES = {"source_push": ("all", "labeled"), "unlabeled_bound": ("soft", "binary"),
               "triplet_labeled_belief": ("prediction", "mask")}


def reject_old_cross_fields(names: Iterable[str]) -> None:
    """Setting an old field on a spec that exists (assignment, model_copy) is an error naming
    its replacement; only a new spec (a file, a dict) is upgraded."""
    old = [name for name in names if name in OLD_CROSS_FIELDS]
    if old:
        name = old[0]
        replacement = OLD_CROSS_FIELDS[name]
        raise SpecError(f"spec field {name!r}: no longer a field; " + (
            f"use {replacement} (set spec.cross_supervision to a preset name, the three fields or a "
            "CrossSupervision)" if replacement else
            "measured and rejected (docs/tuning.md): every L_S term counts alike"), [name])


def upgrade_old_cross_fields(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` with the old L_S fields (OLD_CROSS_FIELDS) folded into ``cross_supervision``.

    Each old field keeps its old meaning, and one left out its old default, so an old spec trains
    exactly as it did: its bound is always given explicitly (the old default, source_push
    ``labeled`` with a soft bound, is ``"soft"``, no longer the default), the other two old
    defaults are still the new ones. What cannot be expressed any more, or was invalid
    before, raises naming the old field and what replaces it.
    """
    old = {name: data[name] for name in OLD_CROSS_FIELDS if name in data}
    if not old:
        return data
    if "cross_supervision" in data:
        raise CrossFieldError([*old, "cross_supervision"],
                              f"{', '.join(old)} {'is' if len(old) == 1 else 'are'} now part of cross_supervision; "
                              "give only cross_supervision")
    weight = old.get("unlabeled_target_weight", "uniform")
    if weight != "uniform":
        raise CrossFieldError(["unlabeled_target_weight"],
                              f"{weight!r} was measured and rejected (docs/tuning.md) and is no longer available; "
                              "every L_S term counts alike, as 'uniform' did: remove the field")
    for name, allowed in _OLD_VALUES.items():
        if name in old and old[name] not in allowed:
            raise CrossFieldError([name], f"expected one of {', '.join(map(repr, allowed))}, got {old[name]!r} "
                                          f"(the field is now {OLD_CROSS_FIELDS[name]})")
    push, bound = old.get("source_push", "labeled"), old.get("unlabeled_bound", "soft")
    if (push, bound) == ("all", "binary"):
        raise CrossFieldError(["unlabeled_bound", "source_push"],
                              "a binary bound carries no gradient to the sources, so it needs source_push 'labeled' "
                              "(both are now cross_supervision.unlabeled_bound: 'soft_raises_sources', 'soft' or "
                              "'binary')")
    upgraded: dict[str, Any] = {"unlabeled_bound": _OLD_BOUNDS[(push, bound)]}
    if "triplet_labeled_belief" in old:
        upgraded["labeled_belief"] = old["triplet_labeled_belief"]
    if "triplet_min_labeled" in old:
        upgraded["labeled_per_triplet"] = old["triplet_min_labeled"]
        try:
            CrossSupervision(**upgraded)
        except ValidationError as exc:
            problem = "; ".join(item["msg"] for item in exc.errors())
            raise CrossFieldError(["triplet_min_labeled"],
                                  f"{problem} (the field is now {OLD_CROSS_FIELDS['triplet_min_labeled']})") from None
    rest = {k: v for k, v in data.items() if k not in old}
    return {**rest, "cross_supervision": upgraded}
