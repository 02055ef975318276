"""Ignored pixels (issue 22): a view's ``<frame>.ignore.png`` beside its mask marks pixels whose
label is unknown. No loss or metric counts them; as a hull or transfer source they may be
subject (the prior and the cross bound stay upper bounds); a rig without them trains as before."""
from __future__ import annotations

import shutil

import numpy as np
import torch

from crossview.formats.rig_folder import RigFolder, write_view_mask
from crossview.losses import labeled_loss
from crossview.masks.types import ViewMask
from crossview.train.data import EvalSet
from crossview.train.evaluate import evaluate, uncrop_probability
from crossview.train.method import Transfer
from crossview.train.prior import hull_priors
from tests.crossview.train.runs import load, run, tiny_spec

BAND = slice(30, 44)  # rows of the full 96 x 72 images: a void band across the subject


def _rig_with_band(rig_dir, out, *, flip: bool, ignore: bool):
    """A copy of the test rig whose every mask has the BAND ignored (``ignore``) and, with
    ``flip``, its truth in the BAND inverted (what a void region could hide: anything)."""
    shutil.copytree(rig_dir, out)
    folder = RigFolder.open(out)
    for cam in folder.rig.cameras:
        for frame in folder.mask_paths(cam.name):
            subject = folder.read_mask(cam.name, frame)
            band = np.zeros_like(subject)
            band[BAND] = True
            if flip:
                subject = np.where(band, ~subject, subject)
            write_view_mask(out, cam.name, frame, ViewMask(subject, band if ignore else None))
    return out


def test_labels_under_ignored_pixels_change_no_loss_no_gradient_no_metric(rig_dir, tmp_path):
    """Two rigs whose masks differ only inside their ignored pixels train to the same losses and
    metrics, bit for bit (L_L, L_P from the labeled hull, L_S with the masks as beliefs, IoU and
    pixel accuracy); without the ignore masks the same difference changes them."""
    kept = _rig_with_band(rig_dir, tmp_path / "kept", flip=False, ignore=True)
    flipped = _rig_with_band(rig_dir, tmp_path / "flipped", flip=True, ignore=True)
    unmarked = _rig_with_band(rig_dir, tmp_path / "unmarked", flip=True, ignore=False)
    results = []
    for folder in (kept, flipped, unmarked):
        spec = tiny_spec(folder, iterations=6, eval_interval=3, log_interval=3, checkpoint_interval=100)
        data, eval_set = load(spec)
        results.append(run(spec, data, eval_set))
    a, b, c = results
    assert a.losses == b.losses
    assert a.metrics == b.metrics and a.metrics["overall"]["views"] > 0
    for name, pa in a.model.state_dict().items():
        assert torch.equal(pa, b.model.state_dict()[name]), name
    assert a.losses != c.losses and a.metrics != c.metrics


def test_loaded_ignore_masks_reach_the_training_and_evaluation_views(rig_dir, tmp_path):
    banded = _rig_with_band(rig_dir, tmp_path / "banded", flip=False, ignore=True)
    data, eval_set = load(tiny_spec(banded))
    assert data.label_ignore is not None and data.label_ignore.shape == data.label_masks.shape
    assert bool(data.label_ignore[data.labeled].any()) and not bool(data.label_ignore[~data.labeled].any())
    assert eval_set.crop_ignore is not None and all(i is not None and i.any() for i in eval_set.crop_ignore)
    assert all(i.shape == m.shape for i, m in zip(eval_set.full_ignore, eval_set.full_masks))
    # Hull sources: subject and ignored pixels; loss pixels: all but the ignored ones.
    views = data.labeled_views()
    f, c = torch.tensor([v[0] for v in views]), torch.tensor([v[1] for v in views])
    assert torch.equal(data.label_beliefs(f, c), data.label_masks[f, c] | data.label_ignore[f, c])
    assert torch.equal(data.label_counted(f, c), ~data.label_ignore[f, c])


def test_a_rig_without_ignore_masks_loads_as_before(rig_dir, tmp_path):
    """No ignore file (or one that ignores nothing): no ignore tensors at all, so every loss and
    metric takes exactly the path it took before ignore masks existed."""
    data, eval_set = load(tiny_spec(rig_dir))
    assert data.label_ignore is None and eval_set.crop_ignore is None and eval_set.full_ignore is None
    views = data.labeled_views()
    f, c = torch.tensor([v[0] for v in views]), torch.tensor([v[1] for v in views])
    assert data.label_counted(f, c) is None
    assert data.label_beliefs(f, c).data_ptr() != 0 and torch.equal(data.label_beliefs(f, c), data.label_masks[f, c])
    empty = tmp_path / "empty-ignore"
    shutil.copytree(rig_dir, empty)
    (empty / "masks" / "cam00" / "000000.ignore.png").write_bytes(
        (rig_dir / "masks" / "cam00" / "000000.png").read_bytes())
    import cv2
    cv2.imwrite(str(empty / "masks" / "cam00" / "000000.ignore.png"), np.zeros((72, 96), np.uint8))
    data, _ = load(tiny_spec(empty))
    assert data.label_ignore is None


def test_the_labeled_loss_has_no_gradient_at_ignored_pixels():
    torch.manual_seed(0)
    logits = torch.randn(2, 2, 8, 8, dtype=torch.float64, requires_grad=True)
    labels = torch.rand(2, 8, 8) > 0.5
    ignored = torch.zeros(2, 8, 8, dtype=torch.bool)
    ignored[:, 2:5, 1:6] = True
    loss = labeled_loss(logits, labels, ~ignored, foreground_weight=3.0)
    (grad,) = torch.autograd.grad(loss, logits)
    assert bool((grad[:, :, 2:5, 1:6] == 0).all()) and bool((grad[~ignored[:, None].expand_as(grad)] != 0).all())
    # The truth under the ignored pixels changes neither the loss nor its gradient.
    other = torch.where(ignored, ~labels, labels)
    loss2 = labeled_loss(logits, other, ~ignored, foreground_weight=3.0)
    (grad2,) = torch.autograd.grad(loss2, logits)
    assert torch.equal(loss, loss2) and torch.equal(grad, grad2)
    assert not torch.equal(labeled_loss(logits, labels), labeled_loss(logits, other))


class _Constant(torch.nn.Module):
    """A "model" whose every prediction is one fixed foreground probability map."""

    def __init__(self, prob: torch.Tensor):
        super().__init__()
        p = prob.clamp(1e-4, 1 - 1e-4)
        self.logits = torch.nn.Parameter(torch.stack([torch.zeros_like(p), torch.log(p / (1 - p))]))

    def forward(self, images):
        return self.logits.expand(images.shape[0], -1, -1, -1)


def test_metrics_of_predictions_that_differ_only_in_ignored_pixels_are_equal(rig_dir):
    data, eval_set = load(tiny_spec(rig_dir))
    S = data.size
    region = torch.zeros(S, S, dtype=torch.bool)
    region[10:30, 5:40] = True
    base = torch.rand(S, S, generator=torch.Generator().manual_seed(2))
    other = torch.where(region, 1 - base, base)
    # Every evaluation view ignores the region in crop coordinates, and in full-image coordinates
    # every pixel whose uncropped prediction reads it.
    full_ignore = [uncrop_probability(region.numpy().astype(np.float32), data.boxes[c], m.shape[::-1]) > 0
                   for (_, c), m in zip(eval_set.views, eval_set.full_masks)]
    ignoring = EvalSet(eval_set.views, eval_set.crop_masks, eval_set.full_masks,
                       [region.numpy()] * len(eval_set.views), full_ignore)
    a = evaluate(_Constant(base), data, ignoring, "cpu")
    b = evaluate(_Constant(other), data, ignoring, "cpu")
    assert a == b
    assert evaluate(_Constant(base), data, eval_set, "cpu") != evaluate(_Constant(other), data, eval_set, "cpu")


def test_the_prior_from_labels_with_ignored_pixels_contains_the_true_prior(rig_dir):
    """Labels erased under a void band but marked ignored: every unlabeled view's prior (the
    labeled hull) still holds the prior of the true labels; erased without the mark it does not."""
    spec = tiny_spec(rig_dir, method="prior")
    data, _ = load(spec)
    settings = dict(threshold=spec.prior_threshold, transfer=Transfer.of(spec))
    truth = hull_priors(data, None, **settings)
    band = torch.zeros_like(data.label_masks)
    band[:, :, 14:26, :] = True
    band &= data.labeled[:, :, None, None]
    true_masks = data.label_masks.clone()
    data.label_masks = true_masks & ~band
    erased = hull_priors(data, None, **settings)
    data.label_ignore = band
    ignored = hull_priors(data, None, **settings)
    unlabeled = ~data.labeled
    assert bool((truth[unlabeled] & ~ignored[unlabeled]).sum() == 0)
    assert bool((truth[unlabeled] & ~erased[unlabeled]).any())


def test_an_ignored_label_pushes_no_source_through_the_cross_bound(rig_dir):
    """L_S with labels as beliefs: a labeled target raises its sources only where its label is
    known. With every labeled pixel ignored, L_S is the term of the unlabeled targets alone
    (value and gradient); with the labels known the labeled targets add to the gradient."""
    from crossview.losses import cross_view_loss
    from crossview.train.method import triplet_bounds, triplet_cross_loss
    from crossview.train.spec import CrossSupervision

    spec = tiny_spec(rig_dir)  # labeled cam00, cam02, cam04
    data, _ = load(spec)
    triplets = [[(0, 0), (0, 1), (0, 2)], [(1, 2), (1, 3), (1, 4)]]
    unlabeled_target = torch.tensor([[False, True, False]] * 2)[:, :, None, None]
    choice = CrossSupervision(labeled_belief="mask")
    settings = dict(threshold=0.5, transfer=Transfer.of(spec))

    def grad_of(loss_fn):
        probs = torch.full((2, 3, data.size, data.size), 0.5, requires_grad=True)
        loss = loss_fn(probs)
        return loss, torch.autograd.grad(loss, probs)[0]

    data.label_ignore = data.labeled[:, :, None, None].expand_as(data.label_masks).clone()
    loss, grad = grad_of(lambda p: triplet_cross_loss(data, triplets, p, choice, **settings)[0])

    def unlabeled_only(p):
        beliefs, upper, _ = triplet_bounds(data, triplets, p, choice, **settings)
        return cross_view_loss(beliefs, upper, unlabeled_target.expand_as(beliefs))
    expected, expected_grad = grad_of(unlabeled_only)
    assert torch.allclose(loss, expected) and torch.allclose(grad, expected_grad)
    data.label_ignore = None
    _, known = grad_of(lambda p: triplet_cross_loss(data, triplets, p, choice, **settings)[0])
    assert not torch.allclose(known, grad)
