"""The robust shape transfer (issue 11, point 4): ``robust = k`` leaves out, at every ray point,
the k smallest source factors, so a point is carved only where more than k sources say
background, and one view whose mask or calibration is wrong no longer carves the subject away.

What is asserted:

* the rule itself, against a brute force written here (every sample, factors sorted, the k
  smallest dropped), and ``robust = 0`` bitwise the plain product's brute force (today's
  transfer);
* on exact synthetic rigs the robust transfer is still an upper bound, and it only grows with k;
* with one source's mask corrupted, or its camera perturbed, k = 1 covers the target's mask
  where k = 0 does not;
* gradcheck in float64; the compiled, pruned tensor and exhaustive searches pick the same
  winners (so values agree bitwise, gradients to 1e-12); shape_transfer_many and binary_hull
  take the same rule.
"""
from __future__ import annotations

import functools

import numpy as np
import pytest
import torch

from crossview.geometry import shape_transfer
from crossview.geometry.hull import binary_hull
from crossview.geometry.sampling import DEFAULT_MAX_MEMORY_BYTES, dehomogenize, sample_maps
from crossview.geometry.transfer import search_mode, shape_transfer_many
from crossview.geometry.transfer.compiled import best_samples_compiled
from crossview.geometry.transfer.direct import direct_plan
from crossview.geometry.transfer.rectified import rectified_plan
from crossview.geometry.transfer.search import search_rays
from crossview.geometry.transfer.tables import combine_factors
from crossview.geometry.transfer.tensor_search import best_samples_exhaustive, best_samples_pruned
from crossview.synth import make_scene
from crossview.synth.rigs import perturb_camera
from crossview.synth.testing import (ROI_BOX, RIG_CAMERAS, coverage, cropped_views, look_at, make_rig, smooth_maps,
                                     spread_sources)

METHODS = ["direct", "rectified"]
RIG_KINDS = ["dome", "ring", "handheld"]
CROP_PX = 64
ROI_LO, ROI_HI = np.array(ROI_BOX[0]), np.array(ROI_BOX[1])


def plan_of(method, target, sources, dtype=torch.float64):
    if method == "direct":
        return direct_plan(target, sources, ROI_LO, ROI_HI, dtype, "cpu")
    plan = rectified_plan(target, sources, ROI_LO, ROI_HI, dtype, "cpu")
    assert plan is not None
    return plan


def brute_force(maps: torch.Tensor, plan, robust: int, *, sort: bool) -> torch.Tensor:
    """(B, R): max over every sample of the ray of its factors combined, written independently:
    ``sort``: the product of the n - robust largest factors (torch.sort); else the plain
    product in source order (robust must be 0)."""
    k = torch.arange(int(plan.counts.max()), dtype=plan.first.dtype)
    k = torch.minimum(k, (plan.counts - 1).to(k.dtype)[:, None])  # padding repeats the last sample
    t = plan.first[:, None] + plan.step[:, None] * k
    factors = torch.stack([sample_maps(maps[:, i], dehomogenize(plan.a[i][:, None] + t[..., None] * plan.b[i][:, None])
                                       .reshape(-1, 2)).reshape(maps.shape[0], *t.shape)
                           for i in range(maps.shape[1])])  # (n, B, R, S)
    if sort:
        kept = torch.sort(factors, dim=0).values[robust:]
        value = kept.prod(0) if kept.shape[0] else torch.ones_like(factors[0])
    else:
        assert robust == 0
        value = factors[0]
        for f in factors[1:]:
            value = value * f
    return value.amax(-1)


def analytic_rig():
    target = look_at("t", (3.2, 0.4, 0.6), f=40.0, size=(48, 40))
    sources = [look_at(n, c, f=40.0, size=(48, 40)) for n, c in
               (("a", (0.5, 3.1, 1.0)), ("b", (-2.4, -1.9, 1.4)), ("c", (-1.0, 2.6, -1.2)), ("d", (2.0, -2.6, 0.2)))]
    return target, sources


# ------------------------------------------------------------------------------ the rule
@pytest.mark.parametrize("method", METHODS)
def test_robust_zero_is_bitwise_the_plain_product_and_k_drops_the_k_smallest(method):
    target, sources = analytic_rig()
    maps = torch.stack([smooth_maps(4, 40, 48, seed=s) for s in range(2)])  # (2, 4, 40, 48)
    plan = plan_of(method, target, sources)
    plain = search_rays(maps, plan, DEFAULT_MAX_MEMORY_BYTES)
    # robust = 0 is today's transfer: the first max of the plain product, bit for bit.
    assert torch.equal(search_rays(maps, plan, DEFAULT_MAX_MEMORY_BYTES, robust=0), plain)
    assert torch.equal(plain[:, plan.rays], brute_force(maps, plan, 0, sort=False))
    out = shape_transfer(target, sources, maps, ROI_BOX, method=method)
    assert torch.equal(shape_transfer(target, sources, maps, ROI_BOX, method=method, robust=0), out)
    previous = plain
    for robust in (1, 2, 3, 4):
        got = search_rays(maps, plan, DEFAULT_MAX_MEMORY_BYTES, robust=robust)
        torch.testing.assert_close(got[:, plan.rays], brute_force(maps, plan, robust, sort=True), rtol=0, atol=1e-12)
        assert torch.all(got >= previous) and (got > previous + 1e-3).any()  # grows with k, not vacuously
        previous = got
    # Leaving out all 4 factors leaves nothing to carve: 1 on every ray through the ROI.
    assert torch.all(previous[:, plan.rays] == 1)


def test_combine_factors_is_the_product_of_all_but_the_k_smallest():
    g = torch.Generator().manual_seed(3)
    factors = torch.rand(5, 1000, dtype=torch.float64, generator=g)
    factors[:, :100] = torch.round(factors[:, :100] * 2) / 2  # ties, zeros and ones
    for robust in range(6):
        expected = torch.sort(factors, dim=0).values[robust:].prod(0)
        torch.testing.assert_close(combine_factors(factors.unbind(0), robust), expected, rtol=0, atol=1e-15)
    assert torch.equal(combine_factors(factors.unbind(0), 0), factors[0] * factors[1] * factors[2] * factors[3]
                       * factors[4])


def test_robust_must_be_a_count():
    cams = make_rig("ring", 3, size=(16, 12))
    probs = torch.rand(2, 12, 16)
    for bad in (-1, 1.5, True, "1"):
        with pytest.raises(ValueError, match="robust"):
            shape_transfer(cams[0], cams[1:], probs, ROI_BOX, robust=bad)
        with pytest.raises(ValueError, match="robust"):
            shape_transfer_many([(cams[0], cams[1:], probs)], ROI_BOX, robust=bad)


# ------------------------------------------------------------------------------ synthetic rigs
@functools.lru_cache(maxsize=None)
def synth_views(kind: str):
    scene = make_scene(rig=kind, cameras=RIG_CAMERAS, frames=1, size=(160, 120), seed=0, calib_noise=0.0)
    cameras, masks = cropped_views(scene, 0, size=CROP_PX)
    return scene, cameras, masks


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("kind", RIG_KINDS)
def test_robust_transfer_is_still_an_upper_bound_on_exact_rigs(kind, method):
    scene, cameras, masks = synth_views(kind)
    for target in (0, 4):
        truth = masks[target].bool()
        for count in (4, 8):
            chosen = spread_sources(scene, target, count)
            sources = [cameras[i] for i in chosen]
            exact = shape_transfer(cameras[target], sources, masks[chosen], scene.rig.roi, method=method)
            for robust in (1, 2):
                out = shape_transfer(cameras[target], sources, masks[chosen], scene.rig.roi, method=method,
                                     robust=robust)
                assert coverage(out, truth) >= 0.995
                assert torch.all(out >= exact)
                exact = out


def corrupted(mask: torch.Tensor) -> torch.Tensor:
    """The mask with the subject's upper half erased (a careless annotation)."""
    rows = torch.nonzero(mask.any(1)).squeeze(1).double()
    out = mask.clone()
    out[: int(rows.mean())] = 0
    return out


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("kind", RIG_KINDS)
def test_one_corrupted_mask_or_perturbed_camera_is_tolerated_with_robust_one(kind, method):
    scene, cameras, masks = synth_views(kind)
    target = 0
    truth = masks[target].bool()
    chosen = spread_sources(scene, target, 8)
    sources = [cameras[i] for i in chosen]
    bad_mask = masks[chosen].clone()
    bad_mask[1] = corrupted(bad_mask[1])
    middle = (scene.rig.roi.min + scene.rig.roi.max) / 2
    # The masks come from the true cameras; the transfer is told a camera turned by 2 degrees
    # (about an axis drawn by the seed: seed 1 turns it nearly about its optical axis, which carves little).
    bad_camera = list(sources)
    bad_camera[1] = perturb_camera(sources[1], 2.0, middle, np.random.default_rng(2))
    for cams, maps in ((sources, bad_mask), (bad_camera, masks[chosen])):
        exact = shape_transfer(cameras[target], cams, maps, scene.rig.roi, method=method)
        robust = shape_transfer(cameras[target], cams, maps, scene.rig.roi, method=method, robust=1)
        assert coverage(exact, truth) < 0.99  # the bad view carves the subject away
        assert coverage(robust, truth) >= 0.995
        hull = binary_hull(cameras[target], cams, maps, scene.rig.roi, method=method, robust=1)
        assert torch.equal(hull, robust >= 0.5)


# ------------------------------------------------------------------------------ gradient, searches
@pytest.mark.parametrize("robust", [1, 2])
@pytest.mark.parametrize("method", METHODS)
def test_gradcheck_float64(method, robust):
    target = look_at("t", (3.0, 0.0, 0.2), f=5.0, size=(6, 6))
    sources = [look_at("a", (0.3, 3.0, 0.5), f=7.0, size=(8, 8)),
               look_at("b", (-2.2, -2.0, 0.8), f=7.0, size=(8, 8)),
               look_at("c", (-0.5, 2.5, -1.5), f=7.0, size=(8, 8))]
    probs = (0.2 + 0.6 * torch.rand(3, 8, 8, dtype=torch.float64,
                                    generator=torch.Generator().manual_seed(0))).requires_grad_()

    def fn(p):
        return shape_transfer(target, sources, p, ROI_BOX, method=method, robust=robust)

    out = fn(probs)
    plain = shape_transfer(target, sources, probs, ROI_BOX, method=method)
    assert (out > 0).sum() > 10 and (out > plain + 1e-3).sum() > 10  # not vacuous, not the plain product
    assert torch.autograd.gradcheck(fn, (probs,), eps=1e-6, atol=1e-7)


@pytest.mark.parametrize("robust", [1, 2])
@pytest.mark.parametrize("binary", [False, True])
@pytest.mark.parametrize("method", METHODS)
def test_compiled_pruned_and_exhaustive_searches_pick_the_same_winners(method, binary, robust):
    target, sources = analytic_rig()
    maps = torch.stack([smooth_maps(4, 40, 48, seed=s) for s in range(2)])
    if binary:
        maps = (maps > 0.5).double()
    plan = plan_of(method, target, sources)
    slow = best_samples_exhaustive(maps, plan, DEFAULT_MAX_MEMORY_BYTES, robust=robust)
    assert torch.equal(best_samples_compiled(maps, plan, robust)[0], slow)
    assert torch.equal(best_samples_pruned(maps, plan, DEFAULT_MAX_MEMORY_BYTES, robust=robust), slow)
    assert torch.equal(best_samples_pruned(maps, plan, 200_000, robust=robust), slow)  # chunked
    reference = search_rays(maps, plan, DEFAULT_MAX_MEMORY_BYTES, exhaustive=True, robust=robust)
    for search in ("auto", "tensor"):
        with search_mode(search):
            assert torch.equal(search_rays(maps, plan, DEFAULT_MAX_MEMORY_BYTES, robust=robust), reference)
    # float32: the compiled kernel's arithmetic is the reference's in float32 too.
    plan32 = plan_of(method, target, sources, torch.float32)
    assert torch.equal(best_samples_compiled(maps.float(), plan32, robust)[0],
                       best_samples_exhaustive(maps.float(), plan32, DEFAULT_MAX_MEMORY_BYTES, robust=robust))


@pytest.mark.parametrize("search", ["auto", "tensor"])
@pytest.mark.parametrize("method", METHODS)
def test_gradient_equals_the_exhaustive_search(method, search):
    target, sources = analytic_rig()
    maps = smooth_maps(4, 40, 48, seed=9)[None]
    plan = plan_of(method, target, sources)
    weights = torch.rand(1, plan.pixels, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    grads = []
    for exhaustive in (False, True):
        p = maps.clone().requires_grad_()
        with search_mode(search):
            (search_rays(p, plan, DEFAULT_MAX_MEMORY_BYTES, exhaustive=exhaustive, robust=1) * weights).sum().backward()
        grads.append(p.grad)
    assert grads[0].abs().sum() > 0
    assert (grads[0] - grads[1]).abs().max().item() <= 1e-12


@pytest.mark.parametrize("search", ["auto", "tensor"])
@pytest.mark.parametrize("method", METHODS)
def test_many_equals_separate_robust_transfers(method, search):
    cams = make_rig("dome", 6, seed=3, size=(40, 30))
    jobs = [(cams[0], cams[1:4], smooth_maps(3, 30, 40, seed=1)), (cams[4], [cams[5], cams[1], cams[2]],
                                                                   smooth_maps(3, 30, 40, seed=2))]
    with search_mode(search):
        together = shape_transfer_many(jobs, ROI_BOX, method=method, robust=1)
        for (target, sources, probs), out in zip(jobs, together):
            assert torch.equal(out, shape_transfer(target, sources, probs, ROI_BOX, method=method, robust=1))
