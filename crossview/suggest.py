"""Which view to label next: rank a trained run's unlabeled views by the expected gain of a mask.

The rule is docs/suggest.md "The scoring rule" (written before any held-out measurement); this
module is its one implementation. :func:`score_views` computes each candidate view's terms
(excess over its cross-view bound, looseness of the labeled views' hull, the model's
uncertainty) from the run's model and data; :func:`select` is the greedy, deterministic choice
that adds coverage (the angle to the nearest labeled or selected camera); :func:`suggest_views`
does both from a checkpoint and a rig folder.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

# docs/suggest.md: the weights and the angle at which a camera counts as far enough.
GAIN_WEIGHT = 0.5
SPREAD_WEIGHT = 0.5
SPREAD_DEGREES = 45.0
THRESHOLD = 0.5
ROUND = 6          # decimals of a score before comparison: float noise never decides an order
MAX_COUNT = 100    # the most suggestions any caller gets (the API's bound on count)


@dataclass(frozen=True)
class ViewTerms:
    """The per-view terms of docs/suggest.md, each in [0, 1]; ``bounded``: the frame had a hull."""

    frame: int
    camera: str
    excess: float
    loose: float
    unsure: float
    bounded: bool

    @property
    def gain(self) -> float:
        return (self.excess + self.loose + self.unsure) / 3.0


@dataclass(frozen=True)
class Suggestion:
    frame: int
    camera: str
    score: float
    reason: str
    excess: float
    loose: float
    unsure: float
    nearest_degrees: float  # the angle to the nearest labeled or earlier-selected camera

    def as_dict(self) -> dict:
        return {"frame": self.frame, "camera": self.camera, "score": self.score, "reason": self.reason,
                "excess": self.excess, "loose": self.loose, "unsure": self.unsure,
                "nearest_degrees": self.nearest_degrees}


def view_terms(prob: torch.Tensor, bound: torch.Tensor | None, counted: torch.Tensor) -> tuple[float, float, float]:
    """(excess, loose, unsure) of one view: prob (S, S) float, bound (S, S) bool or None (no
    hull: everything allowed), counted (S, S) bool (the crop's image pixels)."""
    p = (prob > THRESHOLD) & counted
    b = counted.clone() if bound is None else (bound & counted)
    n_p, n_b = int(p.sum()), int(b.sum())
    excess = int((p & ~b).sum()) / max(n_p, 1)
    loose = int((b & ~p).sum()) / max(n_b, 1)
    where = p | b
    unsure = float((4.0 * prob * (1.0 - prob))[where].mean()) if bool(where.any()) else 0.0
    return excess, loose, unsure


def camera_angles(centers: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(C, C) angles in degrees at ``target`` (3,) between the directions to each pair of centers (C, 3)."""
    d = centers - target[None]
    d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    return np.degrees(np.arccos(np.clip(d @ d.T, -1.0, 1.0)))


def reason(terms: ViewTerms, nearest: float, spread: float) -> str:
    """The suggestion's terms in words, largest contribution first (docs/suggest.md)."""
    parts = []
    if nearest >= 180.0:
        parts.append((SPREAD_WEIGHT * spread, "no camera is labeled yet"))
    elif nearest < 0.5:
        parts.append((SPREAD_WEIGHT * spread, "its camera is labeled in another frame"))
    else:
        parts.append((SPREAD_WEIGHT * spread, f"no labeled camera within {nearest:.0f}°"))
    w = GAIN_WEIGHT / 3.0
    if not terms.bounded:
        parts.append((0.0, "fewer than two labeled views in this frame: no hull to check it against"))
    if terms.excess >= 0.005:
        parts.append((w * terms.excess, f"{terms.excess:.0%} of the prediction lies outside the labeled views' hull"))
    if terms.bounded and terms.loose >= 0.005:
        parts.append((w * terms.loose, f"the prediction leaves {terms.loose:.0%} of the hull out (the hull is loose "
                                       "from this camera)"))
    if terms.unsure >= 0.005:
        parts.append((w * terms.unsure, f"the model is unsure ({terms.unsure:.0%}) where the subject can be"))
    parts.sort(key=lambda item: -item[0])  # stable: the spread first among equals
    return "; ".join(text for _, text in parts)


def select(terms: Sequence[ViewTerms], camera_names: Sequence[str], centers: np.ndarray, roi_center: np.ndarray,
           labeled_cameras: Sequence[str], count: int) -> list[Suggestion]:
    """The greedy choice of docs/suggest.md: ``count`` views (at most len(terms)), best first.

    centers: (C, 3) camera centers in ``camera_names`` order; an already labeled camera and each
    selected one count for the spread of the rest.
    """
    if count < 1:
        raise ValueError(f"count: expected at least 1, got {count}")
    index = {name: i for i, name in enumerate(camera_names)}
    angles = camera_angles(np.asarray(centers, dtype=np.float64), np.asarray(roi_center, dtype=np.float64))
    taken = [index[c] for c in labeled_cameras]
    left = sorted(terms, key=lambda t: (t.frame, t.camera))
    out: list[Suggestion] = []
    while left and len(out) < count:
        best = None
        for k, t in enumerate(left):
            c = index[t.camera]
            nearest = float(min(angles[c, j] for j in taken)) if taken else 180.0
            spread = min(nearest / SPREAD_DEGREES, 1.0)
            score = round(GAIN_WEIGHT * t.gain + SPREAD_WEIGHT * spread, ROUND)
            if best is None or score > best[0]:  # strict: the first (smallest frame, camera) keeps a tie
                best = (score, k, nearest, spread)
        score, k, nearest, spread = best
        t = left.pop(k)
        out.append(Suggestion(t.frame, t.camera, score, reason(t, nearest, spread), round(t.excess, ROUND),
                              round(t.loose, ROUND), round(t.unsure, ROUND), round(nearest, 3)))
        taken.append(index[t.camera])
    return out


def score_views(model: torch.nn.Module, data, *, transfer_method: str = "direct", tolerance_px: float = 0.0,
                candidates: Sequence[str] | None = None, device: str = "cpu") -> list[ViewTerms]:
    """The terms of every view of ``data`` (crossview.train.data.MultiviewData) without a training
    mask, of the cameras ``candidates`` (None: every camera)."""
    from crossview.geometry.hull import binary_hull
    from crossview.train.evaluate import predict_probs

    F, C = data.labeled.shape
    allowed = set(data.camera_names if candidates is None else candidates)
    views = [(f, c) for f in range(F) for c in range(C)
             if not bool(data.labeled[f, c]) and data.camera_names[c] in allowed]
    probs = predict_probs(model, data, views, device)
    roi = data.roi.as_tuple()
    out = []
    for (f, c), prob in zip(views, probs):
        sources = [s for s in range(C) if bool(data.labeled[f, s])]
        bound = None
        if len(sources) >= 2:
            # The labeled masks as sources, their crop padding no evidence (it carves nothing).
            maps = data.source_evidence(sources, data.label_masks[f, sources])
            bound = binary_hull(data.cameras[c], [data.cameras[s] for s in sources], maps.to(torch.float32), roi,
                                method=transfer_method, tolerance_px=tolerance_px).cpu()
        excess, loose, unsure = view_terms(prob, bound, data.in_image_of(c))
        out.append(ViewTerms(int(data.frames[f]), data.camera_names[c], excess, loose, unsure, bound is not None))
    return out


def suggest_views(checkpoint: dict, rig_dir: str | Path, *, count: int = 10, candidates: Sequence[str] | None = None,
                  device: str = "cpu") -> list[Suggestion]:
    """The ``count`` views of ``rig_dir`` to label next for the run of ``checkpoint`` (a dict of
    crossview.train.checkpoint.load_checkpoint), best first; ``candidates`` limits the cameras.

    The run's labeled cameras, crops and transfer settings come from the checkpoint's spec.
    """
    from crossview.model import build_model_from_config
    from crossview.train.data import load_rig_data

    if not 1 <= count <= MAX_COUNT:
        raise ValueError(f"count: expected 1 to {MAX_COUNT}, got {count}")
    spec = checkpoint["spec"]
    labeled = spec.get("labeled_cameras")
    if not labeled:
        raise ValueError("checkpoint: its spec names no labeled_cameras (a run's checkpoint resolves them)")
    data, _ = load_rig_data(rig_dir, labeled, size=int(spec["input_size"]), frames=spec.get("frames"),
                            crop_margin=float(spec.get("crop_margin", 0.1)), crop_mode=spec.get("crop_mode", "square"))
    if candidates is not None:
        unknown = [c for c in candidates if c not in data.camera_names]
        if unknown:
            raise ValueError(f"candidates: cameras {unknown} are not in the rig")
    model = build_model_from_config(checkpoint["model"]["config"]).to(device)
    model.load_state_dict(checkpoint["model"]["state"])
    model.eval()
    terms = score_views(model, data, transfer_method=spec.get("transfer_method", "direct"),
                        tolerance_px=float(spec.get("tolerance_px", 0.0)), candidates=candidates, device=device)
    centers = np.stack([cam.center for cam in data.full_cameras])
    roi_center = (np.asarray(data.roi.min) + np.asarray(data.roi.max)) / 2.0
    return select(terms, data.camera_names, centers, roi_center, labeled, count)
