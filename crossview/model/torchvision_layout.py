"""DeepLab v3 on torchvision's backbones, in plain torch, with torchvision's state-dict layout.

A lab's ImageNet (or COCO) weights are torchvision files: ``resnet50-0676ba61.pth``,
``mobilenet_v3_large-8738ca79.pth``, ``deeplabv3_resnet50_coco-cd0a2569.pth``. torchvision itself
is not a dependency (nothing of it is imported, and nothing is ever downloaded): these modules
rebuild its networks with the same module names, so a state dict of theirs maps key for key and
shape for shape onto ours (crossview/model/weights.py loads it, strictly).
``benchmarks/torchvision_layout.py`` compares every key and shape, and the outputs, with the
real torchvision networks.

Registered models (``ExperimentSpec.model``; the spec's ``preset`` is for ``deeplab`` only):

    deeplabv3_resnet18            ResNet-18 backbone, layer3 and layer4 dilated (output stride 8),
                                  DeepLabHead(512). torchvision has no such segmentation model
                                  (its BasicBlock refuses dilation); ours dilates the same 3x3
                                  convolutions, so a ``resnet18-*.pth`` backbone file loads.
    deeplabv3_resnet50            torchvision's deeplabv3_resnet50: ResNet-50, layer3 and layer4
                                  dilated (output stride 8), DeepLabHead(2048).
    deeplabv3_mobilenet_v3_large  torchvision's deeplabv3_mobilenet_v3_large: MobileNetV3-Large
                                  features, the last stage dilated (output stride 16),
                                  DeepLabHead(960).

Keys (torchvision's, ``aux_loss=False``): ``backbone.conv1``, ``backbone.bn1``,
``backbone.layerN.B.{conv,bn}K``, ``backbone.layerN.0.downsample.{0,1}`` for ResNet;
``backbone.N.…`` (the ``features`` of MobileNetV3) for MobileNet; ``classifier.0.convs.*`` and
``classifier.0.project.*`` (ASPP), ``classifier.1`` / ``classifier.2`` (3x3 conv, batch norm) and
``classifier.4`` (the 1x1 classifier, ``num_classes`` out) for the head. Batch norm as
torchvision's: eps 1e-5, momentum 0.1 (ResNet, head); eps 1e-3, momentum 0.01 (MobileNetV3).

Input and output as every crossview model: float images in [0, 1] ``(B, 3, H, W)``, normalised
inside by ImageNet's mean and std (what these weights were trained with), and logits
``(B, num_classes, H, W)`` upsampled bilinearly to the input's size (torchvision's "out").
"""
from __future__ import annotations

import math
from functools import partial
from typing import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from crossview.model.deeplab import IMAGE_MEAN, IMAGE_STD
from crossview.model.registry import register_model

# torchvision's DeepLabHead rates; kept so that a full deeplabv3 file runs as it was trained.
TORCHVISION_RATES = (12, 24, 36)
HEAD_CHANNELS = 256

# Which torchvision file fills which part of a model: the backbone file's name for its ImageNet
# classification network, and the keys of that network's own classifier (not part of a
# segmentation model: dropped when its backbone is read, said in the log).
BACKBONES = {
    "deeplabv3_resnet18": {"backbone": "resnet18", "classifier_keys": ("fc.weight", "fc.bias"), "prefix": ""},
    "deeplabv3_resnet50": {"backbone": "resnet50", "classifier_keys": ("fc.weight", "fc.bias"), "prefix": ""},
    "deeplabv3_mobilenet_v3_large": {
        "backbone": "mobilenet_v3_large", "prefix": "features.",
        "classifier_keys": ("classifier.0.weight", "classifier.0.bias", "classifier.3.weight", "classifier.3.bias"),
    },
}


# --------------------------------------------------------------------------- ResNet (torchvision.models.resnet)
class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, cin: int, planes: int, stride: int, dilation: int, downsample: nn.Module | None):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, planes, 3, stride, padding=dilation, dilation=dilation, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, padding=dilation, dilation=dilation, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        y = self.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return self.relu(y + identity)


class Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, cin: int, planes: int, stride: int, dilation: int, downsample: nn.Module | None):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        # Stride on the 3x3 (ResNet v1.5), as torchvision's.
        self.conv2 = nn.Conv2d(planes, planes, 3, stride, padding=dilation, dilation=dilation, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, planes * self.expansion, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(planes * self.expansion)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        y = self.relu(self.bn1(self.conv1(x)))
        y = self.relu(self.bn2(self.conv2(y)))
        y = self.bn3(self.conv3(y))
        return self.relu(y + identity)


class ResNetBackbone(nn.Module):
    """torchvision's ResNet without ``avgpool`` and ``fc``, with ``replace_stride_with_dilation``
    ``[False, True, True]``: layer3 and layer4 keep stride 8 and dilate (2, then 4)."""

    def __init__(self, block: type[BasicBlock] | type[Bottleneck], layers: Sequence[int]):
        super().__init__()
        self.out_channels = 512 * block.expansion
        self.conv1 = nn.Conv2d(3, 64, 7, 2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, padding=1)
        self._cin, self._dilation = 64, 1
        self.layer1 = self._layer(block, 64, layers[0], stride=1, dilate=False)
        self.layer2 = self._layer(block, 128, layers[1], stride=2, dilate=False)
        self.layer3 = self._layer(block, 256, layers[2], stride=2, dilate=True)
        self.layer4 = self._layer(block, 512, layers[3], stride=2, dilate=True)

    def _layer(self, block, planes: int, count: int, stride: int, dilate: bool) -> nn.Sequential:
        # torchvision's _make_layer: a dilated layer trades its stride for dilation, and its first
        # block keeps the dilation of the layer before (previous_dilation).
        previous = self._dilation
        if dilate:
            self._dilation *= stride
            stride = 1
        downsample = None
        if stride != 1 or self._cin != planes * block.expansion:
            downsample = nn.Sequential(nn.Conv2d(self._cin, planes * block.expansion, 1, stride, bias=False),
                                       nn.BatchNorm2d(planes * block.expansion))
        blocks = [block(self._cin, planes, stride, previous, downsample)]
        self._cin = planes * block.expansion
        blocks += [block(self._cin, planes, 1, self._dilation, None) for _ in range(1, count)]
        return nn.Sequential(*blocks)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))


# --------------------------------------------------------------------------- MobileNetV3 (torchvision.models.mobilenetv3)
def _make_divisible(value: float, divisor: int = 8) -> int:
    """torchvision's (from the TF reference): the nearest multiple of 8, never 10% below."""
    rounded = max(divisor, int(value + divisor / 2) // divisor * divisor)
    return rounded + divisor if rounded < 0.9 * value else rounded


_MOBILE_BN = partial(nn.BatchNorm2d, eps=0.001, momentum=0.01)


class ConvNormActivation(nn.Sequential):
    """torchvision's Conv2dNormActivation: keys ``0`` (conv, no bias) and ``1`` (batch norm)."""

    def __init__(self, cin: int, cout: int, kernel: int, stride: int = 1, dilation: int = 1, groups: int = 1,
                 activation: type[nn.Module] | None = nn.ReLU):
        layers: list[nn.Module] = [
            nn.Conv2d(cin, cout, kernel, stride, padding=(kernel - 1) // 2 * dilation, dilation=dilation,
                      groups=groups, bias=False),
            _MOBILE_BN(cout)]
        if activation is not None:
            layers.append(activation(inplace=True))
        super().__init__(*layers)


class SqueezeExcitation(nn.Module):
    """torchvision.ops.SqueezeExcitation as MobileNetV3 uses it (ReLU, then Hardsigmoid)."""

    def __init__(self, channels: int, squeeze: int):
        super().__init__()
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.fc1 = nn.Conv2d(channels, squeeze, 1)
        self.fc2 = nn.Conv2d(squeeze, channels, 1)
        self.activation = nn.ReLU()
        self.scale_activation = nn.Hardsigmoid()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.scale_activation(self.fc2(self.activation(self.fc1(self.avgpool(x)))))


class InvertedResidual(nn.Module):
    def __init__(self, cin: int, kernel: int, expanded: int, cout: int, use_se: bool, hardswish: bool,
                 stride: int, dilation: int):
        super().__init__()
        self.use_res_connect = stride == 1 and cin == cout
        activation = nn.Hardswish if hardswish else nn.ReLU
        layers: list[nn.Module] = []
        if expanded != cin:
            layers.append(ConvNormActivation(cin, expanded, 1, activation=activation))
        # A dilated block keeps its resolution (torchvision: stride 1 where dilation > 1).
        layers.append(ConvNormActivation(expanded, expanded, kernel, 1 if dilation > 1 else stride, dilation,
                                         groups=expanded, activation=activation))
        if use_se:
            layers.append(SqueezeExcitation(expanded, _make_divisible(expanded // 4)))
        layers.append(ConvNormActivation(expanded, cout, 1, activation=None))
        self.block = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.block(x)
        return y + x if self.use_res_connect else y


# torchvision's mobilenet_v3_large table (input, kernel, expanded, output, SE, hardswish, stride,
# dilation); dilated=True: the last three blocks (C4) at dilation 2.
_MOBILENET_V3_LARGE = (
    (16, 3, 16, 16, False, False, 1, 1), (16, 3, 64, 24, False, False, 2, 1), (24, 3, 72, 24, False, False, 1, 1),
    (24, 5, 72, 40, True, False, 2, 1), (40, 5, 120, 40, True, False, 1, 1), (40, 5, 120, 40, True, False, 1, 1),
    (40, 3, 240, 80, False, True, 2, 1), (80, 3, 200, 80, False, True, 1, 1), (80, 3, 184, 80, False, True, 1, 1),
    (80, 3, 184, 80, False, True, 1, 1), (80, 3, 480, 112, True, True, 1, 1), (112, 3, 672, 112, True, True, 1, 1),
    (112, 5, 672, 160, True, True, 2, 2), (160, 5, 960, 160, True, True, 1, 2), (160, 5, 960, 160, True, True, 1, 2),
)


def mobilenet_v3_large_features() -> nn.Sequential:
    """``MobileNetV3.features`` of torchvision's ``mobilenet_v3_large(dilated=True)``: 17 modules,
    960 channels out at output stride 16."""
    layers: list[nn.Module] = [ConvNormActivation(3, 16, 3, stride=2, activation=nn.Hardswish)]
    layers += [InvertedResidual(*row) for row in _MOBILENET_V3_LARGE]
    layers.append(ConvNormActivation(160, 960, 1, activation=nn.Hardswish))
    features = nn.Sequential(*layers)
    features.out_channels = 960
    return features


# --------------------------------------------------------------------------- the head (torchvision.models.segmentation.deeplabv3)
class ASPPPooling(nn.Sequential):
    def __init__(self, cin: int, cout: int):
        super().__init__(nn.AdaptiveAvgPool2d(1), nn.Conv2d(cin, cout, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = x.shape[-2:]
        return F.interpolate(super().forward(x), size=size, mode="bilinear", align_corners=False)


class ASPP(nn.Module):
    def __init__(self, cin: int, rates: Sequence[int], cout: int = HEAD_CHANNELS):
        super().__init__()
        branches: list[nn.Module] = [nn.Sequential(nn.Conv2d(cin, cout, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU())]
        branches += [nn.Sequential(nn.Conv2d(cin, cout, 3, padding=r, dilation=r, bias=False), nn.BatchNorm2d(cout),
                                   nn.ReLU()) for r in rates]
        branches.append(ASPPPooling(cin, cout))
        self.convs = nn.ModuleList(branches)
        self.project = nn.Sequential(nn.Conv2d(len(branches) * cout, cout, 1, bias=False), nn.BatchNorm2d(cout),
                                     nn.ReLU(), nn.Dropout(0.5))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.project(torch.cat([branch(x) for branch in self.convs], dim=1))


class DeepLabHead(nn.Sequential):
    def __init__(self, cin: int, num_classes: int, rates: Sequence[int] = TORCHVISION_RATES):
        super().__init__(ASPP(cin, rates), nn.Conv2d(HEAD_CHANNELS, HEAD_CHANNELS, 3, padding=1, bias=False),
                         nn.BatchNorm2d(HEAD_CHANNELS), nn.ReLU(), nn.Conv2d(HEAD_CHANNELS, num_classes, 1))


# --------------------------------------------------------------------------- the model
class TorchvisionDeepLabV3(nn.Module):
    """Float images in [0, 1] ``(B, 3, H, W)`` -> logits ``(B, num_classes, H, W)``; channel 0 is
    background, channel 1 the (first) subject, as :class:`crossview.model.deeplab.DeepLabV3`."""

    # The classifier's last layer (its shape follows the class count): what a weights file made
    # for other classes may leave to be initialised here (crossview/model/weights.py).
    last_layer_keys = ("classifier.4.weight", "classifier.4.bias")

    def __init__(self, name: str, backbone: nn.Module, num_classes: int = 2, rates: Sequence[int] = TORCHVISION_RATES,
                 foreground_prior: float = 0.5):
        super().__init__()
        if num_classes < 2:
            raise ValueError(f"{name}: 'num_classes' must be >= 2 (background and a subject), got {num_classes}")
        if not 0 < foreground_prior < 1:
            raise ValueError(f"{name}: 'foreground_prior' must be in (0, 1), got {foreground_prior}")
        if len(rates) != 3 or any(int(r) < 1 for r in rates):
            raise ValueError(f"{name}: 'aspp_rates' must be three rates >= 1, got {tuple(rates)}")
        self.architecture = name
        self.num_classes = num_classes
        self.foreground_prior = foreground_prior
        self.register_buffer("mean", torch.tensor(IMAGE_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGE_STD).view(1, 3, 1, 1), persistent=False)
        self.backbone = backbone
        self.classifier = DeepLabHead(backbone.out_channels, num_classes, tuple(int(r) for r in rates))
        self._initialise()

    def _initialise(self) -> None:
        # torchvision's initialisation for networks trained from scratch (Kaiming, fan_out).
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        self.initialise_last_layer()

    def initialise_last_layer(self) -> None:
        """The classifier's last layer as crossview.model.deeplab starts it: near zero, so every
        pixel starts at ``foreground_prior`` (docs/training.md "Model initialisation")."""
        classifier = self.classifier[-1]
        with torch.no_grad():
            nn.init.normal_(classifier.weight, std=0.01)
            nn.init.zeros_(classifier.bias)
            if self.num_classes == 2:
                classifier.bias[1] = math.log(self.foreground_prior / (1 - self.foreground_prior))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if images.dim() != 4 or images.shape[1] != 3:
            raise ValueError(f"{self.architecture}: 'images' must be (B, 3, H, W), got {tuple(images.shape)}")
        if not images.is_floating_point():
            raise ValueError(f"{self.architecture}: 'images' must be float in [0, 1], got {images.dtype}")
        height, width = images.shape[-2:]
        logits = self.classifier(self.backbone((images - self.mean) / self.std))
        return F.interpolate(logits, size=(height, width), mode="bilinear", align_corners=False)


def _builder(name: str, make_backbone):
    def build(preset: str = "small", *, num_classes: int = 2, aspp_rates: Sequence[int] = TORCHVISION_RATES,
              foreground_prior: float = 0.5) -> TorchvisionDeepLabV3:
        # ``preset`` is the registry's argument; these networks have one architecture each (the
        # spec refuses a preset other than its default with them: crossview/train/spec/model.py).
        return TorchvisionDeepLabV3(name, make_backbone(), int(num_classes), aspp_rates, float(foreground_prior))

    build.__name__ = f"build_{name}"
    build.__doc__ = f"{name}: {BACKBONES[name]['backbone']} backbone in torchvision's layout, DeepLabHead."
    return register_model(name)(build)


build_deeplabv3_resnet18 = _builder("deeplabv3_resnet18", lambda: ResNetBackbone(BasicBlock, (2, 2, 2, 2)))
build_deeplabv3_resnet50 = _builder("deeplabv3_resnet50", lambda: ResNetBackbone(Bottleneck, (3, 4, 6, 3)))
build_deeplabv3_mobilenet_v3_large = _builder("deeplabv3_mobilenet_v3_large", mobilenet_v3_large_features)

__all__ = ["BACKBONES", "TorchvisionDeepLabV3", "build_deeplabv3_mobilenet_v3_large", "build_deeplabv3_resnet18",
           "build_deeplabv3_resnet50", "mobilenet_v3_large_features"]
