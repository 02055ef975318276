"""nerfstudio transforms.json (crossview/formats/nerfstudio.py): round trips, axes and every documented error."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from crossview.errors import CalibrationError, RigFormatError
from crossview.formats.nerfstudio import read_nerfstudio, write_nerfstudio
from crossview.formats.readers import detect_format, read_calibration
from tests.crossview.formats.calibrations import (assert_names, assert_same_camera, assert_same_cameras,
                                                  random_cameras)


def test_nerfstudio_round_trips(tmp_path):
    cameras = random_cameras(12, 3)
    path = write_nerfstudio(cameras, tmp_path / "scene" / "transforms.json")
    assert_same_cameras(cameras, read_nerfstudio(path))
    assert detect_format(path.parent) == "nerfstudio"
    assert_same_cameras(cameras, read_calibration(path.parent))


def _transforms(tmp_path: Path, shared: dict, frames: list[dict]) -> Path:
    path = tmp_path / "transforms.json"
    path.write_text(json.dumps({**shared, "frames": frames}))
    return path


SHARED = {"camera_model": "OPENCV", "fl_x": 500.0, "fl_y": 510.0, "cx": 320.5, "cy": 240.5, "w": 640, "h": 480}


def test_nerfstudio_opengl_axes_become_opencv(tmp_path):
    """An identity camera-to-world pose at z = 5 looks down -z (OpenGL): the origin lands on the
    principal point, world +x to the right and world +y up in the image."""
    pose = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 5], [0, 0, 0, 1]]
    camera = read_nerfstudio(_transforms(tmp_path, SHARED, [{"file_path": "images/f_001.png",
                                                            "transform_matrix": pose}])).cameras[0]
    assert camera.name == "f_001"
    uv, depth = camera.project(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=float))
    assert np.all(depth > 0)
    np.testing.assert_allclose(uv[0], [320.0, 240.0], atol=1e-12)  # cx - 0.5: pixel centers at integers
    np.testing.assert_allclose(uv[1], [320.0 + 500.0 / 5, 240.0], atol=1e-9)
    np.testing.assert_allclose(uv[2], [320.0, 240.0 - 510.0 / 5], atol=1e-9)


def test_nerfstudio_per_frame_intrinsics_distortion_and_angle(tmp_path):
    pose = np.eye(4).tolist()
    frames = [{"file_path": "a.png", "transform_matrix": pose, "fl_x": 700.0, "k1": 0.1, "p2": 0.003, "k3": 0.01},
              {"file_path": "b.png", "transform_matrix": pose}]
    a, b = read_nerfstudio(_transforms(tmp_path, SHARED, frames))
    assert a.K[0, 0] == 700.0 and b.K[0, 0] == 500.0
    np.testing.assert_allclose(a.dist, [0.1, 0, 0, 0.003, 0.01])
    assert b.is_pinhole
    blender = {"camera_angle_x": 2 * np.arctan(320 / 400.0), "w": 640, "h": 480}
    c = read_nerfstudio(_transforms(tmp_path, blender, [{"file_path": "c.png", "transform_matrix": pose}])).cameras[0]
    np.testing.assert_allclose(c.K, [[400, 0, 319.5], [0, 400, 239.5], [0, 0, 1]])


def test_nerfstudio_original_world_undoes_applied_transform(tmp_path):
    camera = random_cameras(13, 1)[0]
    path = write_nerfstudio([camera], tmp_path / "transforms.json")
    data = json.loads(path.read_text())
    A = np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0]])  # ns-process-data's axis change
    M = np.array(data["frames"][0]["transform_matrix"])
    data["frames"][0]["transform_matrix"] = (np.vstack([A, [0, 0, 0, 1]]) @ M).tolist()
    data["applied_transform"] = A.tolist()
    path.write_text(json.dumps(data))
    assert_same_camera(camera, read_nerfstudio(path, original_world=True).cameras[0])
    moved = read_nerfstudio(path).cameras[0]
    np.testing.assert_allclose(moved.center, A[:, :3] @ camera.center, atol=1e-12)


@pytest.mark.parametrize("change, field", [
    ({"camera_model": "OPENCV_FISHEYE"}, "camera_model"),
    ({"camera_model": "EQUIRECTANGULAR"}, "camera_model"),
    ({"k4": 0.01}, "k4"),
    ({"fl_x": None}, "fl_x"),
    ({"fl_x": "500"}, "fl_x"),
    ({"fl_x": -500.0}, "K"),
    ({"w": 0}, "width"),
    ({"h": 480.5}, "height"),
    ({"cx": float("nan")}, "K"),
    ({"transform_matrix": np.eye(3).tolist()}, "transform_matrix"),
    ({"transform_matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]}, "transform_matrix"),
    ({"transform_matrix": np.diag([1.0, 1.0, -1.0, 1.0]).tolist()}, "R"),
    ({"transform_matrix": np.diag([1.0, 1.0, 1.0001, 1.0]).tolist()}, "R"),
    ({"transform_matrix": [[1, 0, 0, float("inf")], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}, "t"),
])
def test_nerfstudio_bad_fields(tmp_path, change, field):
    frame = {"file_path": "images/frame_07.jpg", "transform_matrix": np.eye(4).tolist()}
    shared = dict(SHARED)
    for key, value in change.items():
        target = frame if key == "transform_matrix" else shared
        if value is None:
            target.pop(key)
        else:
            target[key] = value
    path = _transforms(tmp_path, shared, [frame])
    with pytest.raises(CalibrationError) as info:
        read_nerfstudio(path)
    assert_names(info.value, "frame_07", field, path)


def test_nerfstudio_unparsable(tmp_path):
    bad = tmp_path / "transforms.json"
    bad.write_text('{"frames": [')
    with pytest.raises(RigFormatError, match="JSON"):
        read_nerfstudio(bad)
    bad.write_text('{"camera_model": "OPENCV"}')
    with pytest.raises(RigFormatError, match="frames"):
        read_nerfstudio(bad)
