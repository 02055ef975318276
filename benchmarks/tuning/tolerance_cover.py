"""How much calibration slack (`tolerance_px`) a rig needs: the prior's cover of the truth against it.

    .venv/bin/python benchmarks/tuning/tolerance_cover.py [--rig handheld] [--calib-noise 1.0] [--seed 0]
        [--tolerances 0,1,2,3,4] [--labeled 2,5,8] [--size 96] [--doc FILE]

Writes a `crossview synth` rig (16 cameras x 20 frames at 160x120, the reproduction's shape) with
``--seed`` (default 0: the tuning seed, never one of docs/reproduction.md's), draws the labeled
cameras as benchmarks/reproduction/reproduce.py does (nested, from half of the cameras), and for every
tolerance builds the training prior z_hat (crossview.train.loop.compute_priors, from the labeled
masks only) and measures it against the rig's other masks: cover (share of true foreground
inside z_hat; an upper bound covers ~all of it) and IoU (how tight it stays). On a rig with exact
calibration cover is ~1 at tolerance 0; calibration error makes the hull miss truth, which the
one-way losses then push down.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rig", default="handheld")
    p.add_argument("--calib-noise", type=float, default=1.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tolerances", default="0,1,2,3,4")
    p.add_argument("--labeled", default="2,5,8")
    p.add_argument("--size", type=int, default=96)
    p.add_argument("--doc", help="also write the markdown table here")
    args = p.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    from crossview.compare import grid_specs, label_pool
    from crossview.formats.rig_folder import RigFolder
    from crossview.synth import make_scene
    from crossview.train.data import load_rig_data
    from crossview.train.spec import ExperimentSpec
    from benchmarks.reproduction.prior_diagnosis import prior_quality  # the same cover / IoU measure

    folder = Path(tempfile.mkdtemp()) / args.rig
    make_scene(rig=args.rig, cameras=16, frames=20, size=(160, 120), seed=args.seed,
               calib_noise=args.calib_noise).write(folder)
    names = RigFolder.open(folder).rig.names
    base = ExperimentSpec(rig=str(folder), labeled_count=1, method="prior", input_size=args.size, seed=args.seed)
    counts = [int(k) for k in args.labeled.split(",")]
    specs = grid_specs(base, names, ["prior"], counts, label_pool(names, "half"))
    lines = [f"rig {args.rig}, calib-noise {args.calib_noise}, seed {args.seed}, {args.size} px crops", "",
             "| labeled | tolerance px | prior cover | prior IoU |", "|---|---|---|---|"]
    for spec in specs:
        data, eval_set = load_rig_data(spec.rig, spec.labeled_cameras, size=spec.input_size)
        for tol in (float(t) for t in args.tolerances.split(",")):
            cover, iou = prior_quality(data, eval_set, spec.model_copy(update={"tolerance_px": tol}))
            line = f"| {len(spec.labeled_cameras)} | {tol:g} | {cover:.3f} | {iou:.3f} |"
            lines.append(line)
            print(line, flush=True)
    text = "\n".join(lines) + "\n"
    if args.doc:
        Path(args.doc).write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
