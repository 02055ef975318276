"""Autocast where it is safe (crossview/precision.py): under CPU autocast (bfloat16) the losses
stay float32, the transfer run at the training loop's call sites keeps its upper bound bitwise,
and a training step with the spec's ``autocast`` gives the float32 step's losses within 2%."""
from __future__ import annotations

import functools

import pytest
import torch

from crossview.geometry import shape_transfer
from crossview.losses import cross_view_loss, labeled_loss, prior_loss
from crossview.precision import full_precision
from crossview.synth import make_scene
from crossview.synth.testing import coverage

BF16 = dict(device_type="cpu", dtype=torch.bfloat16)


def test_losses_under_autocast_are_float32_and_equal_the_float32_losses():
    logits = torch.randn(2, 2, 24, 24)
    labels = torch.rand(2, 24, 24) > 0.7
    p, bound = torch.rand(2, 24, 24), torch.rand(2, 24, 24)
    valid = torch.rand(2, 24, 24) > 0.2
    exact = [labeled_loss(logits, labels, foreground_weight=5.0), cross_view_loss(p, bound, valid),
             prior_loss(p, bound > 0.5, valid)]
    with torch.autocast(**BF16):
        same = [labeled_loss(logits, labels, foreground_weight=5.0), cross_view_loss(p, bound, valid),
                prior_loss(p, bound > 0.5, valid)]
        # What a network under autocast hands over: bfloat16 logits and probabilities.
        half = [labeled_loss(logits.bfloat16(), labels, foreground_weight=5.0),
                cross_view_loss(p.bfloat16(), bound.bfloat16(), valid), prior_loss(p.bfloat16(), bound > 0.5, valid)]
    assert all(torch.equal(a, b) for a, b in zip(exact, same))  # float32 inputs: bitwise
    assert all(h.dtype == torch.float32 for h in half)
    # bfloat16 inputs: computed in float32 from the rounded inputs (8 bits of mantissa: 0.4%).
    rounded = [labeled_loss(logits.bfloat16().float(), labels, foreground_weight=5.0),
               cross_view_loss(p.bfloat16().float(), bound.bfloat16().float(), valid),
               prior_loss(p.bfloat16().float(), bound > 0.5, valid)]
    assert all(torch.equal(a, b) for a, b in zip(half, rounded))
    assert all(torch.allclose(a, b, rtol=1e-2) for a, b in zip(half, exact))


@functools.lru_cache(maxsize=1)
def dome():
    scene = make_scene(rig="dome", cameras=5, frames=1, size=(80, 60), seed=1)
    _, masks = scene.render(0)
    return scene, masks


@pytest.mark.parametrize("method", ("direct", "rectified"))
def test_transfer_at_the_loops_call_sites_keeps_the_upper_bound_under_autocast(method):
    from crossview.geometry.transfer import PIECE_CACHE, PLAN_CACHE

    scene, masks = dome()
    cams = scene.rig.cameras
    probs = torch.as_tensor(masks[1:], dtype=torch.float32)
    reference = shape_transfer(cams[0], cams[1:], probs, scene.rig.roi, method=method)
    PLAN_CACHE.clear()
    PIECE_CACHE.clear()  # the plans are built again, inside the autocast region
    with torch.autocast(**BF16), full_precision(probs):
        out = shape_transfer(cams[0], cams[1:], probs.bfloat16().float(), scene.rig.roi, method=method)
    assert out.dtype == torch.float32 and torch.equal(out, reference)
    assert masks[0].sum() > 50 and coverage(out, masks[0]) >= 0.995  # the bound property, as test_transfer's


def test_a_training_step_with_autocast_matches_the_float32_step(tmp_path):
    from crossview.train.data import EvalSet, load_rig_data
    from crossview.train.loop import prepare_priors, train
    from crossview.train.spec import ExperimentSpec

    rig = make_scene(rig="dome", cameras=6, frames=1, size=(64, 48), seed=0).write(tmp_path / "rig")
    labeled = ["cam00", "cam02", "cam04"]
    data, _ = load_rig_data(rig, labeled, size=32)
    losses = {}
    for autocast in (False, True):
        spec = ExperimentSpec(rig=str(rig), labeled_cameras=labeled, method="cross", preset="tiny", input_size=32,
                              iterations=2, device="cpu", autocast=autocast, record_views=0)
        result = train(spec, data, EvalSet.empty(data.size), priors=prepare_priors(spec, data))
        losses[autocast] = result.losses
    for fp32, mixed in zip(losses[False], losses[True]):
        for name, value in fp32.items():
            if name.startswith("loss/"):
                assert mixed[name] == pytest.approx(value, rel=0.02, abs=1e-3), (name, fp32, mixed)
