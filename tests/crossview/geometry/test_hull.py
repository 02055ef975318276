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


@pytest.mark.parametrize(("kind", "method"), [("dome", "direct"), ("ring", "rectified")])
def test_ignored_pixels_never_carve_the_hull_stays_an_upper_bound_of_the_truth(kind, method):
    """Ignored pixels (issue 22: a void border, a "void" category) are unknown: a source whose
    label is erased and ignored there carves nothing there, so the hull from masks with ignore
    contains the true hull; the same erasure without ignore carves true subject away."""
    scene = synth_scene(kind)
    cameras, masks = cropped_views(scene, frame=1, size=48)
    chosen = spread_sources(scene, 4, 4)
    sources, truth = [cameras[i] for i in chosen], masks[chosen].bool()
    true_hull = binary_hull(cameras[4], sources, truth, scene.rig.roi, method=method)
    # A void band across every source's subject, its pixels unknown: erased from the labels.
    ignore = torch.zeros_like(truth)
    ignore[:, 18:30, :] = True
    erased = truth & ~ignore
    assert bool((truth & ignore).any())
    with_ignore = binary_hull(cameras[4], sources, erased, scene.rig.roi, method=method, ignore=ignore)
    assert bool((true_hull & ~with_ignore).sum() == 0)  # contains the true hull
    assert coverage(with_ignore.double(), masks[4].bool()) >= 0.995
    without = binary_hull(cameras[4], sources, erased, scene.rig.roi, method=method)
    assert bool((true_hull & ~without).any())  # the test can fail: erasure alone carves
    # Float maps: ignored pixels become 1 (never carve) as bool ones become True.
    soft = binary_hull(cameras[4], sources, erased.double(), scene.rig.roi, method=method, ignore=ignore)
    assert torch.equal(soft, with_ignore)
    # No ignore mask is today's path, bit for bit.
    assert torch.equal(binary_hull(cameras[4], sources, truth, scene.rig.roi, method=method, ignore=None), true_hull)
