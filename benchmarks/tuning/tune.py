"""Ad-hoc training runs on a tuning rig: one line per method with IoU / pixel accuracy at three
evaluation points, median seconds per step and the transfer's forward share.

    .venv/bin/python benchmarks/tuning/tune.py RIG SIZE PRESET ITERATIONS METHODS SPEC_JSON LABELED [THREADS]

e.g. ``benchmarks/tuning/tune.py /tmp/rigs/dome 96 small 600 cross '{"cross_supervision": "paper"}' cam00,cam08 1``
with RIG written by ``crossview synth --rig dome --cameras 16 --frames 20 --size 160x120 --seed 0``.
Fixed: lr 3e-3, transfer `direct`, seed 5, foreground weight 5, CPU; SPEC_JSON overrides spec fields.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from crossview.train.data import load_rig_data  # noqa: E402
from crossview.train.loop import prepare_priors, train  # noqa: E402
from crossview.train.spec import ExperimentSpec  # noqa: E402


def main(argv: list[str]) -> int:
    if len(argv) < 7:
        print(__doc__, file=sys.stderr)
        return 2
    rig, size, preset, iterations, methods, extra, labeled = argv[:7]
    torch.set_num_threads(int(argv[7]) if len(argv) > 7 else 1)
    size, iterations, labeled = int(size), int(iterations), labeled.split(",")
    data, eval_set = load_rig_data(rig, labeled, size=size)
    for method in methods.split(","):
        fields = dict(rig=rig, labeled_cameras=labeled, method=method, preset=preset, input_size=size,
                      iterations=iterations, eval_interval=max(1, iterations // 3), lr=3e-3,
                      transfer_method="direct", device="cpu", seed=5, foreground_weight=5.0)
        spec = ExperimentSpec(**{**fields, **json.loads(extra)})
        started = time.time()
        result = train(spec, data, eval_set, priors=prepare_priors(spec, data))
        evals = [(it, round(m["overall"]["iou"], 3), round(m["overall"]["pixel_acc"], 4)) for it, m in result.evaluations]
        print(Path(rig).name, f"L{len(labeled)}", method, size, preset, iterations, extra, evals,
              f"{result.seconds_per_iteration:.3f}s/it share {result.transfer_forward_share:.2f} "
              f"{time.time() - started:.0f}s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
