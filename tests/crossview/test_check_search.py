"""The fast calibration check (crossview/check.py on crossview/check_search.py) prints exactly the
table of the check before issue 24 (tests/crossview/check_reference.py, which runs the transfer:
a hull per target, n leave-one-out hulls per failing target, two weighted transfers per target
and round of the per-view rule).

On small handheld rigs with wrong calibrations (1 degree) and cut masks, where views fail, have
culprits and get flagged: plain, ``robust="views"``, pointwise robust 1, a tolerance, both
methods; one thread and two. Plus the pieces: the one-pass hull is ``binary_hull``'s on every
pixel, and sole_carvers / find_culprit are the old ones.
"""
from __future__ import annotations

import functools

import numpy as np
import pytest
import torch

from crossview import check
from crossview.geometry.hull import binary_hull
from crossview.synth import make_scene
from tests.crossview import check_reference as reference


@functools.lru_cache(maxsize=None)
def noisy_rig(seed: int):
    """8 handheld cameras at 96x72, the written (1-degree noisy) calibration, 2 cut masks."""
    scene = make_scene(rig="handheld", cameras=8, frames=1, size=(96, 72), seed=seed, calib_noise=1.0,
                       corrupt_masks=2)
    _, masks = scene.render(0)
    masks = scene.written_masks(0, masks)
    cameras = scene.written_rig.cameras
    return cameras, {c.name: masks[i] for i, c in enumerate(cameras)}, scene.rig.roi


def rows(results) -> list[tuple]:
    return [tuple(vars(r).values()) for r in results]


CASES = [  # seed, method, tolerance_px, robust
    (0, "rectified", 0.0, 0),
    (0, "rectified", 0.0, "views"),
    (1, "direct", 0.0, "views"),
    (2, "rectified", 1.0, "views"),
    (2, "direct", 0.0, 1),
]


@pytest.mark.parametrize("seed,method,tolerance,robust", CASES)
def test_fast_check_prints_the_old_table(seed, method, tolerance, robust):
    cameras, masks, roi = noisy_rig(seed)
    old = reference.check_rig(cameras, masks, roi, method=method, tolerance_px=tolerance, robust=robust)
    new = check.check_rig(cameras, masks, roi, method=method, tolerance_px=tolerance, robust=robust, threads=2)
    assert check.format_table(new, 0.99, robust) == reference.format_table(old, 0.99, robust)
    assert rows(new) == rows(old)  # every field, the unprinted digits of cover and excess too
    # Not vacuous: views fail and get culprits; the per-view rule flags some.
    assert any(r.culprit for r in old) and not all(r.passed for r in old)
    if robust == "views":
        assert any(r.left_out for r in old)


def test_threads_do_not_change_the_results_or_the_progress():
    cameras, masks, roi = noisy_rig(0)
    said = {1: [], 3: []}
    out = {t: check.check_rig(cameras, masks, roi, robust="views", threads=t, progress=said[t].append) for t in said}
    assert rows(out[1]) == rows(out[3]) and said[1] == said[3]
    assert [m for m in said[1] if m.startswith("[")] == [
        f"[{k + 1}/8] {r.camera}: cover {r.cover:.4f}" + (f", culprit {r.culprit}" if r.culprit else "")
        for k, r in enumerate(out[1])]
    with pytest.raises(ValueError, match="threads"):
        check.check_rig(cameras, masks, roi, threads=0)


def test_flag_views_with_in_image_and_views_subset_match_the_old():
    cameras, masks, roi = noisy_rig(1)
    in_image = {c.name: np.ones((c.height, c.width), bool) for c in cameras[:3]}
    in_image[cameras[0].name][:, :20] = False  # a band of padding: no evidence, not counted
    assert (check.flag_views(cameras, masks, roi, in_image=in_image, budget=3)
            == reference.flag_views(cameras, masks, roi, in_image=in_image, budget=3))
    views = [c.name for c in cameras[::3]]
    assert rows(check.check_rig(cameras, masks, roi, in_image=in_image, views=views)) == rows(
        reference.check_rig(cameras, masks, roi, in_image=in_image, views=views))


@pytest.mark.parametrize("method", check.METHODS)
def test_one_pass_hull_is_binary_hull_and_sole_carvers_and_culprit_are_the_old(method):
    from crossview.check_search import CarveTables, hull_and_sole, plan_of

    cameras, masks, roi = noisy_rig(2)
    target, sources = cameras[1], cameras[:1] + cameras[2:]
    stack = np.stack([masks[c.name] for c in sources])
    for robust in (0, 1):
        expected = binary_hull(target, sources, torch.from_numpy(stack), roi, method=method, robust=robust).numpy()
        plan = plan_of(method, target, sources, roi, torch.float32)
        hull, _ = hull_and_sole(CarveTables({c.name: masks[c.name] for c in sources}, 0.0), plan, target, sources,
                                robust=robust)
        assert (hull == expected).all() and expected.any() and not expected.all()
    hull, carvers = check.sole_carvers(target, sources, list(stack), roi, method, 0.0)
    old_hull, old_carvers = reference.sole_carvers(target, sources, list(stack), roi, method, 0.0)
    assert (hull == old_hull).all() and all((a == b).all() for a, b in zip(carvers, old_carvers))
    assert sum(c.sum() for c in old_carvers) > 0
    mask = masks[target.name]
    assert check.find_culprit(target, sources, torch.from_numpy(stack), mask, roi, method, 0.0) == \
        reference.find_culprit(target, sources, torch.from_numpy(stack), mask, roi, method, 0.0)
