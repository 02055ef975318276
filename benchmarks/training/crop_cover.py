"""Cover of the prior and of the cross bounds in training crops, and how much of a crop is image.

Issue 11, point 1. On synthetic rigs framed tight on their subject (``make_scene(zoom=...)``:
the ROI's projection reaches past every image, the subject touches the border), exact
calibration, one frame, true masks. Three crop pipelines:

- ``before``: square crops, their padding read as background (the code before 2026-12-15);
- ``square``: square crops, padding no evidence (``MultiviewData.source_evidence``);
- ``clipped``: the square cut to the image (``crop_mode: clipped``, the default), padding none.

Per rig and labeled count: the median share of a crop that is image, the prior's cover of every
unlabeled view (``compute_priors``: the hull of the labeled masks; cover as ``crossview check``
counts it, the mask eroded by a pixel, image pixels only), the cross bounds' cover (every
unlabeled camera as the target of triplets (labeled, labeled, it) and (labeled, other unlabeled,
it) with the true masks as every view's belief, ``triplet_bounds``), and the mean IoU of the
prior with the truth (how tight the bound is).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/training/crop_cover.py [--size 96]
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

# (kind, cameras, zoom, seed): tight framings of dome, ring and handheld layouts.
RIGS = (("dome", 12, 3.0, 3), ("dome", 32, 3.0, 5), ("ring", 32, 2.5, 5), ("handheld", 16, 2.5, 7))
PIPELINES = ("before", "square", "clipped")


def measure(rig_dir: Path, cameras: int, labeled: int, pipeline: str, size: int) -> dict:
    import numpy as np
    import torch

    from crossview.check import cover_and_excess
    from crossview.geometry.roi import in_image_share
    from crossview.train.data import load_rig_data
    from crossview.train.method import Transfer, triplet_bounds
    from crossview.train.prior import compute_priors
    from crossview.train.spec import ExperimentSpec

    names = [f"cam{i:02d}" for i in range(0, cameras, cameras // labeled)][:labeled]
    mode = "clipped" if pipeline == "clipped" else "square"
    data, eval_set = load_rig_data(rig_dir, names, size=size, crop_mode=mode)
    in_image = data.in_image.clone()
    if pipeline == "before":
        data.in_image = None  # every crop pixel counts as image: the padding carves
    spec = ExperimentSpec(rig=str(rig_dir), labeled_cameras=names, method="cross", input_size=size)
    priors = compute_priors(data, spec, "cpu", bootstrap=None)
    truth = {v: eval_set.crop_masks[k] for k, v in enumerate(eval_set.views)}
    truth.update({v: data.label_masks[v] for v in data.labeled_views()})
    prior_cover, prior_iou = [], []
    for k, (f, c) in enumerate(eval_set.views):
        mask, hull, valid = eval_set.crop_masks[k].numpy(), priors[f, c].numpy(), in_image[c].numpy()
        prior_cover.append(cover_and_excess(mask, hull, valid)[0])
        union = ((mask | hull) & valid).sum()
        prior_iou.append(float(((mask & hull) & valid).sum() / union) if union else 1.0)
    lab = [c for c in range(cameras) if data.labeled[0, c]]
    unl = [c for c in range(cameras) if not data.labeled[0, c]]
    triplets = [[(0, lab[0]), (0, lab[1]), (0, c)] for c in unl]
    triplets += [[(0, lab[k % len(lab)]), (0, unl[(k + 3) % len(unl)]), (0, c)] for k, c in enumerate(unl)]
    probs = torch.stack([torch.stack([truth[v].to(torch.float32) for v in t]) for t in triplets])
    _, upper, _ = triplet_bounds(data, triplets, probs, spec.cross_supervision, threshold=spec.prior_threshold,
                                 transfer=Transfer.of(spec),
                                 only_read=False)  # the bounds themselves, every pixel
    cross_cover = [cover_and_excess(probs[k, 2].numpy() > 0.5, upper[k, 2].detach().numpy() >= 0.5,
                                    in_image[t[2][1]].numpy())[0] for k, t in enumerate(triplets)]
    shares = [in_image_share(b, cam.width, cam.height) for b, cam in zip(data.boxes, data.full_cameras)]
    return {"in_image_share_median": float(np.median(shares)),
            "prior_cover_min": float(np.nanmin(prior_cover)), "prior_cover_median": float(np.nanmedian(prior_cover)),
            "cross_cover_min": float(np.nanmin(cross_cover)), "cross_cover_median": float(np.nanmedian(cross_cover)),
            "prior_iou_mean": float(np.mean(prior_iou))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=96)
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "crop_cover.json")
    args = parser.parse_args()

    import numpy as np
    import torch

    torch.set_num_threads(1)
    from crossview.formats.rig_folder import RigFolder
    from crossview.synth import make_scene

    started = time.perf_counter()
    rows = []
    print(f"{'rig':<22} {'L':>2} {'pipeline':<8} {'image':>6} {'prior min/med':>14} {'cross min/med':>14} {'prior IoU':>9}")
    with tempfile.TemporaryDirectory() as tmp:
        for kind, cameras, zoom, seed in RIGS:
            rig_dir = Path(tmp) / f"{kind}-{cameras}"
            make_scene(rig=kind, cameras=cameras, frames=1, size=(160, 120), seed=seed, zoom=zoom).write(rig_dir)
            folder = RigFolder.open(rig_dir)
            masks = [folder.read_mask(c.name, 0) > 0 for c in folder.rig.cameras]
            touching = sum(bool(m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any()) for m in masks)
            rig = f"{kind} {cameras} z{zoom:g} s{seed}"
            for labeled in (2, 5):
                for pipeline in PIPELINES:
                    row = measure(rig_dir, cameras, labeled, pipeline, args.size)
                    row.update(rig=rig, labeled=labeled, pipeline=pipeline, touching=touching,
                               mask_share_median=float(np.median([m.mean() for m in masks])))
                    rows.append(row)
                    print(f"{rig:<22} {labeled:>2} {pipeline:<8} {row['in_image_share_median']:>6.3f} "
                          f"{row['prior_cover_min']:>6.3f}/{row['prior_cover_median']:.3f} "
                          f"{row['cross_cover_min']:>6.3f}/{row['cross_cover_median']:.3f} {row['prior_iou_mean']:>9.3f}",
                          flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"size": args.size, "rows": rows,
                                    "seconds": time.perf_counter() - started}, indent=1))
    print(f"wrote {args.out} ({time.perf_counter() - started:.0f} s)")


if __name__ == "__main__":
    main()
