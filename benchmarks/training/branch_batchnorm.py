"""One joint forward pass vs one pass per Siamese branch, and what batch norm makes of it.

    .venv/bin/python benchmarks/training/branch_batchnorm.py [--rig DIR]

Trains with L_L only (lambda_p = 0) but, as the `prior` method does, also feeds 9 unlabeled
views per iteration through the network: either in the SAME forward pass as the 5 labeled views
(batch norm then normalises labeled views with statistics of a mixed batch) or in a SEPARATE
pass (the paper's Siamese branches; what crossview.train.loop does). Also `no_aug` (labeled views
only). `small` at 64 px, 300 iterations, lr 3e-3, foreground weight 5, seed 5, synthetic dome rig
(16 cameras x 4 frames, seed 0 unless --rig), labeled cam00 and cam08. Prints the IoU on 64
evaluation views (eval-mode batch norm) and the final L_L.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from benchmarks.training.tuning_rig import tuning_rig  # noqa: E402
from crossview.losses import labeled_loss  # noqa: E402
from crossview.model import build_model  # noqa: E402
from crossview.train.data import load_rig_data  # noqa: E402
from crossview.train.evaluate import mask_scores  # noqa: E402


def run(data, eval_set, mode: str, iterations: int) -> tuple[float, float]:
    torch.manual_seed(5)
    model = build_model("deeplab", preset="small")
    opt = torch.optim.Adam(model.parameters(), lr=3e-3, weight_decay=1e-4)
    rng = np.random.default_rng(5)
    lab, unl = data.labeled_views(), data.unlabeled_views()
    for _ in range(iterations):
        sup = [lab[i] for i in rng.integers(len(lab), size=5)]
        extra = [unl[i] for i in rng.integers(len(unl), size=9)] if mode != "no_aug" else []
        views = sup + extra
        x = data.images[[f for f, _ in views], [c for _, c in views]].float() / 255
        if mode == "joint":
            logits = model(x)[:5]
        else:
            logits = model(x[:5])
            if extra:
                model(x[5:])  # the other branch: its batch statistics, no loss (lambda_p = 0)
        labels = data.label_masks[[f for f, _ in sup], [c for _, c in sup]].long()
        loss = labeled_loss(logits, labels, foreground_weight=5.0)
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    views = eval_set.views[:64]
    with torch.no_grad():
        x = data.images[[f for f, _ in views], [c for _, c in views]].float() / 255
        probs = torch.softmax(model(x), 1)[:, 1]
    iou = np.mean([mask_scores(probs[k].numpy() > 0.5, eval_set.crop_masks[k].numpy())[0] for k in range(len(views))])
    return float(iou), float(loss.detach())


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--rig")
    p.add_argument("--iterations", type=int, default=300)
    args = p.parse_args()
    torch.set_num_threads(1)
    rig = tuning_rig(args.rig)
    data, eval_set = load_rig_data(rig, ["cam00", "cam08"], size=64)
    print(f"{'forward':>9} {'eval IoU':>8} {'final L_L':>9}")
    for mode in ("no_aug", "joint", "separate"):
        iou, loss = run(data, eval_set, mode, args.iterations)
        print(f"{mode:>9} {iou:8.3f} {loss:9.3f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
