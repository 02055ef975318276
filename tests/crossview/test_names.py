"""The names rule (crossview/names.py, docs/security/names.md): names are identifiers, never paths.
The rule itself, the frame and metric rules, path_under, and where the library enforces them
(Camera, Rig, rig.json, every calibration reader, the rig folder's frames, import)."""
from __future__ import annotations

import json
import os
import re

import numpy as np
import pytest

from crossview.errors import CalibrationError
from crossview.names import (MAX_FRAME, NAME_PATTERN, NAME_RULE, InvalidName, check_frame, check_metric_name,
                             check_name, frame_name, is_name, metric_name_error, name_from, name_problem,
                             parse_frame_name, path_under)
from tests.crossview.formats.calibrations import good_fields, read_raw

REAL_NAMES = ["cam00", "cam07", "dinoSR0012", "templeSR0001", "00_01", "50_03", "IMG_0001", "DSC01234",
              "frame_00001", "left.rgb", "c", "C" * 100, "0", "a-b_c.d"]


@pytest.mark.parametrize("name", REAL_NAMES)
def test_the_names_real_rigs_use_are_names(name):
    assert name_problem(name) is None and is_name(name) and check_name(name, "camera") == name


@pytest.mark.parametrize("value, problem", [
    ("../../../../../../var/escaped", "it contains '/'"), ("a/b", "it contains '/'"),
    ("a\\b", "it contains '\\\\'"), ("cam\x00", "it contains '\\x00'"), ("cam\x1b[31m", "it contains '\\x1b'"),
    ("cam00\n", "it contains '\\n'"), ("cam\t0", "it contains '\\t'"), ("cam 00", "it contains ' '"),
    ("kamera\u00fc", "it contains '\u00fc'"), ("cam\u2215x", "it contains '\u2215'"),  # a division slash
    ("cam:1", "it contains ':'"), ("cam*", "it contains '*'"),
    (".", "it starts with '.'"), ("..", "it starts with '.'"), (".git", "it starts with '.'"),
    ("-rf", "it starts with '-'"), ("_x", "it starts with '_'"),
    ("a..b", "it contains '..'"), ("cam..", "it contains '..'"),
    ("", "it is empty"), ("c" * 101, "it is 101 characters long"),
    (None, "it is not a string but NoneType"), (7, "it is not a string but int"),
])
def test_anything_else_is_refused_saying_why(value, problem):
    assert name_problem(value) == problem
    with pytest.raises(InvalidName) as refused:
        check_name(value, "camera[3]")
    label = repr(value if not isinstance(value, str) or len(value) <= 64 else value[:32] + "...")
    assert str(refused.value) == f"camera[3]: {label} is not a name ({problem}); {NAME_RULE}"
    assert isinstance(refused.value, ValueError)  # the CLI's and the server's error paths catch it


def test_the_checks_are_the_documented_pattern_without_two_dots():
    """Random strings over an alphabet rich in the dangerous characters: the checks accept exactly
    what NAME_PATTERN matches (whole string, ASCII) and holds no '..'."""
    rng = np.random.default_rng(np.random.randint(2**31))  # seeded from the test's name (tests/conftest.py)
    alphabet = list("aZ09._-/\\ \x00\n:\u00e9") + [".."]
    pattern = re.compile(NAME_PATTERN, re.ASCII)
    accepted = 0
    for _ in range(5000):
        value = "".join(rng.choice(alphabet, size=int(rng.integers(0, 8))))
        expected = bool(pattern.fullmatch(value)) and ".." not in value and not value.endswith("\n")
        assert is_name(value) == expected, repr(value)
        accepted += expected
    assert 200 < accepted < 4800  # both sides were exercised
    assert NAME_PATTERN == r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$"


def test_metric_names_are_names_joined_by_slashes():
    for good in ["lr", "loss/total", "loss/labeled", "metric/iou", "metric/pixel_acc_full", "a/b/c"]:
        assert metric_name_error(good) is None and check_metric_name(good, "name") == good
    for bad, part, problem in [("../x", "..", "it starts with '.'"), ("a//b", "", "it is empty"),
                               ("/a", "", "it is empty"), ("a/", "", "it is empty"), ("a/b c", "b c", "it contains ' '")]:
        assert metric_name_error(bad).startswith(f"{bad!r} is not a metric name: {part!r} is not a name ({problem}); ")
    assert "is 101 characters long" in metric_name_error("a/" * 50 + "b")
    with pytest.raises(InvalidName, match=r"^points\[2\]\.name: 5 is not a metric name"):
        check_metric_name(5, "points[2].name")


def test_frames_are_integers_from_0_to_2_31_minus_1_named_by_six_digits_at_least():
    assert [frame_name(f) for f in (0, 12, 999999, 1000000, MAX_FRAME)] == [
        "000000", "000012", "999999", "1000000", "2147483647"]
    assert check_frame(np.int64(5), "frame") == 5
    for bad, message in [(-1, "frame: a frame index is >= 0, got -1"),
                         (MAX_FRAME + 1, "frame: a frame index is <= 2147483647, got 2147483648"),
                         (True, "frame: a frame index is an integer, got True"),
                         (1.0, "frame: a frame index is an integer, got 1.0"),
                         ("3", "frame: a frame index is an integer, got '3'")]:
        with pytest.raises(InvalidName) as refused:
            frame_name(bad)
        assert str(refused.value) == message
    assert "a frame index is <= 2147483647, got a 16610-bit integer" in str(
        pytest.raises(InvalidName, check_frame, 10**5000, "frame").value)


@pytest.mark.parametrize("stem, frame", [
    ("000000", 0), ("000012", 12), ("7", 7), ("2147483647", MAX_FRAME), ("0000000001", 1),
    ("2147483648", None), ("00000000001", None), ("1" * 5000, None), ("", None), ("-1", None), ("+1", None),
    (" 1", None), ("1\n", None), ("\u0661", None), ("\u00b2", None), ("12a", None), ("1_0", None),
])
def test_frame_file_names_are_ascii_digits_only(stem, frame):
    assert parse_frame_name(stem) == frame


def test_name_from_makes_a_name_of_free_text():
    assert [name_from(t) for t in ["dome", "My Scan", "../../x", "..", "a..b", "sp\u00e4t", "  ", "x" * 300,
                                   "-.-"]] == ["dome", "My-Scan", "x", "rig", "a.b", "sp-t", "rig", "x" * 100, "rig"]
    assert all(is_name(name_from(t)) for t in ["\x00\n/..", "a" * 99 + ".b", ".hidden", "a/" * 80])


def test_path_under_keeps_every_path_under_its_root(tmp_path):
    root = tmp_path / "root"
    root.mkdir()
    assert path_under(root, "masks", "cam00", "000000.png") == root / "masks" / "cam00" / "000000.png"
    assert path_under(root, "masks/cam00/000000.png") == root / "masks" / "cam00" / "000000.png"
    (tmp_path / "outside").mkdir()
    os.symlink(tmp_path / "outside", root / "link")
    os.symlink(root / "masks", root / "inner")
    assert path_under(root, "inner", "x.png") == root / "inner" / "x.png"  # a link that stays inside
    for parts, why in [(("..", "x"), "leaves the folder"), (("masks", "../../x"), "leaves the folder"),
                       (("/etc/passwd",), "leaves the folder"), (("a\\..\\b",), "not a relative path"),
                       (("a\x00",), "not a relative path"), ((), "empty"), ((".",), "empty"),
                       (("link", "x.png"), "outside the folder")]:
        with pytest.raises(InvalidName) as refused:
            path_under(root, *parts)
        assert why in str(refused.value), (parts, str(refused.value))


# ------------------------------------------------------------------------------ where the library enforces it
def _camera(name):
    fields = good_fields()
    from crossview.geometry import Camera

    return Camera(name, fields["K"], fields["R"], fields["t"], 640, 480)


def test_camera_and_rig_names_are_names():
    from crossview.geometry import Rig

    with pytest.raises(CalibrationError) as refused:
        _camera("../x")
    assert (refused.value.camera, refused.value.field) == ("../x", "name")
    assert str(refused.value) == f"camera '../x': field 'name': not a name (it contains '/'); {NAME_RULE}"
    with pytest.raises(CalibrationError) as refused:
        Rig("my rig", (_camera("cam00"),))
    assert str(refused.value) == f"calibration: field 'name': not a name (it contains ' '); {NAME_RULE}"


def test_rig_json_refuses_camera_and_rig_names_that_are_not_names(tmp_path):
    from crossview.formats.rig_folder import read_rig_json, rig_to_dict
    from crossview.geometry import Rig

    path = tmp_path / "rig.json"
    data = rig_to_dict(Rig("dome", (_camera("cam00"),)))
    for key, value, where in [("camera", "cam00/..", "camera 'cam00/..'"), ("rig", "../dome", "calibration")]:
        bad = json.loads(json.dumps(data))
        if key == "camera":
            bad["cameras"][0]["name"] = value
        else:
            bad["name"] = value
        path.write_text(json.dumps(bad))
        with pytest.raises(CalibrationError) as refused:
            read_rig_json(path)
        assert str(refused.value) == f"{where} in {path}: field 'name': not a name (it contains '/'); {NAME_RULE}"


@pytest.mark.parametrize("fmt", ["opencv-yaml", "opencv-xml", "panoptic", "middlebury"])
def test_every_reader_refuses_a_camera_name_that_is_not_a_name(fmt, tmp_path):
    name = "a..b" if fmt == "middlebury" else "../../x"  # a par file names cameras by the image's stem
    path, read = read_raw(fmt, tmp_path, **{**good_fields(), "name": name})
    with pytest.raises(CalibrationError) as refused:
        read()
    assert (refused.value.camera, refused.value.field, refused.value.source) == (name, "name", str(path))


def test_colmap_and_nerfstudio_refuse_image_names_that_are_paths_and_name_rigs_after_their_folder(tmp_path):
    from crossview.formats.colmap import read_colmap_text, write_colmap_text
    from crossview.formats.nerfstudio import read_nerfstudio, write_nerfstudio
    from crossview.formats.readers import read_calibration

    cams = [_camera("cam00"), _camera("IMG_0001")]
    model = write_colmap_text(cams, tmp_path / "My Scan" / "sparse" / "0")
    assert read_calibration(tmp_path / "My Scan").name == "My-Scan"  # a folder name made a name
    images = model / "images.txt"
    images.write_text(images.read_text().replace(" IMG_0001.png", " cam0/0001.jpg"))
    with pytest.raises(CalibrationError) as refused:
        read_colmap_text(model)
    assert (refused.value.camera, refused.value.field) == ("cam0/0001", "name")
    transforms = write_nerfstudio(cams, tmp_path / "nerf" / "transforms.json")
    data = json.loads(transforms.read_text())
    data["frames"][1]["file_path"] = "images/.."
    transforms.write_text(json.dumps(data))
    with pytest.raises(CalibrationError) as refused:
        read_nerfstudio(transforms)
    assert (refused.value.camera, refused.value.field) == ("..", "name")


def test_a_rig_folder_reads_only_frames_named_by_ascii_digits(tmp_path):
    import shutil

    from crossview.formats.rig_folder import RigFolder
    from tests.server.rigdata import write_synth_rig

    folder = write_synth_rig(tmp_path / "rig", cameras=2, frames=1)
    source = folder / "images" / "cam00" / "000000.png"
    for stem in ["\u0661", "00000000001", "2147483648", "1e3"]:
        shutil.copy(source, source.with_name(f"{stem}.png"))
    assert list(RigFolder.open(folder).image_paths("cam00")) == [0]


def test_import_refuses_a_calibration_whose_camera_is_a_path_before_writing(tmp_path):
    from crossview.importer import import_rig

    path, _ = read_raw("opencv-yaml", tmp_path, **{**good_fields(), "name": "../../escaped"})
    (tmp_path / "images").mkdir()
    with pytest.raises(CalibrationError):
        import_rig(path, tmp_path / "images", tmp_path / "out" / "rig")
    assert not (tmp_path / "out").exists() and not (tmp_path / "escaped").exists()
