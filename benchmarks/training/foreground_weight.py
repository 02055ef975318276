"""Plain vs foreground-weighted cross-entropy for a network trained from scratch.

    .venv/bin/python benchmarks/training/foreground_weight.py [--rig DIR] [--weights 1,5]

`no_aug` runs (2 labeled cameras, `small` preset at 96 px, 400 iterations, lr 3e-3, seed 5) on a
synthetic dome rig (16 cameras x 4 frames, seed 0 unless --rig), one per foreground weight;
prints the foreground IoU on the labeled views themselves (did it learn at all?) and on the
evaluation views.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from benchmarks.training.tuning_rig import tuning_rig  # noqa: E402
from crossview.train.data import load_rig_data  # noqa: E402
from crossview.train.evaluate import mask_scores, predict_probs  # noqa: E402
from crossview.train.loop import train  # noqa: E402
from crossview.train.spec import ExperimentSpec  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--rig")
    p.add_argument("--weights", default="1,5")
    p.add_argument("--iterations", type=int, default=400)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    rig = tuning_rig(args.rig)
    labeled = ["cam00", "cam08"]
    data, eval_set = load_rig_data(rig, labeled, size=96)
    print(f"{'weight':>6} {'train IoU':>9} {'eval IoU':>8} {'eval acc':>8} {'seconds':>7}")
    for w in (float(v) for v in args.weights.split(",")):
        spec = ExperimentSpec(rig=rig, labeled_cameras=labeled, method="no_aug", preset="small", input_size=96,
                              iterations=args.iterations, eval_interval=args.iterations, lr=3e-3, seed=5,
                              device="cpu", foreground_weight=w)
        t = time.time()
        result = train(spec, data, eval_set)
        views = data.labeled_views()
        probs = predict_probs(result.model, data, views, "cpu")
        train_iou = np.mean([mask_scores(probs[k].numpy() > 0.5, data.label_masks[f, c].numpy())[0]
                             for k, (f, c) in enumerate(views)])
        o = result.metrics["overall"]
        print(f"{w:6.1f} {train_iou:9.3f} {o['iou']:8.3f} {o['pixel_acc']:8.3f} {time.time() - t:7.0f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
