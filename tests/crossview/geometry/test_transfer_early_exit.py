"""The compiled search's skips (issue 24) pick the reference's winners, bitwise.

A source is read only on the samples it can see (elsewhere its read is the no-evidence 1), and
with every map value in [0, 1] no product of factors exceeds 1, so a sample that no source sees
(its value is exactly 1) ends the search of its ray. Which samples a source can see comes from
:func:`sample_ranges` (float64 interval arithmetic with a margin for the plan dtype's rounding);
these tests check that outside a source's range the plan dtype's own test says "outside" on
every sample, and that the search with the exit finds the exhaustive reference's winner on
crops whose ROI overflows the sources (the cut crops of zoomed rigs), for both methods, both
dtypes, soft, binary and uncapped maps, single and combined plans.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from crossview.geometry.sampling import DEFAULT_MAX_MEMORY_BYTES, MIN_DEPTH
from crossview.geometry.transfer import search_mode
from crossview.geometry.transfer.compiled import RANGE_EPS, best_samples_compiled, sample_ranges
from crossview.geometry.transfer.direct import direct_plan
from crossview.geometry.transfer.plans import combine_plans
from crossview.geometry.transfer.rectified import rectified_plan
from crossview.geometry.transfer.search import search_rays
from crossview.geometry.transfer.tensor_search import best_samples_exhaustive
from crossview.synth import testing

ROI_LO, ROI_HI = np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])
SIZE = (40, 36)  # W, H


def zoomed_rig(f: float):
    """A target and three sources whose focal length ``f`` makes the ROI overflow their maps
    (f = 40 frames the ROI; 120 shows about a third of it), as the cut crops of a zoomed rig do."""
    target = testing.look_at("t", (3.4, 0.5, 0.7), f=f, size=SIZE)
    sources = [testing.look_at("a", (0.6, 3.3, 1.0), f=f, size=SIZE),
               testing.look_at("b", (-2.6, -2.0, 1.3), at=(0.3, 0.2, 0.0), f=f, size=SIZE),
               testing.look_at("c", (-1.1, 2.7, -1.3), at=(-0.2, 0.0, 0.3), f=f, size=SIZE)]
    return target, sources


def maps_of(kind: str, n: int, seed: int, dtype) -> torch.Tensor:
    """(1, n, H, W) beliefs: "soft" in (0, 1), "binary" masks (many exact ties at 0 and 1), or
    "uncapped" soft maps with values up to 2 (the exit must not apply)."""
    g = torch.Generator().manual_seed(seed)
    W, H = SIZE
    smooth = F.interpolate(torch.randn(1, n, H // 6 + 2, W // 6 + 2, generator=g, dtype=dtype), size=(H, W),
                           mode="bicubic", align_corners=True)
    if kind == "binary":
        return (smooth > 0).to(dtype)
    soft = torch.sigmoid(3 * smooth)
    return 2 * soft if kind == "uncapped" else soft


def inside_flags(plan, source, i, dtype) -> torch.Tensor:
    """(R, K) whether sample k of ray r projects into ``source``'s map, tested as the kernel does
    (the plan dtype's arithmetic); False past a ray's count."""
    ks = torch.arange(int(plan.counts.max()), dtype=dtype)
    t = plan.first[:, None] + plan.step[:, None] * ks[None]
    x = plan.a[i][:, None, :] + t[..., None] * plan.b[i][:, None, :]
    u, v = x[..., 0] / x[..., 2], x[..., 1] / x[..., 2]
    inside = (x[..., 2] > MIN_DEPTH) & (u >= -0.5) & (u <= source.width - 0.5) & (v >= -0.5) & (v <= source.height - 0.5)
    return inside & (ks[None] < plan.counts[:, None])


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("method", ["direct", "rectified"])
def test_every_sample_a_source_sees_lies_in_its_range(method, dtype):
    target, sources = zoomed_rig(f=110.0)
    build = direct_plan if method == "direct" else rectified_plan
    plan = build(target, sources, ROI_LO, ROI_HI, dtype, "cpu")
    assert plan is not None
    W, H = SIZE
    ranges = torch.from_numpy(sample_ranges(plan.a.numpy(), plan.b.numpy(), plan.first.numpy(), plan.step.numpy(),
                                            plan.counts.numpy().astype(np.int64), W, H, RANGE_EPS[dtype]))
    k = torch.arange(int(plan.counts.max()))[None]
    skipped = 0
    seen_by_some = torch.zeros(plan.counts.numel(), int(plan.counts.max()), dtype=torch.bool)
    for i, source in enumerate(sources):
        inside = inside_flags(plan, source, i, dtype)
        in_range = (k >= ranges[i, :, :1]) & (k <= ranges[i, :, 1:])
        assert not bool((inside & ~in_range).any()), f"source {i}: a visible sample outside its range"
        skipped += int((~in_range & (k < plan.counts[:, None])).sum())
        seen_by_some |= in_range
    # The ranges are not vacuous: the zoomed sources miss a large part of the samples, and many
    # rays have a sample no source sees (where the exit ends their search).
    exits = (~seen_by_some & (k < plan.counts[:, None])).any(1)
    assert float(exits.float().mean()) > 0.1
    assert skipped > 0.2 * int(plan.counts.sum()) * len(sources)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("method", ["direct", "rectified"])
@pytest.mark.parametrize("kind", ["soft", "binary", "uncapped"])
def test_search_with_the_exit_finds_the_reference_winners(method, dtype, kind):
    target, sources = zoomed_rig(f=110.0)
    build = direct_plan if method == "direct" else rectified_plan
    plan = build(target, sources, ROI_LO, ROI_HI, dtype, "cpu")
    for seed in range(2):
        maps = maps_of(kind, 3, seed, dtype)
        expected = best_samples_exhaustive(maps, plan, DEFAULT_MAX_MEMORY_BYTES)
        assert torch.equal(best_samples_compiled(maps, plan)[0], expected)
        reference = search_rays(maps, plan, DEFAULT_MAX_MEMORY_BYTES, exhaustive=True)
        # The uncapped maps too: the pruned tensor search bounds what it cannot bound from its
        # pyramid by max(1, largest value), not by 1 (test_transfer_value_range.py).
        for search in ("auto", "tensor"):
            with search_mode(search):
                assert torch.equal(search_rays(maps, plan, DEFAULT_MAX_MEMORY_BYTES), reference)


def test_exit_on_combined_batched_plans_and_gradients():
    # The training step's shape: several jobs in one unsorted plan, a batch of two map sets.
    target, sources = zoomed_rig(f=100.0)
    cams = [target, *sources]
    jobs = [(cams[0], [cams[1], cams[2]]), (cams[1], [cams[3], cams[0]]), (cams[3], [cams[2], cams[1]])]
    job_plans = [direct_plan(t, s, ROI_LO, ROI_HI, torch.float32, "cpu") for t, s in jobs]
    maps = [torch.cat([maps_of("soft" if b else "binary", 2, 10 * j + b, torch.float32) for b in range(2)])
            for j in range(3)]
    combined = combine_plans(job_plans)
    best, _, _ = best_samples_compiled(torch.cat(maps, 1), combined)
    expected = torch.cat([best_samples_exhaustive(m, plan, DEFAULT_MAX_MEMORY_BYTES)
                          for m, plan in zip(maps, job_plans)], 1)
    assert torch.equal(best, expected)
    leaf = torch.cat(maps, 1).requires_grad_(True)
    fast = search_rays(leaf, combined, DEFAULT_MAX_MEMORY_BYTES)
    (grad_fast,) = torch.autograd.grad(fast.sum(), leaf)
    with search_mode("tensor"):
        slow = search_rays(leaf, combined, DEFAULT_MAX_MEMORY_BYTES)
    (grad_slow,) = torch.autograd.grad(slow.sum(), leaf)
    assert torch.equal(fast, slow) and torch.equal(grad_fast, grad_slow)
