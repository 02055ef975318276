"""DeepLab v3 style segmentation network in plain torch, trained from scratch.

The paper trains "DeepLab v3" per subject from scratch, 200x200 in, 2 heatmaps (foreground and
background) at 200x200 out, batch norm epsilon 1e-5 and decay 0.9997. This module builds:

    images in [0, 1] -> fixed per-channel normalisation
      -> stem (conv stride 2 + max-pool stride 2: stride 4)
      -> residual stages (BasicBlock or Bottleneck); each stage after the first halves the
         resolution until the output stride (8 or 16) is reached, later stages dilate instead
      -> ASPP: 1x1 conv, three dilated 3x3 convs, image pooling; concat; 1x1 projection
      -> 3x3 conv, 1x1 classifier: 2-class logits at output stride
      -> bilinear upsampling to the input's exact H x W (any H, W, not only stride multiples)

Presets (parameter counts and timings are measured in docs/spec.md's model section):

- ``tiny``: for tests. BasicBlock, three narrow stages.
- ``small``: the CPU default. BasicBlock [1, 1, 1, 1], widths 16-128, output stride 8.
- ``paper``: ResNet-50 class for GPUs. Bottleneck [3, 4, 6, 3], width 64, output stride 16.

Batch norm: eps 1e-5 everywhere (paper). Momentum: torch's momentum is ``1 - decay``, so the
paper's decay 0.9997 is momentum 3e-4 for ``paper``: running statistics average over ~3000
steps, right for its long GPU runs. The small presets use 0.1 (~10 steps): CPU runs last a few
thousand iterations from scratch, and with 3e-4 the running statistics would still be mostly
their initial values when the run is evaluated.

The image-pooling branch of ASPP has no batch norm (a 1x1 pooled map has one value per channel
and image, so batch norm there fails on a batch of one in training); it has a bias instead.
"""
from __future__ import annotations

import math

from dataclasses import dataclass, fields, replace
from typing import Literal, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from crossview.classes import MAX_CLASSES
from crossview.model.registry import register_model

# ImageNet statistics: a fixed, conventional normalisation (nothing is pretrained on ImageNet).
IMAGE_MEAN = (0.485, 0.456, 0.406)
IMAGE_STD = (0.229, 0.224, 0.225)
BN_EPS = 1e-5
MAX_OUTPUTS = 1 + MAX_CLASSES  # background and at most MAX_CLASSES subject classes


@dataclass(frozen=True)
class DeepLabConfig:
    block: Literal["basic", "bottleneck"]
    widths: tuple[int, ...]          # per stage; a Bottleneck stage outputs 4x its width
    blocks: tuple[int, ...]          # residual blocks per stage
    stem_width: int
    stem_kernel: int                 # 7 (ResNet) or 3
    output_stride: int               # 8 or 16
    aspp_channels: int
    aspp_rates: tuple[int, int, int] | None  # None: the preset's rates for its output stride
    bn_momentum: float
    num_classes: int = 2             # background + subject classes (crossview.model.class_outputs)
    # Initial foreground probability of every pixel, from a near-zero classifier and a bias.
    # L_S and L_P are linear in P, so their gradient through the softmax carries a factor
    # P (1 - P) that vanishes where a randomly initialised network starts out saturated at
    # P ~ 1: such pixels would never be pulled down. 0.5 (all logits ~ 0) is where that factor
    # is largest; a small prior such as 0.1 made the labeled loss collapse to all-background
    # on small subjects. benchmarks/training/prior_init.py compares it with a Kaiming-initialised
    # classifier (docs/benchmarks.md: mixed, but independent of the draw).
    foreground_prior: float = 0.5


PRESETS: dict[str, DeepLabConfig] = {
    "tiny": DeepLabConfig(block="basic", widths=(8, 16, 16), blocks=(1, 1, 1), stem_width=8, stem_kernel=3,
                          output_stride=8, aspp_channels=8, aspp_rates=None, bn_momentum=0.1),
    "small": DeepLabConfig(block="basic", widths=(16, 32, 64, 128), blocks=(1, 1, 1, 1), stem_width=16,
                           stem_kernel=3, output_stride=8, aspp_channels=64, aspp_rates=None, bn_momentum=0.1),
    "paper": DeepLabConfig(block="bottleneck", widths=(64, 128, 256, 512), blocks=(3, 4, 6, 3), stem_width=64,
                           stem_kernel=7, output_stride=16, aspp_channels=256, aspp_rates=None,
                           bn_momentum=1 - 0.9997),
}

# DeepLab v3's rates are (6, 12, 18) at output stride 16 and doubled at 8, for 513-pixel crops.
# At 200 pixels the feature map is 25 (stride 8) or 13 (stride 16) wide, and a 3x3 kernel at rate
# 24 or 36 would see mostly padding, so the small presets use rates sized to their maps.
DEFAULT_RATES = {
    ("paper", 16): (6, 12, 18),
    ("paper", 8): (12, 24, 36),
    ("small", 8): (3, 6, 9),
    ("small", 16): (2, 4, 6),
    ("tiny", 8): (2, 4, 6),
    ("tiny", 16): (1, 2, 3),
}


def _bn(channels: int, momentum: float) -> nn.BatchNorm2d:
    return nn.BatchNorm2d(channels, eps=BN_EPS, momentum=momentum)


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, cin: int, width: int, stride: int, dilation: int, momentum: float):
        super().__init__()
        cout = width * self.expansion
        self.conv1 = nn.Conv2d(cin, width, 3, stride, padding=dilation, dilation=dilation, bias=False)
        self.bn1 = _bn(width, momentum)
        self.conv2 = nn.Conv2d(width, cout, 3, 1, padding=dilation, dilation=dilation, bias=False)
        self.bn2 = _bn(cout, momentum)
        self.last_bn = self.bn2
        self.shortcut = _shortcut(cin, cout, stride, momentum)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return F.relu(y + self.shortcut(x))


class Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, cin: int, width: int, stride: int, dilation: int, momentum: float):
        super().__init__()
        cout = width * self.expansion
        self.conv1 = nn.Conv2d(cin, width, 1, bias=False)
        self.bn1 = _bn(width, momentum)
        # Stride on the 3x3 (ResNet v1.5), as DeepLab's backbones do.
        self.conv2 = nn.Conv2d(width, width, 3, stride, padding=dilation, dilation=dilation, bias=False)
        self.bn2 = _bn(width, momentum)
        self.conv3 = nn.Conv2d(width, cout, 1, bias=False)
        self.bn3 = _bn(cout, momentum)
        self.last_bn = self.bn3
        self.shortcut = _shortcut(cin, cout, stride, momentum)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1(x)))
        y = F.relu(self.bn2(self.conv2(y)))
        y = self.bn3(self.conv3(y))
        return F.relu(y + self.shortcut(x))


def _shortcut(cin: int, cout: int, stride: int, momentum: float) -> nn.Module:
    if stride == 1 and cin == cout:
        return nn.Identity()
    return nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), _bn(cout, momentum))


class ASPP(nn.Module):
    """Atrous spatial pyramid pooling (DeepLab v3): 1x1, three dilated 3x3, image pooling."""

    def __init__(self, cin: int, channels: int, rates: Sequence[int], momentum: float):
        super().__init__()

        def branch(kernel: int, rate: int) -> nn.Sequential:
            pad = 0 if kernel == 1 else rate
            return nn.Sequential(nn.Conv2d(cin, channels, kernel, padding=pad, dilation=rate, bias=False),
                                 _bn(channels, momentum), nn.ReLU(inplace=True))

        self.branches = nn.ModuleList([branch(1, 1)] + [branch(3, r) for r in rates])
        self.pool = nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Conv2d(cin, channels, 1), nn.ReLU(inplace=True))
        self.project = nn.Sequential(nn.Conv2d(channels * (len(rates) + 2), channels, 1, bias=False),
                                     _bn(channels, momentum), nn.ReLU(inplace=True))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        outs = [b(x) for b in self.branches]
        outs.append(self.pool(x).expand(-1, -1, x.shape[-2], x.shape[-1]))
        return self.project(torch.cat(outs, dim=1))


class DeepLabV3(nn.Module):
    """Float images in [0, 1], ``(B, 3, H, W)`` -> 2-class logits ``(B, 2, H, W)``.

    Channel 0 of the logits is background, channel 1 foreground (``softmax(...)[:, 1]`` is the
    foreground probability P of the paper).
    """

    def __init__(self, config: DeepLabConfig, preset: str = "custom"):
        super().__init__()
        self.arch = config
        block = BasicBlock if config.block == "basic" else Bottleneck
        momentum = config.bn_momentum
        self.register_buffer("mean", torch.tensor(IMAGE_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGE_STD).view(1, 3, 1, 1), persistent=False)

        k = config.stem_kernel
        self.stem = nn.Sequential(
            nn.Conv2d(3, config.stem_width, k, 2, padding=k // 2, bias=False),
            _bn(config.stem_width, momentum), nn.ReLU(inplace=True),
            nn.MaxPool2d(3, 2, padding=1),
        )
        stages, cin, stride, dilation = [], config.stem_width, 4, 1
        for index, (width, count) in enumerate(zip(config.widths, config.blocks)):
            step = 1
            if index > 0:
                # Downsample until the output stride is reached; dilate from then on (DeepLab's
                # atrous backbone keeps the resolution and grows the receptive field instead).
                if stride < config.output_stride:
                    step, stride = 2, stride * 2
                else:
                    dilation *= 2
            layers = []
            for b in range(count):
                layers.append(block(cin, width, step if b == 0 else 1, dilation, momentum))
                cin = width * block.expansion
            stages.append(nn.Sequential(*layers))
        self.stages = nn.Sequential(*stages)
        rates = config.aspp_rates or DEFAULT_RATES.get((preset, config.output_stride)) \
            or DEFAULT_RATES[("paper", config.output_stride)]
        self.aspp = ASPP(cin, config.aspp_channels, rates, momentum)
        c = config.aspp_channels
        self.head = nn.Sequential(nn.Conv2d(c, c, 3, padding=1, bias=False), _bn(c, momentum), nn.ReLU(inplace=True),
                                  nn.Conv2d(c, config.num_classes, 1))
        self._initialise()

    def _initialise(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        # Zero the last batch norm of each residual branch: every block starts as the identity,
        # which makes training a deep network from scratch markedly more stable.
        for m in self.modules():
            if isinstance(m, (BasicBlock, Bottleneck)):
                nn.init.zeros_(m.last_bn.weight)
        self.initialise_last_layer()

    # The classifier's last layer (its shape follows the class count): what weights made for
    # another class count may leave to be initialised here (crossview/model/weights.py).
    last_layer_keys = ("head.3.weight", "head.3.bias")

    def initialise_last_layer(self) -> None:
        """The classifier near zero, and its bias at ``foreground_prior`` (module docstring)."""
        classifier = self.head[-1]
        with torch.no_grad():
            nn.init.normal_(classifier.weight, std=0.01)
            nn.init.zeros_(classifier.bias)
            prior = self.arch.foreground_prior
            if self.arch.num_classes == 2:
                classifier.bias[1] = math.log(prior / (1 - prior))
            elif self.arch.num_classes > 2:
                # Several classes (docs/multiclass.md): the same start for the subject probability
                # sum_k P_k = K e^0 / (e^b + K) = prior, the map L_S and L_P see, with every class
                # equally likely: the background's bias b = log(K (1 - prior) / prior).
                k = self.arch.num_classes - 1
                classifier.bias[0] = math.log(k * (1 - prior) / prior)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if images.dim() != 4 or images.shape[1] != 3:
            raise ValueError(f"DeepLabV3: 'images' must be (B, 3, H, W), got {tuple(images.shape)}")
        if not images.is_floating_point():
            raise ValueError(f"DeepLabV3: 'images' must be float in [0, 1], got {images.dtype}")
        height, width = images.shape[-2:]
        x = (images - self.mean) / self.std
        x = self.stages(self.stem(x))
        logits = self.head(self.aspp(x))
        return F.interpolate(logits, size=(height, width), mode="bilinear", align_corners=False)


def deeplab_config(preset: str, **overrides) -> DeepLabConfig:
    """The preset's architecture with ``overrides`` (any DeepLabConfig field) applied, checked."""
    if preset not in PRESETS:
        raise ValueError(f"deeplab: unknown 'preset' {preset!r}; available: {', '.join(PRESETS)}")
    allowed = {f.name for f in fields(DeepLabConfig)}
    unknown = sorted(set(overrides) - allowed)
    if unknown:
        raise ValueError(f"deeplab: unknown keyword(s) {unknown}; allowed: {sorted(allowed)}")
    for key in ("widths", "blocks", "aspp_rates"):
        if overrides.get(key) is not None:
            overrides[key] = tuple(int(v) for v in overrides[key])
    config = replace(PRESETS[preset], **overrides)
    if config.output_stride not in (8, 16):
        raise ValueError(f"deeplab: 'output_stride' must be 8 or 16, got {config.output_stride}")
    if len(config.widths) != len(config.blocks) or not config.widths:
        raise ValueError(f"deeplab: 'widths' {config.widths} and 'blocks' {config.blocks} must be non-empty, equal length")
    if 4 * 2 ** (len(config.widths) - 1) < config.output_stride:
        raise ValueError(f"deeplab: {len(config.widths)} stages cannot reach 'output_stride' {config.output_stride}")
    if not 2 <= config.num_classes <= MAX_OUTPUTS:
        raise ValueError(f"deeplab: 'num_classes' must be in [2, {MAX_OUTPUTS}] (background + classes), "
                         f"got {config.num_classes}")
    if not 0 < config.bn_momentum <= 1:
        raise ValueError(f"deeplab: 'bn_momentum' must be in (0, 1], got {config.bn_momentum}")
    if config.aspp_rates is not None and len(config.aspp_rates) != 3:
        raise ValueError(f"deeplab: 'aspp_rates' must be three rates, got {config.aspp_rates}")
    return config


@register_model("deeplab")
def build_deeplab(preset: str = "small", **overrides) -> DeepLabV3:
    """DeepLab v3 from a preset (``tiny``, ``small``, ``paper``) and DeepLabConfig overrides."""
    return DeepLabV3(deeplab_config(preset, **overrides), preset=preset)


__all__ = ["ASPP", "BasicBlock", "Bottleneck", "DeepLabConfig", "DeepLabV3", "PRESETS", "build_deeplab",
           "deeplab_config"]
