"""A rig's subject classes (crossview.classes): parsed bounded, written only when there are any,
class maps read exactly and refused naming the file and value."""
import json

import numpy as np
import pytest

from crossview.classes import MAX_CLASSES, check_classes, class_names
from crossview.errors import CalibrationError, RigFormatError
from crossview.formats.rig_folder import RigFolder, rig_from_dict, rig_to_dict, write_class_map, write_mask
from crossview.synth import make_scene


@pytest.fixture
def rig_dict(tmp_path):
    make_scene(rig="ring", cameras=3, frames=1, size=(32, 24), seed=0).write(tmp_path / "r", force=True)
    return json.loads((tmp_path / "r" / "rig.json").read_text()), tmp_path / "r"


def test_one_class_rig_json_is_unchanged(rig_dict):
    data, _ = rig_dict
    assert "classes" not in data
    rig = rig_from_dict(data)
    assert rig.classes == () and class_names(rig.classes) == ("subject",)
    assert rig_to_dict(rig) == data


def test_classes_round_trip_and_survive_subsets(rig_dict):
    data, _ = rig_dict
    rig = rig_from_dict({**data, "classes": ["monkey-a", "monkey-b"]})
    assert rig.classes == ("monkey-a", "monkey-b")
    assert rig_to_dict(rig)["classes"] == ["monkey-a", "monkey-b"]
    assert rig.subset(rig.names[:2]).classes == rig.classes


@pytest.mark.parametrize("value, field, problem", [
    ([], "classes", "non-empty"),
    ("a", "classes", "non-empty"),
    (["a", "a"], "classes[1]", "duplicate"),
    (["../x"], "classes[0]", "not a name"),
    ([3], "classes[0]", "not a string"),
    (["Background"], "classes[0]", "reserved"),
    (["void"], "classes[0]", "reserved"),
    ([f"c{i}" for i in range(MAX_CLASSES + 1)], "classes", f"at most {MAX_CLASSES}"),
])
def test_bad_class_lists_name_the_field(value, field, problem):
    with pytest.raises(CalibrationError) as err:
        check_classes(value, "rig.json")
    assert err.value.field == field and problem in str(err.value)


def test_class_maps_read_exactly_and_bad_values_are_refused(rig_dict, tmp_path):
    data, root = rig_dict
    data["classes"] = ["a", "b"]
    (root / "rig.json").write_text(json.dumps(data))
    folder = RigFolder.open(root)
    cam = folder.rig.names[0]
    labels = np.zeros((24, 32), np.uint8)
    labels[2:10, 3:9] = 1
    labels[12:20, 10:30] = 2
    write_class_map(root, cam, 0, labels, folder.rig.classes)
    assert np.array_equal(folder.read_class_map(cam, 0), labels)
    assert np.array_equal(folder.read_mask(cam, 0), labels > 0)  # the union of the classes
    write_mask(root / "masks" / cam / "000000.png", labels > 0)  # a 0/255 mask: which class?
    with pytest.raises(RigFormatError, match=r"value 255 is not a class id \(0 background, 1..2: a, b\)"):
        folder.read_class_map(cam, 0)
    with pytest.raises(ValueError, match="not a class id"):
        write_class_map(root, cam, 0, labels * 2, folder.rig.classes)


def test_one_class_rig_reads_its_mask_as_ids(rig_dict):
    _, root = rig_dict
    folder = RigFolder.open(root)
    cam = folder.rig.names[0]
    mask = folder.read_mask(cam, 0)
    assert mask is not None
    assert np.array_equal(folder.read_class_map(cam, 0), mask.astype(np.uint8))
