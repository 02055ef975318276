"""Binary visual hull (paper Eq. sfs) on analytic rigs."""
from __future__ import annotations

import pytest
import torch

from crossview.geometry import binary_hull, shape_transfer
from tests.crossview.test_transfer import ROI_BOX, coverage, iou, make_rig, masks_of, render_mask


@pytest.mark.parametrize("method", ["direct", "rectified"])
def test_hull_is_bool_covers_the_truth_and_equals_thresholded_transfer(method):
    cams = make_rig("dome", 4, seed=3, size=(64, 48))
    masks = masks_of(cams[1:])
    hull = binary_hull(cams[0], cams[1:], masks.bool(), ROI_BOX, method=method)
    assert hull.dtype == torch.bool and hull.shape == (48, 64)
    assert coverage(hull.double(), render_mask(cams[0])) >= 0.995
    transferred = shape_transfer(cams[0], cams[1:], masks, ROI_BOX, method=method)
    assert torch.equal(hull, transferred >= 0.5)


def test_hull_thresholds_soft_maps_and_carries_no_gradient():
    cams = make_rig("ring", 3, seed=4, size=(48, 36))
    masks = masks_of(cams[1:])
    soft = (0.3 + 0.4 * masks).requires_grad_()  # 0.7 inside, 0.3 outside
    hull = binary_hull(cams[0], cams[1:], soft, ROI_BOX, threshold=0.5, method="direct")
    assert not hull.requires_grad
    assert torch.equal(hull, binary_hull(cams[0], cams[1:], masks.bool(), ROI_BOX, method="direct"))
    # A threshold above every value carves everything the sources see.
    empty = binary_hull(cams[0], cams[1:], soft, ROI_BOX, threshold=0.9, method="direct")
    assert iou(empty, hull) < 1 and empty.sum() < hull.sum()


def test_hull_rejects_non_tensor_masks():
    cams = make_rig("ring", 3, size=(16, 12))
    with pytest.raises(ValueError, match="source_masks"):
        binary_hull(cams[0], cams[1:], [[0]], ROI_BOX)
