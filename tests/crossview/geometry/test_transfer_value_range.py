"""Map values above 1, and values that are no beliefs at all.

"The tensor (CUDA) search is wrong on maps > 1": map VALUES above 1. They are not exotic: a
sum of the K subject channels of a softmax rounds above 1 by an ulp or two on many pixels in
float32 (and some in float64); a rig of K >= 2 classes transferred that sum until
``subject_probability`` (crossview/geometry/class_bounds.py) cut it to 1, and shape_transfer
still takes such maps from any caller, so the searches must agree on them. The pruned tensor search
(:func:`best_samples_pruned`, the search on CUDA) bounded a segment it cannot bound from the
pyramid (an end near or outside a map's border, or a box too large) by the no-evidence value 1,
which bounds nothing when a map holds more than 1: it skipped segments holding the maximum and
picked other winners than the exhaustive reference and the compiled search (which is exhaustive
there: its early exit is taken only when every value is in [0, 1]). These tests compare the
three on such maps (both methods, both dtypes, robust 0 and 1, single plans, combined batched
plans with gradients), check the upper bound on exact multi-class data through the tensor
search, and that values below 0 or not finite (no belief, and no search can bound their
products) are refused at the entry points, whichever search is selected.
"""
from __future__ import annotations

import functools

import pytest
import torch
import torch.nn.functional as F

from crossview.geometry import shape_transfer
from crossview.geometry.sampling import DEFAULT_MAX_MEMORY_BYTES
from crossview.geometry.transfer import search_mode, shape_transfer_many
from crossview.geometry.transfer.compiled import best_samples_compiled
from crossview.geometry.transfer.direct import direct_plan
from crossview.geometry.transfer.plans import combine_plans
from crossview.geometry.transfer.rectified import rectified_plan
from crossview.geometry.transfer.search import search_rays
from crossview.geometry.transfer.tensor_search import best_samples_exhaustive, best_samples_pruned
from crossview.synth import make_scene
from crossview.synth.testing import coverage, cropped_views, spread_sources

from tests.crossview.geometry.test_transfer_early_exit import ROI_HI, ROI_LO, SIZE, maps_of, zoomed_rig

MAX = DEFAULT_MAX_MEMORY_BYTES


def class_sum(class_probs: torch.Tensor) -> torch.Tensor:
    """The subject channels' plain sum (dim 1), not cut to 1 as ``subject_probability`` cuts it."""
    return class_probs[:, 1:].sum(dim=1)


def class_sum_maps(n: int, seed: int, dtype) -> torch.Tensor:
    """(1, n, H, W): the subject channels' sum of a 3-class softmax; many values round above 1."""
    g = torch.Generator().manual_seed(seed)
    W, H = SIZE
    logits = F.interpolate(torch.randn(n, 4, H // 6 + 2, W // 6 + 2, generator=g, dtype=dtype), size=(H, W),
                           mode="bicubic", align_corners=True)
    logits[:, 0] -= 4
    return class_sum(torch.softmax(6 * logits, 1))[None]


def maps_above_one(kind: str, n: int, seed: int, dtype) -> torch.Tensor:
    return class_sum_maps(n, seed, dtype) if kind == "class_sum" else maps_of("uncapped", n, seed, dtype)


@pytest.mark.parametrize("robust", [0, 1])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("method", ["direct", "rectified"])
@pytest.mark.parametrize("kind", ["uncapped", "class_sum"])
def test_searches_agree_on_maps_above_one(kind, method, dtype, robust):
    build = direct_plan if method == "direct" else rectified_plan
    above = 0
    for f in (40.0, 110.0):  # the ROI framed, and overflowing the maps (segments cut by borders)
        target, sources = zoomed_rig(f=f)
        plan = build(target, sources, ROI_LO, ROI_HI, dtype, "cpu")
        for seed in range(2):
            maps = maps_above_one(kind, 3, seed, dtype)
            above += int((maps > 1).sum())
            expected = best_samples_exhaustive(maps, plan, MAX, robust=robust)
            assert torch.equal(best_samples_pruned(maps, plan, MAX, robust=robust), expected), (f, seed)
            assert torch.equal(best_samples_compiled(maps, plan, robust)[0], expected), (f, seed)
            reference = search_rays(maps, plan, MAX, exhaustive=True, robust=robust)
            for search in ("auto", "tensor"):
                with search_mode(search):
                    assert torch.equal(search_rays(maps, plan, MAX, robust=robust), reference), (f, seed, search)
    assert above > 0  # not vacuous


@pytest.mark.parametrize("kind", ["uncapped", "class_sum"])
def test_searches_agree_above_one_on_combined_batched_plans_and_gradients(kind):
    # The training step's shape: several jobs in one plan, a batch of two map sets.
    target, sources = zoomed_rig(f=100.0)
    cams = [target, *sources]
    pairs = [(cams[0], [cams[1], cams[2]]), (cams[1], [cams[3], cams[0]]), (cams[3], [cams[2], cams[1]])]
    maps = [torch.cat([maps_above_one(kind, 2, 10 * j + b, torch.float32) for b in range(2)]) for j in range(3)]
    plans = [direct_plan(t, s, ROI_LO, ROI_HI, torch.float32, "cpu") for t, s in pairs]
    combined = combine_plans(plans)
    expected = torch.cat([best_samples_exhaustive(m, p, MAX) for m, p in zip(maps, plans)], 1)
    assert torch.equal(best_samples_pruned(torch.cat(maps, 1), combined, MAX), expected)
    leaves = [m.clone().requires_grad_(True) for m in maps]
    jobs = [(t, s, leaf) for (t, s), leaf in zip(pairs, leaves)]
    fast = shape_transfer_many(jobs, (ROI_LO, ROI_HI), method="direct")
    grad_fast = torch.autograd.grad(sum(o.sum() for o in fast), leaves)
    with search_mode("tensor"):
        slow = shape_transfer_many(jobs, (ROI_LO, ROI_HI), method="direct")
    grad_slow = torch.autograd.grad(sum(o.sum() for o in slow), leaves)
    for a, b in zip(fast, slow):
        assert torch.equal(a, b)
    for a, b in zip(grad_fast, grad_slow):
        assert torch.equal(a, b)


@functools.lru_cache(maxsize=None)
def _ring():
    return make_scene(rig="ring", cameras=9, frames=1, size=(160, 120), seed=0, calib_noise=0.0)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("method", ["direct", "rectified"])
def test_tensor_search_bounds_the_truth_on_exact_class_sum_maps(method, dtype):
    # Exact masks as a 3-class network that is sure of them would give them: on the subject the
    # background's logit is -40 and the probability is split at random between the 3 classes;
    # the subject channels' sum rounds above 1 on some of the subject's pixels. The tensor
    # search must still cover the truth and give the compiled search's values exactly.
    scene = _ring()
    cameras, masks = cropped_views(scene, 0, size=64)
    g = torch.Generator().manual_seed(3)
    split = torch.rand((3, *masks.shape), generator=g, dtype=torch.float64)
    fg = masks.to(torch.float64)
    logits = torch.stack([80 * (1 - fg) - 40, *(3 * split - 40 * (1 - fg))], 1)
    probs = class_sum(torch.softmax(logits.to(dtype), 1))
    assert bool((probs > 1).any())  # the path under test
    target = 0
    truth = masks[target].bool()
    for count in (2, 4):
        chosen = spread_sources(scene, target, count)
        sources = [cameras[i] for i in chosen]
        auto = shape_transfer(cameras[target], sources, probs[chosen], scene.rig.roi, method=method)
        with search_mode("tensor"):
            tensor = shape_transfer(cameras[target], sources, probs[chosen], scene.rig.roi, method=method)
        assert torch.equal(tensor, auto)
        assert coverage(tensor, truth) >= 0.995


@pytest.mark.parametrize("search", ["auto", "tensor"])
@pytest.mark.parametrize("bad", [-0.25, float("nan"), float("inf"), -float("inf")])
def test_values_below_zero_or_not_finite_are_refused_at_the_entry_points(bad, search):
    target, sources = zoomed_rig(f=40.0)
    maps = maps_of("soft", 3, 0, torch.float64)[0]
    maps[1, 5, 7] = bad
    with search_mode(search):
        with pytest.raises(ValueError, match=r"source_probs: .*finite values >= 0"):
            shape_transfer(target, sources, maps, (ROI_LO, ROI_HI), method="direct")
        with pytest.raises(ValueError, match=r"jobs\[1\]\.source_probs: .*finite values >= 0"):
            shape_transfer_many([(target, sources, maps.abs().nan_to_num(0.5, 0.5)), (target, sources, maps)],
                                (ROI_LO, ROI_HI), method="direct")
        # Values above 1 are accepted (the searches agree on them, tests above), as is 0.
        ok = maps.abs().nan_to_num(0.5, 3.0, 3.0)
        ok[0] = 0
        assert shape_transfer(target, sources, ok, (ROI_LO, ROI_HI), method="direct").shape == (SIZE[1], SIZE[0])
