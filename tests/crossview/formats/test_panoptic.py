"""Panoptic Studio calibrations (crossview/formats/panoptic.py): round trips and every documented error."""
from __future__ import annotations

import json

import pytest

from crossview.errors import CalibrationError, RigFormatError
from crossview.formats.panoptic import read_panoptic, write_panoptic
from crossview.formats.readers import detect_format, read_calibration
from tests.crossview.formats.calibrations import assert_names, assert_same_cameras, random_cameras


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
