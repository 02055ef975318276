"""Check a rig's calibration against its masks: is every view's mask inside the others' hull?

:func:`check_rig` transfers the other cameras' masks into each camera with a mask in the frame
(shape transfer of binary masks: the visual hull seen from that view, paper Eq. sfs) and scores
the view with :func:`cover_and_excess`. A right calibration with right masks gives a hull that
contains the view's own mask, cover 1; what low cover and high excess tell a user is said by
``crossview check --help`` (crossview/commands/check.py).

With ``--robust K`` the hull is the robust one (a point is carved only where more than K of the
other views say background, :func:`crossview.geometry.shape_transfer`'s ``robust``): one bad
view then no longer fails the views it carves, and training's bounds use the same rule when the
spec's ``transfer_robust`` is K. That pointwise rule cannot tell "carved by one source" from
"one bad source", so it also loosens the hull of an exact rig. ``--robust views`` is the per-view
rule (:func:`flag_views`): the views that carve the others' masks are found from the masks and
the calibration themselves and left out as sources (they are still checked, against the others);
on an exact rig nothing is flagged and the hull is the exact one.

Pixels that are no image (a training crop's padding beyond its image, ``--crops``; the corners an
undistorted view read from outside its original) are no evidence (docs/architecture.md): given as
``in_image``, they carve nothing as a source and are not counted in a target.

For a view with low cover the check also names its culprit: the source whose removal (its map
set to "not carved") raises the cover the most, with the cover then reached.

The command, `crossview check`, is crossview/commands/check.py.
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


def first_frame_with_two_masks(mask_frames: Iterable[int], what: str) -> int:
    """The frame to check when none is named: the first frame with masks of two or more cameras.

    ``mask_frames`` holds the frame of every mask (one entry per camera and frame); ValueError
    naming ``what`` when no frame has two. ``crossview check`` and the service's check use it.
    """
    counts: dict[int, int] = {}
    for frame in mask_frames:
        counts[frame] = counts.get(frame, 0) + 1
    frames = sorted(f for f, n in counts.items() if n >= 2)
    if not frames:
        raise ValueError(f"{what}: no frame has masks of two or more cameras")
    return frames[0]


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


def working_views(cameras: Sequence[Camera], masks: Mapping[str, np.ndarray], size: tuple[int, int],
                  ignore: Mapping[str, np.ndarray | None] | None = None,
                  ) -> tuple[list[Camera], dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The views as the check takes them: undistorted, scaled to ``size``, and where they are image.

    cameras: the rig's cameras (distortion allowed); masks: name -> (H, W) mask at the camera's
    own size, for the cameras to use. Returns (pinhole cameras at ``size``, name -> bool mask,
    name -> bool in_image for each distorted view). Masks are undistorted as training undistorts
    at load (crossview.train.data), and where undistortion read from outside the original image
    there is no evidence (docs/architecture.md): ``in_image`` is False there, so as a source it carves
    nothing. One rule for every check: ``crossview check`` and the service's rig check both
    call this. ``ignore``: name -> (H, W) bool, a view's ignored pixels (docs/training.md
    "Ignored pixels"): like undistortion fill they are not ``in_image``, so they neither carve
    as a source nor count in a checked view.
    """
    import numpy as np

    from crossview.datasets.middlebury import resize_view

    views, out_masks, in_image = [], {}, {}
    for cam in cameras:
        if masks.get(cam.name) is None:
            continue
        mask, pinhole = cam.undistort_mask(np.asarray(masks[cam.name]).astype(np.uint8))
        small, out_masks[cam.name] = resize_view(pinhole, mask > 0, size, mask=True)
        if not cam.is_pinhole:
            in_image[cam.name] = resize_view(pinhole, cam.undistorted_in_image(), size, mask=True)[1]
        ignored = None if ignore is None else ignore.get(cam.name)
        if ignored is not None and np.asarray(ignored).any():
            ignored = cam.undistort_mask(np.asarray(ignored).astype(np.uint8))[0] > 0
            known = ~resize_view(pinhole, ignored, size, mask=True)[1]
            in_image[cam.name] = known if cam.name not in in_image else in_image[cam.name] & known
        views.append(small)
    return views, out_masks, in_image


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
              budget: int | None = None, threads: int | None = None) -> list[ViewCheck]:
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
    threads: targets checked at once (default ``torch.get_num_threads()``, the cores unless
        OMP_NUM_THREADS says otherwise); the results and the progress messages do not depend on it.
    Returns one :class:`ViewCheck` per checked camera, in ``cameras`` order.

    How (crossview/check_search.py): each view's table is built once; per target one search of
    the hull's plan gives the hull and every source's "leave it out" pixels (the culprit), where
    the culprit once cost a transfer per source.
    """
    check_robust_rule(robust)
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    if not 0.0 <= threshold <= 1.0:
        raise ValueError(f"threshold: expected a share in [0, 1], got {threshold}")
    views_ = _Views(cameras, masks, in_image, roi, method, tolerance_px)
    say = progress or (lambda _msg: None)
    if views is not None:
        unknown = sorted(set(views) - set(views_.maps))
        if unknown:
            raise ValueError(f"views: no masked camera named {unknown}")
    flagged: tuple[str, ...] = ()
    if robust == VIEWS_RULE:
        flagged = _flag_rounds(views_, threshold, budget, say, threads)
        say(f"per-view rule: left out as sources: {', '.join(flagged) or 'none'}")
        robust = 0
    targets = [c for c in views_.masked if views is None or c.name in views]

    def check_one(target: Camera) -> ViewCheck:
        import torch

        from crossview.check_search import hull_and_sole, plan_of

        sources = [c for c in views_.masked if c.name != target.name]
        core = views_.core[target.name]
        plan = plan_of(method, target, sources, roi, torch.float32)  # binary_hull's: bool maps as float32
        hull, sole = hull_and_sole(views_.tables, plan, target, sources, left_out=[c.name in flagged for c in sources],
                                   robust=robust, sole_pixels=core if find_culprits else None)
        valid = views_.valid[target.name]
        cover, excess = cover_and_excess(views_.mask[target.name], hull, valid)
        passed = not math.isnan(cover) and cover >= threshold
        culprit = best_cover = None
        if find_culprits and not passed and not math.isnan(cover):
            culprit, best_cover = _culprit(sources, hull, sole, views_.mask_in_image[target.name], valid)
        return ViewCheck(target.name, int(views_.mask_in_image[target.name].sum()), cover, excess, passed, culprit,
                         best_cover, target.name in flagged)

    results = []
    for k, result in enumerate(in_order(check_one, targets, threads)):
        results.append(result)
        say(f"[{k + 1}/{len(targets)}] {result.camera}: cover {result.cover:.4f}"
            + (f", culprit {result.culprit}" if result.culprit else ""))
    return results


def in_order(work: Callable, items: Sequence, threads: int | None) -> Iterable:
    """``work(item)`` for each item, yielded in order, ``threads`` at a time (default: torch's).

    The check's searches (numba, nogil) and plans (torch) release the GIL, so two targets run on
    two cores; each result is the same as in one thread (targets share only read-only tables).
    """
    import torch

    threads = torch.get_num_threads() if threads is None else threads
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads: expected a number >= 1, got {threads!r}")
    if threads == 1 or len(items) < 2:
        for item in items:
            yield work(item)
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=min(threads, len(items)), thread_name_prefix="crossview-check") as pool:
        yield from pool.map(work, items)


class _Views:
    """What the check reads of each masked view, computed once for all targets and rounds: its
    source map and table (:class:`crossview.check_search.CarveTables`), its mask, where it is
    image, and its core (the mask inside the image eroded by one pixel: what the cover reads)."""

    def __init__(self, cameras, masks, in_image, roi, method, tolerance_px):
        import numpy as np

        from crossview.check_search import CarveTables

        self.masked, self.maps = source_maps(cameras, masks, in_image)
        self.roi, self.method, self.tolerance_px = roi, method, tolerance_px
        self.tables = CarveTables(self.maps, tolerance_px)
        self.mask, self.valid, self.mask_in_image, self.core = {}, {}, {}, {}
        for cam in self.masked:
            mask = np.asarray(masks[cam.name]).astype(bool)
            valid = None if in_image is None else in_image.get(cam.name)
            valid = None if valid is None else np.asarray(valid, dtype=bool)
            inside = mask if valid is None else mask & valid
            core = erode_one_pixel(inside)
            if valid is not None:
                core &= valid
            self.mask[cam.name], self.valid[cam.name] = mask, valid
            self.mask_in_image[cam.name], self.core[cam.name] = inside, core


def _culprit(sources: Sequence[Camera], hull: np.ndarray, sole: np.ndarray, mask: np.ndarray,
             in_image: np.ndarray | None) -> tuple[str, float]:
    """The source whose removal raises the cover the most, and that cover (as :func:`find_culprit`).

    Without source j the hull is ``hull | sole[j]`` on the core (the cover reads nothing else).
    """
    import numpy as np

    covers = [cover_and_excess(mask, hull | sole[j], in_image)[0] for j in range(len(sources))]
    best = int(np.argmax(covers))
    return sources[best].name, float(covers[best])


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
               progress: Callable[[str], None] | None = None, threads: int | None = None) -> tuple[str, ...]:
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
    with no source left out is the exact one. Cost: one search per view and round, of the rays
    of its mask's core only (the cover and the blame read nothing else), against tables built
    once (crossview/check_search.py; the first version ran two weighted transfers of every ray).
    Arguments as :func:`check_rig`. Returns the flagged views' names in the order they were flagged.
    """
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    views_ = _Views(cameras, masks, in_image, roi, method, tolerance_px)
    return _flag_rounds(views_, threshold, budget, progress or (lambda _msg: None), threads)


def _flag_rounds(views_: _Views, threshold: float, budget: int | None, say: Callable[[str], None],
                 threads: int | None) -> tuple[str, ...]:
    """:func:`flag_views`' rounds on views whose tables are built."""
    import numpy as np
    import torch

    from crossview.check_search import hull_and_sole, plan_of
    from crossview.geometry.transfer.plans import PlanCache

    masked = views_.masked
    if budget is None:
        budget = len(masked) // 3
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 0:
        raise ValueError(f"budget: expected a number of views >= 0, got {budget!r}")
    flagged: list[str] = []
    # Rectified plans' per-source speed bounds, shared by the rounds (plan_of's pieces); this
    # call's own, thread-safe cache, freed with it (PLAN_CACHE is left to training's plans).
    pieces = PlanCache(max_bytes=256 * 2**20, max_entries=2**16)
    while len(flagged) < budget:
        active = [c for c in masked if c.name not in flagged]
        if len(active) < 3:
            break

        def blame(target: Camera) -> dict[str, float] | None:
            """The shares of target's missed pixels each source carves alone; None if it passes."""
            core = views_.core[target.name]
            if not core.any():
                return None  # cover NaN: an empty mask blames no one
            sources = [c for c in active if c.name != target.name]
            # float64: the plan of sole_carvers' weighted transfers, the rule's first version.
            plan = plan_of(views_.method, target, sources, views_.roi, torch.float64, pieces=pieces)
            hull, sole = hull_and_sole(views_.tables, plan, target, sources, pixels=core, sole_pixels=core)
            cover, _ = cover_and_excess(views_.mask[target.name], hull, views_.valid[target.name])
            if math.isnan(cover) or cover >= threshold:
                return None
            carvers = credited(sole)
            missed = core & ~hull
            return {c.name: float(carvers[j][missed].mean()) for j, c in enumerate(sources)}

        explained: dict[str, dict[str, float]] = {}
        for target, shares in zip(active, in_order(blame, active, threads)):
            if shares is not None:
                explained[target.name] = shares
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


def credited(sole: np.ndarray) -> np.ndarray:
    """Of each pixel's sole carvers (``sole`` (n, H, W) bool), the first and the last in source order.

    The rule's blame credits at most two sole carvers per pixel: its first version found them as
    the winners of two transfers of weighted maps (:func:`sole_carvers`), whose winners are the
    sole carvers of largest and of smallest weight, the last and the first. Kept, so that the
    rule flags exactly what it flagged.
    """
    import numpy as np

    n = sole.shape[0]
    first = sole.argmax(0)
    last = n - 1 - sole[::-1].argmax(0)
    index = np.arange(n)[:, None, None]
    return sole & ((index == first) | (index == last))


def sole_carvers(target: Camera, sources: Sequence[Camera], source_masks: Sequence[np.ndarray], roi,
                 method: str, tolerance_px: float) -> tuple[np.ndarray, list[np.ndarray]]:
    """The binary hull in ``target`` (H, W) bool, and per source the pixels it carves alone.

    ``carvers[j][x]``: some point of x's ray is carved by source j and by no other source, so
    that leaving j out would put x in the hull (only for x outside the hull). The first version
    found them with two transfers: each source's background given a weight w_j in [0.6, 0.7)
    instead of 0, so a point's product is 1 (in the hull), w_j (carved by j alone) or below 0.49
    (by two or more); the ray's max then names one sole carver, the one of largest weight, and
    the weights given in both orders name the last and the first in source order: the credit
    goes to at most two of a pixel's sole carvers. That is what this returns (:func:`credited`),
    from one search that counts carvers (crossview/check_search.py), on the plan of those float64
    transfers. The hull is that plan's binary hull.
    """
    import numpy as np
    import torch

    from crossview.check_search import CarveTables, hull_and_sole, plan_of

    names = [f"s{j}" for j in range(len(sources))]  # source names need not be unique here
    tables = CarveTables({name: np.asarray(m, dtype=bool) for name, m in zip(names, source_masks)}, tolerance_px)
    renamed = [c.replace(name=name) for c, name in zip(sources, names)]
    plan = plan_of(method, target, sources, roi, torch.float64)
    everywhere = np.ones((target.height, target.width), bool)
    hull, sole = hull_and_sole(tables, plan, target, renamed, sole_pixels=everywhere)
    carvers = credited(sole)
    return hull, [carvers[j] for j in range(len(sources))]


def find_culprit(target: Camera, sources: Sequence[Camera], stack: torch.Tensor, mask: np.ndarray,
                 roi, method: str, tolerance_px: float, robust: int = 0,
                 in_image: np.ndarray | None = None) -> tuple[str, float]:
    """The source whose removal raises ``target``'s cover the most, and that cover.

    Removing source j is setting its map to all foreground: the transfer's factor for j is then
    1 everywhere, exactly as if j were not a source. The first version ran all n leave-one-out
    hulls as one batched transfer, (n, n, H, W); one search that counts carvers gives the same
    hulls on the mask's core (crossview/check_search.py), all the cover reads.
    """
    import numpy as np
    import torch

    from crossview.check_search import CarveTables, hull_and_sole, plan_of

    names = [f"s{j}" for j in range(len(sources))]
    maps = torch.as_tensor(stack).numpy().astype(bool)
    tables = CarveTables(dict(zip(names, maps)), tolerance_px)
    renamed = [c.replace(name=name) for c, name in zip(sources, names)]
    mask = np.asarray(mask, dtype=bool)
    valid = None if in_image is None else np.asarray(in_image, dtype=bool)
    inside = mask if valid is None else mask & valid
    core = erode_one_pixel(inside) & (True if valid is None else valid)
    plan = plan_of(method, target, sources, roi, torch.float32)
    hull, sole = hull_and_sole(tables, plan, target, renamed, robust=robust, sole_pixels=core)
    name, cover = _culprit(renamed, hull, sole, mask, valid)
    return sources[names.index(name)].name, cover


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
