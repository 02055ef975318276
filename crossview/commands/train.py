"""Train one run: ``crossview train SPEC --out DIR``.

SPEC is a JSON or YAML experiment spec (docs/spec.md). ``--preset``, ``--iterations``, ``--size``,
``--seed``, ``--lr`` and ``--device`` override the spec; their help shows the spec's defaults, read
from ExperimentSpec. The run folder gets spec.json, metrics.jsonl, run.rrd,
checkpoint.pt and result.json; ``--resume`` continues from its checkpoint.
"""
from __future__ import annotations

import argparse
import json
import sys
import typing


class SpecField:
    """A spec field's default (``str()``) and choices (``in``, iteration), read from
    ExperimentSpec only when argparse prints a help or checks a value, so that building the
    parser imports no pydantic (``crossview --help`` stays light) and no default is typed twice."""

    def __init__(self, name: str):
        self.name = name

    def _field(self):
        from crossview.train.spec import ExperimentSpec

        return ExperimentSpec.model_fields[self.name]

    def __str__(self) -> str:
        return str(self._field().get_default(call_default_factory=True))

    def __iter__(self):
        return iter(typing.get_args(self._field().annotation))  # a Literal's values

    def __contains__(self, value) -> bool:
        return value in tuple(self)


def add_spec_flag(parser, flag: str, field: str, what: str, *, choices: bool = False, **kwargs) -> argparse.Action:
    """``flag`` sets spec field ``field``; its help says what the spec's default is (and, with
    ``choices``, its values). Its own default is None: a flag left out keeps the spec's value."""
    spec_field = SpecField(field)
    if choices:
        kwargs.update(choices=spec_field, metavar=kwargs.get("metavar", field.upper()))
        what += " (%(choices)s)"
    action = parser.add_argument(flag, default=None, help=f"{what}; overrides the spec (default %(spec_default)s)",
                                 **kwargs)
    action.spec_default = spec_field  # read by argparse's help as %(spec_default)s
    return action


# The flags that override a spec field: (flag, field, type, what it is).
OVERRIDES = [("--preset", "preset", str, "model preset"), ("--iterations", "iterations", int, "training iterations"),
             ("--size", "input_size", int, "network input size in pixels (spec field input_size)"),
             ("--seed", "seed", int, "random seed"), ("--lr", "lr", float, "learning rate"),
             ("--device", "device", str, "cpu, cuda, cuda:N or auto")]


def add_overrides(parser: argparse.ArgumentParser) -> None:
    for flag, field, kind, what in OVERRIDES:
        add_spec_flag(parser, flag, field, what, type=kind, choices=field == "preset")


def overrides(args: argparse.Namespace) -> dict:
    """The spec fields the override flags set (those given)."""
    given = {field: getattr(args, flag[2:].replace("-", "_"), None) for flag, field, _, _ in OVERRIDES}
    return {field: value for field, value in given.items() if value is not None}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("spec", help="experiment spec (.json, .yaml)")
    parser.add_argument("--out", required=True, help="run folder to write")
    parser.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    add_overrides(parser)
    parser.add_argument("--threads", type=int, default=None,
                        help="torch and numba threads of the training (default: OMP_NUM_THREADS if set, "
                             "else every core this process may use)")


def run(args: argparse.Namespace) -> int:
    from crossview.threads import threads_applied, threads_for_run

    try:
        threads = threads_for_run(args.threads)
    except ValueError as exc:
        print(f"crossview train: error: {exc}", file=sys.stderr)
        return 2
    # Intra-op threads of torch and of the compiled search, for this run only (issue 24).
    with threads_applied(threads):
        return _run(args)


def _run(args: argparse.Namespace) -> int:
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
