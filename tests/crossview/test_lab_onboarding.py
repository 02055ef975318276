"""Issue 11, point 6: what a lab meets on the way from its captures to a comparison.

A photo collection laid out as COLMAP names it imports; JPEG masks are thresholded, not read as
``> 0``; ``compare`` limits the cameras, sets ``tolerance_px`` and takes a base spec without
``rig`` / ``labeled_count``; the prior's bootstrap reports progress.
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from crossview.cli import main
from crossview.formats.rig_folder import RigFolder


@pytest.fixture(scope="module")
def rig_dir(tmp_path_factory) -> Path:
    from crossview.synth import make_scene

    out = tmp_path_factory.mktemp("rig") / "dome"
    make_scene(rig="dome", cameras=6, frames=1, size=(96, 72), seed=4).write(out)
    return out


def noisy_jpeg_mask(path: Path, mask: np.ndarray, quality: int = 40) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), mask.astype(np.uint8) * 255, [cv2.IMWRITE_JPEG_QUALITY, quality])


def test_jpeg_masks_are_thresholded(rig_dir, tmp_path):
    truth = RigFolder.open(rig_dir).read_mask("cam00", 0)
    noisy_jpeg_mask(tmp_path / "m.jpg", truth)
    gray = cv2.imread(str(tmp_path / "m.jpg"), cv2.IMREAD_GRAYSCALE)
    naive = gray > 0
    assert (naive & ~truth).sum() > 0.01 * truth.sum()  # compression noise read as subject
    from crossview.formats.rig_folder import mask_from_gray

    read = mask_from_gray(gray, tmp_path / "m.jpg")
    assert (read != truth).sum() <= 0.02 * truth.sum()
    assert (read != truth).sum() < (naive != truth).sum() / 3
    # A PNG keeps "nonzero is subject".
    assert mask_from_gray(np.array([[0, 1, 255]], np.uint8), "m.png").tolist() == [[False, True, True]]


def test_import_takes_a_colmap_photo_collection(rig_dir, tmp_path):
    """One flat folder of images named as the COLMAP model names them, masks beside it."""
    from crossview.formats.colmap import write_colmap_text

    source = RigFolder.open(rig_dir)
    model = write_colmap_text(source.rig, tmp_path / "sparse" / "0", image_suffix=".jpg")
    images, masks = tmp_path / "images", tmp_path / "masks"
    images.mkdir()
    for k, cam in enumerate(source.rig.cameras):
        cv2.imwrite(str(images / f"{cam.name}.jpg"), source.read_image(cam.name, 0)[:, :, ::-1])
        # COLMAP's own mask name (<image>.png) for some, <camera>.jpg (JPEG, noisy) for others.
        truth = source.read_mask(cam.name, 0)
        if k % 2:
            masks.mkdir(exist_ok=True)
            cv2.imwrite(str(masks / f"{cam.name}.jpg.png"), truth.astype(np.uint8) * 255)
        else:
            noisy_jpeg_mask(masks / f"{cam.name}.jpg", truth)
    out = tmp_path / "imported"
    assert main(["import", str(model), "--images", str(images), "--masks", str(masks), "--out", str(out),
                 "--roi=" + ",".join(str(v) for v in [*source.rig.roi.min, *source.rig.roi.max])]) == 0
    imported = RigFolder.open(out)
    assert imported.rig.names == source.rig.names
    assert imported.frames() == [0]
    for cam in source.rig.cameras:
        truth, mask = source.read_mask(cam.name, 0), imported.read_mask(cam.name, 0)
        assert mask is not None
        assert (mask != truth).sum() <= 0.02 * truth.sum(), cam.name


def test_import_names_both_layouts_when_it_finds_no_image(rig_dir, tmp_path, capsys):
    from crossview.formats.colmap import write_colmap_text

    model = write_colmap_text(RigFolder.open(rig_dir).rig, tmp_path / "sparse" / "0")
    (tmp_path / "empty").mkdir()
    assert main(["import", str(model), "--images", str(tmp_path / "empty"), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert "<camera>/<frame>.png|jpg" in err and "<camera>.png|jpg" in err


def test_compare_limits_cameras_sets_tolerance_and_takes_a_partial_base(rig_dir, tmp_path):
    base = tmp_path / "base.yaml"
    # No rig, no labels: compare sets them.
    base.write_text(yaml.safe_dump({"preset": "tiny", "input_size": 32, "iterations": 2, "warmup_iterations": 0,
                                    "supervised_batch": 2, "triplet_batch": 1, "record_views": 0,
                                    "eval_interval": 2, "device": "cpu"}))
    out = tmp_path / "grid"
    rc = main(["compare", "--rig", str(rig_dir), "--methods", "no_aug,cross", "--labeled", "2",
               "--label-pool", "all", "--spec", str(base), "--cameras", "4", "--tolerance", "0.5",
               "--out", str(out), "--quiet"])
    assert rc == 0
    subset = RigFolder.open(out / "rig")
    assert subset.rig.names == ["cam00", "cam01", "cam03", "cam04"]
    assert np.array_equal(subset.read_mask("cam03", 0), RigFolder.open(rig_dir).read_mask("cam03", 0))
    for run in ("no_aug-L2", "cross-L2"):
        spec = json.loads((out / run / "spec.json").read_text())
        assert spec["rig"] == str(out / "rig") and spec["tolerance_px"] == 0.5 and spec["iterations"] == 2
        assert set(spec["labeled_cameras"]) <= set(subset.rig.names)
        result = json.loads((out / run / "result.json").read_text())
        assert result["metrics"]["views"] == 2  # the two unlabeled cameras of four are evaluated
    # A second run keeps the camera subset and the finished runs.
    assert main(["compare", "--rig", str(rig_dir), "--methods", "no_aug", "--labeled", "2", "--label-pool", "all",
                 "--spec", str(base), "--cameras", "cam00,cam01,cam03,cam04", "--tolerance", "0.5",
                 "--out", str(out), "--quiet"]) == 0
    assert main(["compare", "--rig", str(rig_dir), "--cameras", "cam00,nope,cam01", "--out", str(out)]) == 2


def test_the_bootstrap_of_the_prior_reports_progress(rig_dir):
    from crossview.train.data import load_rig_data
    from crossview.train.loop import Callbacks, prepare_priors, train
    from crossview.train.spec import ExperimentSpec

    spec = ExperimentSpec(rig=str(rig_dir), labeled_cameras=["cam00"], method="prior", preset="tiny",
                          input_size=32, iterations=3, bootstrap_iterations=4, warmup_iterations=0,
                          supervised_batch=2, triplet_batch=1, record_views=0, device="cpu")
    data, eval_set = load_rig_data(rig_dir, ["cam00"], size=32)
    boot, main_steps = [], []
    # The bootstrap trains in prepare_priors, the step before train (crossview.train.loop).
    priors = prepare_priors(spec, data, progress=lambda i, n, _: boot.append((i, n)))
    train(spec, data, eval_set, Callbacks(on_progress=lambda i, n, _: main_steps.append((i, n))), priors=priors)
    assert boot == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert main_steps == [(1, 3), (2, 3), (3, 3)]
