"""A trained model's masks for every frame of every camera: the library side of ``crossview predict``.

:func:`predict_rig` writes the PNG masks and the COCO file (its RLE from
:mod:`crossview.masks.rle`). What is written, and the crop each camera is read through,
are said once, in the command's help: the docstring of crossview/commands/predict.py.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from crossview.masks import rle
from crossview.formats.rig_folder import RigFolder, frame_name, staged_folder, view_path, write_mask
from crossview.geometry import ROI, crop_image
from crossview.geometry.roi import crop_box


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
    total = len(frames) * len(cameras)
    # disable=None: no bar when stderr is not a terminal (a log, a pipe); progress=False: never.
    with staged_folder(out) as tmp, tqdm(total=total, unit="view", desc="predict", file=sys.stderr,
                                         disable=None if progress else True) as bar:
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
                                            "area": int(mask.sum()), "bbox": bbox, "segmentation": rle.encode(mask)})
                bar.update(1)
        (tmp / "predictions.json").write_text(json.dumps(coco))
    return out
