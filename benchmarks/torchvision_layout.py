"""crossview's torchvision-layout networks held against torchvision's own (a check, run by hand).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/torchvision_layout.py --torchvision /tmp/tvtest/torchvision
        [--out benchmarks/results/torchvision_layout.json]

``--torchvision`` is the folder of torchvision's python sources (an unpacked wheel): torchvision is
not a dependency, and its package ``__init__`` needs its C extension, which a torchvision build for
another torch cannot load. So a stub ``torchvision`` package module is registered with that folder
as its ``__path__``: its ``__init__`` is skipped and only the pure-python model modules import.
The folder used on 2026-12-21: ``.venv/bin/pip install --no-deps --target /tmp/tvtest
/opt/pypi-more/files/torchvision-0.28.0-cp311-cp311-manylinux_2_28_x86_64.whl`` (the wheel on this
machine's disk; 0.28 is the release paired with torch 2.13).

For each pair (ours, torchvision's, both ``weights=None``; the segmentation models ``aux_loss=False``):

- the state dicts' keys and shapes (every key missing or unexpected, every shape that differs);
- the backbone files: torchvision's classification network (resnet18/50, mobilenet_v3_large) saved
  as its ``state_dict`` and read by ``crossview.model.weights.load_backbone_weights``;
- the outputs: torchvision's randomly initialised segmentation model's state dict loaded strictly
  into ours, both in eval mode, one 3 x 200 x 200 image (ours normalises [0, 1] images inside,
  torchvision's is given the normalised image): the largest absolute difference of the logits.

Prints a table and writes JSON. Nothing is downloaded.
"""
from __future__ import annotations

import argparse
import importlib
import json
import sys
import tempfile
import types
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from crossview.model import build_model  # noqa: E402
from crossview.model.deeplab import IMAGE_MEAN, IMAGE_STD  # noqa: E402
from crossview.model.weights import load_backbone_weights  # noqa: E402
from crossview.train.checkpoint import load_state_dict_file  # noqa: E402


def import_torchvision(folder: str):
    package = types.ModuleType("torchvision")
    package.__path__ = [folder]
    sys.modules["torchvision"] = package
    return (importlib.import_module("torchvision.models.resnet"),
            importlib.import_module("torchvision.models.mobilenetv3"),
            importlib.import_module("torchvision.models.segmentation.deeplabv3"))


def compare_keys(ours: dict, theirs: dict) -> dict:
    missing = sorted(set(theirs) - set(ours))
    unexpected = sorted(set(ours) - set(theirs))
    shapes = {k: [list(ours[k].shape), list(theirs[k].shape)] for k in sorted(set(ours) & set(theirs))
              if ours[k].shape != theirs[k].shape}
    return {"keys": len(theirs), "ours": len(ours), "missing": missing, "unexpected": unexpected, "shapes": shapes}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--torchvision", required=True, help="folder of torchvision's python sources")
    parser.add_argument("--out", default="benchmarks/results/torchvision_layout.json")
    args = parser.parse_args()
    resnet, mobilenet, deeplab = import_torchvision(args.torchvision)
    torch.manual_seed(0)

    backbones = {"deeplabv3_resnet18": resnet.resnet18(weights=None),
                 "deeplabv3_resnet50": resnet.resnet50(weights=None),
                 "deeplabv3_mobilenet_v3_large": mobilenet.mobilenet_v3_large(weights=None)}
    # torchvision has no deeplabv3_resnet18 (its BasicBlock refuses dilation): its segmentation
    # pair is checked for resnet50 and mobilenet_v3_large, resnet18 through its backbone file.
    segmentation = {"deeplabv3_resnet50": lambda: deeplab.deeplabv3_resnet50(weights=None, weights_backbone=None,
                                                                             num_classes=2, aux_loss=False),
                    "deeplabv3_mobilenet_v3_large": lambda: deeplab.deeplabv3_mobilenet_v3_large(
                        weights=None, weights_backbone=None, num_classes=2, aux_loss=False)}
    image = torch.rand(1, 3, 200, 200)
    normalised = (image - torch.tensor(IMAGE_MEAN).view(1, 3, 1, 1)) / torch.tensor(IMAGE_STD).view(1, 3, 1, 1)
    report: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, classification in backbones.items():
            entry: dict = {}
            ours = build_model(name)
            path = Path(tmp) / f"{name}-backbone.pth"
            torch.save(classification.state_dict(), path)
            notes: list[str] = []
            load_backbone_weights(ours, load_state_dict_file(path), name, log=notes.append)
            entry["backbone_file"] = {"keys": len(classification.state_dict()), "loaded": True, "log": notes}
            # Every backbone tensor now equals torchvision's.
            theirs_backbone = classification.state_dict()
            prefix = "features." if "mobilenet" in name else ""
            ours_state = ours.state_dict()
            differing = [k for k, v in theirs_backbone.items() if k.startswith(prefix) and k.split(".")[0] not in
                         ("fc", "classifier") and not torch.equal(ours_state["backbone." + k[len(prefix):]], v)]
            entry["backbone_file"]["tensors_differing"] = differing
            if name in segmentation:
                theirs = segmentation[name]().eval()
                entry["segmentation"] = compare_keys(ours.state_dict(), theirs.state_dict())
                ours.load_state_dict(theirs.state_dict(), strict=True)
                ours.eval()
                with torch.no_grad():
                    reference = theirs(normalised)["out"]
                    difference = (ours(image) - reference).abs().max().item()
                entry["segmentation"]["max_abs_logit_difference"] = difference
                # The logits' spread, so that a difference of 0 is not that of two constant maps.
                entry["segmentation"]["logit_std"] = reference.std().item()
            report[name] = entry

    print("| model | backbone file keys | backbone tensors differing | segmentation keys (ours/theirs) | "
          "missing | unexpected | shapes differing | max abs logit difference (logit sd) |")
    print("|---|---|---|---|---|---|---|---|")
    for name, entry in report.items():
        seg = entry.get("segmentation")
        cells = ([f"{seg['ours']}/{seg['keys']}", len(seg["missing"]), len(seg["unexpected"]), len(seg["shapes"]),
                  f"{seg['max_abs_logit_difference']:.2e} ({seg['logit_std']:.3f})"] if seg else ["-", "-", "-", "-", "-"])
        print(f"| {name} | {entry['backbone_file']['keys']} | {len(entry['backbone_file']['tensors_differing'])} | "
              + " | ".join(str(c) for c in cells) + " |")
        for line in entry["backbone_file"]["log"]:
            print(f"    log: {line}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"command": " ".join(sys.argv), "torch": torch.__version__,
                                          "results": report}, indent=2) + "\n")


if __name__ == "__main__":
    main()
