"""benchmarks/reproduction/prior_diagnosis.py reloads a finished run cropped as it was trained:
the run's stored crop_mode, and "square" for a spec saved before crop_mode existed (issue 11)."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks" / "reproduction"))

import prior_diagnosis  # noqa: E402

from crossview.train.data import load_rig_data  # noqa: E402


@pytest.fixture(scope="module")
def tight_rig(tmp_path_factory) -> Path:
    from crossview.synth import make_scene

    out = tmp_path_factory.mktemp("rig") / "dome"
    # zoom 2.5: the ROI's projection reaches past the image, so square and clipped crops differ.
    make_scene(rig="dome", cameras=6, frames=1, size=(96, 72), seed=3, zoom=2.5).write(out)
    return out


@pytest.mark.parametrize("stored, expected", [(None, "square"), ("square", "square"), ("clipped", "clipped")])
def test_run_data_crops_as_the_run_was_trained(tight_rig, stored, expected):
    fields = dict(rig=str(tight_rig), labeled_cameras=["cam00", "cam02"], method="prior", input_size=32)
    if stored is not None:
        fields["crop_mode"] = stored
    result = {"labeled_cameras": ["cam00", "cam02"]}
    spec, data, _ = prior_diagnosis.run_data(result, fields)
    assert spec.crop_mode == expected
    want, _ = load_rig_data(str(tight_rig), ["cam00", "cam02"], size=32, crop_mode=expected)
    other, _ = load_rig_data(str(tight_rig), ["cam00", "cam02"], size=32,
                             crop_mode="clipped" if expected == "square" else "square")
    assert torch.equal(data.images, want.images)
    assert not torch.equal(data.images, other.images)  # the rig tells the two apart
