"""A trained model's masks for every frame of every camera: the library side of ``crossview predict``.

:func:`predict_rig` writes the PNG masks and the COCO file (its RLE from
:mod:`crossview.masks.rle`). A model of several classes (its checkpoint's ``extra.classes``,
docs/multiclass.md) writes class maps instead, as the rig folder holds them (0 background, k the
k-th class; crossview.formats.rig_folder.write_class_map), each pixel its most probable class as
the evaluation scores it, and a COCO category and annotation per class. What is written, and the crop each camera is read through,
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
from crossview.formats.rig_folder import RigFolder, frame_name, staged_folder, view_path, write_class_map, write_mask
from crossview.geometry import ROI, crop_image
from crossview.geometry.roi import crop_box


def predict_rig(checkpoint: dict, rig_dir: str | Path, out: str | Path, *, device: str = "cpu",
                threshold: float = 0.5, progress: bool = True) -> Path:
    from crossview.model import build_model_from_config
    from crossview.train.evaluate import uncrop_class_probs, uncrop_probability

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
    classes = tuple(extra.get("classes") or ())
    outputs = int(checkpoint["model"]["config"].get("kwargs", {}).get("num_classes", 2))
    if classes and outputs != len(classes) + 1:
        raise ValueError(f"checkpoint: {len(classes)} classes but {outputs} outputs (background + classes)")
    if classes and threshold != 0.5:
        raise ValueError("threshold: a model of several classes labels each pixel with its most probable class "
                         "(as its evaluation does); there is no threshold to set")

    out = Path(out)
    categories = [{"id": k, "name": name} for k, name in enumerate(classes or ("subject",), 1)]
    coco = {"images": [], "annotations": [], "categories": categories}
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
                    probs = torch.softmax(model(x), dim=1)[0].float().cpu().numpy()
                image_id = len(coco["images"]) + 1
                coco["images"].append({"id": image_id, "file_name": f"{cam.name}/{frame_name(frame)}.png",
                                       "camera": cam.name, "frame": frame, "width": cam.width, "height": cam.height})
                if classes:
                    labels = uncrop_class_probs(probs, box, (cam.width, cam.height)).argmax(axis=0).astype(np.uint8)
                    write_class_map(tmp, cam.name, frame, labels, classes)
                    for k in range(1, len(classes) + 1):
                        coco["annotations"].append(_annotation(len(coco["annotations"]) + 1, image_id, k, labels == k))
                else:
                    mask = uncrop_probability(probs[1], box, (cam.width, cam.height)) > threshold
                    write_mask(view_path(tmp, "masks", cam.name, frame, ".png"), mask)
                    coco["annotations"].append(_annotation(image_id, image_id, 1, mask))
                bar.update(1)
        (tmp / "predictions.json").write_text(json.dumps(coco))
    return out


def _annotation(annotation_id: int, image_id: int, category: int, mask: np.ndarray) -> dict:
    """The COCO annotation of one bool mask: its bbox, area and compressed RLE."""
    ys, xs = np.nonzero(mask)
    bbox = [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)] if len(xs) else [0, 0, 0, 0]
    return {"id": annotation_id, "image_id": image_id, "category_id": category, "iscrowd": 0,
            "area": int(mask.sum()), "bbox": bbox, "segmentation": rle.encode(mask)}
