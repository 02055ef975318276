"""Train one run: ``crossview train SPEC --out DIR``.

SPEC is a JSON or YAML experiment spec (docs/spec.md). ``--preset``, ``--iterations``, ``--size``
and ``--seed`` override the spec. The run folder gets spec.json, metrics.jsonl, run.rrd,
checkpoint.pt and result.json; ``--resume`` continues from its checkpoint.
"""
from __future__ import annotations

import argparse
import json
import sys


def add_overrides(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--preset", choices=["tiny", "small", "paper"], help="model preset (overrides the spec)")
    parser.add_argument("--iterations", type=int, help="training iterations (overrides the spec)")
    parser.add_argument("--size", type=int, help="network input size in pixels (overrides the spec's input_size)")
    parser.add_argument("--seed", type=int, help="random seed (overrides the spec)")
    parser.add_argument("--lr", type=float, help="learning rate (overrides the spec)")
    parser.add_argument("--device", help="cpu, cuda, cuda:N or auto (overrides the spec)")


def overrides(args: argparse.Namespace) -> dict:
    names = {"preset": "preset", "iterations": "iterations", "size": "input_size", "seed": "seed", "device": "device",
             "lr": "lr"}
    return {field: getattr(args, flag) for flag, field in names.items() if getattr(args, flag, None) is not None}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("spec", help="experiment spec (.json, .yaml)")
    parser.add_argument("--out", required=True, help="run folder to write")
    parser.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    add_overrides(parser)


def run(args: argparse.Namespace) -> int:
    from crossview.train.offline import run_offline
    from crossview.train.spec import SpecError, load_spec

    try:
        spec = load_spec(args.spec)
        spec = spec.model_copy(update=overrides(args))
        spec = type(spec)(**spec.model_dump())  # re-validate the overrides, naming bad fields
    except SpecError as exc:
        print(f"crossview train: error: {exc}", file=sys.stderr)
        return 2
    result = run_offline(spec, args.out, resume=args.resume, progress=not args.quiet)
    overall = result.metrics.get("overall", {})
    print(json.dumps({"iterations": result.iterations_done, **{k: round(v, 4) for k, v in overall.items()}}))
    return 0
