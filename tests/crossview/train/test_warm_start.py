"""Where a run's weights start: the spec's ``init`` and ``backbone_weights``, parsed where the spec
is, and read by the loop's hook (crossview/train/warm_start.py) on files this test writes."""
from __future__ import annotations

import re

import pytest
import torch

from crossview.model import build_model
from crossview.train.checkpoint import load_checkpoint, save_checkpoint
from crossview.train.spec import SpecError
from crossview.train.warm_start import build_initial_model
from tests.crossview.train.runs import load, run, tiny_spec
from tests.crossview.train.specs import make


# --------------------------------------------------------------------------- the fields
@pytest.mark.parametrize("fields, named", [
    ({"init": "run:0"}, ["init"]),
    ({"init": "run:9223372036854775808"}, ["init"]),
    ({"init": "run:17x"}, ["init"]),
    ({"init": "run:"}, ["init"]),
    ({"init": ""}, ["init"]),
    ({"init": "ckpt\x00.pt"}, ["init"]),
    ({"init": "a" * 4097}, ["init"]),
    ({"backbone_weights": "w.pth"}, ["backbone_weights", "model"]),  # deeplab takes none
    ({"model": "deeplabv3_resnet50", "backbone_weights": "w\n.pth"}, ["backbone_weights"]),
    ({"model": "deeplabv3_resnet50", "backbone_weights": "w.pth", "init": "c.pt"}, ["backbone_weights", "init"]),
    ({"model": "deeplabv3_resnet18", "preset": "tiny"}, ["preset", "model"]),
])
def test_bad_init_and_backbone_fields_are_refused_naming_them(fields, named):
    with pytest.raises(SpecError) as caught:
        make(**fields)
    assert caught.value.fields == named
    assert all(repr(name) in str(caught.value) for name in named)


def test_good_values_are_kept_as_given():
    assert make(init="run:17").init == "run:17"
    assert make(init="runs/a/checkpoint.pt").init == "runs/a/checkpoint.pt"
    spec = make(model="deeplabv3_mobilenet_v3_large", backbone_weights="/w/mobilenet_v3_large-8738ca79.pth")
    assert spec.backbone_weights.endswith(".pth") and spec.init is None


# --------------------------------------------------------------------------- the hook
def test_without_either_field_the_model_is_drawn_exactly_as_before(rig_dir):
    spec = tiny_spec(rig_dir)
    torch.manual_seed(spec.seed)
    before = build_model(spec.model, preset=spec.preset).state_dict()
    torch.manual_seed(spec.seed)
    after = build_initial_model(spec).state_dict()
    assert before.keys() == after.keys() and all(torch.equal(before[k], after[k]) for k in before)


@pytest.fixture(scope="module")
def trained_checkpoint(rig_dir, tmp_path_factory):
    """A tiny no_aug run's checkpoint, written as the offline runner writes it."""
    path = tmp_path_factory.mktemp("source") / "checkpoint.pt"
    spec = tiny_spec(rig_dir, method="no_aug", iterations=6)
    data, eval_set = load(spec)
    from crossview.train.loop import Callbacks

    run(spec, data, eval_set, Callbacks(on_checkpoint=lambda it, state: save_checkpoint(path, **state)))
    return path


def test_init_from_a_checkpoint_file_starts_from_its_weights(rig_dir, trained_checkpoint):
    notes: list[str] = []
    spec = tiny_spec(rig_dir, init=str(trained_checkpoint))
    model = build_initial_model(spec, note=notes.append)
    stored = load_checkpoint(trained_checkpoint)["model"]["state"]
    assert all(torch.equal(model.state_dict()[k], v) for k, v in stored.items())
    assert any("iteration 6" in line and "start afresh" in line for line in notes)


def test_what_was_loaded_is_said_on_stderr_where_no_logging_is_set_up(rig_dir, trained_checkpoint, capsys,
                                                                      monkeypatch):
    from crossview.train import warm_start

    monkeypatch.setattr(warm_start.log, "hasHandlers", lambda: False)
    build_initial_model(tiny_spec(rig_dir, init=str(trained_checkpoint)))
    assert "crossview: init: model weights of" in capsys.readouterr().err


def test_a_run_from_a_checkpoint_trains_from_it_and_starts_at_iteration_one(rig_dir, trained_checkpoint):
    spec = tiny_spec(rig_dir, method="no_aug", iterations=3, init=str(trained_checkpoint))
    data, eval_set = load(spec)
    warm = run(spec, data, eval_set)
    cold = run(tiny_spec(rig_dir, method="no_aug", iterations=3), data, eval_set)
    assert [row["iteration"] for row in warm.losses] == [1, 2, 3]
    # Six iterations ahead, the warm run's labeled loss starts lower than the cold one's.
    assert warm.losses[0]["loss/labeled"] < cold.losses[0]["loss/labeled"]


def test_a_resumed_run_does_not_read_its_init_again(rig_dir, tmp_path):
    spec = tiny_spec(rig_dir, init=str(tmp_path / "gone.pt"))
    with pytest.raises(SpecError, match="no checkpoint file"):
        build_initial_model(spec)
    build_initial_model(spec, resuming=True)  # the run's own checkpoint has every weight


def test_a_checkpoint_of_another_architecture_is_refused_naming_the_parameter_and_shapes(rig_dir, trained_checkpoint):
    spec = tiny_spec(rig_dir, preset="small", init=str(trained_checkpoint))
    with pytest.raises(SpecError) as caught:
        build_initial_model(spec)
    assert caught.value.fields == ["init"]
    message = str(caught.value)
    assert message.startswith("spec field 'init'")
    assert re.search(r"key '[\w.]+' has shape \(\d+(, \d+)*\), the model's is \(\d+(, \d+)*\)", message), message
    assert "preset 'tiny'" in message and "preset 'small'" in message


def test_a_checkpoint_of_another_model_is_refused_naming_both(rig_dir, trained_checkpoint):
    spec = tiny_spec(rig_dir, model="deeplabv3_resnet18", preset="small", init=str(trained_checkpoint))
    with pytest.raises(SpecError, match=r"'deeplab' preset 'tiny' model; this spec trains 'deeplabv3_resnet18'"):
        build_initial_model(spec)


def test_a_run_of_the_service_is_refused_offline_saying_what_to_do(rig_dir):
    with pytest.raises(SpecError, match="crossview pull") as caught:
        build_initial_model(tiny_spec(rig_dir, init="run:17"))
    assert caught.value.fields == ["init"]


def test_init_is_a_crossview_checkpoint_not_any_file(rig_dir, tmp_path):
    torch.save(build_model("deeplab", "tiny").state_dict(), tmp_path / "bare.pt")
    with pytest.raises(SpecError, match=r"spec field 'init': checkpoint .*bare.pt"):
        build_initial_model(tiny_spec(rig_dir, init=str(tmp_path / "bare.pt")))


class _RunsCode:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


@pytest.mark.parametrize("field", ["init", "backbone_weights"])
def test_a_file_that_would_run_code_is_refused_naming_the_field(rig_dir, tmp_path, field):
    marker = tmp_path / "ran"
    torch.save({"format": "crossview-checkpoint", "evil": _RunsCode(marker)}, tmp_path / "evil.pt")
    changes = {field: str(tmp_path / "evil.pt")}
    if field == "backbone_weights":
        changes.update(model="deeplabv3_resnet18", preset="small")
    with pytest.raises(SpecError) as caught:
        build_initial_model(tiny_spec(rig_dir, **changes))
    assert caught.value.fields == [field] and "weights_only" in str(caught.value)
    assert not marker.exists()


def test_backbone_weights_from_a_local_file_fill_the_backbone(rig_dir, tmp_path):
    torch.manual_seed(5)
    source = build_model("deeplabv3_resnet18")
    state = {k[len("backbone."):]: v for k, v in source.state_dict().items() if k.startswith("backbone.")}
    torch.save(state, tmp_path / "resnet18-test.pth")
    notes: list[str] = []
    spec = tiny_spec(rig_dir, model="deeplabv3_resnet18", preset="small", backbone_weights=str(tmp_path / "resnet18-test.pth"))
    model = build_initial_model(spec, note=notes.append)
    assert torch.equal(model.state_dict()["backbone.layer4.1.conv2.weight"], state["layer4.1.conv2.weight"])
    assert any("read into deeplabv3_resnet18" in line for line in notes)
    with pytest.raises(SpecError, match="never downloaded") as caught:
        build_initial_model(spec.model_copy(update={"backbone_weights": str(tmp_path / "absent.pth")}))
    assert caught.value.fields == ["backbone_weights"]
