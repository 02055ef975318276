"""A view's ignore mask in a rig folder: ``masks/<camera>/<frame>.ignore.png`` beside its mask
(issue 22), read as a ViewMask, written whole or not at all, never taken for a frame."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from crossview.client.files import folder_files
from crossview.errors import RigFormatError
from crossview.formats.rig_folder import RigFolder, ignore_path, write_view_mask
from crossview.masks.types import ViewMask
from crossview.names import InvalidName
from crossview.synth import make_scene


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    out = tmp_path_factory.mktemp("rig") / "ring"
    make_scene(rig="ring", cameras=3, frames=2, size=(40, 30), seed=1).write(out)
    return out


def test_an_ignore_file_is_never_a_frame(rig):
    cv2.imwrite(str(rig / "masks" / "cam00" / "000012.ignore.png"), np.full((30, 40), 255, np.uint8))
    cv2.imwrite(str(rig / "images" / "cam00" / "000013.ignore.png"), np.zeros((30, 40, 3), np.uint8))
    folder = RigFolder.open(rig)
    assert sorted(folder.mask_paths("cam00")) == [0, 1]
    assert sorted(folder.image_paths("cam00")) == [0, 1]
    assert folder.frames() == [0, 1]
    assert [f for c, f, _ in folder_files(rig, "masks", ["cam00"])] == [0, 1]  # crossview push's listing
    assert list(folder.ignore_paths("cam00")) == [12]
    # An ignore file without a mask labels nothing.
    assert folder.read_view_mask("cam00", 12) is None


def test_a_view_mask_round_trips_and_a_stale_ignore_file_goes(rig, tmp_path):
    folder = RigFolder.open(rig)
    subject = folder.read_mask("cam01", 0)
    ignore = np.zeros_like(subject)
    ignore[:5] = True
    assert folder.read_view_mask("cam01", 0).ignore is None
    write_view_mask(rig, "cam01", 0, ViewMask(subject, ignore))
    view = folder.read_view_mask("cam01", 0)
    assert np.array_equal(view.subject, subject) and np.array_equal(view.ignore, ignore)
    stored = cv2.imread(str(ignore_path(rig, "cam01", 0)), cv2.IMREAD_UNCHANGED)
    assert stored.dtype == np.uint8 and set(np.unique(stored)) == {0, 255}
    # The mask itself stays 0/255 subject: old readers read the same subject.
    assert set(np.unique(cv2.imread(str(rig / "masks" / "cam01" / "000000.png"), cv2.IMREAD_UNCHANGED))) <= {0, 255}
    assert np.array_equal(folder.read_mask("cam01", 0), subject)
    write_view_mask(rig, "cam01", 0, ViewMask(subject, None))
    assert not ignore_path(rig, "cam01", 0).exists() and folder.read_view_mask("cam01", 0).ignore is None
    write_view_mask(rig, "cam01", 0, ViewMask(subject, np.zeros_like(subject)))  # ignores nothing: no file
    assert not ignore_path(rig, "cam01", 0).exists()
    assert not [p for p in (rig / "masks" / "cam01").iterdir() if p.name.startswith(".")]  # no temporary left


def test_a_wrong_sized_or_unreadable_ignore_mask_is_refused_naming_the_file(rig):
    folder = RigFolder.open(rig)
    path = ignore_path(rig, "cam02", 1)
    cv2.imwrite(str(path), np.zeros((10, 10), np.uint8))
    with pytest.raises(RigFormatError, match=r"000001\.ignore\.png: ignore mask is 10x10, its mask is 40x30"):
        folder.read_view_mask("cam02", 1)
    path.write_bytes(b"not a png")
    with pytest.raises(RigFormatError, match=r"000001\.ignore\.png: unreadable ignore mask"):
        folder.read_view_mask("cam02", 1)
    path.unlink()


def test_writing_refuses_bad_names_and_shapes(tmp_path):
    subject = np.zeros((4, 5), bool)
    with pytest.raises(InvalidName):
        write_view_mask(tmp_path, "../x", 0, ViewMask(subject, None))
    with pytest.raises(ValueError, match="ignore"):
        write_view_mask(tmp_path, "cam", 0, type("V", (), {"subject": subject, "ignore": np.zeros((2, 2), bool)})())
    assert not (tmp_path / "masks").exists() or not any((tmp_path / "masks").rglob("*.png"))
