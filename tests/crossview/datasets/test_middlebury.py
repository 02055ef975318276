"""The real Middlebury rings: calibration, recipe masks, and the dino's cover acceptance.

Cover acceptance (issue 2): every good dino view's recipe mask, eroded by one pixel, lies inside
the hull transferred from the other 15 views, >= 99% of it, at 160x120, for both transfer
methods. A failure here means the calibration import, the masks or the transfer is wrong.
"""
from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from crossview.check import check_rig
from crossview.datasets.middlebury import (load_ring, readme_bounding_box, resize_view,
                                           silhouette_mask, write_rig_folder)
from crossview.formats.rig_folder import RigFolder


@functools.lru_cache(maxsize=2)
def ring(folder: Path):
    return load_ring(folder)


@pytest.mark.parametrize("name, prefix", [("dinoSparseRing", "dinoSR"), ("templeSparseRing", "templeSR")])
def test_par_files_load_16_cameras_of_640x480(middlebury_dir, name, prefix):
    r = ring(middlebury_dir / name)
    assert r.name == prefix
    assert r.rig.names == [f"{prefix}{i:04d}" for i in range(1, 17)]
    for cam in r.cameras:
        assert cam.size == (640, 480)
        assert r.images[cam.name].shape == (480, 640, 3) and r.images[cam.name].dtype == np.uint8
        assert r.masks[cam.name].shape == (480, 640) and r.masks[cam.name].dtype == bool
        # The ROI (the README's box) lies in front of every camera and projects into its image.
        uv, depth = cam.project(r.rig.roi.corners)
        assert (depth > 0).all()
        center = uv.mean(axis=0)
        assert 0 <= center[0] < 640 and 0 <= center[1] < 480


def test_good_views_and_roi_come_from_the_ring_files(middlebury_dir):
    dino = ring(middlebury_dir / "dinoSparseRing")
    assert len(dino.good) == 15 and "dinoSR0006" not in dino.good
    tight = readme_bounding_box(middlebury_dir / "dinoSparseRing" / "README.txt")
    np.testing.assert_allclose(tight.min, [-0.061897, -0.018874, -0.057845])
    np.testing.assert_allclose(tight.max, [0.010897, 0.068227, 0.015495])
    assert np.all(dino.rig.roi.min < tight.min) and np.all(dino.rig.roi.max > tight.max)
    temple = ring(middlebury_dir / "templeSparseRing")
    assert temple.good == tuple(temple.rig.names)  # no list: every view is a candidate
    assert temple.roi_source == "readme"


def test_recipe_mask_fills_shadow_holes_and_grows_by_three_pixels():
    # A bright disc with a dark 6 px hole (a shadow): dilate 10 / erode 7 closes the hole and
    # leaves the disc 3 px larger in radius.
    import cv2

    rgb = np.zeros((120, 120, 3), np.uint8)
    cv2.circle(rgb, (60, 60), 30, (200, 200, 200), -1)
    cv2.circle(rgb, (60, 60), 3, (10, 10, 10), -1)
    mask = silhouette_mask(rgb)
    assert mask[60, 60]
    row = np.flatnonzero(mask[60])
    assert row[0] == 60 - 30 - 3 and row[-1] == 60 + 30 + 3
    # One bright channel suffices (a saturated coloured object is foreground).
    red = np.zeros((40, 40, 3), np.uint8)
    red[10:30, 10:30, 0] = 120
    assert silhouette_mask(red)[20, 20] and not silhouette_mask(red)[0, 0]


def test_resize_view_scales_camera_and_mask_consistently(middlebury_dir):
    dino = ring(middlebury_dir / "dinoSparseRing")
    cam, mask = dino.cameras[0], dino.masks[dino.cameras[0].name]
    small, small_mask = resize_view(cam, mask, (160, 120), mask=True)
    assert small.size == (160, 120) and small_mask.shape == (120, 160)
    # Area preserved within the resampling of the edge pixels.
    assert abs(small_mask.sum() * 16 - mask.sum()) < 0.02 * mask.sum()
    # A world point projects to the same place, in units of the image.
    X = (dino.rig.roi.min + dino.rig.roi.max) / 2
    (u, v), _ = cam.project(X)
    (us, vs), _ = small.project(X)
    assert abs((us + 0.5) * 4 - (u + 0.5)) < 1e-9 and abs((vs + 0.5) * 4 - (v + 0.5)) < 1e-9


def test_write_rig_folder_round_trips(middlebury_dir, tmp_path):
    dino = ring(middlebury_dir / "dinoSparseRing").resized((80, 60))
    folder = RigFolder.open(write_rig_folder(dino, tmp_path / "dino", cameras=dino.good))
    assert folder.rig.names == dino.rig.names and folder.frames() == [0]
    np.testing.assert_allclose(folder.rig.roi.min, dino.rig.roi.min)
    for cam, back in zip(dino.cameras, folder.rig.cameras):
        np.testing.assert_allclose(back.P, cam.P)
        mask = folder.read_mask(cam.name, 0)
        if cam.name in dino.good:
            np.testing.assert_array_equal(mask, dino.masks[cam.name])
        else:
            assert mask is None
        assert np.abs(folder.read_image(cam.name, 0).astype(int) - dino.images[cam.name]).max() == 0


@pytest.mark.slow
@pytest.mark.parametrize("method", ["rectified", "direct"])
def test_dino_good_views_covered_by_the_other_15_at_160x120(middlebury_dir, method):
    dino = ring(middlebury_dir / "dinoSparseRing").resized((160, 120))
    results = check_rig(dino.cameras, dino.masks, dino.rig.roi, method=method, views=dino.good,
                        find_culprits=False)
    assert [r.camera for r in results] == list(dino.good)
    covers = {r.camera: round(r.cover, 4) for r in results}
    assert min(covers.values()) >= 0.99, covers


def test_temple_masks_disagree_some_views_flagged(middlebury_dir):
    # The recipe also keeps bright backdrop in several temple views (measured at 160x120:
    # templeSR0001, 0002, 0011 near 0.81-0.87, others >= 0.99); no other view confirms that
    # backdrop, so those views' cover drops while the clean views pass.
    temple = ring(middlebury_dir / "templeSparseRing").resized((80, 60))
    results = check_rig(temple.cameras, temple.masks, temple.rig.roi, method="direct", find_culprits=False)
    covers = np.array([r.cover for r in results])
    flagged = [r.camera for r in results if not r.passed]
    assert 1 <= len(flagged) < len(results)
    assert covers.max() - covers.min() > 0.05
    # The views that keep the most backdrop are the worst covered.
    assert {"templeSR0001", "templeSR0002", "templeSR0011"} <= set(flagged)
