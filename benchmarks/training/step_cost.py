"""What a cross step costs against a no_aug step under candidate settings (issue 24).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/training/step_cost.py \
        [--families dome48,ring48,...] [--seed 100] [--labeled 2] [--iterations 30] \
        [--candidate 'NAME:{"field": value}' ...] [--clock process] [--out FILE.json]

Per family of docs/regimes.md (the rig benchmarks/reproduction/regime.py makes at ``--seed``,
the labeled views compare draws there; the same as benchmarks/training/profile_step.py), the
training loop itself (``crossview.train.loop.train``, no evaluation, no recording) runs
``no_aug`` once and ``cross`` once per candidate for ``--iterations`` steps, and the loop's own
figures are printed: the median seconds per step, cross / no_aug, and the transfer forward
share, the numbers issue 24's acceptance reads (cross <= 2x no_aug, share < 15%).

A candidate is a name and the spec fields it sets on top of the spec's defaults (JSON; a
``cross_supervision`` given as a dict is merged into the default's). The default candidates
are today's default (S0) and docs/regimes.md's speed candidates: S1a skips a triplet's labeled
views in the network's branch (``cross_supervision.forward_labeled false``), S1b adds one
triplet per step instead of three, S1c is one triplet alone. Timing only: nothing here says
whether a candidate trains as well; that is the tuning sweep's (docs/regimes.md).

``--clock process`` (the default) times with the process's CPU time: with one thread on a
shared machine that is what a step costs. ``--smoke``: one tiny synthetic rig, a few steps (the
test suite runs it).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "benchmarks" / "reproduction"))
sys.path.insert(0, str(REPO / "benchmarks" / "training"))

from profile_step import CLOCKS, FAMILIES, loop_figures  # noqa: E402  (the loop's own figures, one clock)

SKIP = {"cross_supervision": {"forward_labeled": False}}
DEFAULT_CANDIDATES = {"S0": {}, "S1a": SKIP, "S1b": {**SKIP, "triplet_batch": 1}, "S1c": {"triplet_batch": 1}}


def parse_candidate(text: str) -> tuple[str, dict]:
    name, sep, fields = text.partition(":")
    if not sep or not name.isidentifier():
        raise SystemExit(f"--candidate: expected NAME:JSON with NAME an identifier, got {text!r}")
    try:
        value = json.loads(fields)
    except json.JSONDecodeError as exc:
        raise SystemExit(f"--candidate {name}: the fields are not JSON ({exc})") from None
    if not isinstance(value, dict):
        raise SystemExit(f"--candidate {name}: expected a JSON object of spec fields")
    return name, value


def with_fields(spec, fields: dict):
    """``spec`` with ``fields`` set, validated; a dict ``cross_supervision`` merges into the spec's."""
    from crossview.train.spec import ExperimentSpec

    data = spec.model_dump()
    for name, value in fields.items():
        if name == "cross_supervision" and isinstance(value, dict):
            data[name] = {**data[name], **value}
        else:
            data[name] = value
    return ExperimentSpec(**data)


def family_specs(family: str, args) -> dict:
    """The family's rig and its no_aug and cross specs, as compare would run them."""
    from crossview.compare import grid_specs, label_pool
    from crossview.formats.rig_folder import RigFolder
    from crossview.train.spec import ExperimentSpec

    if family == "smoke":
        from crossview.synth import make_scene

        rig = Path(args.rigs) / "smoke"
        if not (rig / "rig.json").exists():
            make_scene(rig="dome", cameras=6, frames=2, size=(96, 72), seed=3).write(rig, force=True)
        pool = "half"
    else:
        import regime  # benchmarks/reproduction/regime.py: the families and their rigs

        rig, pool = regime.make_rig(family, args.seed, Path(args.rigs))
    names = RigFolder.open(rig).rig.names
    base = ExperimentSpec(rig=str(rig), labeled_count=1, preset=args.preset, input_size=args.size,
                          iterations=args.iterations, lr=3e-3, seed=args.seed, device="cpu",
                          record_views=0, eval_interval=10**6, log_interval=10**6, checkpoint_interval=10**6)
    return {s.method: s for s in grid_specs(base, names, ["no_aug", "cross"], [args.labeled], label_pool(names, pool))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--families", default=",".join(FAMILIES))
    p.add_argument("--seed", type=int, default=100)
    p.add_argument("--labeled", type=int, default=2)
    p.add_argument("--iterations", type=int, default=30)
    p.add_argument("--candidate", action="append", default=[], metavar="NAME:JSON",
                   help="a candidate's spec fields (repeatable; default: S0, S1a, S1b, S1c)")
    p.add_argument("--size", type=int, default=96)
    p.add_argument("--preset", default="small")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--clock", default="process", choices=sorted(CLOCKS))
    p.add_argument("--rigs", default=os.path.join(tempfile.gettempdir(), "crossview-profile-rigs"))
    p.add_argument("--smoke", action="store_true", help="one tiny synthetic rig, tiny preset, 3 steps")
    p.add_argument("--out", help="write the figures here (JSON)")
    args = p.parse_args(argv)
    if args.smoke:
        args.families, args.preset, args.size, args.iterations, args.labeled = "smoke", "tiny", 48, 3, 2
    families = [f for f in args.families.split(",") if f]
    unknown = [f for f in families if f not in (*FAMILIES, "smoke")]
    if unknown:
        p.error(f"--families: {unknown} are not families of docs/regimes.md ({', '.join(FAMILIES)})")
    if not (1 <= args.iterations <= 10_000) or not (1 <= args.threads <= 64):
        p.error("--iterations: 1..10000, --threads: 1..64")
    candidates = dict(parse_candidate(c) for c in args.candidate) if args.candidate else DEFAULT_CANDIDATES

    import torch

    torch.set_num_threads(args.threads)
    from crossview.train.data import load_rig_data

    report = {"command": " ".join(sys.argv), "clock": args.clock, "threads": args.threads,
              "load_average_start": os.getloadavg(), "candidates": candidates, "families": {}}
    print(f"{args.threads} torch thread(s), {args.clock} clock, {args.iterations} steps per run, "
          f"load {os.getloadavg()}")
    print("| family | candidate | no_aug s/step | cross s/step | cross / no_aug | transfer fwd share |")
    print("|---|---|---|---|---|---|")
    for family in families:
        specs = family_specs(family, args)
        cross = specs["cross"]
        data, eval_set = load_rig_data(cross.rig, cross.labeled_cameras, size=cross.input_size,
                                       crop_margin=cross.crop_margin, crop_mode=cross.crop_mode)
        no_aug = loop_figures(specs["no_aug"], data, eval_set, args.iterations, args.clock)
        rows = {}
        for name, fields in candidates.items():
            figures = loop_figures(with_fields(cross, fields), data, eval_set, args.iterations, args.clock)
            ratio = figures["seconds_per_step"] / no_aug["seconds_per_step"]
            rows[name] = {**figures, "cross_over_no_aug": ratio}
            print(f"| {family} | {name} | {no_aug['seconds_per_step']:.4f} | {figures['seconds_per_step']:.4f} | "
                  f"{ratio:.2f}x | {figures['transfer_forward_share']:.1%} |", flush=True)
        report["families"][family] = {"labeled": cross.labeled_cameras, "no_aug": no_aug, "cross": rows}
    report["load_average_end"] = os.getloadavg()
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(report, indent=1) + "\n")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
