"""Synthetic rigs of several subjects (``crossview synth --subjects``, docs/multiclass.md):
class maps z-buffered from the scene, rig.json classes, real occlusion, one subject unchanged."""
from __future__ import annotations

import json

import numpy as np
import pytest

from crossview.cli import main
from crossview.formats.rig_folder import RigFolder
from crossview.synth import make_scene

SIZE = (80, 60)


@pytest.fixture(scope="module", params=[2, 3])
def group(request):
    return make_scene(rig="ring", cameras=6, frames=1, size=SIZE, seed=2, subjects=request.param)


def silhouettes(scene, frame: int):
    """(n cameras, K, H, W) bool: each subject's silhouette as if it stood alone."""
    poses = scene.poses(frame)
    return np.stack([np.stack([scene.renderer.render_classes(cam, (p,), np.random.default_rng(0))[1] > 0
                               for p in poses]) for cam in scene.rig.cameras])


def test_class_maps_are_the_subject_each_ray_meets_first(group):
    images, labels = group.render_classes(0)
    K = len(group.classes)
    assert group.classes == ("animal1", "animal2", "animal3")[:K]
    assert labels.dtype == np.uint8 and int(labels.max()) == K
    sil = silhouettes(group, 0)
    # A class's visible pixels lie in its silhouette, and a pixel is background iff no subject is there.
    for k in range(K):
        assert np.all(sil[:, k][labels == k + 1])
    assert np.array_equal(labels > 0, sil.any(axis=1))
    # Where two silhouettes overlap, the label is the nearer subject's: the casts agree.
    cam = group.rig.cameras[0]
    origin, dirs = cam.ray(cam.pixel_grid().reshape(-1, 2))
    from crossview.synth.render import Renderer

    t = np.stack([Renderer.cast_subject(p, origin, dirs)[0] for p in group.poses(0)])
    nearest = np.where(np.isfinite(t).any(0), t.argmin(0) + 1, 0).reshape(cam.height, cam.width)
    assert np.array_equal(labels[0], nearest)
    # The union is what render() gives, the mask of one class.
    assert np.array_equal(group.render(0)[1], labels > 0)


def test_the_subjects_occlude_each_other(group):
    _, labels = group.render_classes(0)
    sil = silhouettes(group, 0)
    hidden = sum(int((sil[:, k] & (labels != k + 1)).sum()) for k in range(len(group.classes)))
    assert hidden > 100, hidden  # pixels of a subject hidden behind another


def test_one_subject_is_todays_scene():
    a = make_scene(rig="dome", cameras=3, frames=1, size=SIZE, seed=4)
    b = make_scene(rig="dome", cameras=3, frames=1, size=SIZE, seed=4, subjects=1)
    assert a.classes == b.classes == () and not b.others
    for x, y in zip(a.render(0), b.render(0)):
        assert np.array_equal(x, y)
    images, labels = b.render_classes(0)
    assert np.array_equal(labels, a.render(0)[1].astype(np.uint8))


def test_cli_writes_class_maps_and_rig_json_classes(tmp_path, capsys):
    out = tmp_path / "rig"
    assert main(["synth", "--rig", "ring", "--cameras", "3", "--frames", "1", "--size", "64x48", "--seed", "1",
                 "--subjects", "2", "--out", str(out)]) == 0
    assert "animal1, animal2" in capsys.readouterr().out
    assert json.loads((out / "rig.json").read_text())["classes"] == ["animal1", "animal2"]
    folder = RigFolder.open(out)
    scene = make_scene(rig="ring", cameras=3, frames=1, size=(64, 48), seed=1, subjects=2)
    _, labels = scene.render_classes(0)
    for i, cam in enumerate(folder.rig.cameras):
        assert np.array_equal(folder.read_class_map(cam.name, 0), labels[i])
        assert np.array_equal(folder.read_mask(cam.name, 0) > 0, labels[i] > 0)


@pytest.mark.parametrize("value", ["0", "4", "two"])
def test_cli_refuses_a_bad_subject_count_naming_the_flag(tmp_path, capsys, value):
    with pytest.raises(SystemExit) as exc:
        main(["synth", "--subjects", value, "--out", str(tmp_path / "r")])
    assert exc.value.code == 2
    assert "--subjects" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_api_refuses_a_bad_subject_count():
    with pytest.raises(ValueError, match="subjects"):
        make_scene(subjects=4)


def test_corrupted_class_maps_lose_their_cut_to_the_background():
    scene = make_scene(rig="ring", cameras=4, frames=1, size=SIZE, seed=2, subjects=2, corrupt_masks=2)
    _, labels = scene.render_classes(0)
    written = scene.written_masks(0, labels)
    assert written.dtype == np.uint8
    changed = written != labels
    assert changed.any() and np.all(written[changed] == 0)
