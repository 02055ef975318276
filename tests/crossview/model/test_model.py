"""The DeepLab v3 model and the registry: shapes, presets, config round-trip, overfitting."""
from __future__ import annotations

import pytest
import torch
from torch import nn

from crossview.losses import labeled_loss
from crossview.model import (
    UnknownModelError,
    available_models,
    build_model,
    build_model_from_config,
    register_model,
)
from crossview.model.deeplab import PRESETS


def count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


@pytest.mark.parametrize("size", [(64, 64), (37, 53), (33, 97), (16, 16)])
@pytest.mark.parametrize("output_stride", [8, 16])
def test_logits_at_input_resolution_for_any_size(size, output_stride):
    model = build_model("deeplab", "tiny", output_stride=output_stride).eval()
    with torch.no_grad():
        logits = model(torch.rand(2, 3, *size))
    assert logits.shape == (2, 2, *size)
    assert logits.dtype == torch.float32
    assert torch.isfinite(logits).all()


def test_small_preset_output_shape_at_paper_resolution():
    model = build_model("deeplab", "small").eval()
    with torch.no_grad():
        assert model(torch.rand(1, 3, 200, 200)).shape == (1, 2, 200, 200)


def test_parameter_counts_are_ordered():
    # 'paper' is only constructed (39.6 M parameters), never run, to keep the test fast.
    counts = {preset: count(build_model("deeplab", preset)) for preset in ("tiny", "small", "paper")}
    assert counts["tiny"] < counts["small"] < counts["paper"]
    assert counts["tiny"] < 50_000
    assert counts["paper"] > 20_000_000  # ResNet-50 class


def test_batch_norm_settings_follow_the_presets():
    for preset, expected in (("paper", 1 - 0.9997), ("small", 0.1), ("tiny", 0.1)):
        bns = [m for m in build_model("deeplab", preset).modules() if isinstance(m, nn.BatchNorm2d)]
        assert bns and all(m.eps == 1e-5 and m.momentum == pytest.approx(expected) for m in bns)


def test_paper_preset_uses_bottlenecks_3_4_6_3():
    from crossview.model.deeplab import Bottleneck

    model = build_model("deeplab", "paper")
    assert [sum(isinstance(b, Bottleneck) for b in stage) for stage in model.stages] == [3, 4, 6, 3]


def test_config_round_trip_loads_state_dict():
    model = build_model("deeplab", "tiny", output_stride=16, aspp_rates=[1, 2, 4])
    assert model.config == {"name": "deeplab", "preset": "tiny", "kwargs": {"output_stride": 16, "aspp_rates": [1, 2, 4]}}
    with torch.no_grad():  # make the state non-trivial (running stats too)
        model.train()(torch.rand(2, 3, 32, 32))
    rebuilt = build_model_from_config(model.config)
    rebuilt.load_state_dict(model.state_dict())  # strict: same architecture
    x = torch.rand(1, 3, 40, 40)
    with torch.no_grad():
        torch.testing.assert_close(rebuilt.eval()(x), model.eval()(x))


def test_different_architecture_does_not_load():
    state = build_model("deeplab", "tiny").state_dict()
    with pytest.raises(RuntimeError, match="size mismatch"):
        build_model("deeplab", "small").load_state_dict(state)


def test_registry_rejects_unknown_names_listing_available():
    assert "deeplab" in available_models()
    with pytest.raises(UnknownModelError, match="unknown model 'unet'.*deeplab"):
        build_model("unet")
    with pytest.raises(ValueError, match="'preset'.*tiny"):
        build_model("deeplab", "huge")
    with pytest.raises(ValueError, match="unknown keyword"):
        build_model("deeplab", "tiny", widht=3)
    with pytest.raises(ValueError, match="'output_stride'"):
        build_model("deeplab", "tiny", output_stride=32)


def test_register_model_adds_a_buildable_name(monkeypatch):
    from crossview.model import registry

    name = "test-constant-model"
    # The registry is process-wide: a copy keeps this name out of later tests in the same worker
    # (the launch form's model list would otherwise offer it).
    monkeypatch.setattr(registry, "_FACTORIES", dict(registry._FACTORIES))

    @register_model(name)
    def factory(preset, **kwargs):
        return nn.Conv2d(3, 2, 1)

    model = build_model(name, "any")
    assert name in available_models()
    assert model.config["name"] == name
    with pytest.raises(ValueError, match="already registered"):
        register_model(name)(lambda preset: nn.Identity())


def test_input_checked_naming_images():
    model = build_model("deeplab", "tiny")
    with pytest.raises(ValueError, match="'images'"):
        model(torch.rand(2, 1, 32, 32))
    with pytest.raises(ValueError, match="'images'"):
        model(torch.randint(0, 255, (2, 3, 32, 32), dtype=torch.uint8))


def test_normalisation_is_internal_and_fixed():
    # Callers pass [0, 1] images; the model subtracts fixed per-channel constants itself. They are
    # neither parameters (not learned) nor state (not in checkpoints).
    model = build_model("deeplab", "tiny")
    assert not any(name in ("mean", "std") for name, _ in model.named_parameters())
    assert "mean" not in model.state_dict() and "std" not in model.state_dict()
    torch.testing.assert_close(model.mean.flatten(), torch.tensor([0.485, 0.456, 0.406]))
    torch.testing.assert_close(model.std.flatten(), torch.tensor([0.229, 0.224, 0.225]))


def test_device_is_respected():
    model = build_model("deeplab", "tiny").to("cpu")
    assert all(p.device.type == "cpu" for p in model.parameters())
    assert model.mean.device.type == "cpu"
    model = model.to(torch.float64)  # buffers follow .to(): the forward still works
    assert model(torch.rand(1, 3, 24, 24, dtype=torch.float64)).dtype == torch.float64
    # On a CPU-only machine the checks above hold for any model; this one fails if the
    # normalisation constants were plain attributes that .to() leaves behind.
    assert model.mean.dtype == torch.float64 and model.std.dtype == torch.float64
    if torch.cuda.is_available():
        cuda = build_model("deeplab", "tiny").to("cuda")
        assert cuda(torch.rand(1, 3, 24, 24, device="cuda")).device.type == "cuda"


def test_gradients_reach_every_parameter():
    model = build_model("deeplab", "tiny")
    logits = model(torch.rand(2, 3, 32, 32))
    labeled_loss(logits, torch.randint(0, 2, (2, 32, 32))).backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None]
    assert not missing


def _disk_image(size: int = 48, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    yy, xx = torch.meshgrid(torch.arange(size), torch.arange(size), indexing="ij")
    mask = ((yy - size * 0.45) ** 2 / (size * 0.3) ** 2 + (xx - size * 0.55) ** 2 / (size * 0.22) ** 2) < 1
    background = 0.5 + 0.2 * torch.rand(3, size, size, generator=g)
    subject = torch.tensor([0.8, 0.3, 0.2]).view(3, 1, 1) + 0.1 * torch.rand(3, size, size, generator=g)
    image = torch.where(mask, subject, background).clamp(0, 1)
    return image[None], mask[None].long()


def test_tiny_overfits_one_image_mask_pair():
    torch.manual_seed(0)
    image, mask = _disk_image()
    model = build_model("deeplab", "tiny")
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
    model.train()
    for _ in range(100):
        loss = labeled_loss(model(image), mask)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    model.eval()  # judged with running statistics, as a checkpoint would be used
    with torch.no_grad():
        predicted = model(image).argmax(1).bool()
    truth = mask.bool()
    iou = (predicted & truth).sum() / (predicted | truth).sum()
    assert iou > 0.9, f"IoU {iou:.3f} after 100 steps"


# --- several classes (docs/multiclass.md) ----------------------------------------------------


def test_one_class_builds_todays_network_and_config():
    from crossview.model import class_outputs

    assert class_outputs(()) == {} and class_outputs(("a",)) == {}
    torch.manual_seed(0)
    plain = build_model("deeplab", "tiny")
    torch.manual_seed(0)
    same = build_model("deeplab", "tiny", **class_outputs(()))
    assert same.config == plain.config
    for (name, a), (_, b) in zip(plain.state_dict().items(), same.state_dict().items()):
        assert torch.equal(a, b), name


@pytest.mark.parametrize("classes", [("a", "b"), ("a", "b", "c")])
def test_k_classes_give_k_plus_one_outputs_starting_at_the_foreground_prior(classes):
    from crossview.model import class_outputs

    model = build_model("deeplab", "tiny", **class_outputs(classes)).eval()
    assert model.config["kwargs"] == {"num_classes": len(classes) + 1}
    with torch.no_grad():
        probs = torch.softmax(model(torch.rand(2, 3, 32, 32)), dim=1)
    assert probs.shape == (2, len(classes) + 1, 32, 32)
    # The subject probability starts near the preset's foreground prior (0.5), classes alike.
    assert abs(float(1 - probs[:, 0].mean()) - 0.5) < 0.05
    per_class = probs[:, 1:].mean(dim=(0, 2, 3))
    assert float(per_class.max() - per_class.min()) < 0.05
    rebuilt = build_model_from_config(model.config)
    assert rebuilt.head[-1].out_channels == len(classes) + 1


def test_num_classes_is_bounded():
    with pytest.raises(ValueError, match="num_classes"):
        build_model("deeplab", "tiny", num_classes=1)
    with pytest.raises(ValueError, match="num_classes"):
        build_model("deeplab", "tiny", num_classes=10)


def test_three_classes_overfit_one_class_map():
    from crossview.model import class_outputs

    torch.manual_seed(0)
    model = build_model("deeplab", "tiny", **class_outputs(("a", "b")))
    images = torch.rand(1, 3, 32, 32)
    labels = torch.zeros(1, 32, 32, dtype=torch.long)
    labels[:, 6:18, 6:18] = 1
    labels[:, 18:30, 16:28] = 2
    colours = torch.tensor([[0.5, 0.5, 0.5], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # background, a, b
    images = 0.8 * colours[labels].permute(0, 3, 1, 2) + 0.2 * images
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
    for _ in range(300):
        optimizer.zero_grad()
        labeled_loss(model(images), labels).backward()
        optimizer.step()
    model.eval()
    with torch.no_grad():
        predicted = model(images).argmax(dim=1)
    for k in (1, 2):
        iou = ((predicted == k) & (labels == k)).sum() / ((predicted == k) | (labels == k)).sum()
        assert iou > 0.6, f"class {k}: IoU {iou:.3f} after 300 steps"  # each class learned, none merged
