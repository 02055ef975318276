"""Issue 11, point 5: metrics count image pixels only, and check and training read a rig folder
with distortion the same way (both undistort at load)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from crossview.check import check_rig, cover_and_excess
from crossview.cli import main
from crossview.train.data import load_rig_data
from crossview.train.evaluate import evaluate

SIZE = 64


class Constant(torch.nn.Module):
    """Every pixel foreground (or background) with probability ~1."""

    def __init__(self, foreground: bool):
        super().__init__()
        self.sign = 1.0 if foreground else -1.0

    def forward(self, x):
        B, _, H, W = x.shape
        logits = torch.zeros((B, 2, H, W))
        logits[:, 1] = 20.0 * self.sign
        return logits


@pytest.fixture(scope="module")
def tight_rig(tmp_path_factory) -> Path:
    from crossview.synth import make_scene

    out = tmp_path_factory.mktemp("tight") / "dome"
    make_scene(rig="dome", cameras=8, frames=1, size=(160, 120), seed=3, zoom=3.0).write(out)
    return out


def test_crop_metrics_count_only_image_pixels(tight_rig):
    data, eval_set = load_rig_data(tight_rig, ["cam00", "cam04"], size=SIZE, crop_mode="square")
    assert data.in_image.float().mean() < 0.3  # mostly padding: the case where it matters
    expected_acc, expected_iou = [], []
    for k, (_, c) in enumerate(eval_set.views):
        valid, truth = data.in_image[c].numpy(), eval_set.crop_masks[k].numpy()
        expected_acc.append(1.0 - truth[valid].mean())        # all background: right off the subject
        expected_iou.append(truth[valid].sum() / valid.sum())  # all foreground: |G| / |image|
    background = evaluate(Constant(False), data, eval_set, "cpu")["overall"]
    foreground = evaluate(Constant(True), data, eval_set, "cpu")["overall"]
    assert background["pixel_acc"] == pytest.approx(np.mean(expected_acc), abs=1e-9)
    assert foreground["iou"] == pytest.approx(np.mean(expected_iou), abs=1e-9)
    # Counting the padding as right background would have said far better than that.
    padded_acc = np.mean([1.0 - eval_set.crop_masks[k].float().mean().item() for k in range(len(eval_set.views))])
    assert padded_acc > background["pixel_acc"] + 0.1


def distorted_copy(src: Path, out: Path, dist) -> None:
    """The rig folder ``src`` as seen by cameras with distortion ``dist``: same K, R, t, the
    images and masks warped so that undistorting them gives back ``src``'s (up to resampling)."""
    import cv2

    from crossview.formats.rig_folder import RigFolder, write_image, write_mask, write_rig_json
    from crossview.geometry import Rig

    folder = RigFolder.open(src)
    cams = []
    for cam in folder.rig.cameras:
        bent = cam.replace(dist=np.asarray(dist, float))
        cams.append(bent)
        # Distorted pixel p -> the pinhole pixel it shows: undistortPoints, back through K.
        u, v = np.meshgrid(np.arange(cam.width, dtype=np.float32), np.arange(cam.height, dtype=np.float32))
        pts = np.stack([u, v], -1).reshape(-1, 1, 2)
        pin = cv2.undistortPoints(pts, cam.K, bent.dist, P=cam.K).reshape(cam.height, cam.width, 2)
        for frame in folder.frames():
            image = cv2.remap(folder.read_image(cam.name, frame), pin[..., 0], pin[..., 1], cv2.INTER_LINEAR)
            mask = cv2.remap(folder.read_mask(cam.name, frame).astype(np.uint8), pin[..., 0], pin[..., 1],
                             cv2.INTER_NEAREST)
            write_image(out / "images" / cam.name / f"{frame:06d}.png", image)
            write_mask(out / "masks" / cam.name / f"{frame:06d}.png", mask > 0)
    write_rig_json(Rig(folder.rig.name, tuple(cams), folder.rig.roi), out)


@pytest.fixture(scope="module")
def distorted_rig(tmp_path_factory) -> Path:
    from crossview.synth import make_scene

    base = tmp_path_factory.mktemp("pinhole") / "dome"
    make_scene(rig="dome", cameras=8, frames=1, size=(160, 120), seed=1, zoom=1.6).write(base)
    out = tmp_path_factory.mktemp("bent") / "dome"
    # Pincushion: undistorting reads the corners from outside the image.
    distorted_copy(base, out, [0.12, 0.0, 0.0, 0.0, 0.0])
    return out


def test_check_undistorts_a_rig_folder_as_training_does(distorted_rig, tmp_path, capsys):
    report = tmp_path / "check.json"
    code = main(["check", str(distorted_rig), "--method", "direct", "--json", str(report)])
    assert code == 0, capsys.readouterr().out
    views = json.loads(report.read_text())["views"]
    assert len(views) == 8 and all(v["cover"] >= 0.99 for v in views)
    # Training reads the same folder: its crops' prior covers every unlabeled view too.
    from crossview.train.prior import compute_priors
    from crossview.train.spec import ExperimentSpec

    names = ["cam00", "cam03", "cam06"]
    data, eval_set = load_rig_data(distorted_rig, names, size=SIZE)
    assert not data.in_image.all()  # the undistorted corners hold no image
    spec = ExperimentSpec(rig=str(distorted_rig), labeled_cameras=names, method="prior", input_size=SIZE)
    priors = compute_priors(data, spec, "cpu", bootstrap=None)
    covers = [cover_and_excess(eval_set.crop_masks[k].numpy(), priors[f, c].numpy(), data.in_image[c].numpy())[0]
              for k, (f, c) in enumerate(eval_set.views)]
    assert min(covers) >= 0.99, np.round(covers, 3).tolist()


def test_undistortion_padding_is_not_image(distorted_rig):
    """Pincushion undistortion reads the corners from outside the image: those pixels are marked."""
    from crossview.formats.rig_folder import RigFolder

    cam = RigFolder.open(distorted_rig).rig.cameras[0]
    inside = cam.undistorted_in_image()
    assert not inside[0, 0] and not inside[-1, -1] and inside[cam.height // 2, cam.width // 2]
    assert 0.9 < inside.mean() < 1.0
    assert cam.replace(dist=np.zeros(0)).undistorted_in_image().all()


def test_the_check_reads_padding_as_no_evidence_only_when_told(tight_rig):
    """check_rig's in_image has power: on square crops mostly padding, without it views fail."""
    names = ["cam00", "cam04"]
    data, eval_set = load_rig_data(tight_rig, names, size=SIZE, crop_mode="square")
    masks = {data.camera_names[c]: eval_set.crop_masks[k].numpy() for k, (_, c) in enumerate(eval_set.views)}
    masks.update({data.camera_names[c]: data.label_masks[f, c].numpy() for f, c in data.labeled_views()})
    in_image = {name: data.in_image[c].numpy() for c, name in enumerate(data.camera_names)}
    honest = check_rig(data.cameras, masks, data.roi, method="direct", in_image=in_image, find_culprits=False)
    naive = check_rig(data.cameras, masks, data.roi, method="direct", find_culprits=False)
    assert all(r.passed for r in honest)
    assert not all(r.passed for r in naive)
