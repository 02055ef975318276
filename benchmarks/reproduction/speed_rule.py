"""Issue 24's candidate S1 rule (docs/regimes.md, "A cross step within 2x of no_aug"), applied to
the tuning-side sweep as written there before it ran:

    .venv/bin/python benchmarks/reproduction/speed_rule.py --s0 runs/s1-s0 --s1a runs/s1-s1a \
        --s1b runs/s1-s1b --step-cost benchmarks/results/step_cost_tuning.json --out FILE.json

Each of ``--s0``, ``--s1a``, ``--s1b`` is a regime.py ``--out`` folder or a results JSON whose
``cells`` hold that setting's cells under the name given after a colon (``FILE.json:NAME``); a
setting may be given several times (the cells join, later ones win). Per family and labeled count
(a cell), over its units paired by seed, d is the mean and s the sample standard deviation of:

  (ii) cross_S - cross_S0, for S1a and S1b; and prior_S1b - prior_S0 (S1a leaves the prior alone);

a cell passes when d >= -s. (a) speed, from step_cost.py's JSON: cross_S <= 2x no_aug on every
family timed. A candidate passing (ii) on every cell and (a) becomes the default (both: the faster
by the mean ratio); if none passes (a), the fastest one passing (ii) does only if it cuts the cross
step by >= 25% on every family timed; otherwise S0 stays. A cell with fewer than 2 units, or a
family of the sweep without cells, fails. Prints the table and the verdict; writes ``--out``.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from regime_collect import cells  # noqa: E402

SWEEP = {"dome48": (2, 5), "ring48": (2, 5), "dome16": (2, 5), "handheld32": (2, 5), "dino": (2, 3)}
CANDIDATES = {"S1a": ("cross",), "S1b": ("cross", "prior")}
MIN_CUT = 0.25


def load_setting(sources: list[str]) -> dict:
    """(family, seed, labeled, method) -> cell, from folders and ``FILE.json:NAME`` results."""
    out: dict = {}
    for source in sources:
        if ".json:" in source:
            path, _, name = source.rpartition(":")
            for row in json.loads(Path(path).read_text())["cells"].get(name, []):
                out[(row["family"], int(row["seed"]), int(row["labeled"]), row["method"])] = row
        else:
            out.update(cells(Path(path)))
    return out


def check(values: list[float]) -> dict:
    if len(values) < 2:
        return {"units": len(values), "mean": statistics.fmean(values) if values else None, "sd": None,
                "pass": False, "values": values}
    mean, sd = statistics.fmean(values), statistics.stdev(values)
    return {"units": len(values), "mean": mean, "sd": sd, "pass": mean >= -sd, "values": values}


def paired(candidate: dict, s0: dict, family: str, labeled: int, method: str) -> list[float]:
    return [cell["iou"] - s0[(f, seed, k, m)]["iou"] for (f, seed, k, m), cell in sorted(candidate.items())
            if (f, k, m) == (family, labeled, method) and (f, seed, k, m) in s0]


def decide(s0: dict, settings: dict[str, dict], step_cost: dict) -> dict:
    verdict: dict = {"cells": {}, "speed": {}, "candidates": {}}
    timed = step_cost["families"]
    for name, methods in CANDIDATES.items():
        rows = {f"{f} L{k} {m}": check(paired(settings.get(name, {}), s0, f, k, m))
                for f, counts in SWEEP.items() for k in counts for m in methods}
        verdict["cells"][name] = rows
        ratios = {f: t["cross"][name]["cross_over_no_aug"] for f, t in timed.items() if name in t["cross"]}
        cuts = {f: 1 - t["cross"][name]["seconds_per_step"] / t["cross"]["S0"]["seconds_per_step"]
                for f, t in timed.items() if name in t["cross"] and "S0" in t["cross"]}
        verdict["speed"][name] = {"ratio": ratios, "cut": cuts}
        verdict["candidates"][name] = {
            "ii": bool(rows) and all(r["pass"] for r in rows.values()),
            "a": bool(ratios) and all(r <= 2.0 for r in ratios.values()),
            "cut_25": bool(cuts) and all(c >= MIN_CUT for c in cuts.values()),
            "mean_ratio": statistics.fmean(ratios.values()) if ratios else None}
    c = verdict["candidates"]
    both = [n for n in c if c[n]["ii"] and c[n]["a"]]
    fallback = [n for n in c if c[n]["ii"] and c[n]["cut_25"]]
    if both:
        verdict["default"] = min(both, key=lambda n: c[n]["mean_ratio"])
        verdict["why"] = "passes (ii) on every cell and (a)"
    elif fallback:
        verdict["default"] = min(fallback, key=lambda n: c[n]["mean_ratio"])
        verdict["why"] = "passes (ii) and cuts the cross step by >= 25% everywhere; (a) fails: issue 24's 2x stays open"
    else:
        verdict["default"] = "S0"
        verdict["why"] = "no candidate passes (ii) with (a) or the 25% cut"
    return verdict


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--s0", action="append", required=True)
    p.add_argument("--s1a", action="append", default=[])
    p.add_argument("--s1b", action="append", default=[])
    p.add_argument("--step-cost", type=Path, required=True)
    p.add_argument("--out", type=Path)
    args = p.parse_args(argv)
    s0 = load_setting(args.s0)
    settings = {"S1a": load_setting(args.s1a), "S1b": load_setting(args.s1b)}
    verdict = decide(s0, settings, json.loads(args.step_cost.read_text()))
    print("| cell | " + " | ".join(CANDIDATES) + " |")
    print("|---|" + "---|" * len(CANDIDATES))
    keys = sorted({k for rows in verdict["cells"].values() for k in rows})
    for key in keys:
        shown = []
        for name in CANDIDATES:
            r = verdict["cells"][name].get(key)
            shown.append("-" if r is None else (f"{r['mean']:+.3f} ± {r['sd']:.3f} {'pass' if r['pass'] else 'FAIL'}"
                                                if r["sd"] is not None else f"{r['units']} unit(s) FAIL"))
        print(f"| {key} | " + " | ".join(shown) + " |")
    for name, c in verdict["candidates"].items():
        print(f"{name}: (ii) {'pass' if c['ii'] else 'FAIL'}, (a) {'pass' if c['a'] else 'FAIL'}, "
              f"25% cut {'yes' if c['cut_25'] else 'no'}, mean cross/no_aug {c['mean_ratio']}")
    print(f"default: {verdict['default']} ({verdict['why']})")
    if args.out:
        args.out.write_text(json.dumps(verdict, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
