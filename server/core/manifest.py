"""A manifest's identity: the sha256 of its canonical JSON (cameras in order, ROI, sorted images
and masks by blob hash). The rig's name is a label, not content: renaming keeps the hash.

A mask with ignored pixels adds its ignore blob's hash to its entry; a mask without keeps the
entry it always had, so every manifest written before ignore masks keeps its hash. A rig of
several classes adds ``classes`` (their names in class-id order); a rig of one class has no such
key, so its hash is the one it had before classes existed."""
from __future__ import annotations

import hashlib
import json
from typing import Iterable

from crossview.geometry import Camera, ROI

from crossview.server.core.domain import ImageEntry, MaskEntry


def canonical_manifest(cameras: Iterable[Camera], roi: ROI | None, images: Iterable[ImageEntry],
                       masks: Iterable[MaskEntry], classes: Iterable[str] = ()) -> dict:
    classes = list(classes)
    return ({"classes": classes} if classes else {}) | {
        "cameras": [c.to_dict() for c in cameras],
        "roi": roi.to_dict() if roi is not None else None,
        "images": sorted([i.camera, i.frame, i.sha256] for i in images),
        "masks": sorted([m.camera, m.frame, m.sha256] + ([m.ignore_sha256] if m.ignore_sha256 else [])
                        for m in masks),
    }


def manifest_hash(cameras, roi, images, masks, classes=()) -> str:
    text = json.dumps(canonical_manifest(cameras, roi, images, masks, classes), sort_keys=True,
                      separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()
