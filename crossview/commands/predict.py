"""Export a trained model's masks: ``crossview predict CHECKPOINT --rig DIR --out DIR``.

Writes ``OUT/masks/<camera>/<frame>.png`` (full image resolution, 0/255) for every frame of every
camera, and ``OUT/predictions.json`` in COCO format (images, one category "subject", one
annotation per image with a compressed RLE segmentation). The crop of each camera is the one the
model was trained with (the checkpoint stores the ROI, input size and crop margin). Output goes
to a temporary folder first, so an interrupted export leaves no half-written OUT.

A model of several classes (a rig whose rig.json names ``classes``, docs/multiclass.md) writes
class maps instead (8-bit, 0 background, k the k-th class: the rig folder's format), each pixel
its most probable class, and a COCO category and annotation per class; --threshold is then not
used (a value other than 0.5 is refused).
"""
from __future__ import annotations

import argparse
from pathlib import Path

from crossview.errors import UsageError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoint", help="checkpoint.pt written by crossview train / compare")
    parser.add_argument("--rig", required=True, help="rig folder whose frames to segment")
    parser.add_argument("--out", required=True, help="output folder (replaced when it exists)")
    parser.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    parser.add_argument("--threshold", type=float, default=0.5, help="foreground probability threshold (one class only)")


def run(args: argparse.Namespace) -> int:
    from crossview.predict import predict_rig
    from crossview.train.checkpoint import load_checkpoint

    if not 0.0 <= args.threshold <= 1.0:
        raise UsageError(f"--threshold: expected a probability in [0, 1], got {args.threshold}")
    if not Path(args.checkpoint).exists():
        raise FileNotFoundError(f"checkpoint {args.checkpoint} not found")
    if not Path(args.rig, "rig.json").exists():
        raise FileNotFoundError(f"--rig: {args.rig} has no rig.json")
    out = predict_rig(load_checkpoint(args.checkpoint), args.rig, args.out, device=args.device,
                      threshold=args.threshold)
    print(f"wrote {out / 'masks'} and {out / 'predictions.json'}")
    return 0
