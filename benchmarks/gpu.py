"""Seconds per training step on a GPU: no_aug, prior and cross, fp32 and autocast, and peak memory.

Two settings, each for the three methods and two precisions (12 rows):

* ``paper``: the paper's settings (docs/spec.md, Sec. Experiments of the paper): the ``paper``
  model preset (ResNet-class DeepLab v3), 200 px input, 5 labeled views and 3 triplets per step;
* ``small``: the CPU-sized ``small`` preset at 96 px (the reproduction's, docs/reproduction.md).

Precision ``fp32``, and ``autocast`` (the spec's ``autocast``: the network under float16 autocast
on CUDA, bfloat16 on the CPU; the transfer, bounds and losses stay float32, crossview/precision.py).
Each row trains ``--steps`` steps of crossview.train.loop.train on one synthetic dome rig (8
cameras, 2 frames, 160x120, 4 labeled, so no bootstrap model; --smoke: 6 cameras, 1 frame, 64x48, 3) and reports the median step (the
first steps' warm-up does not count), the transfer forward's share of the steps, and
``torch.cuda.max_memory_allocated`` over the row (CUDA only). No network access, no dependency
beyond crossview's.

    .venv/bin/python benchmarks/gpu.py                   # CUDA; refuses (exit 2) where there is none
    .venv/bin/python benchmarks/gpu.py --smoke           # CPU, tiny preset at 48 / 32 px, 2 steps
        [--steps N] [--device cuda|cuda:N|cpu] [--out JSON] [--rig DIR]

Writes benchmarks/results/gpu.json (the full form; ``--out`` elsewhere, ``--out -`` for none).
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

METHODS = ("no_aug", "prior", "cross")
PRECISIONS = ("fp32", "autocast")
# (setting, preset, input px): the full form, and the smoke form's stand-ins (same table shape).
SETTINGS = (("paper", "paper", 200), ("small", "small", 96))
SMOKE_SETTINGS = (("paper", "tiny", 48), ("small", "tiny", 32))
RIG = dict(rig="dome", cameras=8, frames=2, size=(160, 120), seed=0)
SMOKE_RIG = dict(rig="dome", cameras=6, frames=1, size=(64, 48), seed=0)
# Every other camera labeled: every frame has two or more, so the prior needs no bootstrap model.
LABELED = ("cam00", "cam02", "cam04", "cam06")
SMOKE_LABELED = ("cam00", "cam02", "cam04")
COLUMNS = ("setting", "preset", "px", "method", "precision", "s/step", "transfer", "peak MiB")


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="the CPU form: tiny preset, small sizes, 2 steps")
    parser.add_argument("--device", default=None, help="cuda (default), cuda:N or cpu (--smoke: cpu)")
    parser.add_argument("--steps", type=int, default=None, help="steps per row (default 20; --smoke 2)")
    parser.add_argument("--rig", type=Path, default=None, help="rig folder (default: a synthetic dome, made here)")
    parser.add_argument("--out", default=None, help="JSON path, '-' for none (default benchmarks/results/gpu.json; "
                                                    "--smoke: none)")
    args = parser.parse_args(argv)
    args.device = args.device or ("cpu" if args.smoke else "cuda")
    args.steps = args.steps or (2 if args.smoke else 20)
    if not 1 <= args.steps <= 10_000:
        parser.error(f"--steps: expected 1 to 10000, got {args.steps}")
    return args


def device_of(name: str):
    """The torch device, or SystemExit(2) naming the flag when CUDA is asked for and absent."""
    import torch

    try:
        device = torch.device(name)
    except RuntimeError:
        raise SystemExit(f"benchmarks/gpu.py: --device: not a torch device: {name!r}") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise SystemExit(f"benchmarks/gpu.py: --device {name}: CUDA is not available here (torch "
                             f"{torch.__version__}, built for CUDA {torch.version.cuda}); "
                             f"--smoke runs the CPU form")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise SystemExit(f"benchmarks/gpu.py: --device {name}: only {torch.cuda.device_count()} CUDA devices")
    elif device.type != "cpu":
        raise SystemExit(f"benchmarks/gpu.py: --device: expected cuda, cuda:N or cpu, got {name!r}")
    return device


def measure(rig: Path, device, settings, steps: int, labeled=LABELED, say=print) -> list[dict]:
    import torch

    from crossview.train.data import EvalSet, load_rig_data
    from crossview.train.loop import prepare_priors, train
    from crossview.train.spec import ExperimentSpec

    rows = []
    for setting, preset, px in settings:
        data, _ = load_rig_data(rig, list(labeled), size=px)
        priors = None
        for method in METHODS:
            for precision in PRECISIONS:
                spec = ExperimentSpec(rig=str(rig), labeled_cameras=list(labeled), method=method, preset=preset,
                                      input_size=px, iterations=steps, device=str(device),
                                      autocast=precision == "autocast", eval_interval=10**9, log_interval=10**9,
                                      checkpoint_interval=10**9, record_views=0)
                if method != "no_aug" and priors is None:
                    priors = prepare_priors(spec, data)  # the labeled masks' hulls: one per setting
                if device.type == "cuda":
                    torch.cuda.synchronize(device)
                    torch.cuda.reset_peak_memory_stats(device)
                started = time.perf_counter()
                result = train(spec, data, EvalSet.empty(data.size), priors=priors if method != "no_aug" else None)
                if device.type == "cuda":
                    torch.cuda.synchronize(device)
                peak = torch.cuda.max_memory_allocated(device) / 2**20 if device.type == "cuda" else None
                row = dict(setting=setting, preset=preset, px=px, method=method, precision=precision,
                           seconds_per_step=result.seconds_per_iteration,
                           transfer_share=result.transfer_forward_share if method == "cross" else None,
                           peak_mib=peak, wall_seconds=time.perf_counter() - started,
                           final_loss=result.losses[-1]["loss/total"])
                rows.append(row)
                say(format_row(row))
    return rows


def format_row(row: dict) -> str:
    share = "-" if row["transfer_share"] is None else f"{100 * row['transfer_share']:.1f}%"
    peak = "-" if row["peak_mib"] is None else f"{row['peak_mib']:.0f}"
    cells = (row["setting"], row["preset"], str(row["px"]), row["method"], row["precision"],
             f"{row['seconds_per_step']:.4f}", share, peak)
    return "| " + " | ".join(cells) + " |"


def header() -> str:
    return "| " + " | ".join(COLUMNS) + " |\n|" + "---|" * len(COLUMNS)


def main(argv=None) -> int:
    args = parse_args(argv)
    device = device_of(args.device)
    import torch

    from crossview.synth import make_scene

    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="crossview-gpu-") as tmp:
        rig = args.rig
        if rig is None:
            rig = Path(tmp) / "rig"
            make_scene(**(SMOKE_RIG if args.smoke else RIG)).write(rig)
        name = torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor() or "cpu"
        print(f"device {device} ({name}), torch {torch.__version__}, {torch.get_num_threads()} threads, "
              f"{args.steps} steps per row{', smoke form' if args.smoke else ''}")
        print(header())
        rows = measure(rig, device, SMOKE_SETTINGS if args.smoke else SETTINGS, args.steps,
                       SMOKE_LABELED if args.smoke else LABELED)
    print(f"total {time.perf_counter() - started:.1f} s")
    out = args.out if args.out is not None else (None if args.smoke else str(REPO / "benchmarks/results/gpu.json"))
    if out and out != "-":
        Path(out).write_text(json.dumps({"device": str(device), "device_name": name, "torch": torch.__version__,
                                         "steps": args.steps, "smoke": args.smoke, "rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
