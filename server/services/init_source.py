"""A run that starts from another run's weights: the spec field ``init: "run:ID"``.

Checked when the comparison is created (:func:`check_init_source`: the run named exists and has a
checkpoint, or the request is refused with 422 naming ``base_spec.init``), and resolved when the
worker that holds the run asks (:func:`resolve_init`, ``POST /api/worker/runs/{run}/init``): to
the source run's latest checkpoint, a blob the worker then fetches by its hash as it fetches a
resume checkpoint. The worker reads only the model's weights from it (crossview/train/warm_start.py).
A file path in ``init`` is the worker's own file; the server does not look at it.
"""
from __future__ import annotations

from typing import Any

from crossview.server.core.domain import Invalid, NotFound
from crossview.server.store.worker_runs import CheckpointRef, WorkerRunStore
from crossview.train.spec import parse_init


def init_run(spec: dict[str, Any]) -> int | None:
    """The run a (validated) spec's ``init`` names, or None (no init, or a file)."""
    value = spec.get("init")
    return parse_init(value).run if isinstance(value, str) else None


def check_init_source(base_spec: dict[str, Any], runs, store: WorkerRunStore) -> None:
    """Refuse a base spec whose ``init`` names a run that does not exist or has no checkpoint."""
    source = init_run(base_spec)
    if source is None:
        return
    try:
        runs.get(source)
    except NotFound:
        problem = f"spec field 'init': run {source} does not exist"
    else:
        if store.latest_checkpoint(source) is not None:
            return
        problem = f"spec field 'init': run {source} has no checkpoint (yet): nothing to start from"
    raise Invalid([{"loc": ["body", "base_spec", "init"], "msg": problem, "type": "spec"}])


def resolve_init(run_id: int, runs, store: WorkerRunStore) -> CheckpointRef:
    """The checkpoint run ``run_id`` starts from: the latest of the run its spec's ``init`` names.
    NotFound (naming the field) when it names none, or that run is gone or has no checkpoint."""
    source = init_run(runs.get(run_id).spec)
    if source is None:
        raise NotFound(f"run {run_id}: its spec field 'init' names no run of the service")
    try:
        runs.get(source)
    except NotFound:
        raise NotFound(f"spec field 'init': run {source} does not exist") from None
    checkpoint = store.latest_checkpoint(source)
    if checkpoint is None:
        raise NotFound(f"spec field 'init': run {source} has no checkpoint")
    return checkpoint
