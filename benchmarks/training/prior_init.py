"""Why the classifier starts at a small foreground prior: L_P with and without it.

    .venv/bin/python benchmarks/training/prior_init.py [--rig DIR]

Trains L_L + 0.5 L_P (the `prior` method's loss) for 80 iterations on a synthetic dome rig with
2 labeled cameras, `tiny` preset at 64 px, once with the model as built (classifier at a
P = 0.5 everywhere) and once with the classifier re-initialised like every other conv
(Kaiming), and prints L_L and L_P as they go. Seeds 0 and 5.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from benchmarks.training.tuning_rig import tuning_rig  # noqa: E402
from crossview.losses import labeled_loss, prior_loss  # noqa: E402
from crossview.model import build_model  # noqa: E402
from crossview.train.data import load_rig_data  # noqa: E402
from crossview.train.loop import compute_priors  # noqa: E402
from crossview.train.spec import ExperimentSpec  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--rig", help="rig folder (default: a fresh synthetic dome rig)")
    p.add_argument("--iterations", type=int, default=80)
    args = p.parse_args()
    torch.set_num_threads(1)
    rig = tuning_rig(args.rig)
    labeled = ["cam00", "cam08"]
    data, _ = load_rig_data(rig, labeled, size=64)
    spec = ExperimentSpec(rig=rig, labeled_cameras=labeled, method="prior", transfer_method="direct")
    priors = compute_priors(data, spec, "cpu", None)
    unlabeled, lab = data.unlabeled_views(), data.labeled_views()
    print(f"{'init':>8} {'seed':>4} {'iter':>5} {'L_L':>7} {'L_P':>7}")
    for init in ("near-zero", "kaiming"):
        for seed in (0, 5):
            torch.manual_seed(seed)
            model = build_model("deeplab", preset="tiny")
            if init == "kaiming":
                nn.init.kaiming_normal_(model.head[-1].weight, mode="fan_out", nonlinearity="relu")
                nn.init.zeros_(model.head[-1].bias)
            opt = torch.optim.Adam(model.parameters(), lr=3e-3)
            rng = np.random.default_rng(0)
            for it in range(args.iterations + 1):
                sup = [lab[i] for i in rng.integers(len(lab), size=5)]
                unl = [unlabeled[i] for i in rng.integers(len(unlabeled), size=9)]
                views = sup + unl
                x = data.images[[f for f, _ in views], [c for _, c in views]].float() / 255
                logits = model(x)
                probs = torch.softmax(logits, 1)[:, 1]
                ll = labeled_loss(logits[:5], data.label_masks[[f for f, _ in sup], [c for _, c in sup]].long())
                lp = prior_loss(probs[5:], priors[[f for f, _ in unl], [c for _, c in unl]].float())
                if it % 20 == 0:
                    print(f"{init:>8} {seed:>4} {it:>5} {float(ll.detach()):7.3f} {float(lp.detach()):7.3f}")
                opt.zero_grad()
                (ll + 0.5 * lp).backward()
                opt.step()
    return 0


if __name__ == "__main__":
    sys.exit(main())
