"""Analytic ray-primitive intersection for the synthetic scenes.

Every shape answers three questions, vectorised over N rays or points (float64 numpy):

- ``intersect(origins (N, 3), dirs (N, 3) unit) -> t (N,)``: distance to the nearest hit in
  front of the origin (``t > 0``), ``inf`` on a miss. Rays start outside every shape (cameras
  never sit inside the subject or a distractor), so the nearest root is the entry point.
- ``normal(points (N, 3)) -> (N, 3)`` unit outward normals at surface points.
- ``inside(points (N, 3)) -> (N,) bool`` exact occupancy (closed set), the ground truth that the
  masks are tested against.
- ``bounds() -> (lo (3,), hi (3,))`` the exact axis-aligned bounding box.

Exactness matters: a mask pixel is foreground iff its center ray hits the subject, and the
tests check that against ``inside`` along the same ray.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Directions with a component this small are treated as parallel to that axis.
PARALLEL_EPS = 1e-12


def _first_positive_root(b: np.ndarray, disc: np.ndarray, a: np.ndarray | float = 1.0) -> np.ndarray:
    """Smallest positive root of ``a t^2 + 2 b t + c = 0`` given ``disc = b^2 - a c``; inf if none."""
    with np.errstate(invalid="ignore", divide="ignore"):
        sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
        near = (-b - sq) / a
        far = (-b + sq) / a
    t = np.where(near > 0, near, np.where(far > 0, far, np.inf))
    return np.where(np.isnan(t), np.inf, t)


@dataclass(frozen=True)
class Ellipsoid:
    """``{p : |Q^T (p - center) / axes| <= 1}``; Q's columns are the local axes in world."""

    center: np.ndarray
    axes: np.ndarray
    rotation: np.ndarray

    def _local(self, points: np.ndarray) -> np.ndarray:
        return ((points - self.center) @ self.rotation) / self.axes

    def intersect(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        # In local coordinates the ellipsoid is the unit sphere; t is unchanged by the affine map.
        o = self._local(origins)
        d = (dirs @ self.rotation) / self.axes
        a = np.einsum("ij,ij->i", d, d)
        b = np.einsum("ij,ij->i", o, d)
        c = np.einsum("ij,ij->i", o, o) - 1.0
        return _first_positive_root(b, b * b - a * c, a)

    def normal(self, points: np.ndarray) -> np.ndarray:
        grad = (self._local(points) / self.axes) @ self.rotation.T
        return grad / np.linalg.norm(grad, axis=-1, keepdims=True)

    def inside(self, points: np.ndarray) -> np.ndarray:
        p = self._local(points)
        return np.einsum("ij,ij->i", p, p) <= 1.0

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        # Support function of an ellipsoid along axis e: |diag(axes) Q^T e|.
        half = np.sqrt(((self.rotation * self.axes) ** 2).sum(axis=1))
        return self.center - half, self.center + half


@dataclass(frozen=True)
class Capsule:
    """Points within ``radius`` of the segment ``a``-``b``."""

    a: np.ndarray
    b: np.ndarray
    radius: float

    def _segment_param(self, points: np.ndarray) -> np.ndarray:
        ab = self.b - self.a
        return np.clip(((points - self.a) @ ab) / (ab @ ab), 0.0, 1.0)

    def intersect(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        ab = self.b - self.a
        abab = ab @ ab
        oa = origins - self.a
        ab_d = dirs @ ab
        ab_oa = oa @ ab
        d_oa = np.einsum("ij,ij->i", dirs, oa)
        oa_oa = np.einsum("ij,ij->i", oa, oa)
        r2 = self.radius ** 2
        # Infinite cylinder around the axis, then keep hits whose axial coordinate lies on the segment.
        qa = abab - ab_d * ab_d
        qb = abab * d_oa - ab_oa * ab_d
        qc = abab * oa_oa - ab_oa * ab_oa - r2 * abab
        with np.errstate(invalid="ignore", divide="ignore"):
            t_side = _first_positive_root(qb, qb * qb - qa * qc, np.where(qa > PARALLEL_EPS, qa, np.nan))
            axial = ab_oa + t_side * ab_d
            t_side = np.where((axial >= 0) & (axial <= abab), t_side, np.inf)
        # End caps are spheres; the nearer valid hit of the three wins.
        t_caps = np.minimum(_sphere_hit(origins, dirs, self.a, r2), _sphere_hit(origins, dirs, self.b, r2))
        return np.minimum(t_side, t_caps)

    def normal(self, points: np.ndarray) -> np.ndarray:
        s = self._segment_param(points)
        axis_point = self.a + s[:, None] * (self.b - self.a)
        n = points - axis_point
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def inside(self, points: np.ndarray) -> np.ndarray:
        s = self._segment_param(points)
        axis_point = self.a + s[:, None] * (self.b - self.a)
        return np.einsum("ij,ij->i", points - axis_point, points - axis_point) <= self.radius ** 2

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return np.minimum(self.a, self.b) - self.radius, np.maximum(self.a, self.b) + self.radius


def _sphere_hit(origins: np.ndarray, dirs: np.ndarray, center: np.ndarray, r2: float) -> np.ndarray:
    oc = origins - center
    b = np.einsum("ij,ij->i", dirs, oc)
    c = np.einsum("ij,ij->i", oc, oc) - r2
    return _first_positive_root(b, b * b - c)


@dataclass(frozen=True)
class Sphere:
    center: np.ndarray
    radius: float

    def intersect(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        return _sphere_hit(origins, dirs, self.center, self.radius ** 2)

    def normal(self, points: np.ndarray) -> np.ndarray:
        n = points - self.center
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def inside(self, points: np.ndarray) -> np.ndarray:
        return np.einsum("ij,ij->i", points - self.center, points - self.center) <= self.radius ** 2

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.center - self.radius, self.center + self.radius


def _slabs(origins: np.ndarray, dirs: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    safe = np.where(np.abs(dirs) < PARALLEL_EPS, PARALLEL_EPS, dirs)
    t1 = (lo - origins) / safe
    t2 = (hi - origins) / safe
    return np.minimum(t1, t2), np.maximum(t1, t2)


@dataclass(frozen=True)
class Box:
    """Axis-aligned solid box ``[lo, hi]``, seen from outside."""

    lo: np.ndarray
    hi: np.ndarray

    def intersect(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        near, far = _slabs(origins, dirs, self.lo, self.hi)
        t_in, t_out = near.max(axis=1), far.min(axis=1)
        return np.where((t_in <= t_out) & (t_in > 0), t_in, np.inf)

    def normal(self, points: np.ndarray) -> np.ndarray:
        # The face is the one the point is closest to (relative to the half extent).
        center, half = (self.lo + self.hi) / 2, (self.hi - self.lo) / 2
        rel = (points - center) / half
        axis = np.abs(rel).argmax(axis=1)
        n = np.zeros_like(points)
        n[np.arange(len(points)), axis] = np.sign(rel[np.arange(len(points)), axis])
        return n

    def inside(self, points: np.ndarray) -> np.ndarray:
        return np.all((points >= self.lo) & (points <= self.hi), axis=1)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.lo.copy(), self.hi.copy()


@dataclass(frozen=True)
class Cylinder:
    """Vertical solid cylinder standing on ``z = base[2]``, of ``radius`` and ``height``."""

    base: np.ndarray
    radius: float
    height: float

    def intersect(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        o = origins[:, :2] - self.base[:2]
        d = dirs[:, :2]
        a = np.einsum("ij,ij->i", d, d)
        b = np.einsum("ij,ij->i", o, d)
        c = np.einsum("ij,ij->i", o, o) - self.radius ** 2
        with np.errstate(invalid="ignore", divide="ignore"):
            t_side = _first_positive_root(b, b * b - a * c, np.where(a > PARALLEL_EPS, a, np.nan))
        z = origins[:, 2] + t_side * dirs[:, 2] - self.base[2]
        t_side = np.where((z >= 0) & (z <= self.height), t_side, np.inf)
        # Top cap (the bottom one rests on the floor and is never seen from above it).
        safe = np.where(np.abs(dirs[:, 2]) < PARALLEL_EPS, PARALLEL_EPS, dirs[:, 2])
        t_top = (self.base[2] + self.height - origins[:, 2]) / safe
        xy = o + t_top[:, None] * d
        t_top = np.where((t_top > 0) & (np.einsum("ij,ij->i", xy, xy) <= self.radius ** 2), t_top, np.inf)
        return np.minimum(t_side, t_top)

    def normal(self, points: np.ndarray) -> np.ndarray:
        rel = points - self.base
        on_top = rel[:, 2] >= self.height - 1e-9
        side = np.concatenate([rel[:, :2], np.zeros((len(points), 1))], axis=1)
        side /= np.maximum(np.linalg.norm(side, axis=1, keepdims=True), 1e-12)
        return np.where(on_top[:, None], np.array([0.0, 0.0, 1.0]), side)

    def inside(self, points: np.ndarray) -> np.ndarray:
        rel = points - self.base
        return (np.einsum("ij,ij->i", rel[:, :2], rel[:, :2]) <= self.radius ** 2) \
            & (rel[:, 2] >= 0) & (rel[:, 2] <= self.height)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        r = np.array([self.radius, self.radius, 0.0])
        return self.base - r, self.base + r + np.array([0.0, 0.0, self.height])


def room_exit(origins: np.ndarray, dirs: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where rays starting inside the box ``[lo, hi]`` leave it.

    Returns ``(t (N,), face (N,) int)``: face ``2 * axis + (0 for the lo wall, 1 for the hi wall)``.
    """
    _, far = _slabs(origins, dirs, lo, hi)
    axis = far.argmin(axis=1)
    t = far[np.arange(len(far)), axis]
    face = 2 * axis + (dirs[np.arange(len(dirs)), axis] > 0)
    return t, face
