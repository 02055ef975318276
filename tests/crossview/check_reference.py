"""The calibration check as it was before issue 24 (crossview/check.py at fa67206), kept as the
reference that tests/crossview/test_check_search.py compares the fast check with, table for table.

It runs the transfer itself: one binary hull per target, a batched transfer of n leave-one-out
hulls per failing target (the culprit), two weighted float64 transfers per target and round (the
per-view rule). Only the functions the comparison needs are kept.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Iterable, Mapping, Sequence

# numpy, torch and the geometry are imported in the functions that use them: `crossview check`'s
# parser (crossview/commands/check.py) reads this module's constants and must stay light.
if TYPE_CHECKING:
    import numpy as np
    import torch

    from crossview.geometry.camera import Camera

DEFAULT_THRESHOLD = 0.99
# The per-view robust rule (flag_views): robust="views" in check_rig, `--robust views`, the spec's
# transfer_robust="views".
VIEWS_RULE = "views"
# flag_views: a target blames a source that alone carves at least this share of what the
# target's cover misses; a source is flagged when two targets blame it (or one, not blamed back).
MIN_EXPLAINED = 0.25
MIN_BLAMERS = 2
# Default working resolution: views are scaled so that their longer side is this many pixels,
# as fine as the transfer stays quick on a CPU (160x120 for 640x480 cameras).
DEFAULT_LONG_SIDE = 160
METHODS = ("rectified", "direct")


@dataclass(frozen=True)
class ViewCheck:
    """The check of one view. ``cover`` is NaN when the eroded mask is empty."""

    camera: str
    mask_pixels: int
    cover: float
    excess: float
    passed: bool
    culprit: str | None = None          # source whose removal raises the cover the most
    cover_without_culprit: float | None = None
    left_out: bool = False              # flagged by the per-view rule: carves no other view

    @property
    def verdict(self) -> str:
        if self.mask_pixels == 0 or math.isnan(self.cover):
            return "EMPTY MASK"
        return "OK" if self.passed else "LOW COVER"


def erode_one_pixel(mask: np.ndarray) -> np.ndarray:
    """(H, W) bool mask eroded by a 3x3 square; pixels past the border count as foreground."""
    import cv2
    import numpy as np

    return cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0


def cover_and_excess(mask: np.ndarray, hull: np.ndarray,
                     in_image: np.ndarray | None = None) -> tuple[float, float]:
    """(cover, excess) of a view's bool ``mask`` (H, W) against the others' bool ``hull`` (H, W).

    cover: the share of the mask's core (the mask eroded by one pixel, as its edge pixels are
    resampling noise) inside the hull, NaN for an empty core; excess: the share of the hull
    outside the mask (0 for an empty hull).
    ``in_image`` (H, W) bool: the pixels that are image (a crop's padding is not); only they
    count, in the mask's core and in the hull (default: every pixel).
    """
    import numpy as np

    mask, hull = np.asarray(mask, dtype=bool), np.asarray(hull, dtype=bool)
    if in_image is not None:
        in_image = np.asarray(in_image, dtype=bool)
        mask, hull = mask & in_image, hull & in_image
    core = erode_one_pixel(mask)
    if in_image is not None:
        # Erosion reads padding as foreground; padding itself is no mask pixel.
        core &= in_image
    cover = float(hull[core].mean()) if core.any() else float("nan")
    excess = float((hull & ~mask).sum() / hull.sum()) if hull.any() else 0.0
    return cover, excess


def check_rig(cameras: Sequence[Camera], masks: Mapping[str, np.ndarray], roi, *,
              method: str = "rectified", tolerance_px: float = 0.0,
              threshold: float = DEFAULT_THRESHOLD, find_culprits: bool = True,
              views: Sequence[str] | None = None, progress: Callable[[str], None] | None = None,
              robust: int | str = 0, in_image: Mapping[str, np.ndarray] | None = None,
              budget: int | None = None) -> list[ViewCheck]:
    """Check every camera that has a mask against the hull of all the other masked cameras.

    cameras: pinhole cameras, all of one size W x H (resize first, e.g. with
        :func:`crossview.datasets.middlebury.resize_view`).
    masks: camera name -> (H, W) bool mask; cameras without one are neither checked nor carve.
    roi: ``(min_xyz, max_xyz)`` or ROI. method, tolerance_px: as :func:`shape_transfer`.
    threshold: the cover a view needs to pass.
    find_culprits: name, for each view that fails, the source whose removal helps most.
    views: names of the cameras to check (default all masked ones); all masked cameras carve.
    robust: an int k, as :func:`shape_transfer`: a point is carved only where more than k
        sources say background (0: the exact hull); or ``"views"``, the per-view rule: the views
        :func:`flag_views` finds (with ``budget``) carve nothing, every other view carves as in
        the exact hull. Flagged views are still checked; their results say ``left_out``.
    in_image: camera name -> (H, W) bool, the pixels that are image, for views that are crops
        reaching past their image (``crossview.geometry.roi.crop_in_image``). Padding is no
        evidence (docs/architecture.md): as a source it carves nothing, as a target it is not counted.
        Default: every pixel is image.
    Returns one :class:`ViewCheck` per checked camera, in ``cameras`` order.
    """
    import numpy as np
    import torch

    from crossview.geometry.hull import binary_hull
    from crossview.geometry.transfer import leave_out_sources

    check_robust_rule(robust)
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    if not 0.0 <= threshold <= 1.0:
        raise ValueError(f"threshold: expected a share in [0, 1], got {threshold}")
    masked, maps = source_maps(cameras, masks, in_image)
    say = progress or (lambda _msg: None)
    if views is not None:
        unknown = sorted(set(views) - set(maps))
        if unknown:
            raise ValueError(f"views: no masked camera named {unknown}")
    flagged: tuple[str, ...] = ()
    if robust == VIEWS_RULE:
        flagged = flag_views(masked, masks, roi, method=method, tolerance_px=tolerance_px, threshold=threshold,
                             budget=budget, in_image=in_image, progress=say)
        say(f"per-view rule: left out as sources: {', '.join(flagged) or 'none'}")
        robust = 0
    targets = [c for c in masked if views is None or c.name in views]
    results = []
    for k, target in enumerate(targets):
        sources = [c for c in masked if c.name != target.name]
        stack = leave_out_sources(torch.from_numpy(np.stack([maps[c.name] for c in sources])),
                                  [c.name in flagged for c in sources])
        hull = binary_hull(target, sources, stack, roi, method=method, tolerance_px=tolerance_px,
                           robust=robust).numpy()
        valid = None if in_image is None else in_image.get(target.name)
        mask = np.asarray(masks[target.name]).astype(bool)
        cover, excess = cover_and_excess(mask, hull, valid)
        if valid is not None:
            mask = mask & np.asarray(valid, dtype=bool)
        passed = not math.isnan(cover) and cover >= threshold
        culprit = best_cover = None
        if find_culprits and not passed and not math.isnan(cover):
            culprit, best_cover = find_culprit(target, sources, stack, mask, roi, method, tolerance_px, robust,
                                               valid)
        results.append(ViewCheck(target.name, int(mask.sum()), cover, excess, passed, culprit, best_cover,
                                 target.name in flagged))
        say(f"[{k + 1}/{len(targets)}] {target.name}: cover {cover:.4f}"
            + (f", culprit {culprit}" if culprit else ""))
    return results


def check_robust_rule(robust) -> None:
    """``robust`` must be a count of sources >= 0 (bool refused) or ``"views"``."""
    if robust == VIEWS_RULE:
        return
    if isinstance(robust, bool) or not isinstance(robust, int) or robust < 0:
        raise ValueError(f"robust: expected a number of sources >= 0 or {VIEWS_RULE!r}, got {robust!r}")


def source_maps(cameras: Sequence[Camera], masks: Mapping[str, np.ndarray],
                in_image: Mapping[str, np.ndarray] | None) -> tuple[list[Camera], dict[str, np.ndarray]]:
    """The masked cameras, and their masks as sources: bool, True on padding (no evidence)."""
    import numpy as np

    masked = [c for c in cameras if masks.get(c.name) is not None]
    if len(masked) < 2:
        raise ValueError(f"masks: need masks of at least two cameras, got {len(masked)}")
    maps = {}
    for cam in masked:
        m = np.asarray(masks[cam.name]).astype(bool)
        if m.shape != (cam.height, cam.width):
            raise ValueError(f"masks[{cam.name!r}]: is {m.shape[1]}x{m.shape[0]}, camera is "
                             f"{cam.width}x{cam.height}")
        if in_image is not None and in_image.get(cam.name) is not None:
            # A source that holds True does not carve, exactly as outside its map.
            m = m | ~np.asarray(in_image[cam.name], dtype=bool)
        maps[cam.name] = m
    return masked, maps


def flag_views(cameras: Sequence[Camera], masks: Mapping[str, np.ndarray], roi, *,
               method: str = "rectified", tolerance_px: float = 0.0, threshold: float = DEFAULT_THRESHOLD,
               budget: int | None = None, in_image: Mapping[str, np.ndarray] | None = None,
               progress: Callable[[str], None] | None = None) -> tuple[str, ...]:
    """The views whose masks or calibration carve the other views' masks: the per-view rule.

    Rounds, each on the views not flagged yet (at least three): check every one of them against
    the hull of the others (as :func:`check_rig`); if every cover reaches ``threshold`` (they
    agree), stop. Otherwise every failing target t blames the sources that carve its mask alone:
    ``explained[t][s]``, the share of t's missing pixels (eroded mask outside the hull) whose
    ray has a point carved by s and no other source (leaving s out would give the pixel back;
    :func:`sole_carvers`). The source with the largest sum of shares is flagged if two targets
    blame it (share >= ``MIN_EXPLAINED``), or one target that it does not blame back; else stop.
    At most ``budget`` views are flagged (default: a third of the masked views).

    Why a source, and why this vote: a wrong mask (cut) or a wrong camera carves the subject away
    in the views it disagrees with, so their misses point at it. A view whose OWN mask holds too
    much (a backdrop fold) fails as a target, but no single source explains its miss (several
    carve it), and it carves nothing itself: it is not flagged. Two views that blame each other
    and no one else say nothing about which is wrong: nothing is flagged. A view blamed by one
    target that it does not blame back is taken to be the wrong one: it carves a view that all
    the other views let be.

    On an exact rig every view passes in the first round: nothing is flagged, and the transfer
    with no source left out is the exact one. Cost: two transfers per view and round (no
    leave-one-out hulls). Arguments as :func:`check_rig`. Returns the flagged views' names in
    the order they were flagged.
    """
    import numpy as np

    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    masked, maps = source_maps(cameras, masks, in_image)
    if budget is None:
        budget = len(masked) // 3
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 0:
        raise ValueError(f"budget: expected a number of views >= 0, got {budget!r}")
    say = progress or (lambda _msg: None)
    flagged: list[str] = []
    while len(flagged) < budget:
        active = [c for c in masked if c.name not in flagged]
        if len(active) < 3:
            break
        explained: dict[str, dict[str, float]] = {}
        for target in active:
            sources = [c for c in active if c.name != target.name]
            valid = None if in_image is None else in_image.get(target.name)
            mask = np.asarray(masks[target.name]).astype(bool)
            hull, carvers = sole_carvers(target, sources, [maps[c.name] for c in sources], roi, method, tolerance_px)
            cover, _ = cover_and_excess(mask, hull, valid)
            if math.isnan(cover) or cover >= threshold:
                continue
            if valid is not None:
                mask = mask & np.asarray(valid, dtype=bool)
            core = erode_one_pixel(mask) & (True if valid is None else np.asarray(valid, dtype=bool))
            missed = core & ~hull
            explained[target.name] = {c.name: float(carvers[j][missed].mean()) for j, c in enumerate(sources)}
        if not explained:
            break
        score = {c.name: sum(e.get(c.name, 0.0) for e in explained.values()) for c in active}
        worst = max(score, key=lambda name: score[name])  # the first of equals: views in rig order
        blamers = [t for t, e in explained.items() if e.get(worst, 0.0) >= MIN_EXPLAINED]
        mutual = [t for t in blamers if explained.get(worst, {}).get(t, 0.0) >= MIN_EXPLAINED]
        say(f"per-view rule, round {len(flagged) + 1}: {len(explained)} of {len(active)} views below "
            f"{threshold:g}; {worst} explains {score[worst]:.2f} of their misses, blamed by {len(blamers)}"
            + (f" (mutually by {', '.join(mutual)})" if mutual else ""))
        if not (len(blamers) >= MIN_BLAMERS or (len(blamers) == 1 and not mutual)):
            break
        flagged.append(worst)
    return tuple(flagged)


def sole_carvers(target: Camera, sources: Sequence[Camera], source_masks: Sequence[np.ndarray], roi,
                 method: str, tolerance_px: float) -> tuple[np.ndarray, list[np.ndarray]]:
    """The binary hull in ``target`` (H, W) bool, and per source the pixels it carves alone.

    ``carvers[j][x]``: some point of x's ray is carved by source j and by no other source, so
    that leaving j out would put x in the hull (only for x outside the hull). Found with two
    transfers instead of one per source: each source's background is given a weight w_j in
    [0.6, 0.7) instead of 0, so a point's product is 1 (in the hull), w_j (carved by j alone) or
    below 0.49 (by two or more); the ray's max is then 1, or the w_j of one sole carver. The
    transfer's max names one sole carver per ray, the one of largest weight, so the weights
    are given in both orders and both winners count: the credit goes to at most two of a
    pixel's sole carvers (leave-one-out hulls would find them all, at a transfer per source).
    The hull is exactly :func:`binary_hull`'s (the same plan; a sample's product is 1 iff all
    its factors are).
    """
    import numpy as np
    import torch

    from crossview.geometry.transfer import shape_transfer

    n = len(sources)
    stack = torch.from_numpy(np.stack([np.asarray(m, dtype=bool) for m in source_masks]))
    weights = 0.6 + 0.1 * torch.arange(n, dtype=torch.float64) / n  # distinct, every pair below 0.6
    hull, carvers = None, [np.zeros((target.height, target.width), dtype=bool) for _ in range(n)]
    for order in (weights, weights.flip(0)):
        maps = torch.where(stack, torch.ones((), dtype=torch.float64), order[:, None, None])
        with torch.no_grad():
            value = shape_transfer(target, sources, maps, roi, method=method, tolerance_px=tolerance_px).numpy()
        hull = value >= 1.0
        alone = (value >= 0.6) & ~hull
        # The winner's value is exactly one w_j (a product of ones and one weight).
        which = np.abs(value[..., None] - order.numpy()).argmin(-1)
        for j in range(n):
            carvers[j] |= alone & (which == j)
    return hull, carvers


def find_culprit(target: Camera, sources: Sequence[Camera], stack: torch.Tensor, mask: np.ndarray,
                 roi, method: str, tolerance_px: float, robust: int = 0,
                 in_image: np.ndarray | None = None) -> tuple[str, float]:
    """The source whose removal raises ``target``'s cover the most, and that cover.

    Removing source j is setting its map to all foreground: the transfer's factor for j is then
    1 everywhere, exactly as if j were not a source. All n leave-one-out hulls go through one
    batched transfer, (n, n, H, W).
    """
    import numpy as np
    import torch

    from crossview.geometry.hull import binary_hull

    n = len(sources)
    batch = stack.unsqueeze(0).repeat(n, 1, 1, 1)
    batch[torch.arange(n), torch.arange(n)] = True
    hulls = binary_hull(target, sources, batch, roi, method=method, tolerance_px=tolerance_px,
                        robust=robust).numpy()
    covers = [cover_and_excess(mask, h, in_image)[0] for h in hulls]
    best = int(np.argmax(covers))
    return sources[best].name, float(covers[best])


def format_table(results: Sequence[ViewCheck], threshold: float, robust: int | str = 0) -> str:
    """The per-view table printed by ``crossview check``; its last line names a robust hull."""
    name_w = max(6, *(len(r.camera) for r in results))
    lines = [f"{'camera':<{name_w}}  {'mask px':>8}  {'cover':>7}  {'excess':>7}  verdict"]
    for r in results:
        verdict = r.verdict
        if verdict == "LOW COVER":
            verdict += (f" (< {threshold:g}): calibration or mask of this view or of the views that "
                        f"carve it disagree")
            if r.culprit and r.cover_without_culprit >= threshold:
                verdict += (f"; carved away by {r.culprit} (cover {r.cover_without_culprit:.4f} without it): "
                            f"check its mask and calibration")
            elif r.culprit:
                verdict += (f"; no single source explains it (without {r.culprit}: "
                            f"{r.cover_without_culprit:.4f}): suspect this view's own mask or calibration")
        if r.left_out:
            verdict += "; LEFT OUT as a source: it carves the others' masks, check its mask and calibration"
        lines.append(f"{r.camera:<{name_w}}  {r.mask_pixels:>8d}  {r.cover:>7.4f}  {r.excess:>7.4f}  {verdict}")
    failed = sum(not r.passed for r in results)
    if robust == VIEWS_RULE:
        left_out = [r.camera for r in results if r.left_out]
        rule = (f"; per-view rule: {len(left_out)} view(s) left out as sources"
                + (f": {', '.join(left_out)}" if left_out else ""))
    elif robust:
        rule = f"; robust hull: a point is carved only where more than {robust} sources say background"
    else:
        rule = ""
    lines.append(f"{len(results) - failed}/{len(results)} views pass (cover >= {threshold:g}{rule})")
    return "\n".join(lines)
