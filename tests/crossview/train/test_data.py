"""Training data: the three roles of views (labeled, evaluation, unlabeled) and color-only
augmentation."""
from __future__ import annotations

import pytest
import torch

from crossview.train.data import EvalSet, color_augment, load_rig_data
from tests.crossview.train.runs import SIZE


def test_views_take_their_roles_from_the_labeled_cameras(rig_dir):
    data, eval_set = load_rig_data(rig_dir, ["cam01", "cam04"], size=SIZE)
    assert data.images.shape == (2, 6, 3, SIZE, SIZE) and data.images.dtype == torch.uint8
    assert data.labeled_views() == [(f, c) for f in (0, 1) for c in (1, 4)]
    # Every other camera's masks are held out for evaluation, and their views are unlabeled data.
    assert eval_set.views == [(f, c) for f in (0, 1) for c in (0, 2, 3, 5)] == data.unlabeled_views()
    assert eval_set.crop_masks.shape == (8, SIZE, SIZE) and len(eval_set.full_masks) == 8
    assert eval_set.full_masks[0].shape == (72, 96)
    assert not bool(data.label_masks[~data.labeled].any())  # no training mask outside the labeled views
    assert all(bool(data.label_masks[f, c].any()) for f, c in data.labeled_views())
    assert len(data.cameras) == 6 and all(cam.width == cam.height == SIZE for cam in data.cameras)


def test_loading_names_what_is_wrong(rig_dir):
    with pytest.raises(ValueError, match="labeled_cameras.*cam09"):
        load_rig_data(rig_dir, ["cam09"], size=SIZE)
    with pytest.raises(ValueError, match=r"frames: \[7\]"):
        load_rig_data(rig_dir, ["cam00"], size=SIZE, frames=[0, 7])
    data, _ = load_rig_data(rig_dir, ["cam00"], size=SIZE, frames=[1])
    assert data.frames == [1] and data.images.shape[0] == 1


def test_an_empty_evaluation_set_has_no_views():
    empty = EvalSet.empty(32)
    assert empty.views == [] and empty.crop_masks.shape == (0, 32, 32) and empty.full_masks == []


def test_color_augment_changes_colors_only_and_repeats_by_generator():
    """A per-image, per-channel monotone map: pixels equal before are equal after (no pixel
    moves, so the cropped cameras stay right), values stay in [0, 1], and one generator seed
    gives one result."""
    checker = (torch.arange(16 * 16).reshape(16, 16) + torch.arange(16).reshape(16, 1)) % 2
    images = torch.stack([checker.float() * 0.6 + 0.2] * 3)[None].repeat(4, 1, 1, 1)  # (4, 3, 16, 16)
    out = color_augment(images, torch.Generator().manual_seed(3))
    assert torch.equal(out, color_augment(images, torch.Generator().manual_seed(3)))
    assert not torch.equal(out, color_augment(images, torch.Generator().manual_seed(4)))
    assert not torch.equal(out, images) and float(out.min()) >= 0.0 and float(out.max()) <= 1.0
    for b in range(4):
        for ch in range(3):
            on, off = out[b, ch][checker == 1], out[b, ch][checker == 0]
            assert bool((on == on[0]).all()) and bool((off == off[0]).all()) and float(on[0]) > float(off[0])
