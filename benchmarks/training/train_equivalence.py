"""Train the same short runs in two source trees and compare them bit for bit.

    .venv/bin/python benchmarks/training/train_equivalence.py --baseline /tmp/baseline --out runs/equivalence

For a refactoring that must not change results: every method and every way of forming L_S
(CrossSupervision: tuned, paper, binary bounds, two labeled views per triplet, ...), with the
prior bootstrapped (one labeled camera) and not (three), each a 40-iteration run of preset
`tiny` at 48 px on one torch thread on a `crossview synth` dome (6 cameras x 2 frames), trained
through `run_offline` in this tree and in ``--baseline`` (a checkout with its own ``.venv``).
The runs name the L_S choices with the spec fields of before cross_supervision, which both trees
read; this tree also runs them written as cross_supervision. Prints one line per run (SAME or
DIFF: every loss of every iteration, every evaluation, the final metrics, sha256 of the
checkpoint's weights and priors) and writes OUT/<tree>.json.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
L3, L1 = ["cam00", "cam02", "cam04"], ["cam00"]
OLD_PAPER = dict(triplet_min_labeled=0, triplet_labeled_belief="prediction", source_push="all",
                 unlabeled_bound="soft", unlabeled_target_weight="uniform")
# name: (method, labeled cameras, L_S in the old fields, L_S as cross_supervision)
RUNS = {
    "no_aug-L3": ("no_aug", L3, {}, {}),
    "prior-L3": ("prior", L3, {}, {}),
    "prior-L1-bootstrap": ("prior", L1, {}, {}),
    "cross-tuned-L3": ("cross", L3, {}, {}),
    "cross-tuned-L1-bootstrap": ("cross", L1, {}, {}),
    "cross-paper-L3": ("cross", L3, OLD_PAPER, {"cross_supervision": "paper"}),
    "cross-paper-L1-bootstrap": ("cross", L1, OLD_PAPER, {"cross_supervision": "paper"}),
    "cross-binary-L3": ("cross", L3, {"unlabeled_bound": "binary"}, {"cross_supervision": {"unlabeled_bound": "binary"}}),
    "cross-binary-all-fields-L3": ("cross", L3, {"unlabeled_bound": "binary", "source_push": "labeled",
                                                "triplet_min_labeled": 1, "triplet_labeled_belief": "mask"},
                                   {"cross_supervision": {"labeled_per_triplet": 1, "labeled_belief": "mask",
                                                          "unlabeled_bound": "binary"}}),
    "cross-two-labeled-L3": ("cross", L3, {"triplet_min_labeled": 2}, {"cross_supervision": {"labeled_per_triplet": 2}}),
    "cross-masks-raise-sources-L3": ("cross", L3, {"source_push": "all"},
                                     {"cross_supervision": {"unlabeled_bound": "soft_raises_sources"}}),
}


def _digest(tensors) -> str:
    h = hashlib.sha256()
    for name, t in tensors:
        h.update(name.encode())
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def train_all(rig: str, out: Path, style: str) -> dict:
    """In the tree on sys.path: every run of RUNS, its L_S written in ``style`` ("old" / "new")."""
    import torch

    torch.set_num_threads(1)
    from crossview.train.checkpoint import load_checkpoint
    from crossview.train.offline import run_offline
    from crossview.train.spec import ExperimentSpec

    report = {}
    for name, (method, labeled, old, new) in RUNS.items():
        fields = dict(rig=rig, labeled_cameras=labeled, method=method, preset="tiny", input_size=48, iterations=40,
                      foreground_weight=20.0, lr=1e-2, warmup_iterations=3, supervised_batch=3, triplet_batch=2,
                      eval_interval=10, log_interval=10, checkpoint_interval=20, record_views=2, device="cpu", seed=4)
        spec = ExperimentSpec(**{**fields, **(old if style == "old" else new)})
        result = run_offline(spec, out / name, progress=False, run_id="equivalence")
        ckpt = load_checkpoint(out / name / "checkpoint.pt")
        priors = ckpt["extra"].get("priors")
        report[name] = {"losses": result.losses, "evaluations": result.evaluations, "metrics": result.metrics,
                        "model": _digest(sorted(ckpt["model"]["state"].items())),
                        "priors": _digest([("priors", priors)]) if priors is not None else None}
    return report


def compare(a: dict, b: dict, label: str) -> int:
    differ = 0
    for name, ra in a.items():
        rb = b.get(name, {})
        diffs = [k for k in ra if ra[k] != rb.get(k)]
        differ += bool(diffs)
        values = sum(len(row) - 1 for row in ra["losses"])
        iou = ra["metrics"].get("overall", {}).get("iou", float("nan"))
        print(f"{label:<16} {'SAME' if not diffs else 'DIFF'}  {name:<30} {len(ra['losses'])} iterations, "
              f"{values} losses, {len(ra['evaluations'])} evaluations, IoU {iou:.4f}"
              + (f"  differs in {', '.join(diffs)}" if diffs else ""))
    return differ


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--baseline", required=True, help="the other source tree, with a .venv of its own")
    p.add_argument("--out", default="runs/equivalence")
    p.add_argument("--_worker", nargs=2, metavar=("STYLE", "TREE_NAME"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    out = Path(args.out).resolve()
    rig = out / "rig"
    if args._worker:
        style, tree = args._worker
        report = train_all(str(rig), out / tree, style)
        (out / f"{tree}.json").write_text(json.dumps(report))
        return 0

    out.mkdir(parents=True, exist_ok=True)
    if not (rig / "rig.json").exists():
        sys.path.insert(0, str(REPO))
        from crossview.synth import make_scene

        make_scene(rig="dome", cameras=6, frames=2, size=(96, 72), seed=3).write(rig)
    baseline = Path(args.baseline).resolve()
    trees = [("baseline-old", baseline, "old"), ("this-old", REPO, "old"), ("this-new", REPO, "new")]
    for tree, root, style in trees:
        # PYTHONPATH first: an editable install in the other tree's venv may point elsewhere.
        env = {**os.environ, "PYTHONPATH": str(root), "OMP_NUM_THREADS": "1"}
        subprocess.run([str(root / ".venv" / "bin" / "python"), str(Path(__file__).resolve()), "--baseline",
                        str(baseline), "--out", str(out), "--_worker", style, tree], check=True, env=env, cwd=root)
    reports = {tree: json.loads((out / f"{tree}.json").read_text()) for tree, _, _ in trees}
    differ = sum(compare(reports["baseline-old"], reports[tree], tree) for tree in ("this-old", "this-new"))
    print("all runs identical to the baseline, bit for bit" if not differ else f"{differ} runs differ")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
