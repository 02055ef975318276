"""The check with ignored pixels (issue 22): a view's ignored pixels neither carve the others'
hull nor count in its own cover, as undistortion fill; ``crossview check`` reads them."""
from __future__ import annotations

import numpy as np

from crossview.check import check_rig, working_views
from crossview.cli import main
from crossview.formats.rig_folder import RigFolder, write_view_mask
from crossview.masks.types import ViewMask
from tests.crossview.dino import VIEWS, damaged_rig_folder, small_dino


def _erased_rows(mask: np.ndarray) -> np.ndarray:
    """The rows tests.crossview.dino.top_half_erased erases, as an ignore mask."""
    rows = np.flatnonzero(mask.any(axis=1))
    out = np.zeros_like(mask, dtype=bool)
    out[: int(rows.mean())] = True
    return out


def test_an_erased_part_marked_ignored_carves_nothing(middlebury_dir, tmp_path):
    dino = small_dino(middlebury_dir)
    folder = damaged_rig_folder(middlebury_dir, tmp_path / "damaged")
    assert main(["check", str(folder), "--method", "direct"]) == 1  # erased and not marked: it carves
    view = RigFolder.open(folder).read_view_mask("dinoSR0008", 0)
    write_view_mask(folder, "dinoSR0008", 0, ViewMask(view.subject, _erased_rows(dino.masks["dinoSR0008"])))
    assert main(["check", str(folder), "--method", "direct"]) == 0
    # The library's rule itself: ignored pixels are not in_image, and nothing else changes.
    cams = [c for c in dino.rig.cameras if c.name in VIEWS]
    masks = {c.name: dino.masks[c.name] for c in cams}
    size = (masks[cams[0].name].shape[1], masks[cams[0].name].shape[0])
    plain = working_views(cams, masks, size)
    assert working_views(cams, masks, size, {}) [2] == plain[2]
    ignored = working_views(cams, masks, size, {"dinoSR0008": _erased_rows(dino.masks["dinoSR0008"])})
    assert set(ignored[2]) == {"dinoSR0008"} | set(plain[2])
    assert not ignored[2]["dinoSR0008"][0].any() and ignored[2]["dinoSR0008"][-1].all()
    results = check_rig(ignored[0], ignored[1], dino.rig.roi, method="direct", in_image=ignored[2])
    assert all(r.passed for r in results)
