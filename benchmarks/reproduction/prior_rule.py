"""The tolerant prior's rule (docs/regimes.md, "A prior that tolerates calibration error"), applied
to the tuning-side sweep as written there before it ran:

    .venv/bin/python benchmarks/reproduction/prior_rule.py runs/prior-p0 runs/prior-p1 \
        --out benchmarks/results/prior_rule.json

``runs/prior-p0`` is regime.py's ``--out`` of P0 (no_aug, prior, cross under today's prior);
``runs/prior-p1`` of P1 (prior and cross with ``prior_robust: "half"``; its no_aug is P0's, which
the field does not touch). Per family, over its units (seeds) paired by seed, d is the mean and s
the sample standard deviation of a difference:

  (i)  prior_P - no_aug >= -s, for P0 and for P1;
  (ii) cross_P1 - cross_P0 >= -s.

P1 becomes the default when it passes (ii) on every family and (i) on handheld32 and on at least
as many families as P0 passes (i). A family with fewer than 2 paired units has no spread: it is
reported and fails (the rule asks for 3). Prints the table and the verdict; writes ``--out``.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from regime_collect import cells  # noqa: E402

MUST_PASS_I = "handheld32"
# The sweep's families (docs/regimes.md): the rule decides only when every one was measured.
RULE_FAMILIES = ("dome48", "ring48", "dome16", "handheld32", "dino")


def paired(a: dict, b: dict, family: str, method_a: str, method_b: str) -> list[float]:
    """a[method_a] - b[method_b] per seed of ``family`` where both finished (any labeled count:
    the sweep has one per family)."""
    out = []
    for (f, seed, k, m), cell in sorted(a.items()):
        if f == family and m == method_a and (f, seed, k, method_b) in b:
            out.append(cell["iou"] - b[(f, seed, k, method_b)]["iou"])
    return out


def check(values: list[float]) -> dict:
    if len(values) < 2:
        return {"units": len(values), "mean": statistics.fmean(values) if values else None, "sd": None, "pass": False}
    mean, sd = statistics.fmean(values), statistics.stdev(values)
    return {"units": len(values), "mean": mean, "sd": sd, "pass": mean >= -sd, "values": values}


def decide(p0: dict, p1: dict, candidate: str = "P1 (prior_robust: half)") -> dict:
    families = sorted({key[0] for key in p0} | {key[0] for key in p1})
    rows = {}
    for f in families:
        rows[f] = {"i_P0": check(paired(p0, p0, f, "prior", "no_aug")),
                   "i_P1": check(paired(p1, p0, f, "prior", "no_aug")),
                   "ii": check(paired(p1, p0, f, "cross", "cross"))}
    passes_i = {p: sum(rows[f][f"i_{p}"]["pass"] for f in families) for p in ("P0", "P1")}
    ii_everywhere = all(rows[f]["ii"]["pass"] for f in families)
    handheld = rows.get(MUST_PASS_I, {}).get("i_P1", {}).get("pass", False)
    wins = bool(families) and ii_everywhere and handheld and passes_i["P1"] >= passes_i["P0"]
    missing = [f for f in RULE_FAMILIES if f not in rows]
    default = ("undecided: the rule needs every family of the sweep; missing " + ", ".join(missing) if missing
               else candidate if wins else "P0 (transfer)")
    return {"families": rows, "passes_i": passes_i, "ii_on_every_family": ii_everywhere,
            f"i_P1_on_{MUST_PASS_I}": handheld, "missing_families": missing, "default": default}


def json_cells(path: Path, setting: str) -> dict:
    """The cells of one setting in a results JSON written from regime_collect's cells."""
    rows = json.loads(path.read_text())["cells"].get(setting, [])  # a candidate's file holds no P0
    return {(r["family"], int(r["seed"]), int(r["labeled"]), r["method"]): r for r in rows}


def cell_text(c: dict) -> str:
    if c["sd"] is None:
        return f"{c['units']} unit(s): no spread"
    return f"{c['mean']:+.3f} ± {c['sd']:.3f} {'pass' if c['pass'] else 'FAIL'}"


def report(verdict: dict, name: str = "P1") -> list[str]:
    """The verdict as markdown; ``name`` is the candidate's short name (P1, P2, ...)."""
    lines = [f"| family | (i) prior_P0 - no_aug | (i) prior_{name} - no_aug | (ii) cross_{name} - cross_P0 |",
             "|---|---|---|---|"]
    for f, r in verdict["families"].items():
        same = " (P0's cells)" if f in verdict.get("same_as_p0", ()) else ""
        lines.append(f"| {f}{same} | {cell_text(r['i_P0'])} | {cell_text(r['i_P1'])} | {cell_text(r['ii'])} |")
    lines += ["", f"(i) passes: P0 {verdict['passes_i']['P0']}, {name} {verdict['passes_i']['P1']} of "
              f"{len(verdict['families'])}; (ii) on every family: {verdict['ii_on_every_family']}; "
              f"(i) of {name} on {MUST_PASS_I}: {verdict[f'i_P1_on_{MUST_PASS_I}']}.",
              f"Default by the rule: **{verdict['default']}**."]
    return lines


def take_p0_cells(p0: dict, candidate: dict, families: list[str]) -> None:
    """The candidate's prior and cross cells of ``families`` are P0's: the candidate trains P0's
    prior there bit for bit (P2 "auto" where prior_auto_k.py gave k = 0 on every unit)."""
    for (f, seed, k, m), cell in p0.items():
        if f in families and m in ("prior", "cross"):
            candidate[(f, seed, k, m)] = cell


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("p0", type=Path, help="regime.py --out of P0")
    parser.add_argument("p1", type=Path, help="regime.py --out of P1")
    parser.add_argument("--cells", type=Path, action="append", default=[],
                        help="cells measured before, kept rather than trained again (training is deterministic): "
                             "a JSON with 'cells' of 'prior-p0' and 'prior-p1', as "
                             "benchmarks/results/prior_sweep_handheld32.json; a folder's own cell wins")
    parser.add_argument("--p0-cells", type=Path, action="append", default=[],
                        help="as --cells, but only its 'prior-p0' cells are read (another candidate's sweep "
                             "file, whose 'prior-p1' is not this candidate's)")
    parser.add_argument("--candidate", default="P1 (prior_robust: half)",
                        help="the candidate the second folder (and 'prior-p1' cells) hold, as the verdict names it; "
                             "its first word is its short name in the table")
    parser.add_argument("--same-as-p0", default="",
                        help="comma list of families where the candidate is P0 bit for bit (P2: k = 0 on every "
                             "unit, benchmarks/reproduction/prior_auto_k.py): its cells there are P0's")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    p0, p1 = {}, {}
    for path in args.cells:
        p0.update(json_cells(path, "prior-p0"))
        p1.update(json_cells(path, "prior-p1"))
    for path in args.p0_cells:
        p0.update(json_cells(path, "prior-p0"))
    p0.update(cells(args.p0) if args.p0.exists() else {})
    p1.update(cells(args.p1) if args.p1.exists() else {})
    same = [f for f in args.same_as_p0.split(",") if f]
    measured = sorted({f for (f, *_rest) in p1} & set(same))
    if measured:
        print(f"prior_rule.py: --same-as-p0 {', '.join(measured)}: the candidate has cells of its own there",
              file=sys.stderr)
        return 2
    take_p0_cells(p0, p1, same)
    verdict = {**decide(p0, p1, args.candidate), "same_as_p0": same}
    print("\n".join(report(verdict, args.candidate.split()[0])))
    if args.out:
        args.out.write_text(json.dumps({"p0": str(args.p0), "p1": str(args.p1), "candidate": args.candidate,
                                        **verdict}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
