"""PLAN_CACHE and PIECE_CACHE (:class:`PlanCache`) used from several threads at once.

``crossview check`` runs targets in threads (crossview/check.py ``in_order``) and a worker may
run threads too; both caches are module-level. What went wrong without a lock, read from the
code and shown below:

* two threads that miss the same key both build it and both insert it: the second insert
  replaces the first's entry but adds its bytes again, so ``_bytes`` overstates the cache for
  good; once it stays above ``max_bytes`` every insert is evicted at once (hit rate 0), and the
  eviction loop can pop an empty dict (KeyError);
* a hit between ``_plans.get(key)`` and ``move_to_end(key)`` races another thread's eviction
  of that key (KeyError); ``hits += 1``, ``_bytes += size`` are read-modify-writes that lose
  updates when threads switch between the read and the write.

The first is deterministic (the build of one thread is held open until the other thread has
missed too) and is tested as such; the others are hammered with a tiny switch interval and the
invariants checked afterwards.
"""
from __future__ import annotations

import sys
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import torch

from crossview.geometry.transfer import PIECE_CACHE, PLAN_CACHE, PlanCache, shape_transfer
from crossview.geometry.transfer.plans import _nbytes
from tests.crossview.geometry.test_transfer_early_exit import ROI_HI, ROI_LO, maps_of, zoomed_rig

ENTRY = 1000  # float64 elements per entry: 8000 bytes


def entry(tag: float) -> tuple[torch.Tensor]:
    return (torch.full((ENTRY,), float(tag), dtype=torch.float64),)


def assert_consistent(cache: PlanCache) -> None:
    entries = list(cache._plans.items())
    assert cache._bytes == sum(_nbytes(plan) for _, plan in entries)
    assert cache._bytes <= cache.max_bytes and len(entries) <= cache.max_entries


def test_two_threads_missing_one_key_build_it_once_and_keep_the_byte_count():
    cache = PlanCache(max_bytes=int(1.5 * ENTRY * 8))
    builds, second_arrived = [], threading.Event()

    def build():
        builds.append(threading.current_thread().name)
        if len(builds) == 1:
            # Hold the first build open until the other thread has missed as well (or 1 s).
            second_arrived.wait(timeout=1.0)
        else:
            second_arrived.set()
        return entry(1)

    start = threading.Barrier(2)

    def worker(_):
        start.wait()
        return cache.get("k", build)

    with ThreadPoolExecutor(2) as pool:
        got = list(pool.map(worker, range(2)))
    assert len(builds) == 1, builds  # the second thread waited for the first's build
    assert got[0] is got[1]
    assert cache.hits + cache.misses == 2 and cache.misses == 1
    assert_consistent(cache)
    # The cache still caches: a new key is kept and hit (with _bytes overstated by a double
    # insert, every insert of an entry was evicted at once).
    other = cache.get("other", lambda: entry(2))
    assert cache.get("other", lambda: entry(3)) is other
    assert_consistent(cache)


def test_hammered_from_threads_the_cache_stays_consistent():
    cache = PlanCache(max_bytes=6 * ENTRY * 8, max_entries=5)
    keys = 12
    calls_per_thread, threads = 3000, 8
    errors, wrong = [], []

    def worker(seed):
        rng = np.random.default_rng(seed)
        try:
            for key in rng.integers(0, keys, calls_per_thread).tolist():
                plan = cache.get(("k", key), lambda key=key: entry(key))
                if float(plan[0][0]) != key:
                    wrong.append(key)
        except Exception as exc:  # noqa: BLE001 - the test reports whatever a race raises
            errors.append(repr(exc))

    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads as often as possible: races show up
    try:
        pool = [threading.Thread(target=worker, args=(s,)) for s in range(threads)]
        for t in pool:
            t.start()
        for t in pool:
            t.join()
    finally:
        sys.setswitchinterval(old)
    assert not errors, errors[:3]
    assert not wrong
    assert cache.hits + cache.misses == threads * calls_per_thread
    assert_consistent(cache)


@pytest.mark.parametrize("method", ["direct", "rectified"])
def test_transfers_in_threads_equal_one_thread_and_build_each_plan_once(method):
    # The module caches as crossview check and a threaded worker use them: shape_transfer on a
    # few camera sets from 4 threads at once, from empty caches.
    target, sources = zoomed_rig(f=60.0)
    cams = [target, *sources]
    sets = [(cams[t], [cams[s] for s in range(4) if s != t][:2]) for t in range(4)]
    maps = maps_of("soft", 2, 0, torch.float64)[0]
    PLAN_CACHE.clear()
    PIECE_CACHE.clear()
    expected = [shape_transfer(t, s, maps, (ROI_LO, ROI_HI), method=method) for t, s in sets]
    plan_misses, piece_misses = PLAN_CACHE.misses, PIECE_CACHE.misses
    PLAN_CACHE.clear()
    PIECE_CACHE.clear()
    work = [j for _ in range(6) for j in range(len(sets))]
    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-5)
    try:
        with ThreadPoolExecutor(4) as pool:
            got = list(pool.map(lambda j: (j, shape_transfer(*sets[j], maps, (ROI_LO, ROI_HI), method=method)), work))
    finally:
        sys.setswitchinterval(old)
    for j, out in got:
        assert torch.equal(out, expected[j])
    # Each plan and piece built once, as in one thread (the waiters count as hits).
    assert PLAN_CACHE.misses == plan_misses and PIECE_CACHE.misses == piece_misses
    assert PLAN_CACHE.hits + PLAN_CACHE.misses == len(work)
    assert_consistent(PLAN_CACHE)
    assert_consistent(PIECE_CACHE)


def test_a_build_that_raises_leaves_the_waiter_to_build_and_the_cache_clean():
    cache = PlanCache()
    first_in, calls = threading.Event(), []

    def build():
        calls.append(1)
        if len(calls) == 1:
            first_in.set()
            second_waiting.wait(timeout=1.0)
            raise RuntimeError("build failed")
        return entry(7)

    second_waiting = threading.Event()

    def failing():
        with pytest.raises(RuntimeError, match="build failed"):
            cache.get("k", build)

    def waiting():
        first_in.wait(timeout=1.0)
        second_waiting.set()  # get waits on the failing build, or comes after it: either way it builds
        return cache.get("k", build)

    with ThreadPoolExecutor(2) as pool:
        a, b = pool.submit(failing), pool.submit(waiting)
        a.result()
        plan = b.result()
    assert float(plan[0][0]) == 7 and len(calls) == 2
    assert not cache._building and cache.get("k", build) is plan
    assert_consistent(cache)
