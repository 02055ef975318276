"""Export a trained model's masks: ``crossview predict CHECKPOINT --rig DIR --out DIR``.

Writes ``OUT/masks/<camera>/<frame>.png`` (full image resolution, 0/255) for every frame of every
camera, and ``OUT/predictions.json`` in COCO format (images, one category "subject", one
annotation per image with a compressed RLE segmentation). The crop of each camera is the one the
model was trained with (the checkpoint stores the ROI, input size and crop margin). Output goes
to a temporary folder first, so an interrupted export leaves no half-written OUT.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch

from crossview.formats.rig_folder import RigFolder, frame_name, staged_folder, view_path, write_mask
from crossview.geometry import ROI, crop_image
from crossview.geometry.roi import crop_box


def rle_encode(mask: np.ndarray) -> dict:
    """COCO compressed RLE of a bool (H, W) mask (column-major run lengths, LEB128-like text)."""
    flat = np.asarray(mask, dtype=bool).flatten(order="F")
    change = np.flatnonzero(np.diff(flat.astype(np.int8))) + 1
    bounds = np.concatenate([[0], change, [flat.size]])
    counts = np.diff(bounds).tolist()
    if flat.size and flat[0]:
        counts = [0] + counts  # runs start with background
    chars = []
    for i, value in enumerate(counts):
        x = int(value) - (int(counts[i - 2]) if i > 2 else 0)
        more = True
        while more:
            c = x & 0x1F
            x >>= 5
            more = (x != -1) if (c & 0x10) else (x != 0)
            if more:
                c |= 0x20
            chars.append(chr(c + 48))
    return {"size": [int(mask.shape[0]), int(mask.shape[1])], "counts": "".join(chars)}


def rle_decode(rle: dict) -> np.ndarray:
    """Inverse of :func:`rle_encode`."""
    h, w = rle["size"]
    s = rle["counts"]
    counts, p = [], 0
    while p < len(s):
        x, k, more = 0, 0, True
        while more:
            c = ord(s[p]) - 48
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            p += 1
            k += 1
            if not more and (c & 0x10):
                x |= -1 << (5 * k)
        if len(counts) > 2:
            x += counts[-2]
        counts.append(x)
    flat = np.zeros(h * w, dtype=bool)
    pos, value = 0, False
    for n in counts:
        flat[pos:pos + n] = value
        pos += n
        value = not value
    return flat.reshape((h, w), order="F")


def predict_rig(checkpoint: dict, rig_dir: str | Path, out: str | Path, *, device: str = "cpu",
                threshold: float = 0.5, progress: bool = True) -> Path:
    from crossview.model import build_model_from_config
    from crossview.train.evaluate import uncrop_probability

    folder = RigFolder.open(rig_dir)
    spec = checkpoint["spec"]
    extra = checkpoint.get("extra", {})
    roi = folder.rig.roi
    if extra.get("roi") is not None:
        roi = ROI(*extra["roi"])
    if roi is None:
        raise ValueError("roi: neither the checkpoint nor rig.json gives the ROI the model was trained with")
    size = int(spec["input_size"])
    model = build_model_from_config(checkpoint["model"]["config"]).to(device)
    model.load_state_dict(checkpoint["model"]["state"])
    model.eval()

    out = Path(out)
    coco = {"images": [], "annotations": [], "categories": [{"id": 1, "name": "subject"}]}
    frames = folder.frames()
    cameras = folder.rig.cameras
    total, done = len(frames) * len(cameras), 0
    with staged_folder(out) as tmp:
        for cam in cameras:
            # Checkpoints from before crop_mode existed were trained on uncut square crops.
            box = crop_box(cam, roi, margin=float(spec.get("crop_margin", 0.1)),
                           mode=spec.get("crop_mode", "square"))
            for frame in frames:
                image, _ = cam.undistort_image(folder.read_image(cam.name, frame))
                crop = crop_image(image, box, size)
                x = torch.from_numpy(crop.transpose(2, 0, 1).copy()).float().div(255).unsqueeze(0).to(device)
                with torch.no_grad():
                    prob = torch.softmax(model(x), dim=1)[0, 1].float().cpu().numpy()
                mask = uncrop_probability(prob, box, (cam.width, cam.height)) > threshold
                write_mask(view_path(tmp, "masks", cam.name, frame, ".png"), mask)
                image_id = len(coco["images"]) + 1
                coco["images"].append({"id": image_id, "file_name": f"{cam.name}/{frame_name(frame)}.png",
                                       "camera": cam.name, "frame": frame, "width": cam.width, "height": cam.height})
                ys, xs = np.nonzero(mask)
                bbox = [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)] if len(xs) else [0, 0, 0, 0]
                coco["annotations"].append({"id": image_id, "image_id": image_id, "category_id": 1, "iscrowd": 0,
                                            "area": int(mask.sum()), "bbox": bbox, "segmentation": rle_encode(mask)})
                done += 1
                if progress:
                    print(f"\rpredict: {done}/{total} views", end="", file=sys.stderr, flush=True)
        if progress:
            print(file=sys.stderr)
        (tmp / "predictions.json").write_text(json.dumps(coco))
    return out
