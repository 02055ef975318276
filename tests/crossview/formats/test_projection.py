"""3x4 projection matrices (crossview/formats/projection.py), and the field and duplicate-name
checks every reader shares through its build_camera and build_rig."""
from __future__ import annotations

import numpy as np
import pytest

from crossview.errors import CalibrationError, RigFormatError
from crossview.formats.colmap import write_colmap_text
from crossview.formats.middlebury import write_middlebury_par
from crossview.formats.nerfstudio import write_nerfstudio
from crossview.formats.opencv import write_opencv
from crossview.formats.panoptic import write_panoptic
from crossview.formats.projection import camera_from_projection, read_projection_txt, write_projection_txt
from crossview.formats.readers import detect_format, read_calibration
from crossview.geometry.camera import Camera
from tests.crossview.formats.calibrations import (RAW_WRITERS, assert_names, assert_same_camera,
                                                  assert_same_cameras, good_fields, random_camera,
                                                  random_cameras, read_raw)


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


# --------------------------------------------------------------------------- every reader: build_camera's field checks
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
    fields = good_fields()
    if fmt == "middlebury":
        fields["dist"] = []
    key, change, expected_field = BAD_FIELDS[case]
    fields[key] = change(fields[key])
    path, read = read_raw(fmt, tmp_path, **fields)
    with pytest.raises(CalibrationError) as info:
        read()
    assert_names(info.value, "cam03", expected_field, path)


@pytest.mark.parametrize("fmt", list(RAW_WRITERS))
def test_good_raw_fields_read_back_and_printed_rotations_snap(tmp_path, fmt):
    """The raw writers are not what fails above: good fields load. A rotation printed to ~1e-7
    (as real files are) is within the readers' tolerance and comes back an exact rotation."""
    fields = good_fields()
    if fmt == "middlebury":
        fields["dist"] = []
    expected = Camera(fields["name"], fields["K"], fields["R"], fields["t"], 640, 480, np.asarray(fields["dist"]))
    _, read = read_raw(fmt, tmp_path, **fields)
    assert_same_camera(expected, read().cameras[0])
    fields["R"] = _nudged(fields["R"], 3e-7)
    _, read = read_raw(fmt, tmp_path, **fields)
    R = read().cameras[0].R
    assert np.abs(R @ R.T - np.eye(3)).max() < 1e-12 and abs(np.linalg.det(R) - 1) < 1e-12
    assert np.abs(R - expected.R).max() < 1e-6


# --------------------------------------------------------------------------- every reader: build_rig's duplicate names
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
