"""The per-view robust rule (issue 11, point 4): find the views that carve the others' masks
(``crossview.check.flag_views``), then transfer with those views left out as sources
(``crossview.geometry.transfer.leave_out_sources``: their factor is 1, "not carved").

What is asserted:

* on exact synthetic rigs (dome, ring, handheld) nothing is flagged, so the hull under the rule
  is the exact hull, bitwise;
* a transfer with any views left out is still an upper bound: it contains the exact one, and
  with nothing left out it is the exact transfer, bitwise;
* it is differentiable in the remaining sources' beliefs (gradcheck), and a left-out source gets
  no gradient;
* on a handheld rig with two miscalibrated cameras and two cut masks, only bad views are
  flagged and every good view (own calibration and mask right) is covered >= 0.99 under the
  rule, where the exact hull leaves some below;
* two views that disagree flag nothing (no majority says which is wrong); the budget caps the
  count.
"""
from __future__ import annotations

import functools

import numpy as np
import pytest
import torch

from crossview.check import check_rig, flag_views
from crossview.geometry.hull import binary_hull
from crossview.geometry.transfer import leave_out_sources, shape_transfer
from crossview.synth import make_scene
from crossview.synth.rigs import perturb_camera
from crossview.synth.testing import cropped_views, smooth_maps, spread_sources

SIZE = (120, 90)


@functools.lru_cache(maxsize=None)
def exact_rig(kind: str, cameras: int = 12, seed: int = 0):
    scene = make_scene(rig=kind, cameras=cameras, frames=1, size=SIZE, seed=seed)
    _, masks = scene.render(0)
    cams = list(scene.rig.cameras)
    return cams, {c.name: masks[i] for i, c in enumerate(cams)}, scene.rig.roi


def cut(mask: np.ndarray, angle: float) -> np.ndarray:
    """The mask without its subject beyond a line 0.15 of its extent from its centroid."""
    ys, xs = np.nonzero(mask)
    extent = max(ys.max() - ys.min(), xs.max() - xs.min()) + 1
    yy, xx = np.mgrid[: mask.shape[0], : mask.shape[1]]
    side = (xx - xs.mean()) * np.cos(angle) + (yy - ys.mean()) * np.sin(angle)
    return mask & ~(side > 0.15 * extent)


@functools.lru_cache(maxsize=None)
def noisy_rig():
    """A 12-camera handheld rig: cameras 3 and 8 miscalibrated (1 degree, 1%), masks of 5 and
    10 cut. Returns (cameras, masks, roi, names of the bad views)."""
    cams, masks, roi = exact_rig("handheld", 12, seed=1)
    rng = np.random.default_rng(7)
    middle = (np.asarray(roi.min) + np.asarray(roi.max)) / 2
    cams = list(cams)
    for i in (3, 8):
        cams[i] = perturb_camera(cams[i], 1.0, middle, rng)
    masks = dict(masks)
    for i, angle in ((5, 0.5), (10, 2.5)):
        masks[cams[i].name] = cut(masks[cams[i].name], angle)
    return cams, masks, roi, {cams[i].name for i in (3, 5, 8, 10)}


# ------------------------------------------------------------------------------ exact rigs
@pytest.mark.parametrize("kind", ["dome", "ring", "handheld"])
def test_exact_rig_flags_nothing_and_the_rule_is_the_exact_hull(kind):
    cams, masks, roi = exact_rig(kind)
    assert flag_views(cams, masks, roi, method="direct") == ()
    exact = check_rig(cams, masks, roi, method="direct", find_culprits=False)
    ruled = check_rig(cams, masks, roi, method="direct", find_culprits=False, robust="views")
    assert [(r.cover, r.excess) for r in ruled] == [(r.cover, r.excess) for r in exact]
    assert not any(r.left_out for r in ruled)


# ------------------------------------------------------------------------------ the transfer
@pytest.mark.parametrize("kind", ["dome", "ring", "handheld"])
def test_leaving_sources_out_keeps_the_upper_bound(kind):
    scene = make_scene(rig=kind, cameras=9, frames=1, size=(160, 120), seed=0)
    cams, masks = cropped_views(scene, 0, size=64)
    chosen = spread_sources(scene, 0, 4)
    sources = [cams[i] for i in chosen]
    exact = shape_transfer(cams[0], sources, masks[chosen], scene.rig.roi, method="direct")
    same = shape_transfer(cams[0], sources, leave_out_sources(masks[chosen], [False] * 4), scene.rig.roi,
                          method="direct")
    assert torch.equal(same, exact)
    truth = masks[0] > 0.5
    for left_out in ([True, False, False, False], [False, True, False, True]):
        loose = shape_transfer(cams[0], sources, leave_out_sources(masks[chosen], left_out), scene.rig.roi,
                               method="direct")
        assert bool((loose >= exact).all())
        assert bool((loose[truth] >= 0.5).all())


def test_leave_out_sources_is_differentiable_in_the_remaining_sources():
    scene = make_scene(rig="dome", cameras=9, frames=1, size=(160, 120), seed=0)
    cams, _ = cropped_views(scene, 0, size=16)
    sources = [cams[i] for i in spread_sources(scene, 0, 3)]
    probs = smooth_maps(3, 16, 16, seed=3).requires_grad_()
    left_out = [False, True, False]

    def f(p):
        return shape_transfer(cams[0], sources, leave_out_sources(p, left_out), scene.rig.roi, method="direct")

    assert torch.autograd.gradcheck(f, (probs,), eps=1e-6, atol=1e-5)
    f(probs).sum().backward()
    assert float(probs.grad[1].abs().sum()) == 0.0
    assert float(probs.grad[0].abs().sum()) > 0 and float(probs.grad[2].abs().sum()) > 0
    with pytest.raises(ValueError, match="left_out"):
        leave_out_sources(probs, [True, False])


# ------------------------------------------------------------------------------ noisy rig
def test_noisy_rig_flags_only_bad_views_and_covers_the_good_ones():
    cams, masks, roi, bad = noisy_rig()
    good = [c.name for c in cams if c.name not in bad]
    exact = check_rig(cams, masks, roi, method="direct", find_culprits=False)
    assert min(r.cover for r in exact if r.camera in good) < 0.99  # the bad views carve good ones
    flagged = flag_views(cams, masks, roi, method="direct")
    assert flagged and set(flagged) <= bad, flagged
    ruled = check_rig(cams, masks, roi, method="direct", find_culprits=False, robust="views")
    assert {r.camera for r in ruled if r.left_out} == set(flagged)
    assert len(ruled) == len(cams)  # flagged views still receive a bound
    covers = {r.camera: r.cover for r in ruled}
    assert all(covers[g] >= 0.99 for g in good), covers


def test_two_disagreeing_views_flag_nothing_and_the_budget_caps_the_count():
    cams, masks, roi, bad = noisy_rig()
    pair = [cams[0], cams[3]]  # cams[3] is miscalibrated, but two views cannot say which is wrong
    assert flag_views(pair, {c.name: masks[c.name] for c in pair}, roi, method="direct") == ()
    assert len(flag_views(cams, masks, roi, method="direct", budget=1)) == 1
    with pytest.raises(ValueError, match="budget"):
        flag_views(cams, masks, roi, budget=-1)


def test_binary_hull_with_flagged_sources_equals_masks_set_to_foreground():
    cams, masks, roi, _ = noisy_rig()
    stack = torch.from_numpy(np.stack([masks[c.name] for c in cams[1:]]))
    left_out = [c.name in ("cam03", "cam05") for c in cams[1:]]
    by_rule = binary_hull(cams[0], cams[1:], leave_out_sources(stack, left_out), roi, method="direct")
    manual = stack.clone()
    manual[torch.tensor(left_out)] = True
    assert torch.equal(by_rule, binary_hull(cams[0], cams[1:], manual, roi, method="direct"))


def test_sole_carvers_agree_with_leave_one_out_hulls():
    from crossview.check import sole_carvers

    cams, masks, roi, _ = noisy_rig()
    target, sources = cams[9], [c for c in cams if c.name != "cam09"]
    stack = torch.from_numpy(np.stack([masks[c.name] for c in sources]))
    hull, carvers = sole_carvers(target, sources, list(stack.numpy()), roi, "direct", 0.0)
    assert np.array_equal(hull, binary_hull(target, sources, stack, roi, method="direct").numpy())
    restorable = binary_hull(target, sources, stack, roi, method="direct", robust=1).numpy() & ~hull
    assert restorable.any()
    credited = np.zeros_like(hull)
    for j, c in enumerate(sources):
        alone = leave_out_sources(stack, [i == j for i in range(len(sources))])
        gained = binary_hull(target, sources, alone, roi, method="direct").numpy() & ~hull
        assert not (carvers[j] & ~gained).any(), c.name  # credit only where leaving j out helps
        credited |= carvers[j]
    assert np.array_equal(credited, restorable)  # and every pixel one source can give back is credited
