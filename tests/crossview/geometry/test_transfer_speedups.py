"""The fast paths of shape transfer compute exactly what the brute-force search computes.

Reference: :func:`best_samples_exhaustive` evaluates every sample of every ray with the 4-corner
:func:`sample_maps`. The fast paths, :func:`best_samples_pruned` (tensor code: reads a
precomputed conservative table once per sample and skips the segments whose upper bound cannot
win) and :func:`best_samples_compiled` (numba, the CPU default), must pick the same sample (the
first maximum) on every ray, so values AND gradients agree.
"""
from __future__ import annotations

import threading

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from crossview.geometry import Camera, shape_transfer
from crossview.geometry.sampling import DEFAULT_MAX_MEMORY_BYTES, dehomogenize, sample_maps
from crossview.geometry.transfer import PLAN_CACHE, PlanCache, search_mode, shape_transfer_many
from crossview.geometry.transfer.compiled import best_samples_compiled
from crossview.geometry.transfer.direct import combined_direct_plan_cpu, direct_plan
from crossview.geometry.transfer.plans import combine_plans
from crossview.geometry.transfer.rectified import rectified_plan
from crossview.geometry.transfer.search import search_rays, use_compiled_search, value_at_corners
from crossview.geometry.transfer.tables import (bound_index, clear_of_border, lookup_tables, pixel_positions,
                                                product_of_reads, value_index)
from crossview.geometry.transfer.tensor_search import best_samples_exhaustive, best_samples_pruned, sorted_chunks
from crossview.synth import testing

ROI_LO, ROI_HI = np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])
BIG = 2**30


def look_at(name, center, at=(0.0, 0.0, 0.0), f=40.0, size=(48, 40)):
    """The analytic scene's camera (crossview.synth.testing.look_at) with this file's small images."""
    return testing.look_at(name, center, at, f=f, size=size)


def rig() -> tuple[Camera, list[Camera]]:
    target = look_at("t", (3.2, 0.4, 0.6))
    sources = [look_at("a", (0.5, 3.1, 1.0)), look_at("b", (-2.4, -1.9, 1.4)), look_at("c", (-1.0, 2.6, -1.2))]
    return target, sources


def blob_maps(n, H, W, seed, dtype=torch.float64, binary=False) -> torch.Tensor:
    """(1, n, H, W) smooth random beliefs with foreground blobs (values spread over [0, 1])."""
    g = torch.Generator().manual_seed(seed)
    noise = torch.randn(1, n, H // 6 + 2, W // 6 + 2, generator=g, dtype=dtype)
    smooth = F.interpolate(noise, size=(H, W), mode="bicubic", align_corners=True)
    return (smooth > 0).to(dtype) if binary else torch.sigmoid(3 * smooth)


def plans(target, sources, dtype):
    direct = direct_plan(target, sources, ROI_LO, ROI_HI, dtype, "cpu")
    rectified = rectified_plan(target, sources, ROI_LO, ROI_HI, dtype, "cpu")
    assert rectified is not None
    return {"direct": direct, "rectified": rectified}


def assert_same_search(maps, plan, ties=True, memory=DEFAULT_MAX_MEMORY_BYTES):
    """Pruned == exhaustive: the same winning sample on every ray, hence the same value."""
    """... and compiled == exhaustive, and search_rays gives the reference's values either way."""
    stats = {}
    fast = best_samples_pruned(maps, plan, memory, ties=ties, stats=stats)
    slow = best_samples_exhaustive(maps, plan, memory)
    assert torch.equal(best_samples_compiled(maps, plan)[0], slow)
    value_slow = search_rays(maps, plan, memory, exhaustive=True)
    for search in ("auto", "tensor"):
        with search_mode(search):
            value_fast = search_rays(maps, plan, memory)
        assert torch.equal(value_fast, value_slow)
    if ties:
        assert torch.equal(fast, slow)
    return stats


# ------------------------------------------------------------------------------ tables
def test_conservative_table_read_equals_four_corner_sampling_incl_border_band():
    H, W = 9, 13
    maps = torch.rand(2, 1, H, W, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    table = lookup_tables(maps)
    g = torch.Generator().manual_seed(1)
    # Points everywhere, with many in the half-pixel band at the border and on exact integers
    # and half-integers; some outside the map and some behind the camera.
    uv = torch.rand(4000, 2, dtype=torch.float64, generator=g) * torch.tensor([W + 2.0, H + 2.0]) - 1.5
    uv[:500] = torch.round(uv[:500] * 2) / 2
    uv[500:600, 0] = -0.5
    uv[600:700, 0] = W - 0.5
    uv[700:800, 1] = H - 0.5
    z = torch.rand(4000, 1, dtype=torch.float64, generator=g) + 0.5
    z[800:900] = -1.0  # behind
    x = torch.cat([uv * z, z], 1)[None]  # (n=1, N, 3)
    read = product_of_reads(table, value_index(*pixel_positions(x, H, W), H, W, table.shape[1] - 1))  # (B, N)
    reference = sample_maps(maps[:, 0], dehomogenize(x[0]))
    assert torch.equal(read, reference)
    assert (reference == 1).sum() > 100  # outside and behind take part


def test_bound_entry_bounds_every_point_of_the_segment():
    H, W = 20, 24
    maps = blob_maps(1, H, W, seed=3)
    table = lookup_tables(maps)
    sentinel = table.shape[1] - 1
    g = torch.Generator().manual_seed(4)
    n_seg = 3000
    z0 = torch.rand(n_seg, dtype=torch.float64, generator=g) + 0.5
    z1 = torch.rand(n_seg, dtype=torch.float64, generator=g) + 0.5
    uv0 = torch.rand(n_seg, 2, dtype=torch.float64, generator=g) * torch.tensor([W + 1.0, H + 1.0]) - 1.0
    uv1 = uv0 + (torch.rand(n_seg, 2, dtype=torch.float64, generator=g) - 0.5) * 9
    x0 = torch.cat([uv0 * z0[:, None], z0[:, None]], 1)[None]
    x1 = torch.cat([uv1 * z1[:, None], z1[:, None]], 1)[None]
    uv0, uv1 = pixel_positions(x0, H, W)[0], pixel_positions(x1, H, W)[0]
    ok = clear_of_border(x0, uv0, H, W) & clear_of_border(x1, uv1, H, W)
    bound = table[0, bound_index(uv0, uv1, ok, H, W, sentinel)[0].long()]  # (S,)
    s = torch.linspace(0, 1, 101, dtype=torch.float64)[:, None, None]
    points = (1 - s) * x0 + s * x1  # (101, S, 3): the segment, in homogeneous coordinates
    values = sample_maps(maps[:, 0], dehomogenize(points.reshape(-1, 3))).reshape(101, n_seg)
    assert torch.all(values <= bound[None])
    assert (bound < 1).float().mean() > 0.3  # the bound is informative, not just the sentinel


# ------------------------------------------------------------------------------ search
@pytest.mark.parametrize("method", ["direct", "rectified"])
@pytest.mark.parametrize("binary", [False, True])
def test_pruned_search_equals_exhaustive_float64(method, binary):
    target, sources = rig()
    maps = torch.cat([blob_maps(3, 40, 48, seed=s, binary=binary) for s in range(2)])  # (2, 3, H, W)
    plan = plans(target, sources, torch.float64)[method]
    stats = assert_same_search(maps, plan)
    # The pruning path runs and pays: segments were skipped, some were refined. (This rig is
    # hard on pruning: the ROI overflows the small source images, and segments near a border
    # are bounded by the no-evidence value 1.)
    work = stats["coarse_samples"] + stats["fine_samples"]
    assert 0 < stats["fine_samples"] and work < (0.5 if binary else 0.8) * stats["samples"], stats


def test_pruned_search_without_ties_keeps_the_value():
    target, sources = rig()
    maps = blob_maps(3, 40, 48, seed=5, binary=True)
    plan = plans(target, sources, torch.float64)["direct"]
    assert_same_search(maps, plan, ties=False)
    with_ties, without = {}, {}
    best_samples_pruned(maps, plan, DEFAULT_MAX_MEMORY_BYTES, ties=True, stats=with_ties)
    best_samples_pruned(maps, plan, DEFAULT_MAX_MEMORY_BYTES, ties=False, stats=without)
    assert without["fine_samples"] < with_ties["fine_samples"]


def test_constant_maps_refine_only_segments_that_leave_a_source():
    target, sources = rig()
    maps = torch.full((1, 3, 40, 48), 0.5, dtype=torch.float64)
    plan = plans(target, sources, torch.float64)["direct"]
    stats = assert_same_search(maps, plan)
    # Inside every source all values tie (UB = LB): only segments that may leave a source's
    # map (bounded by 1, the no-evidence value) are refined.
    assert stats["fine_samples"] < 0.02 * stats["samples"], stats


def test_rays_missing_the_roi_and_sources_overflowing_or_behind():
    # The target looks past the box's edge (rays with no hit); one source is so close that the
    # subject overflows its image, another sits inside the ROI so ray points lie behind it.
    target = look_at("t", (0.0, -3.5, 0.2), at=(1.2, 0.0, 0.2))
    close = look_at("close", (0.3, 1.4, 0.3), at=(0.0, 0.0, 0.3), f=60.0)
    inside = look_at("inside", (0.6, 0.2, 0.1), at=(0.0, 2.0, 0.0))
    sources = [close, look_at("o", (-2.0, 2.5, 1.2)), inside]
    plan = direct_plan(target, sources, ROI_LO, ROI_HI, torch.float64, "cpu")
    assert plan.rays.numel() < target.width * target.height  # some rays miss
    for binary in (False, True):
        maps = blob_maps(3, 40, 48, seed=7, binary=binary)
        assert_same_search(maps, plan)
    out = search_rays(maps, plan, DEFAULT_MAX_MEMORY_BYTES)
    missed = torch.ones(target.width * target.height, dtype=torch.bool)
    missed[plan.rays] = False
    assert torch.all(out[:, missed] == 0)
    # Points outside the close source or behind the inside one are not carved by them.
    t = plan.first[:, None] + plan.step[:, None] * torch.arange(int(plan.counts.max()), dtype=torch.float64)
    for i in (0, 2):
        x = plan.a[i][:, None] + t[..., None] * plan.b[i][:, None]
        assert (value_index(*pixel_positions(x, 40, 48), 40, 48, BIG) == BIG).any()


def test_small_memory_cap_splits_into_chunks_without_changing_the_result():
    target, sources = rig()
    maps = blob_maps(3, 40, 48, seed=8)
    plan = plans(target, sources, torch.float64)["direct"]
    chunks = sorted_chunks(plan.counts, 100, 200_000)
    assert len(chunks) > 3
    assert chunks[0][0] == 0 and chunks[-1][1] == plan.counts.numel()
    assert all(a[1] == b[0] for a, b in zip(chunks, chunks[1:]))
    full = best_samples_pruned(maps, plan, DEFAULT_MAX_MEMORY_BYTES)
    assert torch.equal(best_samples_pruned(maps, plan, 200_000), full)
    assert_same_search(maps, plan, memory=200_000)


@pytest.mark.parametrize("search", ["auto", "tensor"])
@pytest.mark.parametrize("method", ["direct", "rectified"])
@pytest.mark.parametrize("plateaus", [False, True])
def test_gradient_equals_exhaustive_search(method, plateaus, search):
    # Plateaus (maps quantized to 3 levels) make corners and samples tie exactly: the same
    # sample must win and the corners' gradient must be split as the reference splits it.
    target, sources = rig()
    maps = blob_maps(3, 40, 48, seed=9)
    if plateaus:
        maps = torch.round(maps * 2) / 2
    plan = plans(target, sources, torch.float64)[method]
    weights = torch.rand(1, target.width * target.height, dtype=torch.float64,
                         generator=torch.Generator().manual_seed(2))
    grads = []
    for exhaustive in (False, True):
        p = maps.clone().requires_grad_()
        with search_mode(search):
            (search_rays(p, plan, DEFAULT_MAX_MEMORY_BYTES, exhaustive=exhaustive) * weights).sum().backward()
        grads.append(p.grad)
    assert grads[0].abs().sum() > 0
    assert (grads[0] - grads[1]).abs().max().item() <= 1e-12


def test_float32_fast_path_equals_float32_exhaustive():
    target, sources = rig()
    maps = blob_maps(3, 40, 48, seed=10, dtype=torch.float32)
    plan = direct_plan(target, sources, ROI_LO, ROI_HI, torch.float32, "cpu")
    assert_same_search(maps, plan)


# ------------------------------------------------------------------------------ plan cache
def test_plan_cache_hits_on_equal_cameras_and_misses_on_moved_ones():
    target, sources = rig()
    cache = PLAN_CACHE
    cache.clear()
    probs = blob_maps(3, 40, 48, seed=11)[0]
    first = shape_transfer(target, sources, probs, (ROI_LO, ROI_HI), method="direct")
    again = shape_transfer(target, sources, probs, (ROI_LO, ROI_HI), method="direct")
    assert cache.hits == 1 and cache.misses == 1 and torch.equal(first, again)
    moved = target.replace(t=target.t + np.array([0.0, 0.0, 1e-9]))
    shape_transfer(moved, sources, probs, (ROI_LO, ROI_HI), method="direct")
    shape_transfer(target, sources, probs.float(), (ROI_LO, ROI_HI), method="direct")
    assert cache.misses == 3
    cache.clear()
    uncached = shape_transfer(target, sources, probs, (ROI_LO, ROI_HI), method="direct")
    assert torch.equal(uncached, first)


def test_plan_cache_is_bounded_in_bytes():
    target, sources = rig()
    plan = direct_plan(target, sources, ROI_LO, ROI_HI, torch.float64, "cpu")
    cache = PlanCache(max_bytes=int(2.5 * plan.nbytes))
    for shift in range(5):
        cache.get(("k", shift), lambda: plan)
    assert len(cache._plans) == 2 and cache._bytes <= cache.max_bytes
    assert ("k", 4) in cache._plans and ("k", 0) not in cache._plans


# ------------------------------------------------------------------------------ many at once
@pytest.mark.parametrize("method", ["direct", "rectified"])
def test_many_equals_separate_transfers_values_and_gradients(method):
    target, sources = rig()
    cams = [target, *sources, look_at("small", (2.0, -2.4, 0.9), size=(30, 24))]
    jobs_cams = [(cams[0], [cams[1], cams[2]]), (cams[1], [cams[3], cams[0]]), (cams[4], [cams[2], cams[3]])]
    maps = [blob_maps(2, 40, 48, seed=20 + j)[0].requires_grad_() for j in range(3)]
    together = shape_transfer_many([(t, s, m) for (t, s), m in zip(jobs_cams, maps)], (ROI_LO, ROI_HI),
                                   method=method)
    weights = [torch.rand(o.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(j))
               for j, o in enumerate(together)]
    grads_together = torch.autograd.grad(sum((o * w).sum() for o, w in zip(together, weights)), maps)
    for j, ((t, s), m) in enumerate(zip(jobs_cams, maps)):
        alone = shape_transfer(t, s, m, (ROI_LO, ROI_HI), method=method)
        assert together[j].shape == (t.height, t.width)
        assert torch.equal(together[j], alone)
        (grad_alone,) = torch.autograd.grad((alone * weights[j]).sum(), m)
        assert (grads_together[j] - grad_alone).abs().max().item() <= 1e-12
        assert grad_alone.abs().sum() > 0


def test_many_names_the_bad_job():
    target, sources = rig()
    good = (target, sources[:2], torch.rand(2, 40, 48))
    with pytest.raises(ValueError, match=r"jobs\[1\]\.source_probs"):
        shape_transfer_many([good, (target, sources[:2], torch.rand(2, 40, 47))], (ROI_LO, ROI_HI))
    with pytest.raises(ValueError, match=r"jobs\[1\]\.source_probs"):
        shape_transfer_many([good, (target, sources[:2], torch.rand(2, 40, 48, dtype=torch.float64))],
                            (ROI_LO, ROI_HI))
    with pytest.raises(ValueError, match=r"jobs\[0\]"):
        shape_transfer_many([(target, sources)], (ROI_LO, ROI_HI))
    with pytest.raises(ValueError, match="jobs"):
        shape_transfer_many([], (ROI_LO, ROI_HI))


# ------------------------------------------------------------------------------ search_mode
def test_search_mode_holds_in_its_block_only():
    maps = torch.zeros(1, 3, 40, 48)
    assert use_compiled_search(maps)  # the CPU default
    with search_mode("tensor"):
        assert not use_compiled_search(maps)
        with search_mode("auto"):
            assert use_compiled_search(maps)
        assert not use_compiled_search(maps)
        seen_by_thread = []
        thread = threading.Thread(target=lambda: seen_by_thread.append(use_compiled_search(maps)))
        thread.start()
        thread.join()
        assert seen_by_thread == [True]  # another thread keeps the default
    assert use_compiled_search(maps)
    with pytest.raises(RuntimeError, match="inside"):
        with search_mode("tensor"):
            raise RuntimeError("inside")
    assert use_compiled_search(maps)  # restored when the block raises
    with pytest.raises(ValueError, match="search: expected one of"):
        with search_mode("numba"):
            pass


# ------------------------------------------------------------------------------ compiled search
def test_compiled_search_takes_unsorted_multi_job_batched_plans():
    # Three jobs (different targets and source sets) in one combined, unsorted plan, with a
    # batch of two map sets: each ray's winner is its own job's exhaustive winner.
    target, sources = rig()
    cams = [target, *sources]
    jobs = [(cams[0], [cams[1], cams[2]]), (cams[1], [cams[3], cams[0]]), (cams[3], [cams[2], cams[1]])]
    job_plans = [direct_plan(t, s, ROI_LO, ROI_HI, torch.float64, "cpu") for t, s in jobs]
    maps = [torch.cat([blob_maps(2, 40, 48, seed=30 + 2 * j + b, binary=(j == 1)) for b in range(2)])
            for j in range(3)]  # each (B=2, 2, H, W)
    combined = combine_plans(job_plans)
    assert not bool((combined.counts[1:] >= combined.counts[:-1]).all())  # really unsorted
    best, corners, inside = best_samples_compiled(torch.cat(maps, 1), combined)
    expected = torch.cat([best_samples_exhaustive(m, plan, DEFAULT_MAX_MEMORY_BYTES)
                          for m, plan in zip(maps, job_plans)], 1)
    assert torch.equal(best, expected)
    assert corners.shape == (4, 2, 2, combined.counts.numel()) and inside.shape == (2, 2, combined.counts.numel())
    assert bool(inside.any()) and not bool(inside.all())  # some winners fall outside a source
    # The tensor path on the same combined plan agrees.
    with search_mode("tensor"):
        tensor_values = search_rays(torch.cat(maps, 1), combined, DEFAULT_MAX_MEMORY_BYTES)
    assert torch.equal(search_rays(torch.cat(maps, 1), combined, DEFAULT_MAX_MEMORY_BYTES), tensor_values)


def test_compiled_search_float32_is_bitwise_the_float32_reference():
    target = look_at("t", (0.0, -3.5, 0.2), at=(1.2, 0.0, 0.2))
    sources = [look_at("close", (0.3, 1.4, 0.3), at=(0.0, 0.0, 0.3), f=60.0), look_at("o", (-2.0, 2.5, 1.2)),
               look_at("inside", (0.6, 0.2, 0.1), at=(0.0, 2.0, 0.0))]
    plan = direct_plan(target, sources, ROI_LO, ROI_HI, torch.float32, "cpu")
    for seed in range(3):
        maps = torch.round(blob_maps(3, 40, 48, seed=40 + seed, dtype=torch.float32) * 4) / 4  # ties
        assert torch.equal(best_samples_compiled(maps, plan)[0],
                           best_samples_exhaustive(maps, plan, DEFAULT_MAX_MEMORY_BYTES))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_numpy_composed_direct_plan_is_bitwise_the_tensor_composition(dtype):
    # shape_transfer_many composes the CPU training step's direct plans in numpy; every field
    # must be bitwise what combine_plans(direct_plan(...)) gives, including single-sample rays
    # (sources that look away from the ROI see no ray), and three sources.
    target, sources = rig()
    inside = look_at("inside", (0.6, 0.2, 0.1), at=(0.0, 2.0, 0.0))
    away = [look_at("away1", (0.0, 0.0, 5.0), at=(0.0, 0.5, 9.0)), look_at("away2", (4.0, 0.0, 5.0), at=(9.0, 0.0, 5.0))]
    cams = [target, *sources, inside]
    jobs = [(cams[0], [cams[1], cams[2]]), (cams[1], [cams[3], cams[0]]), (cams[3], away),
            (cams[2], [cams[4], cams[0]]), (cams[0], [cams[1], cams[2], cams[3]])]
    single_samples = []
    for jobs_here in (jobs[:4], jobs[4:]):
        expected = combine_plans([direct_plan(t, s, ROI_LO, ROI_HI, dtype, "cpu") for t, s in jobs_here])
        got = combined_direct_plan_cpu(jobs_here, ROI_LO, ROI_HI, dtype)
        for field in ("rays", "a", "b", "first", "step", "counts"):
            assert torch.equal(getattr(got, field), getattr(expected, field)), field
            assert getattr(got, field).dtype == getattr(expected, field).dtype, field
        assert got.pixels == expected.pixels
        assert (got.job is None) == (expected.job is None)
        if expected.job is not None:
            assert torch.equal(got.job, expected.job) and got.job.dtype == expected.job.dtype
        single_samples.append(int((expected.counts == 1).sum()))
    assert single_samples[0] > 0, "the case of single-sample rays is not exercised"


def test_winners_gradient_repeats_bit_for_bit_with_several_threads():
    """Many rays share a winning pixel, so the backward accumulates into it. Indexing's backward
    (index_put_ with accumulate) sums in thread order on a multi-threaded CPU, and the same spec
    then trained to different models; index_select's backward sums in index order."""
    generator = torch.Generator().manual_seed(0)
    probs0 = torch.rand((2, 9, 96, 96), generator=generator)
    corners = torch.randint(0, probs0.numel() // 50, (4, 9, 2, 4 * 96 * 96), generator=generator)
    inside = torch.rand(corners.shape[1:], generator=generator) > 0.1
    weights = torch.rand(corners.shape[2:], generator=generator)

    def gradient():
        probs = probs0.clone().requires_grad_(True)
        (value_at_corners(probs, corners, inside) * weights).sum().backward()
        return probs.grad

    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        reference = gradient()
        assert all(torch.equal(reference, gradient()) for _ in range(5))
        torch.set_num_threads(1)
        assert torch.equal(reference, gradient())  # and the one-thread sum is the same
    finally:
        torch.set_num_threads(threads)
