"""Helpers of the training tests: a tiny spec on the test rig, its data, and a run with its
priors prepared as the offline runner does (prepare_priors, then train)."""
from __future__ import annotations

from pathlib import Path

from crossview.train.data import load_rig_data
from crossview.train.loop import prepare_priors, train
from crossview.train.spec import ExperimentSpec

SIZE = 48
DATA = Path(__file__).parent / "data"


def write_rig(out: Path) -> Path:
    """The tiny synthetic rig of these tests: a dome of 6 cameras, 2 frames at 96 x 72."""
    from crossview.synth import make_scene

    make_scene(rig="dome", cameras=6, frames=2, size=(96, 72), seed=3).write(out)
    return out


def tiny_spec(rig_dir, **changes) -> ExperimentSpec:
    fields = dict(rig=str(rig_dir), labeled_cameras=["cam00", "cam02", "cam04"], method="cross",
                  preset="tiny", input_size=SIZE, iterations=12, lr=3e-3, warmup_iterations=2,
                  supervised_batch=3, triplet_batch=1, eval_interval=6, log_interval=6, checkpoint_interval=6,
                  record_views=2, bootstrap_iterations=4, device="cpu", seed=1)
    fields.update(changes)
    return ExperimentSpec(**fields)


def load(spec):
    return load_rig_data(spec.rig, spec.labeled_cameras, size=spec.input_size, crop_margin=spec.crop_margin)


def run(spec, data, eval_set, callbacks=None, *, resume=None):
    """One run as crossview.train.offline runs it: the priors first, then the loop."""
    return train(spec, data, eval_set, callbacks, resume=resume, priors=prepare_priors(spec, data, resume=resume))
