"""Why the prior baseline does not grow with labeled views: the prior itself vs what the model learns.

    .venv/bin/python benchmarks/reproduction/prior_diagnosis.py runs/reproduce_v2 --doc docs/prior-diagnosis.md

Reads the finished runs of ``benchmarks/reproduction/reproduce.py`` (``OUT/seed*/<rig>/<method>-L<k>``). For
every prior run it rebuilds the run's visual-hull prior z_hat (crossview.train.loop.compute_priors,
from the labeled masks only, as training did) and measures it against the evaluation masks:
coverage (share of true foreground inside z_hat: an upper bound covers ~all of it) and IoU. For
every run it measures the trained model's foreground precision and recall on the evaluation
views (threshold 0.5). Evaluation masks are only read here, after training.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from crossview.model import build_model_from_config  # noqa: E402
from crossview.train.checkpoint import load_checkpoint  # noqa: E402
from crossview.train.data import load_rig_data  # noqa: E402
from crossview.train.evaluate import predict_probs  # noqa: E402
from crossview.train.loop import compute_priors  # noqa: E402
from crossview.train.spec import ExperimentSpec  # noqa: E402


def prior_quality(data, eval_set, spec) -> tuple[float, float]:
    """Mean over evaluation views with foreground of (coverage, IoU) of the run's prior."""
    priors = compute_priors(data, spec, "cpu", bootstrap=None)
    cover, iou = [], []
    for (f, c), truth in zip(eval_set.views, eval_set.crop_masks):
        if truth.sum() == 0:
            continue
        z = priors[f, c]
        cover.append(float((z & truth).sum() / truth.sum()))
        iou.append(float((z & truth).sum() / (z | truth).sum()))
    return statistics.fmean(cover), statistics.fmean(iou)


def model_scores(run: Path, data, eval_set) -> tuple[float, float]:
    """Foreground precision and recall of the run's final model over all evaluation pixels."""
    ckpt = load_checkpoint(run / "checkpoint.pt")
    model = build_model_from_config(ckpt["model"]["config"])
    model.load_state_dict(ckpt["model"]["state"])
    model.eval()
    pred = torch.stack([torch.as_tensor(p) for p in predict_probs(model, data, eval_set.views, "cpu")]) > 0.5
    truth = eval_set.crop_masks
    tp = float((pred & truth).sum())
    return tp / max(1.0, float(pred.sum())), tp / max(1.0, float(truth.sum()))


def run_data(result: dict, fields: dict):
    """A finished run's training data and evaluation set, cropped as that run was trained.

    ``crop_mode`` as the run's spec.json stores it; a spec saved before the field existed was
    trained on uncut square crops (as crossview/predict.py reads such checkpoints), whatever
    today's default is.
    """
    spec = ExperimentSpec(**{k: v for k, v in fields.items() if k in ExperimentSpec.model_fields})
    crop_mode = fields.get("crop_mode", "square")
    data, eval_set = load_rig_data(spec.rig, result["labeled_cameras"], size=spec.input_size, frames=spec.frames,
                                   crop_margin=spec.crop_margin, crop_mode=crop_mode)
    return spec.model_copy(update={"crop_mode": crop_mode}), data, eval_set


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", help="the --out folder of benchmarks/reproduction/reproduce.py")
    p.add_argument("--rigs", default="dome,ring,handheld")
    p.add_argument("--doc", help="write the markdown table here")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    rows = []
    for seed_dir in sorted(Path(args.out).glob("seed*")):
        for kind in args.rigs.split(","):
            # reproduce.py's draws beyond the first sit beside it, as <rig>-d<draw>.
            runs = [r for grid in [seed_dir / kind, *sorted(seed_dir.glob(f"{kind}-d*"))] for r in sorted(grid.glob("*-L*"))]
            for run in runs:
                if not (run / "result.json").exists():
                    continue
                result = json.loads((run / "result.json").read_text())
                fields = json.loads((run / "spec.json").read_text())
                spec, data, eval_set = run_data(result, fields)
                row = {"seed": seed_dir.name, "rig": kind, "method": result["method"],
                       "labeled": len(result["labeled_cameras"]), "iou": result["metrics"]["iou"]}
                row["precision"], row["recall"] = model_scores(run, data, eval_set)
                if result["method"] == "prior":
                    row["prior_cover"], row["prior_iou"] = prior_quality(data, eval_set, spec)
                rows.append(row)
                print(row, flush=True)
    # Means over seeds per (rig, method, labeled).
    cells: dict[tuple, list[dict]] = {}
    for r in rows:
        cells.setdefault((r["rig"], r["method"], r["labeled"]), []).append(r)
    lines = ["# Why the prior baseline does not grow with labeled views", "",
             "Measured by:", "", "    python benchmarks/reproduction/prior_diagnosis.py " + " ".join(argv or sys.argv[1:]), "",
             "On the runs of docs/reproduction.md, mean over seeds. `prior cover` / `prior IoU`: the visual-hull "
             "prior z_hat of the unlabeled views (built from the labeled masks, as in training) against the "
             "evaluation masks. `precision` / `recall`: the trained model's foreground on the evaluation views.", "",
             "| rig | labeled | prior cover | prior IoU | no_aug P / R | prior P / R | cross P / R | IoU no_aug / prior / cross |",
             "|---|---|---|---|---|---|---|---|"]
    counts = sorted({r["labeled"] for r in rows})
    for kind in args.rigs.split(","):
        for k in counts:
            def mean(method, key):
                vals = [r[key] for r in cells.get((kind, method, k), []) if key in r]
                return statistics.fmean(vals) if vals else float("nan")
            lines.append(f"| {kind} | {k} | {mean('prior', 'prior_cover'):.3f} | {mean('prior', 'prior_iou'):.3f} | "
                         + " | ".join(f"{mean(m, 'precision'):.3f} / {mean(m, 'recall'):.3f}"
                                      for m in ("no_aug", "prior", "cross"))
                         + f" | {mean('no_aug', 'iou'):.3f} / {mean('prior', 'iou'):.3f} / {mean('cross', 'iou'):.3f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.doc:
        Path(args.doc).write_text(text)
        print(f"wrote {args.doc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
