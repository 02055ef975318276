"""A run's metric series, downsampled in the database: per bucket of iterations its min, max and
last value, so a plot of ``max_points`` points still shows every spike (a mean, or every k-th
point, would hide a one-iteration divergence)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from sqlalchemy import and_, func, select

from server.db import Database
from server.models import MetricPoint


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


def metric_series(db: Database, run_id: int, names: Sequence[str] | None, max_points: int) -> list[Series]:
    mp = MetricPoint
    where = [mp.run_id == run_id] + ([mp.name.in_(list(names))] if names else [])
    out = []
    with db.read() as s:
        stats = s.execute(select(mp.name, func.count(), func.min(mp.iteration), func.max(mp.iteration))
                          .where(*where).group_by(mp.name).order_by(mp.name)).all()
        for name, count, first, last in stats:
            if count <= max_points:
                rows = s.execute(select(mp.iteration, mp.value).where(mp.run_id == run_id, mp.name == name)
                                 .order_by(mp.iteration)).all()
                its = [r[0] for r in rows]
                vals = [r[1] for r in rows]
                out.append(Series(name, count, False, its, vals, vals, vals))
                continue
            width = bucket_width(first, last, max_points)
            bucket = ((mp.iteration - first) // width).label("bucket")  # integer division
            agg = (select(bucket, func.min(mp.value).label("lo"), func.max(mp.value).label("hi"),
                          func.max(mp.iteration).label("last_it"))
                   .where(mp.run_id == run_id, mp.name == name).group_by(bucket).subquery())
            rows = s.execute(select(agg.c.last_it, mp.value, agg.c.lo, agg.c.hi)
                             .join(mp, and_(mp.run_id == run_id, mp.name == name, mp.iteration == agg.c.last_it))
                             .order_by(agg.c.last_it)).all()
            out.append(Series(name, count, True, [r[0] for r in rows], [r[1] for r in rows], [r[2] for r in rows],
                              [r[3] for r in rows]))
    return out
