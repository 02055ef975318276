"""The calibration check's search: per ray, in one pass, the binary hull and its sole carvers.

``crossview check`` (crossview/check.py) asks three things of binary masks, all from the same
ray plans as :func:`crossview.geometry.hull.binary_hull`:

* the hull (a ray is in it when some sample is carved by at most ``robust`` sources),
* for a view that fails, the hull with each source left out in turn (``find_culprit``): the old
  code ran one transfer per source, a batch of n maps of n sources,
* for the per-view rule, the sources that carve a missed pixel's ray alone (``sole_carvers``):
  the old code ran two transfers of weighted maps.

On binary maps all three follow from one count per sample: how many sources carve it (their
conservative read, the transfer's, is 0; ``"carves"`` below). The ray is in the hull iff some
sample has at most ``robust`` carvers, and, for a ray outside the hull, leaving source j out puts
it in iff some sample has exactly ``robust + 1`` carvers, j among them: source j is then one of
the ray's *sole carvers* (with robust 0: the only source that carves that sample). One pass over
the samples (n reads each, as one transfer) gives the hull and every sole carver, where the old
code paid n + 1 transfers for the culprit and 2 for the rule. The results are the transfer's,
bitwise: the same plan (:func:`plan_of`), the same sample positions and the same conservative
reads (:func:`_carves`, the arithmetic of the compiled search's read), only counted instead of
multiplied; tests/crossview/test_check_search.py compares them with ``binary_hull`` and the
weighted transfers on rigs with wrong masks and calibrations, both methods, tolerance and robust.

Why counting is exact: a binary map's conservative read is 0 or 1 (the largest of four 0/1
pixels), a product of 0/1 factors is 1 iff no factor is 0, and the robust product (the k smallest
factors left out) is 1 iff at most k are 0. The tolerance's max-pool keeps maps binary.

Only the pixels the check reads are searched (``pixels``): the cover reads the hull on the
mask's core only, and the rule's blame reads sole carvers on the missed pixels only, so most
rays of a round of the per-view rule are never sampled.
"""
from __future__ import annotations

from typing import Sequence

import numba
import numpy as np
import torch

from crossview.geometry.camera import Camera
from crossview.geometry.sampling import MIN_DEPTH, roi_bounds
from crossview.geometry.transfer import dilate_maps
from crossview.geometry.transfer.compiled import conservative_table
from crossview.geometry.transfer.direct import direct_plan
from crossview.geometry.transfer.plans import PlanCache, RayPlan
from crossview.geometry.transfer.rectified import rectified_plan

class CarveTables:
    """Each view's conservative "carves" table, built once per check and read by every target.

    maps: name -> (H, W) bool source map (True: foreground or no evidence), all of one size.
    Entry ``[floor(v) + 1, floor(u) + 1]`` of a view's (H+1) x (W+1) table is 1 where the
    transfer's conservative read of the (tolerance-dilated) map at (u, v) is 0, the same table
    :func:`crossview.geometry.transfer.compiled.conservative_table` builds for every call.
    """

    def __init__(self, maps: dict[str, np.ndarray], tolerance_px: float):
        names = list(maps)
        stack = torch.from_numpy(np.stack([np.asarray(maps[n], dtype=bool) for n in names])).to(torch.float32)
        H, W = stack.shape[-2:]
        dilated = dilate_maps(stack[None], tolerance_px)
        table = conservative_table(dilated)[0, :-1].reshape(len(names), (H + 1) * (W + 1))
        self.carves = (table == 0).numpy().astype(np.uint8)
        self.index = {name: i for i, name in enumerate(names)}
        self.height, self.width = int(H), int(W)


def plan_of(method: str, target: Camera, sources: Sequence[Camera], roi, dtype, *,
            pieces: PlanCache | None = None) -> RayPlan:
    """The ray plan ``shape_transfer`` searches (``transfer.api.plan_for``: rectified, falling
    back to direct), built here instead of through ``PLAN_CACHE``: the check builds each plan
    once per round, would only evict training's plans, and builds them in several threads.

    pieces: the check's own cache of rectified plans' per-source pieces
    (:func:`rectified_plan`'s ``pieces``), kept through the per-view rule's rounds: a round's
    source sets are the last round's less the flagged view, so its plans reuse them (the same
    plans, bitwise)."""
    lo, hi = roi_bounds(roi)
    if method == "rectified":
        plan = rectified_plan(target, list(sources), lo, hi, dtype, "cpu", pieces=pieces)
        if plan is not None:
            return plan
    # direct_plan composes cached pieces (PIECE_CACHE, thread-safe: plans.PlanCache); rectified_plan is pure.
    return direct_plan(target, list(sources), lo, hi, dtype, "cpu")


def hull_and_sole(tables: CarveTables, plan: RayPlan, target: Camera, sources: Sequence[Camera], *,
                  left_out: Sequence[bool] | None = None, robust: int = 0,
                  pixels: np.ndarray | None = None, sole_pixels: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray | None]:
    """The binary hull of ``plan``'s target and, per source, the pixels it carves alone.

    plan: from :func:`plan_of` for (target, sources); left_out: sources that carve nothing (their
    maps as ``leave_out_sources`` sets them, to 1; the plan keeps them). pixels: (H_t, W_t) bool,
    the target pixels to search (default all; the others come back False). sole_pixels: where to
    find sole carvers (default none); only pixels outside the hull have any.
    Returns hull (H_t, W_t) bool, ``binary_hull``'s on ``pixels``; and sole (n, H_t, W_t) bool
    (None without ``sole_pixels``): ``sole[j, x]``, x is outside the hull and leaving source j
    out would put it in.
    """
    n = len(sources)
    P = plan.pixels
    rays = plan.rays.numpy()
    want = np.ones(rays.shape[0], bool) if pixels is None else np.asarray(pixels, bool).reshape(-1)[rays]
    wanted_sole = (np.zeros(rays.shape[0], bool) if sole_pixels is None
                   else np.asarray(sole_pixels, bool).reshape(-1)[rays])
    keep = want | wanted_sole
    pick = np.nonzero(keep)[0]
    np_dtype = np.float32 if plan.first.dtype == torch.float32 else np.float64
    active = np.ones(n, np.bool_) if left_out is None else ~np.asarray(left_out, bool)
    blocks = np.array([tables.index[c.name] for c in sources], np.int64)
    counts = plan.counts.numpy()[pick].astype(np.int64)
    hull_r = np.zeros(pick.shape[0], np.bool_)
    sole_r = np.zeros((pick.shape[0], n), np.bool_)
    if pick.shape[0]:
        H, W = tables.height, tables.width
        consts = np.array([MIN_DEPTH, -0.5, W - 0.5, H - 0.5], dtype=np_dtype)
        ks = np.arange(int(counts.max()) + 1, dtype=np_dtype)
        _hull_and_sole_kernel(tables.carves, blocks, active, W + 1,
                              np.ascontiguousarray(plan.a.numpy()[:, pick]), np.ascontiguousarray(plan.b.numpy()[:, pick]),
                              plan.first.numpy()[pick], plan.step.numpy()[pick], counts, ks, consts, int(robust),
                              wanted_sole[pick], hull_r, sole_r)
    hull = np.zeros(P, bool)
    hull[rays[pick]] = hull_r
    if pixels is not None:
        hull &= np.asarray(pixels, bool).reshape(-1)
    shape = (target.height, target.width)
    sole = None
    if sole_pixels is not None:
        sole = np.zeros((n, P), bool)
        sole[:, rays[pick]] = sole_r.T
    return hull.reshape(shape), None if sole is None else sole.reshape(n, *shape)


@numba.njit(inline="always", error_model="numpy")
def _carves(row, ax, ay, az, bx, by, bz, t, min_depth, lo, u_hi, v_hi, row_step):
    """1 where the source carves the ray point of parameter t: inside its map and its conservative
    read 0. The arithmetic of the compiled search's read (compiled._read): x = a + t b, u = x / z,
    the same inside test; the entry [floor(v) + 1, floor(u) + 1] in integers (the compiled search's
    float indices are exact integers where it runs)."""
    x = ax + t * bx
    y = ay + t * by
    z = az + t * bz
    u = x / z
    v = y / z
    inside = (z > min_depth) & (u >= lo) & (u <= u_hi) & (v >= lo) & (v <= v_hi)
    uu = u if inside else lo
    vv = v if inside else lo
    index = (np.int64(np.floor(vv)) + 1) * row_step + np.int64(np.floor(uu)) + 1
    return row[index] if inside else np.uint8(0)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _hull_and_sole_kernel(carves, blocks, active, row_step, a, b, first, step, counts, ks, consts, robust, want_sole,
                          hull, sole):
    """Per ray r: hull[r] (some sample carved by <= robust active sources) and, where want_sole[r]
    and not hull[r], sole[r, i] (some sample carved by exactly robust + 1 active sources, i one).

    carves (m, (H+1)(W+1)) uint8; blocks (n,) each source's row of carves; active (n,) bool;
    a, b (n, R, 3); first, step (R,); counts (R,) int64; ks (K,) = 0, 1, ... in the plan's dtype;
    consts = [MIN_DEPTH, -0.5, W - 0.5, H - 0.5] in the plan's dtype. nogil: the check runs targets
    in threads.

    Sample by sample, each counted only as far as the answer needs: a ray stops at its first
    sample in the hull, a sample at its (robust + 1)-th carver (robust + 2 when looking for sole
    carvers). Most samples of a background ray are carved by one of the first sources read, so a
    ray costs a few reads per sample instead of n (measured 4.7x faster than counting every
    source of every sample: 74 ms against 347 ms for one 39-source hull of benchmarks/check/speed.py's rig,
    machine shared); what exists does not depend on the order read.
    """
    min_depth, lo, u_hi, v_hi = consts[0], consts[1], consts[2], consts[3]
    n = blocks.shape[0]
    carvers = np.empty(robust + 2, np.int64)
    for r in range(counts.shape[0]):
        c, first_r, step_r = counts[r], first[r], step[r]
        inside_hull = False
        for k in range(c):
            t = first_r + step_r * ks[k]
            z = 0
            for i in range(n):
                if active[i] and _carves(carves[blocks[i]], a[i, r, 0], a[i, r, 1], a[i, r, 2], b[i, r, 0], b[i, r, 1],
                                         b[i, r, 2], t, min_depth, lo, u_hi, v_hi, row_step):
                    z += 1
                    if z > robust:
                        break
            if z <= robust:
                inside_hull = True
                break
        hull[r] = inside_hull
        if inside_hull or not want_sole[r]:
            continue
        for k in range(c):
            t = first_r + step_r * ks[k]
            z = 0
            for i in range(n):
                if active[i] and _carves(carves[blocks[i]], a[i, r, 0], a[i, r, 1], a[i, r, 2], b[i, r, 0], b[i, r, 1],
                                         b[i, r, 2], t, min_depth, lo, u_hi, v_hi, row_step):
                    carvers[z] = i
                    z += 1
                    if z > robust + 1:
                        break
            if z == robust + 1:
                for j in range(z):
                    sole[r, carvers[j]] = True
