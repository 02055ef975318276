"""The bound holds in training crops when the subject fills the view and leaves it.

A synthetic dome framed tight (``zoom`` 3: the ROI's projection reaches far past every image,
the subject touches the border of most views), exact calibration, one frame. With the true
masks, the binary hull of the labeled views (the prior), the cross bounds of triplets and the
check, all computed on the training crops, must cover every unlabeled view's mask: a crop's
padding beyond its image is no evidence (docs/architecture.md), in every one of these code paths.
Before 2026-12-15 the padding carved like background: minimum prior cover 0.14-0.55 here.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from crossview.check import check_rig, cover_and_excess
from crossview.geometry.roi import crop_box, crop_in_image, in_image_share
from crossview.train.data import load_rig_data
from crossview.train.method import Transfer, triplet_bounds
from crossview.train.prior import compute_priors
from crossview.train.spec import ExperimentSpec

SIZE = 64
CAMERAS = 12
MIN_COVER = 0.99  # the issue's acceptance threshold, on the mask eroded by a pixel as the check


@pytest.fixture(scope="module")
def tight_rig(tmp_path_factory) -> Path:
    from crossview.synth import make_scene

    out = tmp_path_factory.mktemp("tight") / "dome"
    make_scene(rig="dome", cameras=CAMERAS, frames=1, size=(160, 120), seed=3, zoom=3.0).write(out)
    return out


def labeled_names(count: int) -> list[str]:
    return [f"cam{i:02d}" for i in range(0, CAMERAS, CAMERAS // count)][:count]


def test_the_rig_is_the_regime_of_issue_11(tight_rig):
    """Its subject touches the border of most views and the ROI reaches past every image."""
    from crossview.formats.rig_folder import RigFolder

    folder = RigFolder.open(tight_rig)
    touching, shares = 0, []
    for cam in folder.rig.cameras:
        mask = folder.read_mask(cam.name, 0) > 0
        touching += bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())
        shares.append(in_image_share(crop_box(cam, folder.rig.roi, mode="square"), cam.width, cam.height))
    assert touching >= CAMERAS // 2
    assert max(shares) < 0.75 and np.median(shares) < 0.6


@pytest.mark.parametrize("mode", ["clipped", "square"])
def test_training_crops_hold_only_image_when_clipped(tight_rig, mode):
    data, _ = load_rig_data(tight_rig, labeled_names(2), size=SIZE, crop_mode=mode)
    share = np.mean([in_image_share(box, cam.width, cam.height) for box, cam in zip(data.boxes, data.full_cameras)])
    valid = data.in_image.float().mean().item()
    if mode == "clipped":
        assert share == 1.0 and valid == 1.0
    else:
        assert share < 0.6
        # The validity mask is the crop's in-image share, pixel for pixel (up to a pixel's edge).
        assert abs(valid - share) < 2.0 / SIZE * 2


def test_crop_in_image_marks_exactly_the_pixels_inside():
    box = (-10.0, 5.0, 30.0, 45.0)  # 40 px wide, 10 px of it left of a 20x30 image
    inside = crop_in_image(box, 8, width=20, height=30)
    # Column j's center is at -10 + (j + 1/2) 5: inside [-0.5, 19.5) for j = 2..5 (2.5 .. 17.5).
    assert inside[0].tolist() == [False, False, True, True, True, True, False, False]
    # Row i's center at 5 + (i + 1/2) 5: inside below 29.5 for i = 0..4 (7.5 .. 27.5).
    assert inside[:, 2].tolist() == [True, True, True, True, True, False, False, False]


@pytest.mark.parametrize("mode", ["clipped", "square"])
@pytest.mark.parametrize("labeled", [2, 5])
def test_the_prior_covers_every_unlabeled_view(tight_rig, mode, labeled):
    names = labeled_names(labeled)
    data, eval_set = load_rig_data(tight_rig, names, size=SIZE, crop_mode=mode)
    spec = ExperimentSpec(rig=str(tight_rig), labeled_cameras=names, method="prior", input_size=SIZE)
    priors = compute_priors(data, spec, "cpu", bootstrap=None)
    covers = [cover_and_excess(eval_set.crop_masks[k].numpy(), priors[f, c].numpy(), data.in_image[c].numpy())[0]
              for k, (f, c) in enumerate(eval_set.views)]
    assert len(covers) == CAMERAS - labeled
    assert min(covers) >= MIN_COVER, np.round(covers, 3).tolist()


@pytest.mark.parametrize("mode", ["clipped", "square"])
def test_cross_bounds_cover_every_target(tight_rig, mode):
    """With the truth as every view's belief, each triplet target's transferred bound holds its mask."""
    names = labeled_names(2)
    data, eval_set = load_rig_data(tight_rig, names, size=SIZE, crop_mode=mode)
    truth = {v: eval_set.crop_masks[k] for k, v in enumerate(eval_set.views)}
    truth.update({v: data.label_masks[v] for v in data.labeled_views()})
    labeled = [c for c in range(CAMERAS) if data.labeled[0, c]]
    unlabeled = [c for c in range(CAMERAS) if not data.labeled[0, c]]
    # Every unlabeled camera in a triplet with one labeled and one other unlabeled view, and
    # every pair of unlabeled views with both labeled views: all three roles of each view.
    triplets = [[(0, labeled[k % 2]), (0, c), (0, unlabeled[(k + 3) % len(unlabeled)])]
                for k, c in enumerate(unlabeled)]
    triplets += [[(0, labeled[0]), (0, labeled[1]), (0, c)] for c in unlabeled]
    probs = torch.stack([torch.stack([truth[v].to(torch.float32) for v in t]) for t in triplets])
    # The old source_push "labeled" and "all": the same bound, with and without its gradient.
    for unlabeled_bound in ("soft", "soft_raises_sources"):
        spec = ExperimentSpec(rig=str(tight_rig), labeled_cameras=names, input_size=SIZE,
                              cross_supervision={"unlabeled_bound": unlabeled_bound})
        _, upper, _ = triplet_bounds(data, triplets, probs, spec.cross_supervision,
                                     threshold=spec.prior_threshold, transfer=Transfer.of(spec))
        covers = [cover_and_excess(probs[k, t].numpy() > 0.5, upper[k, t].detach().numpy() >= 0.5,
                                   data.in_image[c].numpy())[0]
                  for k, tri in enumerate(triplets) for t, (_, c) in enumerate(tri)]
        covers = [x for x in covers if not np.isnan(x)]
        assert len(covers) >= 2 * len(triplets)
        assert min(covers) >= MIN_COVER, (unlabeled_bound, np.round(sorted(covers)[:5], 3).tolist())


@pytest.mark.parametrize("mode", ["clipped", "square"])
def test_the_check_on_training_crops_passes_every_view(tight_rig, mode):
    names = labeled_names(2)
    data, eval_set = load_rig_data(tight_rig, names, size=SIZE, crop_mode=mode)
    masks = {data.camera_names[c]: eval_set.crop_masks[k].numpy() for k, (_, c) in enumerate(eval_set.views)}
    masks.update({data.camera_names[c]: data.label_masks[f, c].numpy() for f, c in data.labeled_views()})
    in_image = {name: data.in_image[c].numpy() for c, name in enumerate(data.camera_names)}
    results = check_rig(data.cameras, masks, data.roi, method="direct", in_image=in_image, find_culprits=False)
    assert len(results) == CAMERAS
    assert all(r.passed for r in results), [(r.camera, round(r.cover, 3)) for r in results if not r.passed]


def test_zoom_scales_only_the_focal_lengths():
    from crossview.synth import make_scene

    for kind in ("dome", "ring", "handheld"):
        plain = make_scene(rig=kind, cameras=4, frames=1, size=(64, 48), seed=2)
        tight = make_scene(rig=kind, cameras=4, frames=1, size=(64, 48), seed=2, zoom=2.5)
        for a, b in zip(plain.rig.cameras, tight.rig.cameras):
            assert np.allclose(b.K[[0, 1], [0, 1]], 2.5 * a.K[[0, 1], [0, 1]])
            assert np.array_equal(a.K[:2, 2], b.K[:2, 2])
            assert np.array_equal(a.R, b.R) and np.array_equal(a.t, b.t)
        assert np.array_equal(plain.rig.roi.min, tight.rig.roi.min)
    with pytest.raises(ValueError, match="zoom"):
        make_scene(zoom=0.0)
