"""torchvision-layout models and weights read into them: the layout (keys and shapes of
torchvision's own networks, as benchmarks/torchvision_layout.py measured them against
torchvision), and files this test makes and saves in that layout, good and hostile."""
from __future__ import annotations

import pickle
from pathlib import Path

import pytest
import torch

from crossview.model import available_models, build_model
from crossview.model.torchvision_layout import BACKBONES
from crossview.model.weights import WeightsError, load_backbone_weights, load_model_weights
from crossview.train import checkpoint as checkpoint_module
from crossview.train.checkpoint import CheckpointError, load_state_dict_file
from crossview.train.spec import TORCHVISION_MODELS

RESNETS = ["deeplabv3_resnet18", "deeplabv3_resnet50"]
MOBILENET = "deeplabv3_mobilenet_v3_large"


def backbone_file(model, name: str, path: Path) -> dict:
    """``model``'s backbone saved as torchvision's classification network saves it (its prefix,
    and the classifier of its own), with random values, so that loading it shows."""
    layout = BACKBONES[name]
    state = {layout["prefix"] + k[len("backbone."):]: torch.randn_like(v.float()).to(v.dtype) if v.is_floating_point()
             else v.clone() for k, v in model.state_dict().items() if k.startswith("backbone.")}
    width = 2048 if name == "deeplabv3_resnet50" else 512 if name == "deeplabv3_resnet18" else 1280
    if "mobilenet" in name:
        state.update({"classifier.0.weight": torch.randn(1280, 960), "classifier.0.bias": torch.randn(1280),
                      "classifier.3.weight": torch.randn(1000, 1280), "classifier.3.bias": torch.randn(1000)})
    else:
        state.update({"fc.weight": torch.randn(1000, width), "fc.bias": torch.randn(1000)})
    torch.save(state, path)
    return state


def test_the_registered_torchvision_models_are_the_specs_list():
    assert set(TORCHVISION_MODELS) == set(BACKBONES) <= set(available_models())


@pytest.mark.parametrize("name, keys, stride, probes", [
    # Key counts and shapes are torchvision's (benchmarks/torchvision_layout.py: 362 and 352 keys
    # of deeplabv3_resnet50 / _mobilenet_v3_large(aux_loss=False), none missing or unexpected).
    ("deeplabv3_resnet50", 362, 8, {"backbone.conv1.weight": (64, 3, 7, 7),
                                    "backbone.layer3.0.downsample.0.weight": (1024, 512, 1, 1),
                                    "backbone.layer4.2.conv3.weight": (2048, 512, 1, 1),
                                    "classifier.0.convs.4.1.weight": (256, 2048, 1, 1),
                                    "classifier.0.project.0.weight": (256, 1280, 1, 1),
                                    "classifier.4.weight": (2, 256, 1, 1)}),
    ("deeplabv3_resnet18", None, 8, {"backbone.layer3.0.downsample.0.weight": (256, 128, 1, 1),
                                     "backbone.layer4.1.conv2.weight": (512, 512, 3, 3),
                                     "classifier.0.convs.0.0.weight": (256, 512, 1, 1)}),
    ("deeplabv3_mobilenet_v3_large", 352, 16, {"backbone.0.0.weight": (16, 3, 3, 3),
                                               "backbone.4.block.2.fc1.weight": (24, 72, 1, 1),
                                               "backbone.16.0.weight": (960, 160, 1, 1),
                                               "classifier.0.convs.0.0.weight": (256, 960, 1, 1)}),
])
def test_the_layout_is_torchvisions_and_the_output_is_the_inputs_size(name, keys, stride, probes):
    model = build_model(name).eval()
    state = model.state_dict()
    if keys is not None:
        assert len(state) == keys
    for key, shape in probes.items():
        assert tuple(state[key].shape) == shape, key
    with torch.no_grad():
        assert model.backbone(torch.rand(1, 3, 64, 64)).shape[-1] == 64 // stride
        logits = model(torch.rand(2, 3, 50, 70))
    assert logits.shape == (2, 2, 50, 70) and torch.isfinite(logits).all()


@pytest.mark.parametrize("name", RESNETS + [MOBILENET])
def test_a_backbone_file_fills_the_backbone_and_leaves_the_head_as_it_starts(name, tmp_path):
    torch.manual_seed(0)
    model = build_model(name)
    head_before = {k: v.clone() for k, v in model.state_dict().items() if k.startswith("classifier.")}
    saved = backbone_file(model, name, tmp_path / "backbone.pth")
    notes: list[str] = []
    load_backbone_weights(model, load_state_dict_file(tmp_path / "backbone.pth"), name, log=notes.append)
    state = model.state_dict()
    prefix = BACKBONES[name]["prefix"]
    for key, tensor in saved.items():
        if key in BACKBONES[name]["classifier_keys"]:
            continue
        assert torch.equal(state["backbone." + key[len(prefix):]], tensor), key
    assert all(torch.equal(state[k], v) for k, v in head_before.items())
    assert any("dropped" in line and BACKBONES[name]["classifier_keys"][0] in line for line in notes)


def test_a_segmentation_file_for_other_classes_loads_with_its_last_layer_initialised_here(tmp_path):
    torch.manual_seed(0)
    source = build_model("deeplabv3_resnet18", num_classes=21)
    state = {k: torch.randn_like(v.float()).to(v.dtype) if v.is_floating_point() else v
             for k, v in source.state_dict().items()}
    state["aux_classifier.0.weight"] = torch.randn(256, 256, 3, 3)  # torchvision's FCNHead, dropped
    state["aux_classifier.4.weight"] = torch.randn(21, 256, 1, 1)
    torch.save(state, tmp_path / "deeplabv3.pth")
    model = build_model("deeplabv3_resnet18")
    notes: list[str] = []
    load_backbone_weights(model, load_state_dict_file(tmp_path / "deeplabv3.pth"), "deeplabv3_resnet18",
                          log=notes.append)
    loaded = model.state_dict()
    assert torch.equal(loaded["backbone.layer2.1.conv1.weight"], state["backbone.layer2.1.conv1.weight"])
    assert torch.equal(loaded["classifier.1.weight"], state["classifier.1.weight"])
    # The last layer: 2 classes, initialised as from scratch (near zero, the foreground prior's bias).
    assert loaded["classifier.4.weight"].shape == (2, 256, 1, 1)
    assert loaded["classifier.4.weight"].abs().max() < 0.1 and torch.all(loaded["classifier.4.bias"] == 0)
    assert any("classifier.4.weight (21, 256, 1, 1) -> (2, 256, 1, 1)" in line for line in notes)
    assert any("aux_classifier" in line and "dropped" in line for line in notes)


def test_a_crossview_state_dict_for_another_class_count_keeps_all_but_the_last_layer():
    torch.manual_seed(0)
    three = build_model("deeplab", "tiny", num_classes=3)
    model = build_model("deeplab", "tiny")
    notes: list[str] = []
    load_model_weights(model, three.state_dict(), what="checkpoint", log=notes.append)
    assert torch.equal(model.state_dict()["stem.0.weight"], three.state_dict()["stem.0.weight"])
    assert model.state_dict()["head.3.weight"].shape[0] == 2
    assert any("head.3.weight (3, 8, 1, 1) -> (2, 8, 1, 1)" in line for line in notes)


# --------------------------------------------------------------------------- refused, naming what
def test_a_wrong_shape_is_refused_naming_the_key_and_both_shapes(tmp_path):
    model = build_model("deeplabv3_resnet18")
    state = backbone_file(model, "deeplabv3_resnet18", tmp_path / "b.pth")
    state["layer2.0.conv1.weight"] = torch.randn(128, 64, 1, 1)
    with pytest.raises(WeightsError, match=r"'backbone.layer2.0.conv1.weight' \(the file's 'layer2.0.conv1.weight'\) has shape \(128, 64, 1, 1\), the "
                                           r"model's is \(128, 64, 3, 3\)"):
        load_backbone_weights(model, state, "deeplabv3_resnet18", log=print)


def test_a_resnet50_file_is_refused_by_the_resnet18_model():
    fifty = build_model("deeplabv3_resnet50")
    state = {k[len("backbone."):]: v for k, v in fifty.state_dict().items() if k.startswith("backbone.")}
    with pytest.raises(WeightsError, match=r"has shape .* the model's is"):
        load_backbone_weights(build_model("deeplabv3_resnet18"), state, "deeplabv3_resnet18", log=print)


@pytest.mark.parametrize("change, problem", [
    (lambda s: s.pop("layer1.0.bn1.running_var"), r"the model's key 'backbone.layer1.0.bn1.running_var' .* missing"),
    (lambda s: s.update({"layer5.0.conv1.weight": torch.zeros(1)}), r"key 'backbone.layer5.0.conv1.weight' \(the file's 'layer5.0.conv1.weight'\) is not in the model"),
    (lambda s: s["conv1.weight"].fill_(float("nan")), r"'backbone.conv1.weight' \(the file's 'conv1.weight'\) holds values that are not finite"),
    (lambda s: s.update({"bn1.weight": "ones"}), r"key 'bn1.weight' holds a str, not a tensor"),
])
def test_a_missing_unexpected_non_finite_or_non_tensor_key_is_refused_naming_it(change, problem, tmp_path):
    model = build_model("deeplabv3_resnet18")
    state = backbone_file(model, "deeplabv3_resnet18", tmp_path / "b.pth")
    before = {k: v.clone() for k, v in model.state_dict().items()}
    change(state)
    with pytest.raises(WeightsError, match=problem):
        load_backbone_weights(model, state, "deeplabv3_resnet18", log=print)
    # Nothing was copied: the checks come before the first write.
    assert all(torch.equal(model.state_dict()[k], v) for k, v in before.items())


def test_absent_batch_norm_counters_are_allowed_and_said(tmp_path):
    model = build_model("deeplabv3_resnet18")
    state = {k: v for k, v in backbone_file(model, "deeplabv3_resnet18", tmp_path / "b.pth").items()
             if not k.endswith("num_batches_tracked")}
    notes: list[str] = []
    load_backbone_weights(model, state, "deeplabv3_resnet18", log=notes.append)
    assert any("num_batches_tracked" in line for line in notes)


@pytest.mark.parametrize("content, problem", [
    ([torch.zeros(1)], "found a list"),
    ({}, "empty"),
    ({"format": "crossview-checkpoint", "model": {}}, "use the spec field 'init'"),
])
def test_what_is_not_a_torchvision_state_dict_is_refused(content, problem, tmp_path):
    torch.save(content, tmp_path / "w.pth")
    with pytest.raises(WeightsError, match=problem):
        load_backbone_weights(build_model("deeplabv3_resnet18"), load_state_dict_file(tmp_path / "w.pth"),
                              "deeplabv3_resnet18", log=print)


def test_a_crossview_models_weights_are_not_taken_for_a_backbone():
    with pytest.raises(WeightsError, match="use the spec field 'init'"):
        load_backbone_weights(build_model("deeplabv3_resnet18"), build_model("deeplab", "tiny").state_dict(),
                              "deeplabv3_resnet18", log=print)


def test_the_deeplab_model_takes_no_torchvision_weights():
    with pytest.raises(WeightsError, match="takes no torchvision weights"):
        load_backbone_weights(build_model("deeplab", "tiny"), {"x": torch.zeros(1)}, "deeplab", log=print)


class _RunsCode:
    """Unpickled, this would create ``marker``: torch.load(weights_only=True) must refuse it."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_a_pickle_that_runs_code_is_refused_and_runs_nothing(tmp_path):
    marker = tmp_path / "ran"
    torch.save({"conv1.weight": torch.zeros(1), "evil": _RunsCode(marker)}, tmp_path / "evil.pth")
    with pytest.raises(CheckpointError, match="weights_only"):
        load_state_dict_file(tmp_path / "evil.pth")
    assert not marker.exists()
    # A plain pickle (not torch's format) with the same payload: refused alike.
    (tmp_path / "plain.pth").write_bytes(pickle.dumps(_RunsCode(marker)))
    with pytest.raises(CheckpointError):
        load_state_dict_file(tmp_path / "plain.pth")
    assert not marker.exists()


def test_garbage_and_oversized_files_are_refused_before_use(tmp_path, monkeypatch):
    (tmp_path / "garbage.pth").write_bytes(b"\x00not a torch file" * 10)
    with pytest.raises(CheckpointError, match="garbage.pth"):
        load_state_dict_file(tmp_path / "garbage.pth")
    torch.save({"w": torch.zeros(100)}, tmp_path / "big.pth")
    monkeypatch.setattr(checkpoint_module, "MAX_WEIGHTS_BYTES", 64)
    with pytest.raises(CheckpointError, match="over the 64 bytes"):
        load_state_dict_file(tmp_path / "big.pth")
    with pytest.raises(FileNotFoundError):
        load_state_dict_file(tmp_path / "absent.pth")
