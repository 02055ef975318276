"""Voxel carving, the transfer's slow reference (crossview.geometry.carving), checked on its own.

Its octree brackets the exact hull (:func:`exact_hull`) independently, and keeps exactly the
uniform grid's voxels: the transfer's acceptance tests (test_transfer.py) rest on both.
"""
from __future__ import annotations

import pytest
import torch

from crossview.geometry.carving import (matched_resolution, octree_carve, render_boxes, render_occupancy,
                                        voxel_carve)
from tests.crossview.geometry.test_transfer import (CROP_PX, RIG_KINDS, carving_case, carving_views, exact_case,
                                                    uniform_grid_by_octree)


@pytest.mark.parametrize("kind", RIG_KINDS)
def test_octree_carving_brackets_the_exact_hull(kind):
    # An independent check of exact_hull: boxes the octree proves inside the hull render inside
    # its exact silhouette, and all boxes not proven outside render over it. Finest boxes 0.5 px.
    target, sources, masks, roi, _, truth = carving_case(kind)
    exact = exact_case(kind)
    boxes = octree_carve(sources, masks, roi, matched_resolution([target, *sources], roi, footprint_px=2.0), 2)
    inner = render_boxes(boxes.select(boxes.proven), target)
    outer = render_boxes(boxes, target)
    assert inner.sum() > 0.9 * exact.sum()  # not vacuous: the bracket is tight
    assert not (inner & ~exact).any()
    assert not (exact & ~outer).any()
    assert not (truth & ~exact).any()  # the hull holds the subject


def test_octree_keeps_the_uniform_voxel_hull():
    # What lets the acceptance test afford fine voxels: the octree's kept boxes render exactly
    # as voxel_carve's grid at the same (finest) resolution. 64 px crops, half-pixel voxels.
    target, sources, masks, roi, _ = carving_views("dome", CROP_PX)
    resolution = matched_resolution([target, *sources], roi, footprint_px=0.5)
    kept, fine = uniform_grid_by_octree(sources, masks, roi, resolution, 2)
    uniform = render_occupancy(voxel_carve(sources, masks, roi, fine), roi, target) >= 0.5
    octree = render_boxes(kept, target)
    assert uniform.sum() > 200  # not vacuous
    assert torch.equal(octree, uniform)
