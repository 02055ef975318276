"""The dispatcher (crossview/formats/readers.py): every format detected and read, unknown ones refused."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from crossview.errors import RigFormatError
from crossview.formats.colmap import write_colmap_text
from crossview.formats.middlebury import write_middlebury_par
from crossview.formats.nerfstudio import write_nerfstudio
from crossview.formats.opencv import write_opencv
from crossview.formats.panoptic import write_panoptic
from crossview.formats.projection import write_projection_txt
from crossview.formats.readers import detect_format, read_calibration
from crossview.formats.rig_folder import write_rig_json
from crossview.geometry.rig import Rig
from tests.crossview.formats.calibrations import assert_same_cameras, random_cameras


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
