"""The learning-rate schedule: a pure function of the spec and the iteration (nanoGPT style)."""
from __future__ import annotations

import math

# "step" schedule: the rate drops by STEP_FACTOR at each of these fractions of the post-warmup run.
STEP_MILESTONES = (2 / 3, 8 / 9)
STEP_FACTOR = 0.1


def lr_at(spec, iteration: int) -> float:
    """Learning rate of step ``iteration`` of a run of ``spec.iterations`` steps.

    Steps are counted from 1 (the loop runs ``iteration = 1 .. iterations``, and a checkpoint's
    iteration is the number of steps done); ``iteration = 0`` is accepted and gives the rate
    before the first step. ``spec`` needs ``lr``, ``lr_schedule``, ``warmup_iterations`` and
    ``iterations``.

    Linear warmup: ``lr * iteration / warmup`` for ``iteration <= warmup``, reaching ``lr`` at
    the last warmup step. After it, with ``progress = (iteration - warmup - 1) / (iterations -
    warmup)`` running from 0 at the first post-warmup step to just under 1 at the last:

    - ``constant``: ``lr``;
    - ``cosine``: ``lr * (1 + cos(pi * progress)) / 2`` (the last step is small, not zero: no
      step is wasted at rate 0);
    - ``step``: ``lr``, times 0.1 from 2/3 of the post-warmup run, times 0.01 from 8/9.
    """
    if not isinstance(iteration, int) or isinstance(iteration, bool) or iteration < 0:
        raise ValueError(f"lr_at: 'iteration' must be an integer >= 0, got {iteration!r}")
    base = float(spec.lr)
    warmup = int(spec.warmup_iterations)
    if iteration <= warmup and warmup > 0:
        return base * iteration / warmup
    if spec.lr_schedule == "constant":
        return base
    span = max(1, spec.iterations - warmup)
    progress = min(1.0, max(0.0, (iteration - warmup - 1) / span))
    if spec.lr_schedule == "cosine":
        return base * 0.5 * (1.0 + math.cos(math.pi * progress))
    if spec.lr_schedule == "step":
        drops = sum(progress >= m for m in STEP_MILESTONES)
        return base * STEP_FACTOR**drops
    raise ValueError(f"lr_at: unknown 'lr_schedule' {spec.lr_schedule!r}")
