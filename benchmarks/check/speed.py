"""`crossview check` before and after issue 24, back to back: seconds and whether the tables are equal.

Runs ``crossview check RIG`` (plain) and ``crossview check RIG --robust views`` as subprocesses of
two trees, the one before (``--base``, e.g. a ``git worktree add --detach /tmp/check-base <commit>``)
and this one, each selected by PYTHONPATH, and prints per run the wall seconds, the CPU seconds
(user + system of the child), the load average before and after (``os.getloadavg``; the
development machine is shared) and whether its table (stdout) is byte for byte the base's. The
base runs on one thread (OMP_NUM_THREADS=1, as the issue measured it); this tree with
``--threads`` (default 2: both cores). Each tree runs the check once before timing so that numba's
on-disk cache holds its kernels (a first run compiles them: seconds, not the check's cost).

The default rig: 40 handheld views at 320x480 (107x160 working size, the issue's "40 internet
photos", which are not on disk), 1 degree of calibration noise and 3 cut masks, so that views
fail, have culprits and get flagged; made once with ``crossview synth`` into ``--rig``.

    .venv/bin/python benchmarks/check/speed.py --base /tmp/check-base [--rig DIR] [--synth-args ...]
        [--modes plain,views] [--threads 2] [--skip-base] [--out JSON]

Writes benchmarks/results/check_speed.json.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
DEFAULT_RIG = Path("/tmp/crossview-check-speed/rig40")
SYNTH = "--rig handheld --cameras 40 --frames 1 --size 320x480 --seed 0 --calib-noise 1 --corrupt-masks 3"
MODES = {"plain": [], "views": ["--robust", "views"]}


def run_check(tree: Path, rig: Path, extra: list[str], threads: int) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS=str(threads))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    load_before = os.getloadavg()
    started = time.perf_counter()
    # cwd: `python -m` puts it first on sys.path, ahead of PYTHONPATH; the tree's own root is the one.
    done = subprocess.run([sys.executable, "-m", "crossview", "check", str(rig), *extra], env=env, cwd=tree,
                          capture_output=True, text=True)
    wall = time.perf_counter() - started
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode not in (0, 1):  # 0/1: the verdict; anything else is trouble
        raise SystemExit(f"check in {tree} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    return {"wall_s": wall, "cpu_s": (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime),
            "load_before": load_before[0], "load_after": os.getloadavg()[0], "status": done.returncode,
            "table": done.stdout}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--base", type=Path, help="the tree before (a checkout whose root is on PYTHONPATH)")
    parser.add_argument("--rig", type=Path, default=DEFAULT_RIG)
    parser.add_argument("--synth-args", default=SYNTH, help=f"crossview synth's arguments for a missing --rig "
                                                            f"(default {SYNTH!r})")
    parser.add_argument("--modes", default="plain,views")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--skip-base", action="store_true", help="this tree only (no table comparison)")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks/results/check_speed.json")
    args = parser.parse_args(argv)
    modes = args.modes.split(",")
    if unknown := sorted(set(modes) - set(MODES)):
        parser.error(f"--modes: unknown {unknown} (choose from {', '.join(MODES)})")
    if not args.skip_base and (args.base is None or not (args.base / "crossview" / "check.py").exists()):
        parser.error("--base: expected a crossview checkout (or --skip-base)")
    if not 1 <= args.threads <= 64:
        parser.error(f"--threads: expected 1 to 64, got {args.threads}")
    if not (args.rig / "rig.json").exists():
        subprocess.run([sys.executable, "-m", "crossview", "synth", *args.synth_args.split(), "--out", str(args.rig)],
                       env=dict(os.environ, PYTHONPATH=str(REPO)), cwd=REPO, check=True)
    trees = ([] if args.skip_base else [("base", args.base, 1)]) + [("this", REPO, args.threads)]
    for _, tree, threads in trees:  # warm numba's cache (a first run compiles the kernels)
        for mode in modes:
            run_check(tree, args.rig, ["--size", "16x24", *MODES[mode]], threads)
    print(f"rig {args.rig}; trees: " + ", ".join(f"{name} {tree} ({threads} thread(s))" for name, tree, threads in trees))
    print("| mode | tree | wall s | CPU s | load before/after | table |\n|---|---|---|---|---|---|")
    results = []
    for mode in modes:
        tables = {}
        for name, tree, threads in trees:
            r = run_check(tree, args.rig, MODES[mode], threads)
            tables[name] = r["table"]
            same = "-" if name == "base" or "base" not in tables else ("equal" if r["table"] == tables["base"]
                                                                       else "DIFFERENT")
            print(f"| {mode} | {name} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | {r['load_before']:.1f} / "
                  f"{r['load_after']:.1f} | {same} |", flush=True)
            results.append({"mode": mode, "tree": name, "path": str(tree), "threads": threads, "same_table": same,
                            **{k: v for k, v in r.items() if k != "table"}})
    args.out.write_text(json.dumps({"rig": str(args.rig), "runs": results}, indent=2) + "\n")
    return 0 if all(r["same_table"] != "DIFFERENT" for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
