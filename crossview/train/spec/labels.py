"""Which cameras of a rig a run's masks train: :func:`resolve_labeled_cameras`."""
from __future__ import annotations

import random
from typing import Sequence

from crossview.train.spec.errors import SpecError
from crossview.train.spec.model import ExperimentSpec


def resolve_labeled_cameras(spec: ExperimentSpec, camera_names: Sequence[str]) -> list[str]:
    """The run's labeled cameras, in rig order.

    ``labeled_cameras`` is taken as given (each must be in the rig). ``labeled_count`` draws
    that many cameras from ``label_pool`` (None = every camera) with ``random.Random(seed)``:
    a fixed shuffle of the pool, of which the first ``labeled_count`` are taken, so the draws
    for growing counts at one seed are nested (2 labeled views are a subset of 3), which keeps a
    Table-1 sweep over labeled-view counts a controlled comparison.
    """
    rig = list(camera_names)
    if spec.labeled_cameras is not None:
        unknown = [c for c in spec.labeled_cameras if c not in rig]
        if unknown:
            raise SpecError(f"spec field 'labeled_cameras': cameras {unknown} are not in the rig {rig}", ["labeled_cameras"])
        chosen = set(spec.labeled_cameras)
    else:
        pool = rig if spec.label_pool is None else list(spec.label_pool)
        unknown = [c for c in pool if c not in rig]
        if unknown:
            raise SpecError(f"spec field 'label_pool': cameras {unknown} are not in the rig {rig}", ["label_pool"])
        if spec.labeled_count > len(pool):
            raise SpecError(
                f"spec field 'labeled_count': cannot draw {spec.labeled_count} cameras from a pool of {len(pool)}",
                ["labeled_count"],
            )
        # Shuffle in rig order, so the draw does not depend on how the pool list was written.
        order = [c for c in rig if c in set(pool)]
        random.Random(spec.seed).shuffle(order)
        chosen = set(order[: spec.labeled_count])
    return [c for c in rig if c in chosen]
