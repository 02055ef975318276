"""The learning-rate schedule: warmup, then constant, cosine or step, as a pure function."""
from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from crossview.train.schedule import lr_at
from crossview.train.spec import ExperimentSpec


def make(**fields) -> ExperimentSpec:
    return ExperimentSpec(rig="rigs/dome", labeled_count=2, **fields)


# --- lr_at ---------------------------------------------------------------------------------


@pytest.mark.parametrize("schedule", ["constant", "cosine", "step"])
def test_lr_warmup_is_monotone_and_reaches_lr(schedule):
    spec = make(lr=2e-3, warmup_iterations=10, iterations=100, lr_schedule=schedule)
    warm = [lr_at(spec, i) for i in range(0, 11)]
    assert warm[0] == 0.0
    assert all(b > a for a, b in zip(warm, warm[1:]))
    assert warm[-1] == pytest.approx(2e-3)
    after = [lr_at(spec, i) for i in range(11, 101)]
    assert after[0] == pytest.approx(2e-3)  # the first post-warmup step runs at full rate
    assert all(b <= a for a, b in zip(after, after[1:]))
    assert all(lr > 0 for lr in after)  # no step is wasted at rate 0


def test_lr_schedule_endpoints():
    cosine = make(lr=1e-3, warmup_iterations=0, iterations=1000, lr_schedule="cosine")
    assert lr_at(cosine, 1) == pytest.approx(1e-3)
    assert lr_at(cosine, 501) == pytest.approx(0.5e-3)
    assert 0 < lr_at(cosine, 1000) < 1e-8
    constant = make(lr=1e-3, warmup_iterations=5, iterations=50, lr_schedule="constant")
    assert lr_at(constant, 50) == 1e-3
    step = make(lr=1e-3, warmup_iterations=0, iterations=900, lr_schedule="step")
    assert lr_at(step, 600) == pytest.approx(1e-3)
    assert lr_at(step, 601) == pytest.approx(1e-4)
    assert lr_at(step, 900) == pytest.approx(1e-5)
    # Warmup longer than the run still ramps without dividing by zero.
    short = make(lr=1e-3, warmup_iterations=50, iterations=10)
    assert lr_at(short, 10) == pytest.approx(1e-3 * 10 / 50)


def test_lr_at_is_pure_and_checks_iteration():
    """A function of the spec's four fields and the iteration only: no state carried between
    calls, no other field read (a plain object with those four fields gives the same rate)."""
    spec = make()
    first = lr_at(spec, 123)
    others = [lr_at(spec, i) for i in (500, 0, 2000)]
    assert lr_at(spec, 123) == first and first not in others
    plain = SimpleNamespace(lr=spec.lr, lr_schedule=spec.lr_schedule, warmup_iterations=spec.warmup_iterations,
                            iterations=spec.iterations)
    assert lr_at(plain, 123) == first
    # cosine after the 50 warmup steps: lr (1 + cos(pi (123 - 50 - 1) / (2000 - 50))) / 2
    assert first == pytest.approx(1e-3 * 0.5 * (1 + math.cos(math.pi * 72 / 1950)), rel=1e-12)
    with pytest.raises(ValueError, match="'iteration'"):
        lr_at(spec, -1)
    with pytest.raises(ValueError, match="'iteration'"):
        lr_at(spec, 1.5)
