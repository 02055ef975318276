"""The offline wiring of the training loop: callbacks write files into one run folder.

    <out>/spec.json        the resolved spec (labeled cameras made explicit)
    <out>/metrics.jsonl    one JSON line per iteration (losses) and per evaluation (metrics)
    <out>/run.rrd          the rerun recording (valid while the run is going)
    <out>/checkpoint.pt    the latest checkpoint (atomic writes)
    <out>/result.json      final metrics, per-camera metrics, timing
"""
from __future__ import annotations

import json
import time
import uuid
from pathlib import Path

from crossview.formats.rig_folder import RigFolder, write_json_atomic
from crossview.recording import RunRecorder, ViewLog
from crossview.train.checkpoint import load_checkpoint, save_checkpoint
from crossview.train.data import load_rig_data
from crossview.train.loop import Callbacks, TrainResult, prepare_priors, train
from crossview.train.spec import ExperimentSpec, resolve_labeled_cameras, save_spec


def resolve_spec(spec: ExperimentSpec) -> ExperimentSpec:
    """Make the labeled cameras explicit (a count is drawn by seed from the pool)."""
    rig = RigFolder.open(spec.rig).rig
    labeled = resolve_labeled_cameras(spec, rig.names)
    return spec.model_copy(update={"labeled_cameras": labeled, "labeled_count": None})


class _Progress:
    """A tqdm bar with iteration, losses and ETA (stderr), or nothing when quiet or when stderr is
    not a terminal."""

    def __init__(self, total: int, desc: str, enabled: bool):
        self.bar = None
        if enabled:
            from tqdm import tqdm

            # disable=None: no bar when stderr is not a terminal (a log file, a pipe, a worker's log).
            bar = tqdm(total=total, desc=desc, unit="it", dynamic_ncols=True, disable=None)
            self.bar = None if bar.disable else bar

    def __call__(self, iteration: int, total: int, losses: dict) -> None:
        if self.bar is None:
            return
        self.bar.n = iteration
        self.bar.set_postfix({k.split("/")[-1]: f"{v:.4f}" for k, v in losses.items() if k.startswith("loss/")},
                             refresh=False)
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run_offline(spec: ExperimentSpec, out: str | Path, *, resume: bool = False, progress: bool = True,
                run_id: str | None = None) -> TrainResult:
    """Train ``spec`` into the folder ``out`` (see module docstring). ``resume`` continues
    from ``out/checkpoint.pt`` when it exists."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    spec = resolve_spec(spec)
    checkpoint_path = out / "checkpoint.pt"
    resume_state = load_checkpoint(checkpoint_path) if resume and checkpoint_path.exists() else None
    save_spec(spec, out / "spec.json")
    run_id = run_id or (resume_state or {}).get("extra", {}).get("run_id") or uuid.uuid4().hex[:12]

    started = time.time()
    data, eval_set = load_rig_data(spec.rig, spec.labeled_cameras, size=spec.input_size,
                                   frames=spec.frames, crop_margin=spec.crop_margin,
                                   crop_mode=spec.crop_mode)
    log_mode = "a" if resume_state is not None else "w"
    # A resumed run appends to its recording under the same recording id.
    rrd_path = out / "run.rrd" if resume_state is None else out / f"run.resumed-{resume_state['iteration']}.rrd"
    bar = _Progress(spec.iterations, f"{spec.method} L{len(spec.labeled_cameras)}", progress)
    boot_bar = None

    def on_bootstrap_progress(iteration: int, total: int, losses: dict) -> None:
        # The prior's no_aug model trains before the run's first iteration (docs/training.md).
        nonlocal boot_bar
        if boot_bar is None:
            boot_bar = _Progress(total, f"bootstrap of the prior ({spec.method} L{len(spec.labeled_cameras)})",
                                 progress)
        boot_bar(iteration, total, losses)
        if iteration == total:
            boot_bar.close()

    # The prior first (prior, cross): it may train the bootstrap model; a resumed run keeps its own.
    priors = prepare_priors(spec, data, resume=resume_state, progress=on_bootstrap_progress)
    with open(out / "metrics.jsonl", log_mode) as metrics_file, RunRecorder(rrd_path, run_id) as recorder:
        recorder.log_rig(data.cameras, data.roi)

        def on_metrics(iteration: int, values: dict) -> None:
            metrics_file.write(json.dumps({"iteration": iteration, **values}) + "\n")
            if iteration % 10 == 0 or any(k.startswith("metric/") for k in values):
                recorder.log_scalars(iteration, values)

        def on_record(iteration: int, views: list[dict]) -> None:
            recorder.log_views(iteration, [ViewLog(**v) for v in views])
            metrics_file.flush()

        def on_checkpoint(iteration: int, state: dict) -> None:
            state = dict(state)
            state["extra"] = {**state.get("extra", {}), "run_id": run_id}
            save_checkpoint(checkpoint_path, **state)

        result = train(spec, data, eval_set,
                       Callbacks(on_metrics=on_metrics, on_record=on_record, on_checkpoint=on_checkpoint,
                                 on_progress=bar), resume=resume_state, priors=priors)
    bar.close()
    summary = {
        "run_id": run_id, "method": spec.method, "labeled_cameras": spec.labeled_cameras,
        "iterations": result.iterations_done, "cancelled": result.cancelled,
        "metrics": result.metrics.get("overall", {}), "per_camera": result.metrics.get("per_camera", {}),
        "seconds_per_iteration": result.seconds_per_iteration,
        "transfer_forward_share": result.transfer_forward_share,
        "wall_seconds": time.time() - started,
        "final_losses": result.losses[-1] if result.losses else {},
    }
    write_json_atomic(out / "result.json", summary)
    return result
