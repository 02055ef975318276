"""Per-class bounds under occlusion between subjects (crossview.geometry.class_bounds).

An analytic scene of three subjects (crossview.synth.testing.CLASS_SUBJECTS) that stand in
front of each other from most directions, seen by ring, dome and handheld rigs. Class maps are
z-buffered at pixel centers (the visible class), silhouettes cast per subject alone. On these
exact data the transfer of each class's "may be k" source maps must hold, at every pixel, the
target's visible class-k mask AND k's whole silhouette; the transfer of the visible k-masks alone
must not (the scene really occludes: that shortcut is no upper bound).
"""
from __future__ import annotations

import functools

import numpy as np
import pytest
import torch

from crossview.geometry import shape_transfer
from crossview.geometry.class_bounds import (class_transfer, may_be_class_labels, may_be_class_probs,
                                             subject_probability, visible_class_maps)
from crossview.synth.testing import CLASS_SUBJECTS, ROI_BOX, make_rig, render_classes

CAMERAS = 6
K = len(CLASS_SUBJECTS)


@functools.lru_cache(maxsize=None)
def scene(kind: str):
    cams = make_rig(kind, CAMERAS, seed=2, size=(64, 48))
    visible, silhouettes = zip(*[render_classes(c) for c in cams])
    return cams, torch.as_tensor(np.stack(visible)), torch.as_tensor(np.stack(silhouettes))


def transfers(kind: str, method: str, target: int, maps_of):
    cams, visible, _ = scene(kind)
    src = [i for i in range(CAMERAS) if i != target]
    return class_transfer(cams[target], [cams[i] for i in src], maps_of(visible[src]), ROI_BOX, method=method)


@pytest.mark.parametrize("method", ["direct", "rectified"])
@pytest.mark.parametrize("kind", ["ring", "dome", "handheld"])
def test_class_transfer_of_exact_class_maps_holds_every_class_at_every_pixel(kind, method):
    _, visible, silhouettes = scene(kind)
    for target in range(CAMERAS):
        upper = transfers(kind, method, target, lambda v: may_be_class_labels(v, K))
        assert upper.shape == (K, 48, 64)
        for k in range(K):
            truth = visible[target] == k + 1
            assert truth.sum() > 20 or k > 0  # class 1 is in every view
            assert torch.all(upper[k][truth] >= 0.5), (target, k)
            # More: k's whole silhouette, the part hidden behind another subject included.
            assert torch.all(upper[k][silhouettes[target, k]] >= 0.5), (target, k)


@pytest.mark.parametrize("kind", ["ring", "dome", "handheld"])
def test_the_scene_occludes_so_the_visible_mask_alone_is_no_bound(kind):
    _, visible, silhouettes = scene(kind)
    hidden = (silhouettes.sum(1) >= 2).sum()
    assert hidden > 100  # pixels where one subject stands in front of another
    cut = 0
    for target in range(CAMERAS):
        naive = transfers(kind, "direct", target, lambda v: visible_class_maps(v, K))
        for k in range(K):
            truth = visible[target] == k + 1
            cut += int((naive[k][truth] < 0.5).sum())
    assert cut > 50, cut


def test_may_be_class_is_every_subject_class_and_the_ignored_pixels_for_every_class():
    labels = torch.tensor([[0, 1, 2], [3, 0, 1]])
    ignore = torch.tensor([[True, False, False], [False, False, False]])
    maps = may_be_class_labels(labels, 3, ignore)
    assert maps.shape == (3, 2, 3)
    expected = torch.tensor([[True, True, True], [True, False, True]])
    for k in range(3):
        assert torch.equal(maps[k], expected)
    assert torch.equal(may_be_class_labels(labels, 3)[0], labels > 0)


def test_soft_maps_of_one_hot_class_maps_are_the_label_maps():
    _, visible, _ = scene("ring")
    one_hot = torch.nn.functional.one_hot(visible.long(), K + 1).permute(0, 3, 1, 2).double()
    assert torch.equal(may_be_class_probs(one_hot), may_be_class_labels(visible, K).double())


def test_subject_probability_is_one_minus_background_and_the_foreground_channel_for_one_class():
    logits = torch.randn(4, 4, 8, 8, generator=torch.Generator().manual_seed(0))
    probs = torch.softmax(logits, dim=1)
    assert torch.allclose(subject_probability(probs), 1 - probs[:, 0], atol=1e-6)
    two = torch.softmax(logits[:, :2], dim=1)
    assert subject_probability(two).data_ptr() == two[:, 1].data_ptr()  # the very channel: bit for bit
    with pytest.raises(ValueError, match="K\\+1"):
        subject_probability(probs[:, :1])


@pytest.mark.parametrize("method", ["direct", "rectified"])
def test_every_class_bound_is_the_union_transfer_that_training_computes_once(method):
    cams, visible, _ = scene("dome")
    g = torch.Generator().manual_seed(1)
    probs = torch.softmax(torch.randn(CAMERAS - 1, K + 1, 48, 64, generator=g, dtype=torch.float64), dim=1)
    per_class = class_transfer(cams[0], cams[1:], may_be_class_probs(probs), ROI_BOX, method=method)
    union = shape_transfer(cams[0], cams[1:], subject_probability(probs), ROI_BOX, method=method)
    for k in range(K):
        assert torch.allclose(per_class[k], union, atol=1e-12)


def test_class_transfer_checks_its_maps():
    cams, visible, _ = scene("ring")
    with pytest.raises(ValueError, match="source_maps"):
        class_transfer(cams[0], cams[1:], may_be_class_labels(visible[1:], K)[:, 0], ROI_BOX)


def test_subject_probability_of_several_classes_never_exceeds_one_and_keeps_its_gradient():
    """The classes' sum rounds above 1 by an ulp on some pixels (float32 softmax); a map above 1
    turns off the compiled search's exact early exit (crossview/geometry/transfer/compiled.py,
    ``capped``) for every transfer of a class rig. The sum is cut to 1 there, and its gradient is
    the sum's everywhere (the cut is a constant, so training sees today's gradient)."""
    g = torch.Generator().manual_seed(0)
    logits = (4 * torch.randn(4, 4, 64, 64, generator=g)).requires_grad_()
    probs = torch.softmax(logits, dim=1)
    raw = probs[:, 1:].sum(dim=1)
    assert bool((raw > 1).any())  # the case exists in this sample
    subject = subject_probability(probs)
    assert bool((subject <= 1).all()) and bool((subject >= 0).all())
    assert torch.equal(subject[raw <= 1], raw[raw <= 1])  # bit for bit where nothing is cut
    assert bool((subject[raw > 1] == 1).all())
    weights = torch.rand(subject.shape, generator=g)
    (grad_cut,) = torch.autograd.grad((subject * weights).sum(), logits, retain_graph=True)
    (grad_sum,) = torch.autograd.grad((raw * weights).sum(), logits)
    assert torch.equal(grad_cut, grad_sum)
