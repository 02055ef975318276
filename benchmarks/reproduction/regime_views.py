"""Where a run gains or loses against its baseline, view by view: IoU, precision and recall.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/reproduction/regime_views.py runs/regime-dino/rigs/dino \
        runs/regime-dino/dino-s101/no_aug-L2 runs/regime-dino/dino-s101/cross-L2

Each run's masks come from ``crossview predict`` of its checkpoint (written once into
``RUN/predictions``), full images, against the rig folder's masks, every view with a mask that
is not one of the run's labeled views. Per view: IoU, precision (share of the predicted
foreground that is subject) and recall (share of the subject predicted), and for every run
after the first its differences from the first: a loss with recall down and precision level is
subject carved away (the bounds' failure mode), precision down is foreground added. The views'
distance from the labeled ones is given as the angle between their optical axes and the
nearest labeled camera's. Prints a table; ``--json`` writes the numbers.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))


def predicted(run: Path, rig: Path) -> Path:
    out = run / "predictions"
    if not (out / "predictions.json").exists():
        subprocess.run([sys.executable, "-m", "crossview", "predict", str(run / "checkpoint.pt"), "--rig", str(rig),
                        "--out", str(out)], check=True, capture_output=True)
    return out / "masks"


def scores(pred: np.ndarray, truth: np.ndarray) -> dict:
    inter = float((pred & truth).sum())
    union = float((pred | truth).sum())
    return {"iou": inter / union if union else 1.0, "precision": inter / pred.sum() if pred.sum() else 1.0,
            "recall": inter / truth.sum() if truth.sum() else 1.0}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rig", type=Path)
    parser.add_argument("runs", type=Path, nargs="+", help="the baseline run folder first")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    from crossview.formats.rig_folder import RigFolder

    folder = RigFolder.open(args.rig)
    rig = folder.rig
    labeled = json.loads((args.runs[0] / "result.json").read_text())["labeled_cameras"]
    axes = {c.name: c.R[2] / np.linalg.norm(c.R[2]) for c in rig.cameras}

    def angle(name: str) -> float:
        return min(float(np.degrees(np.arccos(np.clip(axes[name] @ axes[l], -1, 1)))) for l in labeled)

    def label(run: Path) -> str:
        # <out>/<run> (e.g. tune-v0/cross-L2): runs of two settings share their own names.
        return f"{run.parent.parent.name}/{run.name}" if len(run.parts) >= 3 else run.name

    table: dict[str, dict[str, dict]] = {}
    for run in args.runs:
        exported = RigFolder(predicted(run, args.rig).parent, rig)
        for cam in rig.names:
            if cam in labeled:
                continue
            for frame in folder.mask_paths(cam):
                truth, pred = folder.read_mask(cam, frame), exported.read_mask(cam, frame)
                table.setdefault(f"{cam}/{frame}", {})[label(run)] = scores(pred, truth)
    base, others = label(args.runs[0]), [label(r) for r in args.runs[1:]]
    head = f"{'view':>18} {'angle':>6} | {base + ' IoU / prec / rec':>28}"
    for o in others:
        head += f" | {o + ' dIoU / dprec / drec':>30}"
    print(f"labeled: {', '.join(labeled)}")
    print(head)
    for view, row in sorted(table.items(), key=lambda item: angle(item[0].split('/')[0])):
        b = row[base]
        line = f"{view:>18} {angle(view.split('/')[0]):>6.1f} | {b['iou']:>10.3f} / {b['precision']:.3f} / {b['recall']:.3f}"
        for o in others:
            d = {k: row[o][k] - b[k] for k in b}
            line += f" | {d['iou']:>+12.3f} / {d['precision']:+.3f} / {d['recall']:+.3f}"
        print(line)
    for o in others:
        d = {k: float(np.mean([row[o][k] - row[base][k] for row in table.values()])) for k in ("iou", "precision", "recall")}
        print(f"mean {o} - {base}: IoU {d['iou']:+.3f}, precision {d['precision']:+.3f}, recall {d['recall']:+.3f} "
              f"over {len(table)} views")
    if args.json:
        args.json.write_text(json.dumps({"rig": str(args.rig), "labeled": labeled, "runs": [str(r) for r in args.runs],
                                         "views": table}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
