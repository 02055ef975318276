"""The synthetic rig families of issue 11's regime (docs/regimes.md): corrupted masks."""
from __future__ import annotations

import numpy as np
import pytest

from crossview.formats.rig_folder import RigFolder
from crossview.synth import make_scene


def test_corrupted_masks_lose_part_of_the_subject_in_the_named_views_only(tmp_path):
    scene = make_scene(rig="handheld", cameras=8, frames=1, size=(96, 72), seed=5, zoom=1.5,
                       calib_noise=1.0, corrupt_masks=3)
    assert len(scene.corrupted) == 3 and set(scene.corrupted) <= set(scene.rig.names)
    # The draw is the seed's: the same cameras every time, other cameras at another seed.
    assert make_scene(rig="handheld", cameras=8, frames=1, size=(96, 72), seed=5, corrupt_masks=3).corrupted \
        == scene.corrupted
    scene.write(tmp_path / "rig")
    folder = RigFolder.open(tmp_path / "rig")
    _, exact = scene.render(0)
    for cam, truth in zip(scene.rig.cameras, exact):
        written = folder.read_mask(cam.name, 0)
        if cam.name in scene.corrupted:
            assert not (written & ~truth).any()          # only ever loses subject
            lost = (truth & ~written).sum() / truth.sum()
            assert 0.02 < lost < 0.9, (cam.name, lost)
        else:
            assert np.array_equal(written, truth)
    with pytest.raises(ValueError, match="corrupt_masks"):
        make_scene(cameras=4, corrupt_masks=5)


def test_no_corruption_leaves_the_scene_as_it_was():
    plain = make_scene(rig="dome", cameras=4, frames=1, size=(64, 48), seed=2)
    assert plain.corrupted == ()
    _, masks = plain.render(0)
    assert np.array_equal(plain.written_masks(0, masks), masks)
