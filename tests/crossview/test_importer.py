"""crossview import: calibration + image folders -> rig folder, undistorted, nothing half-written."""
from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest

from crossview.cli import main
from crossview.formats.opencv import write_opencv
from crossview.formats.rig_folder import RigFolder


@pytest.fixture(scope="module")
def scene_folder(tmp_path_factory):
    from crossview.synth import make_scene

    scene = make_scene(rig="ring", cameras=5, frames=2, size=(96, 72), seed=2)
    root = tmp_path_factory.mktemp("src")
    scene.write(root / "rig")
    write_opencv(list(scene.rig.cameras), root / "calib.yaml")
    return scene, root


def test_import_round_trips_a_rig_folder_and_estimates_the_roi(scene_folder, tmp_path):
    scene, root = scene_folder
    rc = main(["import", str(root / "calib.yaml"), "--images", str(root / "rig" / "images"),
               "--masks", str(root / "rig" / "masks"), "--out", str(tmp_path / "imported")])
    assert rc == 0
    folder = RigFolder.open(tmp_path / "imported")
    assert folder.rig.names == scene.rig.names
    for a, b in zip(folder.rig.cameras, scene.rig.cameras):
        np.testing.assert_allclose(a.P, b.P, rtol=1e-9, atol=1e-9)
    assert folder.frames() == [0, 1]
    original = RigFolder.open(root / "rig")
    assert np.array_equal(folder.read_image("cam01", 1), original.read_image("cam01", 1))
    assert np.array_equal(folder.read_mask("cam03", 0), original.read_mask("cam03", 0))
    # The estimated ROI holds the subject of frame 0 (its exact occupancy, sampled).
    roi = folder.rig.roi
    lo, hi = scene.pose(0).bounds()
    pts = np.random.default_rng(0).uniform(lo, hi, size=(20000, 3))
    inside = pts[scene.inside(pts, 0)]
    assert len(inside) > 100
    assert np.all(inside >= roi.min - 1e-6) and np.all(inside <= roi.max + 1e-6)


def test_import_undistorts_images_and_writes_a_pinhole_rig(scene_folder, tmp_path):
    scene, root = scene_folder
    cams = [c.replace(dist=np.array([-0.05, 0.01, 0.0, 0.0, 0.0])) for c in scene.rig.cameras]
    write_opencv(cams, tmp_path / "distorted.yaml")
    rc = main(["import", str(tmp_path / "distorted.yaml"), "--images", str(root / "rig" / "images"),
               "--roi=-1,-1,0,1,1,1.2", "--out", str(tmp_path / "out")])
    assert rc == 0
    folder = RigFolder.open(tmp_path / "out")
    assert all(c.is_pinhole for c in folder.rig.cameras)
    img = folder.read_image("cam00", 0)
    expected, _ = cams[0].undistort_image(RigFolder.open(root / "rig").read_image("cam00", 0))
    assert np.array_equal(img, expected)
    assert folder.rig.roi.min.tolist() == [-1, -1, 0]


def test_import_errors_name_the_problem_and_leave_nothing(scene_folder, tmp_path, capsys):
    scene, root = scene_folder
    bad = tmp_path / "images"
    shutil.copytree(root / "rig" / "images", bad)
    small = cv2.resize(cv2.imread(str(bad / "cam02" / "000001.png")), (40, 30))
    cv2.imwrite(str(bad / "cam02" / "000001.png"), small)
    rc = main(["import", str(root / "calib.yaml"), "--images", str(bad), "--roi=-1,-1,0,1,1,1",
               "--out", str(tmp_path / "out")])
    assert rc == 1  # bad data: a failure; a bad flag is a usage error, 2 (docs/service.md "Command-line conventions")
    err = capsys.readouterr().err
    assert "cam02" in err and "40x30" in err
    assert not (tmp_path / "out").exists()
    assert [p.name for p in tmp_path.iterdir() if "out" in p.name] == []

    assert main(["import", str(root / "calib.yaml"), "--images", str(root / "rig" / "images"),
                 "--roi=1,2,3", "--out", str(tmp_path / "x")]) == 2
    assert "--roi" in capsys.readouterr().err
    assert main(["import", str(root / "calib.yaml"), "--images", str(tmp_path / "nothing"),
                 "--roi=-1,-1,0,1,1,1", "--out", str(tmp_path / "y")]) == 1
    assert "--images" in capsys.readouterr().err
