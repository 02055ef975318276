"""COLMAP text models (crossview/formats/colmap.py): round trips, its camera models and every documented error."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from crossview.errors import CalibrationError, RigFormatError
from crossview.formats.colmap import (quaternion_to_rotation, read_colmap_text, rotation_to_quaternion,
                                      write_colmap_text)
from crossview.formats.readers import detect_format, read_calibration
from tests.crossview.formats.calibrations import (assert_names, assert_same_cameras, random_camera,
                                                  random_cameras, random_rotation)


def test_colmap_round_trips_pinhole_opencv_and_full_opencv(tmp_path):
    cameras = random_cameras(9, 3)
    cameras.append(random_camera(np.random.default_rng(10), "cam03", dist=(0.1, -0.02, 1e-3, 2e-3, 5e-3, 0.01, 0.002, 1e-4)))
    folder = write_colmap_text(cameras, tmp_path / "sparse" / "0")
    models = [line.split()[1] for line in (folder / "cameras.txt").read_text().splitlines() if not line.startswith("#")]
    assert models == ["PINHOLE", "OPENCV", "FULL_OPENCV", "FULL_OPENCV"]
    for path in (folder, folder / "cameras.txt", folder / "images.txt"):
        assert_same_cameras(cameras, read_colmap_text(path))
    assert detect_format(tmp_path) == "colmap"
    assert_same_cameras(cameras, read_calibration(tmp_path))


def _numbers(values) -> str:
    return " ".join(f"{float(v):.17g}" for v in values)


def _colmap_folder(tmp_path: Path, camera_lines: list[str], image_lines: list[str]) -> Path:
    folder = tmp_path / "model"
    folder.mkdir(exist_ok=True)
    (folder / "cameras.txt").write_text("# Camera list\n" + "\n".join(camera_lines) + "\n")
    (folder / "images.txt").write_text("# Image list\n" + "".join(f"{line}\n\n" for line in image_lines))
    return folder


def test_colmap_models_follow_colmaps_projection(tmp_path):
    """Each model's pixel is COLMAP's own formula, minus the half-pixel shift of its origin."""
    q, t = np.array([0.9, 0.1, -0.3, 0.2]), np.array([0.1, -0.2, 3.0])
    q = q / np.linalg.norm(q)
    models = {"SIMPLE_PINHOLE": [800, 320, 240], "PINHOLE": [800, 820, 320, 240],
              "SIMPLE_RADIAL": [800, 320, 240, 0.05], "RADIAL": [800, 320, 240, 0.05, -0.01],
              "OPENCV": [800, 820, 320, 240, 0.05, -0.01, 0.001, 0.002],
              "FULL_OPENCV": [800, 820, 320, 240, 0.05, -0.01, 0.001, 0.002, 0.003, 0.01, 0.002, 0.001]}
    camera_lines = [f"{i} {model} 640 480 " + _numbers(p) for i, (model, p) in enumerate(models.items(), 1)]
    image_lines = [f"{i} {_numbers(q)} {_numbers(t)} {i} img{i}.jpg" for i in range(1, 7)]
    rig = read_colmap_text(_colmap_folder(tmp_path, camera_lines, image_lines))
    X = np.random.default_rng(11).uniform(-0.5, 0.5, size=(20, 3))
    cam_points = X @ quaternion_to_rotation(q).T + t
    x, y = cam_points[:, 0] / cam_points[:, 2], cam_points[:, 1] / cam_points[:, 2]
    for camera, (model, p) in zip(rig, models.items()):
        if model.startswith("SIMPLE") or model == "RADIAL":
            fx = fy = p[0]
            cx, cy, extra = p[1], p[2], p[3:]
        else:
            fx, fy, cx, cy, extra = *p[:4], p[4:]
        k = np.zeros(8)
        slots = {"SIMPLE_RADIAL": [0], "RADIAL": [0, 1], "OPENCV": [0, 1, 2, 3], "FULL_OPENCV": list(range(8))}.get(model, [])
        k[slots] = extra
        k1, k2, p1, p2, k3, k4, k5, k6 = k
        r2 = x * x + y * y
        radial = (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (1 + k4 * r2 + k5 * r2**2 + k6 * r2**3)
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        colmap_uv = np.stack([fx * xd + cx, fy * yd + cy], axis=-1)
        uv, _ = camera.project(X, distort=True)
        assert np.abs(uv - (colmap_uv - 0.5)).max() < 1e-9 * np.abs(colmap_uv).max(), model


def test_quaternions_round_trip_including_half_turns():
    rng = np.random.default_rng(22)
    rotations = [random_rotation(rng) for _ in range(200)]
    rotations += [np.diag(d) for d in ([1.0, -1, -1], [-1.0, 1, -1], [-1.0, -1, 1], [1.0, 1, 1])]
    rotations += [cv2.Rodrigues(np.pi * v / np.linalg.norm(v))[0] for v in rng.normal(size=(20, 3))]
    for R in rotations:
        q = rotation_to_quaternion(R)
        assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-15 * 10
        np.testing.assert_allclose(quaternion_to_rotation(q), R, atol=1e-12)


@pytest.mark.parametrize("model", ["OPENCV_FISHEYE", "FOV", "THIN_PRISM_FISHEYE", "pinhole"])
def test_colmap_unknown_model(tmp_path, model):
    folder = _colmap_folder(tmp_path, [f"1 {model} 640 480 500 500 320 240 0 0 0 0"],
                            ["1 1 0 0 0 0 0 1 1 a.jpg"])
    with pytest.raises(CalibrationError) as info:
        read_colmap_text(folder)
    assert_names(info.value, "camera_id 1", "model", folder / "cameras.txt")


@pytest.mark.parametrize("q", ["1 1 0 0", "0.5 0.5 0.5 0.4999", "0 0 0 0", "nan 0 0 1", "inf 0 0 0", "1.0001 0 0 0"])
def test_colmap_non_unit_quaternion(tmp_path, q):
    folder = _colmap_folder(tmp_path, ["1 PINHOLE 640 480 500 500 320 240"], [f"1 {q} 0 0 1 1 dir/a.jpg"])
    with pytest.raises(CalibrationError) as info:
        read_colmap_text(folder)
    assert_names(info.value, "dir/a", "qvec", folder / "images.txt")


def test_colmap_nearly_unit_quaternion_is_normalised(tmp_path):
    q = np.array([0.5, 0.5, 0.5, 0.5]) * (1 + 2e-6)
    folder = _colmap_folder(tmp_path, ["1 PINHOLE 640 480 500 500 320 240"],
                            [f"1 {_numbers(q)} 0 0 1 1 a.jpg"])
    R = read_colmap_text(folder).cameras[0].R
    np.testing.assert_allclose(R, [[0, 0, 1], [1, 0, 0], [0, 1, 0]], atol=1e-12)


def test_colmap_other_errors(tmp_path):
    cases = [
        (["1 PINHOLE 640 480 500 500 320"], ["1 1 0 0 0 0 0 1 1 a.jpg"], "camera_id 1", "params", "cameras.txt"),
        (["1 PINHOLE 640 480 -500 500 320 240"], ["1 1 0 0 0 0 0 1 1 a.jpg"], "a", "K", "images.txt"),
        (["1 PINHOLE 0 480 500 500 320 240"], ["1 1 0 0 0 0 0 1 1 a.jpg"], "a", "width", "images.txt"),
        (["1 PINHOLE 640 480 500 500 320 240"], ["1 1 0 0 0 0 0 1 2 a.jpg"], "a", "camera_id", "images.txt"),
    ]
    for camera_lines, image_lines, camera, field, file in cases:
        folder = _colmap_folder(tmp_path, camera_lines, image_lines)
        with pytest.raises(CalibrationError) as info:
            read_colmap_text(folder)
        assert_names(info.value, camera, field, folder / file)
    for camera_lines, image_lines in ((["1 PINHOLE 640 480 500 five 320 240"], ["1 1 0 0 0 0 0 1 1 a.jpg"]),
                                      (["1 PINHOLE 640 480 500 500 320 240"], ["1 one 0 0 0 0 0 1 1 a.jpg"]),
                                      (["1 PINHOLE 640 480 500 500 320 240"], ["1 1 0 0 0 0 0 1"])):
        folder = _colmap_folder(tmp_path, camera_lines, image_lines)
        with pytest.raises(RigFormatError):
            read_colmap_text(folder)
    (tmp_path / "empty_model").mkdir()
    with pytest.raises(RigFormatError, match="no such"):
        read_colmap_text(tmp_path / "empty_model")
