"""Share of a `cross` training iteration spent in shape transfer.

One iteration of the `cross` method (crossview/train/loop.py) is: a forward pass of the model on
the supervised batch plus 3 triplets (14 images), the labeled and prior losses, 9 shape
transfers (each view of each triplet is the target of the other two), the cross-view loss, one
backward pass and an optimizer step. This script times the two parts separately on a
synthetic dome rig, at network input sizes 64 and 96 and model presets tiny and small:

* model: forward of the 14 images, softmax, a labeled loss, backward, Adam step;
* transfer: the 9 transfers of the triplets' probabilities (a leaf tensor with gradients),
  the cross-view loss and its backward into that leaf; as 9 ``shape_transfer`` calls
  (``per-call``, what crossview/train/loop.py does) or one ``shape_transfer_many`` call
  (``many``).

The transfer share is transfer / (model + transfer), each the median over the timed
iterations after a warm-up. Triplets are drawn at random as in training: with 16 cameras there
are 3360 ordered (target, sources) sets, so most calls here build their geometry (the plan
cache of crossview.geometry.transfer hits only when a set comes back).

    .venv/bin/python benchmarks/transfer/train_step.py            # 2 torch threads, both methods

Writes benchmarks/results/train_step.json.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
import torch  # noqa: E402

RIG = dict(rig="dome", cameras=16, frames=4, size=(160, 120), seed=0)
SUPERVISED_BATCH = 5
TRIPLETS = 3


def synth_rig(folder: Path) -> Path:
    """`crossview synth --rig dome --cameras 16 --frames 4 --size 160x120` into ``folder`` (once)."""
    from crossview.synth import make_scene

    if not (folder / "rig.json").exists():
        make_scene(**RIG).write(folder, force=True)
    return folder


def triplet_jobs(data, triplets, leaf):
    """The 9 (target, sources, probs) transfers of the triplets (crossview/train/loop.py)."""
    jobs = []
    for k, triplet in enumerate(triplets):
        p = leaf[3 * k:3 * k + 3]
        for t in range(3):
            src = [s for s in range(3) if s != t]
            jobs.append((data.cameras[triplet[t][1]], [data.cameras[triplet[s][1]] for s in src], p[src], p[t]))
    return jobs


def time_parts(data, preset: str, method: str, mode: str, iterations: int, warmup: int, seed: int = 0) -> dict:
    from crossview.losses import cross_view_loss, labeled_loss
    from crossview.model import build_model
    from crossview.train.loop import sample_triplets
    from crossview.geometry import shape_transfer

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = build_model("deeplab", preset=preset)
    model.train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)
    labeled = data.labeled_views()
    roi = data.roi.as_tuple()
    model_s, transfer_s = [], []
    for it in range(warmup + iterations):
        sup = [labeled[i] for i in rng.integers(len(labeled), size=SUPERVISED_BATCH)]
        triplets = sample_triplets(data, rng, TRIPLETS)
        views = sup + [v for t in triplets for v in t]
        images = data.images[[v[0] for v in views], [v[1] for v in views]].float() / 255.0
        labels = data.label_masks[[v[0] for v in sup], [v[1] for v in sup]].long()

        start = time.perf_counter()
        logits = model(images)
        probs = torch.softmax(logits, dim=1)[:, 1]
        loss = labeled_loss(logits[:SUPERVISED_BATCH], labels)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        t_model = time.perf_counter() - start

        leaf = probs[SUPERVISED_BATCH:].detach().requires_grad_()
        start = time.perf_counter()
        jobs = triplet_jobs(data, triplets, leaf)
        if mode == "many":  # one call for the 9 transfers
            from crossview.geometry.transfer import shape_transfer_many

            uppers = shape_transfer_many([job[:3] for job in jobs], roi, method=method)
        else:
            uppers = [shape_transfer(target, sources, p, roi, method=method) for target, sources, p, _ in jobs]
        terms = [cross_view_loss(job[3], upper) for job, upper in zip(jobs, uppers)]
        torch.stack(terms).mean().backward()
        t_transfer = time.perf_counter() - start
        if it >= warmup:
            model_s.append(t_model)
            transfer_s.append(t_transfer)
    m, t = statistics.median(model_s), statistics.median(transfer_s)
    return {"model_s": m, "transfer_s": t, "share": t / (m + t)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--iterations", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--methods", nargs="+", default=["rectified", "direct"])
    parser.add_argument("--modes", nargs="+", default=["per-call", "many"], choices=["per-call", "many"],
                        help="9 shape_transfer calls, or one shape_transfer_many call")
    parser.add_argument("--searches", nargs="+", default=["auto", "tensor"], choices=["auto", "tensor"],
                        help="crossview.geometry.transfer.search_mode: auto = the compiled search on CPU, "
                             "tensor = the pruned tensor search")
    parser.add_argument("--sizes", nargs="+", type=int, default=[64, 96])
    parser.add_argument("--presets", nargs="+", default=["tiny", "small"])
    parser.add_argument("--rig-dir", type=Path, default=Path(tempfile.gettempdir()) / "crossview_train_step_rig")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "train_step.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    from crossview.train.data import load_rig_data

    rig = synth_rig(args.rig_dir)
    rows = []
    from crossview.geometry.transfer import search_mode

    print(f"{'size':>4} {'preset':>6} {'method':>9} {'mode':>8} {'search':>6} {'model ms':>9} {'transfer ms':>11} "
          f"{'share':>6}")
    for size in args.sizes:
        data, _ = load_rig_data(rig, ["cam00", "cam01", "cam02"], size=size)
        for preset in args.presets:
            for method in args.methods:
                for mode in args.modes:
                    for search in args.searches:
                        with search_mode(search):
                            r = time_parts(data, preset, method, mode, args.iterations, args.warmup)
                        rows.append({"size": size, "preset": preset, "method": method, "mode": mode,
                                     "search": search, **r})
                        print(f"{size:>4} {preset:>6} {method:>9} {mode:>8} {search:>6} {1e3 * r['model_s']:>9.1f} "
                              f"{1e3 * r['transfer_s']:>11.1f} {r['share']:>6.1%}", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"rig": {**RIG, "size": list(RIG["size"])}, "threads": args.threads,
                                    "supervised_batch": SUPERVISED_BATCH, "triplets": TRIPLETS,
                                    "iterations": args.iterations, "warmup": args.warmup, "rows": rows}, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
