"""cross_supervision.forward_labeled (issue 24's candidate S1): a triplet's labeled views may skip
the network's second branch, because with labeled_belief "mask" nothing reads their prediction
there. The claim to hold: the skip changes nothing but batch norm's statistics. On a network
without batch norm the two settings train to the same losses, bit for bit; on any network the
branch pass sees exactly the triplets' unlabeled views."""
from __future__ import annotations

import pytest
import torch
from pydantic import ValidationError
from torch import nn

from crossview.model import registry
from crossview.train.method import branch_forwarded, branch_logits, sample_branch_views
from crossview.train.spec import CrossSupervision, ExperimentSpec
from crossview.train.spec.errors import SpecError
from tests.crossview.train.runs import load, run, tiny_spec

SKIP = {"forward_labeled": False}


@pytest.fixture
def batch_sizes(monkeypatch):
    """Registers "test-bn-free" (two convolutions, no batch norm) and "test-deeplab-counted" (the
    deeplab tiny network), both recording the batch size of every forward pass, in a copy of the
    registry (the registry is process-wide)."""
    monkeypatch.setattr(registry, "_FACTORIES", dict(registry._FACTORIES))
    sizes: list[int] = []

    class Counted(nn.Module):
        def __init__(self, inner):
            super().__init__()
            self.inner = inner

        def forward(self, images):
            if self.training:
                sizes.append(len(images))
            return self.inner(images)

    @registry.register_model("test-bn-free")
    def bn_free(preset, **kwargs):
        torch.manual_seed(0)
        return Counted(nn.Sequential(nn.Conv2d(3, 8, 3, padding=1), nn.ReLU(), nn.Conv2d(8, 2, 1)))

    @registry.register_model("test-deeplab-counted")
    def deeplab(preset, **kwargs):
        return Counted(registry._FACTORIES["deeplab"](preset, **kwargs))

    return sizes


def test_the_default_forwards_every_view_and_the_presets_are_unchanged():
    assert CrossSupervision().forward_labeled is True
    assert CrossSupervision.named("paper").forward_labeled is True
    assert CrossSupervision(**SKIP).preset_name is None


@pytest.mark.parametrize("fields, words", [
    ({"labeled_belief": "prediction"}, "needs labeled_belief 'mask'"),
    ({"labeled_per_triplet": 3}, "labeled_per_triplet 3"),
])
def test_a_skip_that_would_lose_a_term_is_refused_naming_why(rig_dir, fields, words):
    with pytest.raises(ValidationError, match=words):
        CrossSupervision(**SKIP, **fields)
    with pytest.raises(SpecError, match="spec field 'cross_supervision': .*" + words) as refused:
        ExperimentSpec(rig=str(rig_dir), cross_supervision={**SKIP, **fields})
    assert refused.value.fields == ["cross_supervision"]


def test_only_a_triplets_labeled_views_are_skipped(rig_dir):
    import numpy as np

    data, _ = load(tiny_spec(rig_dir))
    rng = np.random.default_rng(0)
    views, triplets = sample_branch_views("cross", data, rng, triplet_batch=6, labeled_per_triplet=1)
    kept = branch_forwarded(data, views, triplets, CrossSupervision(**SKIP))
    assert kept == [i for i, (f, c) in enumerate(views) if not data.labeled[f, c]]
    assert len(kept) < len(views)  # every triplet holds a labeled view
    assert branch_forwarded(data, views, triplets, CrossSupervision()) == list(range(len(views)))
    prior_views, none = sample_branch_views("prior", data, rng, triplet_batch=2, labeled_per_triplet=1)
    assert branch_forwarded(data, prior_views, none, CrossSupervision(**SKIP)) == list(range(len(prior_views)))


def test_skipped_logits_are_zeros_without_gradient_and_the_rest_is_one_pass():
    torch.manual_seed(0)
    model = nn.Conv2d(3, 2, 1)
    images = torch.rand(5, 3, 8, 8)
    out = branch_logits(model, images, [1, 3, 4], like=model(images[:1]))
    assert torch.equal(out[[1, 3, 4]], model(images[[1, 3, 4]]))
    assert torch.equal(out[[0, 2]], torch.zeros(2, 2, 8, 8))
    out[[0, 2]].sum().backward()
    assert model.weight.grad is None or not bool(model.weight.grad.any())
    assert torch.equal(branch_logits(model, images, [0, 1, 2, 3, 4], like=model(images[:1])), model(images))
    # Nothing to forward (a triplet of labeled views): zeros shaped as the supervised pass's logits.
    assert torch.equal(branch_logits(model, images, [], like=model(images[:1])), torch.zeros(5, 2, 8, 8))


def test_without_batch_norm_the_skip_trains_bit_for_bit_the_same(rig_dir, batch_sizes):
    spec = tiny_spec(rig_dir, model="test-bn-free", triplet_batch=3, iterations=8)
    data, eval_set = load(spec)
    every = run(spec, data, eval_set)
    sizes_every = list(batch_sizes)
    batch_sizes.clear()
    skipped = run(tiny_spec(rig_dir, model="test-bn-free", triplet_batch=3, iterations=8,
                            cross_supervision=SKIP), data, eval_set)
    assert skipped.losses == every.losses
    assert all("loss/cross" in row and "loss/prior" in row for row in every.losses)
    assert skipped.evaluations == every.evaluations
    # Supervised pass, branch pass, per iteration: the branch lost exactly one view per triplet
    # (labeled_per_triplet 1 draws one labeled view; the others are unlabeled by the tiny spec's draw).
    assert sizes_every[1::2] == [9] * 8 and sizes_every[0::2] == [3] * 8
    assert batch_sizes[0::2] == [3] * 8
    assert all(size <= 6 for size in batch_sizes[1::2])


def test_with_batch_norm_the_branch_sees_only_unlabeled_views_and_trains(rig_dir, batch_sizes):
    spec = tiny_spec(rig_dir, model="test-deeplab-counted", triplet_batch=2, iterations=4, cross_supervision=SKIP)
    data, eval_set = load(spec)
    result = run(spec, data, eval_set)
    assert len(result.losses) == 4 and all(torch.isfinite(torch.tensor(row["loss/total"])) for row in result.losses)
    assert batch_sizes[0::2] == [3] * 4
    assert all(1 <= size <= 4 for size in batch_sizes[1::2])


def test_a_triplet_of_labeled_views_alone_forwards_nothing_and_still_trains(rig_dir, batch_sizes):
    """labeled_per_triplet 1 may still draw three labeled views when most cameras are labeled: the
    branch then has nothing to forward (batch norm cannot normalise an empty batch), and the step
    trains on L_L and the triplet's masks alone."""
    labeled = ["cam00", "cam01", "cam02", "cam03", "cam04"]
    spec = tiny_spec(rig_dir, model="test-deeplab-counted", labeled_cameras=labeled, triplet_batch=1,
                     iterations=12, cross_supervision=SKIP)
    data, eval_set = load(spec)
    result = run(spec, data, eval_set)
    assert len(result.losses) == 12
    # 12 supervised passes of 3 views; branch passes of the triplet's 1 or 2 unlabeled views, and
    # none on the steps whose triplet was labeled throughout.
    assert batch_sizes.count(3) == 12 and set(batch_sizes) <= {1, 2, 3} and len(batch_sizes) < 24
