"""Middlebury *_par.txt (crossview/formats/middlebury.py): the real rings, round trips and errors."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from crossview.errors import CalibrationError, RigFormatError
from crossview.formats.middlebury import read_middlebury_par, write_middlebury_par
from crossview.formats.readers import detect_format, read_calibration
from tests.crossview.formats.calibrations import (assert_names, assert_same_cameras, good_fields,
                                                  points_in_front, random_cameras, raw_middlebury)


DINO_BOX = (np.array([-0.061897, -0.018874, -0.057845]), np.array([0.010897, 0.068227, 0.015495]))


@pytest.mark.parametrize("obj, stem", [("dinoSparseRing", "dinoSR"), ("templeSparseRing", "templeSR")])
def test_middlebury_real_par_files_load(middlebury_dir, obj, stem):
    path = middlebury_dir / obj / f"{stem}_par.txt"
    rig = read_middlebury_par(path)
    assert len(rig) == 16 and rig.name == stem
    assert rig.names == [f"{stem}{i:04d}" for i in range(1, 17)]
    assert all((c.width, c.height) == (640, 480) for c in rig)
    assert detect_format(path) == "middlebury"
    assert read_calibration(path).names == rig.names
    # Snapping the printed rotations moves projections by far less than a pixel.
    raw = np.array(path.read_text().splitlines()[1].split()[1:], dtype=float)
    raw_P = raw[:9].reshape(3, 3) @ np.hstack([raw[9:18].reshape(3, 3), raw[18:, None]])
    X = points_in_front(rig.cameras[0], np.random.default_rng(17))
    Xh = np.hstack([X, np.ones((len(X), 1))]) @ raw_P.T
    assert np.abs(Xh[:, :2] / Xh[:, 2:] - rig.cameras[0].project(X)[0]).max() < 0.01


def test_middlebury_dino_box_center_lands_in_every_image(middlebury_dir):
    rig = read_middlebury_par(middlebury_dir / "dinoSparseRing" / "dinoSR_par.txt")
    center = (DINO_BOX[0] + DINO_BOX[1]) / 2
    for camera in rig:
        (u, v), depth = camera.project(center)
        assert depth > 0, camera.name
        assert 0 <= u < camera.width and 0 <= v < camera.height, (camera.name, u, v)
        corners = np.where(np.indices((2, 2, 2)).reshape(3, -1).T == 1, DINO_BOX[1], DINO_BOX[0])
        assert np.all(camera.project(corners)[1] > 0), camera.name


def test_middlebury_round_trip_and_image_size_from_png(tmp_path):
    cameras = [c.replace(dist=np.zeros(0)) for c in random_cameras(18, 3)]
    path = write_middlebury_par(cameras, tmp_path / "obj_par.txt")
    assert_same_cameras(cameras, read_middlebury_par(path, width=640, height=480))
    for cam in cameras:  # images next to the file carry the size
        cv2.imwrite(str(tmp_path / f"{cam.name}.png"), np.zeros((480, 640), np.uint8))
    assert_same_cameras(cameras, read_middlebury_par(path))
    with pytest.raises(CalibrationError) as info:
        read_middlebury_par(path, width=320)
    assert_names(info.value, "cam00", "width", path)


def test_middlebury_errors(tmp_path):
    cameras = [c.replace(dist=np.zeros(0)) for c in random_cameras(19, 2)]
    path = write_middlebury_par(cameras, tmp_path / "obj_par.txt")
    with pytest.raises(CalibrationError) as info:  # no image and no size
        read_middlebury_par(path)
    assert_names(info.value, "cam00", "width", path)
    lines = path.read_text().splitlines()
    for count in ("3", "1"):
        path.write_text("\n".join([count] + lines[1:]) + "\n")
        with pytest.raises(CalibrationError) as info:
            read_middlebury_par(path, width=640, height=480)
        assert_names(info.value, None, "count", path)
        assert count in str(info.value)
    for text in ("sixteen\n" + "\n".join(lines[1:]), "\n".join(lines[:2] + [lines[2].replace(lines[2].split()[3], "x")]), ""):
        path.write_text(text)
        with pytest.raises(RigFormatError, match="obj_par.txt"):
            read_middlebury_par(path, width=640, height=480)


def test_middlebury_bad_value_count_is_named(tmp_path):
    fields = good_fields()
    path = raw_middlebury(tmp_path / "x_par.txt", **{**fields, "dist": []})
    path.write_text(path.read_text().rstrip() + " 1.0\n")
    with pytest.raises(CalibrationError) as info:
        read_middlebury_par(path, width=640, height=480)
    assert_names(info.value, "cam03", "values", path)
