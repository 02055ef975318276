"""Calibration readers: round trips to the same camera, and every documented error.

Round trips compare projections of random points in front of the camera (relative 1e-9), so
they test the conventions, not only the numbers. Bad-input tests check the exception type and
that it names the camera, the field and the source file.
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from crossview.errors import CalibrationError, RigFormatError
from crossview.formats.colmap import (quaternion_to_rotation, read_colmap_text, rotation_to_quaternion,
                                      write_colmap_text)
from crossview.formats.middlebury import read_middlebury_par, write_middlebury_par
from crossview.formats.nerfstudio import read_nerfstudio, write_nerfstudio
from crossview.formats.opencv import read_opencv, write_opencv
from crossview.formats.panoptic import read_panoptic, write_panoptic
from crossview.formats.projection import camera_from_projection, read_projection_txt, write_projection_txt
from crossview.formats.readers import detect_format, read_calibration
from crossview.formats.rig_folder import write_rig_json
from crossview.geometry.camera import Camera
from crossview.geometry.rig import Rig

DINO_BOX = (np.array([-0.061897, -0.018874, -0.057845]), np.array([0.010897, 0.068227, 0.015495]))


# --------------------------------------------------------------------------- helpers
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


# --------------------------------------------------------------------------- projection matrices
@pytest.mark.parametrize("scale", [1.0, -3.7, 2.5e-4, -250.0])
def test_projection_decomposes_any_scale_to_the_same_camera(scale):
    camera = random_camera(np.random.default_rng(1), "p", skew=0.8)
    got = camera_from_projection("p", scale * camera.P, 640, 480)
    assert np.all(np.diag(got.K) > 0) and got.K[2, 2] == 1
    assert abs(np.linalg.det(got.R) - 1) < 1e-12
    np.testing.assert_allclose(got.K, camera.K, rtol=1e-10)
    np.testing.assert_allclose(got.R, camera.R, atol=1e-12)
    assert_same_camera(camera, got)


@pytest.mark.parametrize("contour", [False, True])
def test_projection_text_file_round_trips(tmp_path, contour):
    camera = random_camera(np.random.default_rng(2), "view7")
    path = write_projection_txt(camera, tmp_path / "view7.txt")
    if contour:
        path.write_text("CONTOUR\n" + path.read_text() + "# trailing comment\n")
    assert_same_camera(camera, read_projection_txt(path, 640, 480))
    assert detect_format(path) == "projection"
    assert_same_cameras([camera], read_calibration(path, width=640, height=480))


@pytest.mark.parametrize("P, problem", [
    (np.ones((3, 3)), "shape"),
    (np.ones(11), "shape"),
    (np.where(np.eye(3, 4) == 1, np.nan, 1.0), "NaN"),
    (np.where(np.eye(3, 4) == 1, np.inf, 1.0), "NaN"),
    (np.hstack([np.ones((3, 3)), np.ones((3, 1))]), "singular"),
])
def test_projection_rejects_bad_matrices(P, problem):
    with pytest.raises(CalibrationError) as info:
        camera_from_projection("bad", P, 640, 480)
    assert_names(info.value, "bad", "P", None)
    assert problem in str(info.value)


def test_projection_text_errors_name_the_file(tmp_path):
    short = tmp_path / "short.txt"
    short.write_text("1 2 3 4\n5 6 7 8\n9 10 11\n")
    with pytest.raises(CalibrationError) as info:
        read_projection_txt(short, 640, 480)
    assert_names(info.value, "short", "P", short)
    words = tmp_path / "words.txt"
    words.write_text("1 0 0 0\n0 1 zero 0\n0 0 1 0\n")
    with pytest.raises(RigFormatError, match="words.txt"):
        read_projection_txt(words, 640, 480)
    camera = random_camera(np.random.default_rng(3), "c")
    with pytest.raises(CalibrationError) as info:
        read_projection_txt(write_projection_txt(camera, tmp_path / "c.txt"), 0, 480)
    assert_names(info.value, "c", "width", tmp_path / "c.txt")


# --------------------------------------------------------------------------- OpenCV FileStorage
@pytest.mark.parametrize("suffix", [".yaml", ".yml", ".xml"])
@pytest.mark.parametrize("count", [1, 3])
def test_opencv_round_trips(tmp_path, suffix, count):
    cameras = random_cameras(4, count)
    path = write_opencv(cameras, tmp_path / f"calib{suffix}")
    assert_same_cameras(cameras, read_opencv(path))
    assert detect_format(path) == "opencv"
    assert_same_cameras(cameras, read_calibration(path))


def test_opencv_reads_alternative_keys_rvec_and_per_camera_nodes(tmp_path):
    """Hand-written YAML: nodes named per camera, plain lists, rvec/tvec, image_size."""
    left, right = random_cameras(5, 2)

    def node(cam: Camera) -> str:
        rvec = cv2.Rodrigues(cam.R)[0].ravel()
        return (f"   cameraMatrix: {json.dumps(cam.K.tolist())}\n"
                f"   distCoeffs: {json.dumps(cam.dist.tolist())}\n"
                f"   rvec: {json.dumps(rvec.tolist())}\n"
                f"   tvec: {json.dumps(cam.t.tolist())}\n"
                f"   image_size: [{cam.width}, {cam.height}]\n")

    path = tmp_path / "stereo.yaml"
    path.write_text(f"%YAML:1.0\n---\ncam00:\n{node(left)}cam01:\n{node(right)}")
    rig = read_opencv(path)
    # Rodrigues through text: %.17g digits keep R to ~1e-16, well inside 1e-9 in projection.
    assert_same_cameras([left, right], rig)


def test_opencv_reads_a_cameras_map(tmp_path):
    cam = random_cameras(6, 1)[0]
    path = tmp_path / "m.xml"
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    storage.startWriteStruct("cameras", cv2.FileNode_MAP)
    storage.startWriteStruct("cam00", cv2.FileNode_MAP)
    for key, value in (("K", cam.K), ("R", cam.R), ("T", cam.t.reshape(3, 1)), ("dist", cam.dist.reshape(1, -1))):
        storage.write(key, value)
    storage.write("width", cam.width)
    storage.write("height", cam.height)
    storage.endWriteStruct()
    storage.endWriteStruct()
    storage.release()
    assert_same_cameras([cam], read_opencv(path))


def test_opencv_missing_fields(tmp_path):
    path = tmp_path / "nor.yaml"
    path.write_text("%YAML:1.0\n---\nK: [[500, 0, 320], [0, 500, 240], [0, 0, 1]]\nt: [0, 0, 1]\n"
                    "image_width: 640\nimage_height: 480\n")
    with pytest.raises(CalibrationError) as info:
        read_opencv(path)
    assert_names(info.value, "nor", "R", path)
    path = tmp_path / "nosize.yaml"
    path.write_text("%YAML:1.0\n---\nname: left\nK: [[500, 0, 320], [0, 500, 240], [0, 0, 1]]\n"
                    "R: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\nt: [0, 0, 1]\n")
    with pytest.raises(CalibrationError) as info:
        read_opencv(path)
    assert_names(info.value, "left", "width", path)
    path = tmp_path / "badrvec.yaml"
    path.write_text("%YAML:1.0\n---\nname: left\nK: [[500, 0, 320], [0, 500, 240], [0, 0, 1]]\n"
                    "rvec: [0.1, .Nan, 0]\nt: [0, 0, 1]\nimage_width: 640\nimage_height: 480\n")
    with pytest.raises(CalibrationError) as info:
        read_opencv(path)
    assert_names(info.value, "left", "rvec", path)


@pytest.mark.parametrize("suffix", [".yaml", ".xml"])
def test_opencv_unparsable_or_empty_files(tmp_path, suffix):
    garbage = tmp_path / f"garbage{suffix}"
    garbage.write_text("K: : : {{{ <not" if suffix == ".yaml" else "<opencv_storage><K></opencv_storage")
    with pytest.raises(RigFormatError, match="garbage"):
        read_opencv(garbage)
    empty = tmp_path / f"nothing{suffix}"
    storage = cv2.FileStorage(str(empty), cv2.FILE_STORAGE_WRITE)
    storage.write("answer", 42)
    storage.release()
    with pytest.raises(RigFormatError, match="no camera"):
        read_opencv(empty)
    with pytest.raises(RigFormatError, match="no such"):
        read_opencv(tmp_path / f"missing{suffix}")


# --------------------------------------------------------------------------- raw writers for bad values
# Each writes one camera's fields as given (no validation), so bad values reach the reader.
def _raw_opencv(path: Path, name, K, R, t, width, height, dist) -> Path:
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


def _raw_panoptic(path: Path, name, K, R, t, width, height, dist) -> Path:
    entry = {"name": name, "type": "hd", "resolution": [width, height], "K": np.asarray(K).tolist(),
             "distCoef": list(dist), "R": np.asarray(R).tolist(), "t": np.asarray(t).reshape(-1, 1).tolist()}
    path.write_text(json.dumps({"cameras": [entry]}))  # NaN and Infinity: Python's json reads them back
    return path


def _raw_middlebury(path: Path, name, K, R, t, width, height, dist) -> Path:
    values = np.concatenate([np.asarray(K, float).ravel(), np.asarray(R, float).ravel(), np.asarray(t, float)])
    path.write_text(f"1\n{name}.png " + " ".join(repr(float(v)) for v in values) + "\n")
    return path


RAW_WRITERS = {
    "opencv-yaml": (lambda tmp: tmp / "calib.yaml", _raw_opencv, read_opencv),
    "opencv-xml": (lambda tmp: tmp / "calib.xml", _raw_opencv, read_opencv),
    "panoptic": (lambda tmp: tmp / "calibration_seq.json", _raw_panoptic, read_panoptic),
    # No image next to the par file: the size comes from the arguments (the raw width/height).
    "middlebury": (lambda tmp: tmp / "obj_par.txt", _raw_middlebury, None),
}


def _read_raw(fmt: str, tmp_path: Path, **fields):
    make_path, write, read = RAW_WRITERS[fmt]
    path = write(make_path(tmp_path), **fields)
    if read is None:
        return path, lambda: read_middlebury_par(path, width=fields["width"], height=fields["height"])
    return path, lambda: read(path)


def _good_fields(seed: int = 7) -> dict:
    cam = random_camera(np.random.default_rng(seed), "cam03", dist=(0.1, 0.01, 0.001, 0.002, 0.003))
    return {"name": cam.name, "K": cam.K.copy(), "R": cam.R.copy(), "t": cam.t.copy(),
            "width": 640, "height": 480, "dist": list(cam.dist)}


def _reflected(R):
    return R @ np.diag([1.0, 1.0, -1.0])


def _nudged(R, amount):
    R = R.copy()
    R[0, 1] += amount
    return R


def _with(matrix, index, value):
    matrix = np.array(matrix, dtype=float)
    matrix[index] = value
    return matrix


BAD_FIELDS = {
    # case: (field to change, change, field named in the error)
    "R scaled": ("R", lambda R: 1.01 * R, "R"),
    "R reflected": ("R", _reflected, "R"),
    "R negated": ("R", lambda R: -R, "R"),
    "R off by 1e-4": ("R", lambda R: _nudged(R, 1e-4), "R"),
    "R NaN": ("R", lambda R: _with(R, (1, 1), np.nan), "R"),
    "negative focal": ("K", lambda K: _with(K, (0, 0), -K[0, 0]), "K"),
    "zero focal": ("K", lambda K: _with(K, (1, 1), 0.0), "K"),
    "K NaN": ("K", lambda K: _with(K, (0, 2), np.nan), "K"),
    "K inf": ("K", lambda K: _with(K, (1, 1), np.inf), "K"),
    "K 2x3": ("K", lambda K: K[:2], "K"),
    "t inf": ("t", lambda t: _with(t, 2, np.inf), "t"),
    "t NaN": ("t", lambda t: _with(t, 0, np.nan), "t"),
    "zero width": ("width", lambda w: 0, "width"),
    "negative height": ("height", lambda h: -480, "height"),
    "3 distortion coefficients": ("dist", lambda d: d[:3], "dist"),
    "6 distortion coefficients": ("dist", lambda d: d + [0.0], "dist"),
    "dist NaN": ("dist", lambda d: [np.nan] + d[1:], "dist"),
}
# The par format fixes the layout: no distortion and a K of 9 numbers (its own shape error).
NOT_IN_PAR = {"K 2x3", "3 distortion coefficients", "6 distortion coefficients", "dist NaN"}


@pytest.mark.parametrize("fmt, case", [(fmt, case) for fmt in RAW_WRITERS for case in BAD_FIELDS
                                       if not (fmt == "middlebury" and case in NOT_IN_PAR)])
def test_bad_camera_fields_are_rejected_naming_camera_field_and_file(tmp_path, fmt, case):
    fields = _good_fields()
    if fmt == "middlebury":
        fields["dist"] = []
    key, change, expected_field = BAD_FIELDS[case]
    fields[key] = change(fields[key])
    path, read = _read_raw(fmt, tmp_path, **fields)
    with pytest.raises(CalibrationError) as info:
        read()
    assert_names(info.value, "cam03", expected_field, path)


@pytest.mark.parametrize("fmt", list(RAW_WRITERS))
def test_good_raw_fields_read_back_and_printed_rotations_snap(tmp_path, fmt):
    """The raw writers are not what fails above: good fields load. A rotation printed to ~1e-7
    (as real files are) is within the readers' tolerance and comes back an exact rotation."""
    fields = _good_fields()
    if fmt == "middlebury":
        fields["dist"] = []
    expected = Camera(fields["name"], fields["K"], fields["R"], fields["t"], 640, 480, np.asarray(fields["dist"]))
    _, read = _read_raw(fmt, tmp_path, **fields)
    assert_same_camera(expected, read().cameras[0])
    fields["R"] = _nudged(fields["R"], 3e-7)
    _, read = _read_raw(fmt, tmp_path, **fields)
    R = read().cameras[0].R
    assert np.abs(R @ R.T - np.eye(3)).max() < 1e-12 and abs(np.linalg.det(R) - 1) < 1e-12
    assert np.abs(R - expected.R).max() < 1e-6


def test_middlebury_bad_value_count_is_named(tmp_path):
    fields = _good_fields()
    path = _raw_middlebury(tmp_path / "x_par.txt", **{**fields, "dist": []})
    path.write_text(path.read_text().rstrip() + " 1.0\n")
    with pytest.raises(CalibrationError) as info:
        read_middlebury_par(path, width=640, height=480)
    assert_names(info.value, "cam03", "values", path)


# --------------------------------------------------------------------------- duplicates
def test_duplicate_camera_names_are_rejected_in_every_format(tmp_path):
    a, b = random_cameras(8, 2)
    twins = [a, b.replace(name=a.name)]
    writers = {
        "opencv": lambda: write_opencv(twins, tmp_path / "twins.yaml"),
        "panoptic": lambda: write_panoptic(twins, tmp_path / "calibration_twins.json"),
        "nerfstudio": lambda: write_nerfstudio(twins, tmp_path / "ns" / "transforms.json"),
        "colmap": lambda: write_colmap_text(twins, tmp_path / "colmap"),
        "middlebury": lambda: write_middlebury_par([c.replace(dist=np.zeros(0)) for c in twins],
                                                   tmp_path / "twins_par.txt"),
    }
    for fmt, write in writers.items():
        path = write()
        source = path / "images.txt" if fmt == "colmap" else path
        options = {"width": 640, "height": 480} if fmt == "middlebury" else {}
        with pytest.raises(CalibrationError) as info:
            read_calibration(path, **options)
        assert_names(info.value, a.name, "name", source)


# --------------------------------------------------------------------------- COLMAP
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


# --------------------------------------------------------------------------- nerfstudio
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


# --------------------------------------------------------------------------- Panoptic
def test_panoptic_round_trips_and_filters_by_type(tmp_path):
    hd, vga = random_cameras(14, 3), random_cameras(15, 2)
    vga = [c.replace(name=f"vga_{c.name}") for c in vga]
    path = tmp_path / "calibration_171204_pose1.json"
    write_panoptic(hd, path, camera_type="hd")
    data = json.loads(path.read_text())
    data["cameras"] += json.loads(write_panoptic(vga, tmp_path / "v.json", camera_type="vga").read_text())["cameras"]
    path.write_text(json.dumps(data))
    assert detect_format(path) == "panoptic"
    assert_same_cameras(hd + vga, read_panoptic(path))
    assert_same_cameras(hd, read_calibration(path, types="hd"))
    assert_same_cameras(vga, read_panoptic(path, types=["vga", "kinect-color"]))
    with pytest.raises(CalibrationError) as info:
        read_panoptic(path, types="kinect-depth")
    assert_names(info.value, None, "type", path)


def test_panoptic_structure_errors(tmp_path):
    path = tmp_path / "calibration_x.json"
    good = json.loads(write_panoptic(random_cameras(16, 1), path).read_text())["cameras"][0]
    for key in ("resolution", "K", "R", "t"):
        path.write_text(json.dumps({"cameras": [{k: v for k, v in good.items() if k != key}]}))
        with pytest.raises(CalibrationError) as info:
            read_panoptic(path)
        assert_names(info.value, "cam00", key, path)
    path.write_text(json.dumps({"cameras": [{**good, "resolution": [640]}]}))
    with pytest.raises(CalibrationError) as info:
        read_panoptic(path)
    assert_names(info.value, "cam00", "resolution", path)
    path.write_text("{not json")
    with pytest.raises(RigFormatError, match="JSON"):
        read_panoptic(path)


# --------------------------------------------------------------------------- Middlebury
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


# --------------------------------------------------------------------------- dispatcher
def test_read_calibration_detects_every_format(tmp_path):
    cameras = random_cameras(20, 2)
    pinhole = [c.replace(dist=np.zeros(0)) for c in cameras]
    files = {
        "rig": write_rig_json(Rig("r", tuple(cameras)), tmp_path / "rigfolder"),
        "opencv": write_opencv(cameras, tmp_path / "c.xml"),
        "colmap": write_colmap_text(cameras, tmp_path / "colmap") / "images.txt",
        "nerfstudio": write_nerfstudio(cameras, tmp_path / "ns" / "transforms_train.json"),
        "panoptic": write_panoptic(cameras, tmp_path / "calibration_s.json"),
        "middlebury": write_middlebury_par(pinhole, tmp_path / "o_par.txt"),
    }
    for fmt, path in files.items():
        assert detect_format(path) == fmt
        expected = pinhole if fmt == "middlebury" else cameras
        options = {"width": 640, "height": 480} if fmt == "middlebury" else {}
        assert_same_cameras(expected, read_calibration(path, **options))
    # Content sniffing for generic names.
    for fmt in ("nerfstudio", "panoptic", "rig"):
        renamed = tmp_path / f"{fmt}_generic.json"
        source = files[fmt] if fmt != "rig" else files["rig"]
        renamed.write_text(Path(source).read_text())
        assert detect_format(renamed) == fmt
    par = tmp_path / "par.txt"
    par.write_text(files["middlebury"].read_text())
    assert detect_format(par) == "middlebury"


def test_read_calibration_rejects_unknown(tmp_path):
    odd = tmp_path / "notes.txt"
    odd.write_text("hello world\n")
    with pytest.raises(RigFormatError, match="unknown calibration format"):
        read_calibration(odd)
    with pytest.raises(RigFormatError, match="unknown calibration format"):
        read_calibration(odd, format="bundler")
    with pytest.raises(RigFormatError, match="no such"):
        read_calibration(tmp_path / "absent.yaml")
    with pytest.raises(RigFormatError, match="no calibration"):
        read_calibration(tmp_path)
    P = tmp_path / "P.txt"
    write_projection_txt(random_cameras(21, 1)[0], P)
    with pytest.raises(RigFormatError, match="width and height"):
        read_calibration(P)
