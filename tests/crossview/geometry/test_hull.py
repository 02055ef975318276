"""Binary visual hull (paper Eq. sfs) on the project's synthetic rigs (crossview.synth)."""
from __future__ import annotations

import pytest
import torch

from crossview.geometry import binary_hull, shape_transfer
from crossview.synth.testing import ROI_BOX, coverage, cropped_views, iou, make_rig, spread_sources
from tests.crossview.geometry.test_transfer import synth_scene


@pytest.mark.parametrize(("kind", "method"), [("dome", "direct"), ("ring", "rectified"), ("handheld", "direct")])
def test_hull_is_bool_covers_the_truth_and_equals_thresholded_transfer(kind, method):
    scene = synth_scene(kind)
    cameras, masks = cropped_views(scene, frame=1, size=48)
    chosen = spread_sources(scene, 4, 4)
    sources = [cameras[i] for i in chosen]
    hull = binary_hull(cameras[4], sources, masks[chosen].bool(), scene.rig.roi, method=method)
    assert hull.dtype == torch.bool and hull.shape == (48, 48)
    assert coverage(hull.double(), masks[4].bool()) >= 0.995
    transferred = shape_transfer(cameras[4], sources, masks[chosen], scene.rig.roi, method=method)
    assert torch.equal(hull, transferred >= 0.5)


def test_hull_thresholds_soft_maps_and_carries_no_gradient():
    scene = synth_scene("ring")
    cameras, masks = cropped_views(scene, frame=0, size=48)
    chosen = spread_sources(scene, 0, 2)
    sources, masks = [cameras[i] for i in chosen], masks[chosen]
    soft = (0.3 + 0.4 * masks).requires_grad_()  # 0.7 inside, 0.3 outside
    hull = binary_hull(cameras[0], sources, soft, scene.rig.roi, threshold=0.5, method="direct")
    assert not hull.requires_grad
    assert torch.equal(hull, binary_hull(cameras[0], sources, masks.bool(), scene.rig.roi, method="direct"))
    # A threshold above every value carves everything the sources see.
    empty = binary_hull(cameras[0], sources, soft, scene.rig.roi, threshold=0.9, method="direct")
    assert iou(empty, hull) < 1 and empty.sum() < hull.sum()


def test_hull_rejects_non_tensor_masks():
    cams = make_rig("ring", 3, size=(16, 12))
    with pytest.raises(ValueError, match="source_masks"):
        binary_hull(cams[0], cams[1:], [[0]], ROI_BOX)
