"""shape_transfer_many's ``wanted``: a job searches only the target pixels it is asked for.

L_S reads a labeled target's bound only where its mask is 1 (elsewhere the term is 0 times the
bound), so training asks for those rays alone (crossview.train.method.transfer_triplets). Where
a pixel is wanted the value and the gradient are the full transfer's, bitwise, on every method
and search; elsewhere the value is 1, the trivial upper bound, with no gradient, so the result
is still an upper bound of the truth at every pixel.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from crossview.geometry.transfer import search_mode, shape_transfer_many
from crossview.synth import testing

from .test_transfer_speedups import ROI_HI, ROI_LO, blob_maps, look_at, rig

ROI = (ROI_LO, ROI_HI)


def jobs_and_wanted(dtype):
    target, sources = rig()
    cams = [target, *sources, look_at("small", (2.0, -2.4, 0.9), size=(30, 24))]
    pairs = [(cams[0], [cams[1], cams[2]]), (cams[1], [cams[3], cams[0]]), (cams[4], [cams[2], cams[3]])]
    maps = [blob_maps(2, 40, 48, seed=40 + j, dtype=dtype)[0].requires_grad_() for j in range(3)]
    g = torch.Generator().manual_seed(5)
    wanted = [torch.rand(pairs[0][0].height, pairs[0][0].width, generator=g) < 0.3, None,
              torch.rand(pairs[2][0].height, pairs[2][0].width, generator=g) < 0.6]
    return [(t, s, m) for (t, s), m in zip(pairs, maps)], maps, wanted


@pytest.mark.parametrize("method", ["direct", "rectified"])
@pytest.mark.parametrize("search", ["auto", "tensor"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_wanted_pixels_are_the_full_transfer_bitwise_and_the_rest_is_one(method, search, dtype):
    jobs, maps, wanted = jobs_and_wanted(dtype)
    with search_mode(search):
        full = shape_transfer_many(jobs, ROI, method=method)
        part = shape_transfer_many(jobs, ROI, method=method, wanted=wanted)
    for j, (f, p, w) in enumerate(zip(full, part, wanted)):
        w = torch.ones_like(f, dtype=torch.bool) if w is None else w
        assert p.shape == f.shape and p.dtype == f.dtype
        assert torch.equal(p[w], f[w]), f"job {j}"
        assert bool((p[~w] == 1).all()), f"job {j}"
    # The gradient of anything that reads only wanted pixels is the full transfer's.
    g = torch.Generator().manual_seed(9)
    weights = [torch.rand(f.shape, generator=g, dtype=dtype) * (1 if w is None else w) for f, w in zip(full, wanted)]
    grad_full = torch.autograd.grad(sum((f * w).sum() for f, w in zip(full, weights)), maps)
    grad_part = torch.autograd.grad(sum((p * w).sum() for p, w in zip(part, weights)), maps)
    for a, b in zip(grad_full, grad_part):
        assert torch.equal(a, b)
        assert a.abs().sum() > 0


def test_wanted_keeps_the_upper_bound_on_exact_masks():
    """Exact binary masks of the analytic scene: the transfer with any selection still covers
    the target's true mask (1 where not searched, the full transfer where searched)."""
    cams = testing.make_rig("dome", 5, seed=1, size=(48, 40))
    masks = torch.as_tensor(np.stack([testing.render_mask(c) for c in cams])).double()
    wanted = torch.zeros(cams[0].height, cams[0].width, dtype=torch.bool)
    wanted[::2] = True
    (out,) = shape_transfer_many([(cams[0], cams[1:], masks[1:])], testing.ROI_BOX, method="direct", wanted=[wanted])
    truth = masks[0] > 0.5
    assert bool(truth.any()) and bool((out[truth] >= 1 - 1e-9).all())


def test_wanted_names_the_bad_entry():
    jobs, _, wanted = jobs_and_wanted(torch.float64)
    with pytest.raises(ValueError, match=r"wanted: expected one entry per job \(3\), got 2"):
        shape_transfer_many(jobs, ROI, wanted=wanted[:2])
    with pytest.raises(ValueError, match=r"wanted\[2\]: expected a bool tensor of the target's 24x30 pixels"):
        shape_transfer_many(jobs, ROI, wanted=[None, None, wanted[0]])
    with pytest.raises(ValueError, match=r"wanted\[0\]: expected a bool tensor"):
        shape_transfer_many(jobs, ROI, wanted=[wanted[0].double(), None, None])


@pytest.mark.parametrize("search", ["auto", "tensor"])
def test_nothing_wanted_searches_nothing_and_is_one(search):
    jobs, maps, _ = jobs_and_wanted(torch.float64)
    nothing = [torch.zeros(t.height, t.width, dtype=torch.bool) for t, _, _ in jobs]
    with search_mode(search):
        out = shape_transfer_many(jobs, ROI, method="direct", wanted=nothing)
    assert all(bool((o == 1).all()) for o in out)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_composing_only_the_wanted_rays_is_selecting_them_from_the_whole_plan(dtype):
    """The compiled direct path composes the wanted rays only (combined_direct_plan_cpu's
    ``wanted``); the other paths select them from the whole plan (plans.select_rays). Field for
    field the same plan."""
    from crossview.geometry.transfer.direct import combined_direct_plan_cpu
    from crossview.geometry.transfer.plans import select_rays

    jobs, _, wanted = jobs_and_wanted(dtype)
    pairs = [(t, list(s)) for t, s, _ in jobs]
    flat = [None if w is None else w.reshape(-1).numpy() for w in wanted]
    whole = combined_direct_plan_cpu(pairs, ROI_LO, ROI_HI, dtype)
    mask = torch.cat([torch.ones(t.height * t.width, dtype=torch.bool) if w is None else w.reshape(-1)
                      for (t, _), w in zip(pairs, wanted)])
    selected = select_rays(whole, mask)
    composed = combined_direct_plan_cpu(pairs, ROI_LO, ROI_HI, dtype, flat)
    assert composed.pixels == selected.pixels and 0 < composed.rays.numel() < whole.rays.numel()
    for name in ("rays", "a", "b", "first", "step", "counts", "job"):
        assert torch.equal(getattr(composed, name), getattr(selected, name)), name
