"""Shared by the calibration readers' tests: random cameras, the round-trip comparison, the error
check, and raw writers that put bad values in a file unvalidated so that they reach a reader.

Round trips compare projections of random points in front of the camera (relative 1e-9), so
they test the conventions, not only the numbers. Bad-input tests check the exception type and
that it names the camera, the field and the source file.
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from crossview.errors import CalibrationError
from crossview.formats.middlebury import read_middlebury_par
from crossview.formats.opencv import read_opencv
from crossview.formats.panoptic import read_panoptic
from crossview.geometry.camera import Camera


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    return cv2.Rodrigues(rng.normal(size=3) * 1.5)[0]


def random_camera(rng: np.random.Generator, name: str, dist=(), skew: float = 0.0) -> Camera:
    fx, fy = rng.uniform(400, 1500, size=2)
    K = np.array([[fx, skew, rng.uniform(250, 390)], [0, fy, rng.uniform(180, 300)], [0, 0, 1]])
    return Camera(name, K, random_rotation(rng), rng.normal(size=3), 640, 480, np.asarray(dist, float))


def random_cameras(seed: int, count: int = 3) -> list[Camera]:
    rng = np.random.default_rng(seed)
    dists = [(), (0.1, -0.02, 1e-3, -2e-3), (0.1, -0.02, 1e-3, -2e-3, 5e-3)]
    return [random_camera(rng, f"cam{i:02d}", dists[i % 3]) for i in range(count)]


def points_in_front(camera: Camera, rng: np.random.Generator, n: int = 50) -> np.ndarray:
    uv = rng.uniform([0, 0], [camera.width, camera.height], size=(n, 2))
    return camera.unproject(uv, rng.uniform(0.5, 10, size=n))


def assert_same_camera(expected: Camera, actual: Camera, seed: int = 0) -> None:
    """Same name, size and distortion; projections of random points agree to 1e-9 relative."""
    assert actual.name == expected.name
    assert (actual.width, actual.height) == (expected.width, expected.height)
    dist_e, dist_a = np.zeros(14), np.zeros(14)
    dist_e[: expected.dist.size], dist_a[: actual.dist.size] = expected.dist, actual.dist
    np.testing.assert_allclose(dist_a, dist_e, rtol=0, atol=1e-12)
    X = points_in_front(expected, np.random.default_rng(seed))
    uv_e, depth_e = expected.project(X)
    uv_a, depth_a = actual.project(X)
    assert np.all(depth_a > 0)
    scale = np.abs(uv_e).max()
    assert np.abs(uv_a - uv_e).max() <= 1e-9 * scale
    np.testing.assert_allclose(depth_a, depth_e, rtol=1e-9)


def assert_same_cameras(expected, actual) -> None:
    assert [c.name for c in actual] == [c.name for c in expected]
    for e, a in zip(expected, actual):
        assert_same_camera(e, a)


def assert_names(exc: CalibrationError, camera: str | None, field: str, source: Path | None) -> None:
    assert exc.field == field, str(exc)
    assert exc.camera == camera, str(exc)
    assert repr(field) in str(exc)
    if camera is not None:
        assert repr(camera) in str(exc)
    if source is not None:
        assert exc.source == str(source)
        assert str(source) in str(exc)


# --------------------------------------------------------------------------- raw writers for bad values
# Each writes one camera's fields as given (no validation), so bad values reach the reader.
def raw_opencv(path: Path, name, K, R, t, width, height, dist) -> Path:
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    storage.write("name", name)
    storage.write("image_width", width)
    storage.write("image_height", height)
    storage.write("camera_matrix", np.asarray(K, float))
    if len(dist):
        storage.write("distortion_coefficients", np.asarray(dist, float).reshape(1, -1))
    storage.write("R", np.asarray(R, float))
    storage.write("t", np.asarray(t, float).reshape(-1, 1))
    storage.release()
    return path


def raw_panoptic(path: Path, name, K, R, t, width, height, dist) -> Path:
    entry = {"name": name, "type": "hd", "resolution": [width, height], "K": np.asarray(K).tolist(),
             "distCoef": list(dist), "R": np.asarray(R).tolist(), "t": np.asarray(t).reshape(-1, 1).tolist()}
    path.write_text(json.dumps({"cameras": [entry]}))  # NaN and Infinity: Python's json reads them back
    return path


def raw_middlebury(path: Path, name, K, R, t, width, height, dist) -> Path:
    values = np.concatenate([np.asarray(K, float).ravel(), np.asarray(R, float).ravel(), np.asarray(t, float)])
    path.write_text(f"1\n{name}.png " + " ".join(repr(float(v)) for v in values) + "\n")
    return path


RAW_WRITERS = {
    "opencv-yaml": (lambda tmp: tmp / "calib.yaml", raw_opencv, read_opencv),
    "opencv-xml": (lambda tmp: tmp / "calib.xml", raw_opencv, read_opencv),
    "panoptic": (lambda tmp: tmp / "calibration_seq.json", raw_panoptic, read_panoptic),
    # No image next to the par file: the size comes from the arguments (the raw width/height).
    "middlebury": (lambda tmp: tmp / "obj_par.txt", raw_middlebury, None),
}


def read_raw(fmt: str, tmp_path: Path, **fields):
    make_path, write, read = RAW_WRITERS[fmt]
    path = write(make_path(tmp_path), **fields)
    if read is None:
        return path, lambda: read_middlebury_par(path, width=fields["width"], height=fields["height"])
    return path, lambda: read(path)


def good_fields(seed: int = 7) -> dict:
    cam = random_camera(np.random.default_rng(seed), "cam03", dist=(0.1, 0.01, 0.001, 0.002, 0.003))
    return {"name": cam.name, "K": cam.K.copy(), "R": cam.R.copy(), "t": cam.t.copy(),
            "width": 640, "height": 480, "dist": list(cam.dist)}
