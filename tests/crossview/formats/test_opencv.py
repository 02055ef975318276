"""OpenCV FileStorage calibrations (crossview/formats/opencv.py): round trips and every documented error."""
from __future__ import annotations

import json

import cv2
import pytest

from crossview.errors import CalibrationError, RigFormatError
from crossview.formats.opencv import read_opencv, write_opencv
from crossview.formats.readers import detect_format, read_calibration
from crossview.geometry.camera import Camera
from tests.crossview.formats.calibrations import assert_names, assert_same_cameras, random_cameras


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


K_YAML = "K: [[500, 0, 320], [0, 500, 240], [0, 0, 1]]\n"
SIZE_YAML = "image_width: 640\nimage_height: 480\n"


# (file stem, its YAML after the header, the camera and the field the error names)
@pytest.mark.parametrize("stem, body, camera, field", [
    ("nor", K_YAML + "t: [0, 0, 1]\n" + SIZE_YAML, "nor", "R"),
    ("nosize", "name: left\n" + K_YAML + "R: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\nt: [0, 0, 1]\n", "left", "width"),
    ("badrvec", "name: left\n" + K_YAML + "rvec: [0.1, .Nan, 0]\nt: [0, 0, 1]\n" + SIZE_YAML, "left", "rvec"),
])
def test_opencv_missing_fields(tmp_path, stem, body, camera, field):
    path = tmp_path / f"{stem}.yaml"
    path.write_text("%YAML:1.0\n---\n" + body)
    with pytest.raises(CalibrationError) as info:
        read_opencv(path)
    assert_names(info.value, camera, field, path)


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
