"""Why prior and cross lose on a regime rig: cover and tightness of their bounds in training crops.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/reproduction/regime_cover.py --family handheld32 --seed 0

For one tuning unit of docs/regimes.md (its rig folder as ``regime.py`` writes it, the labeled
views ``crossview compare`` draws for it: label pool ``half``, the run's seed), every setting of
the transfer (``transfer_robust`` k, ``tolerance_px`` t) gets:

- the prior (``compute_priors``: the hull of the labeled masks in the 96 px crops): cover of
  every unlabeled view's written mask (as ``crossview check`` counts it: the mask eroded by a
  pixel, image pixels only), its IoU with that mask (how tight), and the share of the crop it
  leaves foreground;
- the cross bounds L_S compares with, as ``triplet_bounds`` forms them with the spec's defaults,
  every view's belief its written mask: each unlabeled camera the target of one triplet
  (labeled, unlabeled, it) and one (unlabeled, unlabeled, it), the composition the default
  ``labeled_per_triplet: 1`` draws.

Corrupted views (``make_scene``'s ``corrupted``: their written mask lost a part) are counted
apart: a corrupt target's cover says nothing, a corrupt labeled source carves every other view.
Tuning seeds only (the split). Writes benchmarks/results/regime_cover_<family>_s<seed>.json.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks" / "reproduction"))

SETTINGS = ((0, 0.0), (1, 0.0), (2, 0.0), (0, 1.0), (0, 2.0), (0, 3.0))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--family", default="handheld32")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--labeled", type=int, default=2)
    parser.add_argument("--size", type=int, default=96)
    parser.add_argument("--rigs", default="runs/regime-cover", help="where the unit's rig folder is written")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    import numpy as np
    import torch

    torch.set_num_threads(1)
    from regime import FAMILIES, make_rig, wrong_side

    if wrong_side("tuning", [args.family], [args.seed]):
        parser.error("tuning families and seeds only (docs/regimes.md)")
    from crossview.check import cover_and_excess
    from crossview.compare import label_pool
    from crossview.formats.rig_folder import RigFolder
    from crossview.synth import make_scene
    from crossview.train.data import load_rig_data
    from crossview.train.method import Transfer, triplet_bounds
    from crossview.train.prior import compute_priors
    from crossview.train.spec import ExperimentSpec, resolve_labeled_cameras

    started = time.perf_counter()
    rig_dir, pool = make_rig(args.family, args.seed, Path(args.rigs))
    names = RigFolder.open(rig_dir).rig.names
    draw = ExperimentSpec(rig=str(rig_dir), labeled_count=args.labeled, label_pool=label_pool(names, pool),
                          seed=args.seed)
    labeled = resolve_labeled_cameras(draw, names)
    # Middlebury rings (dino): no synthetic corruption; their views without a mask are never evaluated.
    corrupted = set() if "middlebury" in FAMILIES[args.family] else \
        set(make_scene(frames=1, size=(160, 120), seed=args.seed, **FAMILIES[args.family]).corrupted)
    data, eval_set = load_rig_data(rig_dir, labeled, size=args.size)
    C = len(names)
    lab = [c for c in range(C) if data.labeled[0, c]]
    truth = {v: eval_set.crop_masks[k] for k, v in enumerate(eval_set.views)}
    # Unlabeled views with a mask (a ring's view without one trains, but has no belief to stand in here).
    unl = [c for c in range(C) if not data.labeled[0, c] and (0, c) in truth]
    truth.update({v: data.label_masks[v] for v in data.labeled_views()})
    print(f"{args.family} s{args.seed}: labeled {labeled}; corrupted {sorted(corrupted)} "
          f"(labeled among them: {sorted(corrupted & set(labeled))})")
    rng = np.random.default_rng(0)
    triplets = [[(0, lab[k % len(lab)]), (0, unl[(k + 3) % len(unl)]), (0, c)] for k, c in enumerate(unl)]
    triplets += [[(0, unl[(k + 5) % len(unl)]), (0, unl[(k + 11) % len(unl)]), (0, c)] for k, c in enumerate(unl)]
    rng.shuffle(triplets)  # no order effect; the list is fixed by its seed
    probs = torch.stack([torch.stack([truth[v].to(torch.float32) for v in t]) for t in triplets])

    def summary(values: dict[int, float]) -> dict:
        good = [v for c, v in values.items() if names[c] not in corrupted]
        bad = [v for c, v in values.items() if names[c] in corrupted]
        out = {"good_min": float(np.min(good)), "good_median": float(np.median(good)),
               "good_pass": int(sum(v >= 0.99 for v in good)), "good_views": len(good)}
        if bad:
            out.update(bad_min=float(np.min(bad)), bad_median=float(np.median(bad)))
        return out

    rows = []
    head = f"{'k':>2} {'tol':>4} | {'prior cover good min/med (pass)':>32} {'IoU':>6} {'fg':>5} | " \
           f"{'cross cover lab-unl min/med':>28} {'unl-unl min/med':>16} {'bound IoU':>9}"
    print(head)
    for robust, tol in SETTINGS:
        spec = ExperimentSpec(rig=str(rig_dir), labeled_cameras=labeled, method="cross", input_size=args.size,
                              transfer_robust=robust, tolerance_px=tol)
        priors = compute_priors(data, spec, "cpu", bootstrap=None)
        cover, iou, share = {}, [], []
        for k, (f, c) in enumerate(eval_set.views):
            mask, hull, valid = eval_set.crop_masks[k].numpy(), priors[f, c].numpy(), data.in_image[c].numpy()
            cover[c] = cover_and_excess(mask, hull, valid)[0]
            union = ((mask | hull) & valid).sum()
            iou.append(float(((mask & hull) & valid).sum() / union) if union else 1.0)
            share.append(float((hull & valid).sum() / valid.sum()))
        _, upper, _ = triplet_bounds(data, triplets, probs, spec.cross_supervision, threshold=spec.prior_threshold,
                                     transfer=Transfer.of(spec),
                                     only_read=False)  # the bounds themselves, every pixel
        upper = upper.detach()
        by_kind: dict[str, dict[int, float]] = {"lab_unl": {}, "unl_unl": {}}
        bound_iou = []
        for k, t in enumerate(triplets):
            target = t[2][1]
            kind = "lab_unl" if data.labeled[0, t[0][1]] else "unl_unl"
            mask, bound, valid = probs[k, 2].numpy() > 0.5, upper[k, 2].numpy() >= 0.5, data.in_image[target].numpy()
            by_kind[kind][target] = cover_and_excess(mask, bound, valid)[0]
            union = ((mask | bound) & valid).sum()
            bound_iou.append(float(((mask & bound) & valid).sum() / union) if union else 1.0)
        row = {"robust": robust, "tolerance_px": tol, "prior_cover": summary(cover),
               "prior_iou_mean": float(np.mean(iou)), "prior_share_mean": float(np.mean(share)),
               "cross_cover_lab_unl": summary(by_kind["lab_unl"]), "cross_cover_unl_unl": summary(by_kind["unl_unl"]),
               "cross_bound_iou_mean": float(np.mean(bound_iou)),
               "prior_cover_per_view": {names[c]: v for c, v in cover.items()}}
        rows.append(row)
        p, a, b = row["prior_cover"], row["cross_cover_lab_unl"], row["cross_cover_unl_unl"]
        print(f"{robust:>2} {tol:>4g} | {p['good_min']:>12.3f} / {p['good_median']:.3f} ({p['good_pass']}/{p['good_views']})"
              f"{'':>6} {row['prior_iou_mean']:>6.3f} {row['prior_share_mean']:>5.2f} | {a['good_min']:>12.3f} / "
              f"{a['good_median']:.3f} {'':>8} {b['good_min']:>6.3f} / {b['good_median']:.3f} "
              f"{row['cross_bound_iou_mean']:>9.3f}", flush=True)
    out = args.out or REPO / "benchmarks" / "results" / f"regime_cover_{args.family}_s{args.seed}.json"
    out.write_text(json.dumps({"family": args.family, "seed": args.seed, "labeled": labeled, "size": args.size,
                               "corrupted": sorted(corrupted), "rows": rows,
                               "seconds": time.perf_counter() - started}, indent=1))
    print(f"wrote {out} ({time.perf_counter() - started:.0f} s)")


if __name__ == "__main__":
    main()
