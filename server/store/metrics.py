"""A run's metric series, downsampled: per bucket of iterations its min, max and last value, so
a plot of ``max_points`` points still shows every spike (a mean, or every k-th point, would hide
a one-iteration divergence).

Reading 100,000 points per request costs a scan of them all (hundreds of ms on a loaded 2-core
machine); a plot polls while the run goes. So the series are kept in memory per run
(:class:`MetricCache`, a bounded LRU) and each request reads only what arrived since: per series
the points past its last cached iteration (a range of the (run, name, iteration) key), and the
series' names by a loose scan of the same key (one short query per name). That is exact because
a series' points arrive in iteration order: a worker posts them in order, and a run resumed from
a checkpoint replays iterations whose points are stored already (ignored, issue "Workers").
"""
from __future__ import annotations

import math
import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from sqlalchemy import select

from crossview.server.store.db import Database
from crossview.server.store.models import MetricPoint


@dataclass(frozen=True)
class Series:
    """One metric: ``iteration`` and ``value`` are each bucket's last point; ``min``/``max`` its extremes.
    Not downsampled (``count <= max_points``): one bucket per point, min = max = value."""

    name: str
    count: int
    downsampled: bool
    iteration: list[int]
    value: list[float]
    min: list[float]
    max: list[float]


def bucket_width(first: int, last: int, max_points: int) -> int:
    """Iterations per bucket so that ``first..last`` makes at most ``max_points`` buckets."""
    return max(1, math.ceil((last - first + 1) / max_points))


def downsample(name: str, iterations: np.ndarray, values: np.ndarray, max_points: int) -> Series:
    """Buckets of equal iteration width; each keeps its last point, its min and its max."""
    count = len(iterations)
    if count <= max_points:
        vals = values.tolist()
        return Series(name, count, False, iterations.tolist(), vals, vals, vals)
    width = bucket_width(int(iterations[0]), int(iterations[-1]), max_points)
    buckets = (iterations - iterations[0]) // width
    starts = np.concatenate([[0], np.flatnonzero(np.diff(buckets)) + 1])
    ends = np.concatenate([starts[1:], [count]]) - 1
    with np.errstate(invalid="ignore"):  # a NaN in a bucket makes its min/max NaN, which is what it is
        lo, hi = np.minimum.reduceat(values, starts), np.maximum.reduceat(values, starts)
    return Series(name, count, True, iterations[ends].tolist(), values[ends].tolist(), lo.tolist(), hi.tolist())


@dataclass
class _RunSeries:
    lock: threading.Lock = field(default_factory=threading.Lock)
    iterations: dict[str, np.ndarray] = field(default_factory=dict)
    values: dict[str, np.ndarray] = field(default_factory=dict)


class MetricCache:
    """The metric series of the ``max_runs`` runs read last, refreshed on every read."""

    def __init__(self, max_runs: int = 32):
        self.max_runs = max_runs
        self._runs: OrderedDict[int, _RunSeries] = OrderedDict()
        self._lock = threading.Lock()

    def _entry(self, run_id: int) -> _RunSeries:
        with self._lock:
            entry = self._runs.pop(run_id, None) or _RunSeries()
            self._runs[run_id] = entry
            while len(self._runs) > self.max_runs:
                self._runs.popitem(last=False)
            return entry

    @staticmethod
    def _names(s, run_id: int) -> list[str]:
        """The run's series names: a loose scan of the (run, name, iteration) key, one step per name."""
        mp, names, after = MetricPoint, [], None
        while True:
            query = select(mp.name).where(mp.run_id == run_id).order_by(mp.name).limit(1)
            if after is not None:
                query = query.where(mp.name > after)
            after = s.scalar(query)
            if after is None:
                return names
            names.append(after)

    def series(self, db: Database, run_id: int, names: Sequence[str] | None, max_points: int) -> list[Series]:
        mp = MetricPoint
        entry = self._entry(run_id)
        with entry.lock, db.read() as s:
            wanted = [n for n in self._names(s, run_id) if not names or n in names]
            for name in wanted:
                known = entry.iterations.get(name)
                query = select(mp.iteration, mp.value).where(mp.run_id == run_id, mp.name == name)
                if known is not None and len(known):
                    query = query.where(mp.iteration > int(known[-1]))
                rows = s.execute(query.order_by(mp.iteration)).all()
                if not rows and known is not None:
                    continue
                its = np.fromiter((r[0] for r in rows), np.int64, len(rows))
                vals = np.fromiter((r[1] for r in rows), np.float64, len(rows))
                if known is not None:
                    its, vals = np.concatenate([known, its]), np.concatenate([entry.values[name], vals])
                entry.iterations[name], entry.values[name] = its, vals
            return [downsample(n, entry.iterations[n], entry.values[n], max_points) for n in wanted]


def metric_series(db: Database, run_id: int, names: Sequence[str] | None, max_points: int) -> list[Series]:
    """The series without a cache (each call reads every point)."""
    return MetricCache(max_runs=1).series(db, run_id, names, max_points)


def comparison_series(db: Database, comparison_id: int, names: Sequence[str] | None, max_points: int,
                      run_ids: Sequence[int] | None = None) -> dict[int, list[Series]]:
    """The series of every run of a comparison (or of those of ``run_ids`` in it), downsampled,
    by run id in id order; a run without points maps to ``[]``. :class:`NotFound` for an unknown
    comparison, :class:`Invalid` (located at the ``runs`` query) for run ids not in it.

    Two queries whatever the number of runs: the runs' ids, then their points, joined on the
    comparison and read in the (run, name, iteration) key's order (a range of the primary key per
    run and name, on SQLite and Postgres). Not through :class:`MetricCache`: a comparison's page
    asks once for all its runs, then only for the runs still going."""
    from crossview.server.core.domain import Invalid, NotFound
    from crossview.server.store.models import Comparison, Run

    mp = MetricPoint
    runs = select(Run.id).where(Run.comparison_id == comparison_id).order_by(Run.id)
    points = (select(mp.run_id, mp.name, mp.iteration, mp.value).join(Run, Run.id == mp.run_id)
              .where(Run.comparison_id == comparison_id).order_by(mp.run_id, mp.name, mp.iteration))
    if run_ids is not None:
        runs = runs.where(Run.id.in_(list(run_ids)))
        points = points.where(mp.run_id.in_(list(run_ids)))
    if names:
        points = points.where(mp.name.in_(list(names)))
    with db.read() as s:
        if s.get(Comparison, comparison_id) is None:
            raise NotFound(f"comparison {comparison_id} not found")
        out: dict[int, list[Series]] = {rid: [] for rid in s.scalars(runs)}
        if run_ids is not None and len(out) < len(set(run_ids)):
            strangers = sorted(set(run_ids) - set(out))
            raise Invalid([{"loc": ["query", "runs"], "type": "value_error",
                            "msg": f"runs {strangers} are not in comparison {comparison_id}"}])
        # The DBAPI cursor's own tuples (plain ints, strings and floats on SQLite and Postgres alike):
        # building 20,000 ORM or Core rows took one to two thirds of the read, measured.
        rows = []
        if out:
            result = s.connection().execute(points)
            rows = result.cursor.fetchall()
            result.close()
    if not rows:
        return out
    its = np.fromiter((r[2] for r in rows), np.int64, len(rows))
    vals = np.fromiter((r[3] for r in rows), np.float64, len(rows))
    # A new series starts where the run or the name changes (rows come sorted by both).
    starts = [0] + [i for i in range(1, len(rows)) if rows[i][0] != rows[i - 1][0] or rows[i][1] != rows[i - 1][1]]
    for start, end in zip(starts, starts[1:] + [len(rows)]):
        out[rows[start][0]].append(downsample(rows[start][1], its[start:end], vals[start:end], max_points))
    return out
