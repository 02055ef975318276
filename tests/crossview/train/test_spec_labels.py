"""The labeled-camera draw: resolve_labeled_cameras keeps rig order, draws by seed from the pool,
nests the draws of growing counts, and names the field of every problem."""
from __future__ import annotations

import pytest

from crossview.train.spec import SpecError, resolve_labeled_cameras
from tests.crossview.train.specs import CAMERAS, make


def test_named_cameras_resolve_in_rig_order():
    spec = make(labeled_cameras=["cam07", "cam02"])
    assert resolve_labeled_cameras(spec, CAMERAS) == ["cam02", "cam07"]


def test_draw_is_deterministic_by_seed_and_respects_pool():
    pool = CAMERAS[:5]
    a = resolve_labeled_cameras(make(labeled_count=3, label_pool=pool, seed=4), CAMERAS)
    b = resolve_labeled_cameras(make(labeled_count=3, label_pool=list(reversed(pool)), seed=4), CAMERAS)
    assert a == b  # same seed, same pool (whatever its order): same draw
    assert len(a) == 3 and set(a) <= set(pool)
    draws = {tuple(resolve_labeled_cameras(make(labeled_count=3, seed=s), CAMERAS)) for s in range(20)}
    assert len(draws) > 5  # the seed matters
    all_cameras = resolve_labeled_cameras(make(labeled_count=len(CAMERAS)), CAMERAS)
    assert all_cameras == CAMERAS


def test_draws_for_growing_counts_are_nested():
    previous: set[str] = set()
    for count in range(1, 6):
        drawn = set(resolve_labeled_cameras(make(labeled_count=count, label_pool=CAMERAS[:5], seed=9), CAMERAS))
        assert len(drawn) == count and previous <= drawn
        previous = drawn


def test_resolve_errors_name_the_field():
    with pytest.raises(SpecError, match="'labeled_cameras'.*cam99"):
        resolve_labeled_cameras(make(labeled_cameras=["cam00", "cam99"]), CAMERAS)
    with pytest.raises(SpecError, match="'label_pool'.*cam42"):
        resolve_labeled_cameras(make(labeled_count=1, label_pool=["cam00", "cam42"]), CAMERAS)
    with pytest.raises(SpecError, match="'labeled_count'"):
        resolve_labeled_cameras(make(labeled_count=4), CAMERAS[:3])

