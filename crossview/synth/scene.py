"""Scene content: an articulated subject that moves, and a textured room with distractors.

World frame: meters, z up, the floor is ``z = 0``. The subject is a four-legged animal about
1 m long (torso, neck, head, two-segment limbs, a three-segment tail), built from ellipsoids
and capsules posed by joint angles that are smooth, periodic functions of the frame index
(period :data:`MOTION_PERIOD` frames, phases and amplitudes drawn from the seed). Because the
motion is periodic, the box over one period bounds the subject in every frame, so the ROI and
the cameras do not depend on how many frames are written.

The room is an axis-aligned box (floor, four walls, ceiling) with distractor objects standing
against the walls, outside every camera's view of the subject (see :func:`place_distractors`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from crossview.synth.shapes import Box, Capsule, Cylinder, Ellipsoid, Sphere

MOTION_PERIOD = 48  # frames; every joint angle repeats with this period
FLOOR_CLEARANCE = 0.02  # m between the subject's lowest point and the floor, so the floor never cuts it
ROI_MARGIN = 0.05  # m added on every side of the subject's motion envelope

# Body plan in the body frame (x forward, y left, z up), meters. About 1 m nose to rump, plus tail.
TORSO_AXES = (0.30, 0.14, 0.13)
HEAD_AXES = (0.11, 0.085, 0.085)
NECK_LENGTH, NECK_RADIUS = 0.14, 0.05
UPPER_LIMB, LOWER_LIMB, LIMB_RADIUS = 0.19, 0.19, 0.04
TAIL_SEGMENTS, TAIL_LENGTH, TAIL_RADIUS = 3, 0.14, 0.025
HIP_HEIGHT = 0.45
# Shoulders and hips: (x, y) in the body frame, and the gait phase of each leg (diagonal pairs).
LIMB_ROOTS = (((0.20, 0.09), 0.0), ((0.20, -0.09), np.pi), ((-0.20, 0.09), np.pi), ((-0.20, -0.09), 0.0))


def rotation_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclass(frozen=True)
class Motion:
    """Seeded phases and amplitudes of the subject's joint angles (radians, meters)."""

    heading: float
    phases: np.ndarray  # one per degree of freedom, see Subject.pose
    amplitudes: np.ndarray

    @classmethod
    def from_seed(cls, rng: np.random.Generator) -> "Motion":
        return cls(heading=float(rng.uniform(0, 2 * np.pi)),
                   phases=rng.uniform(0, 2 * np.pi, size=12),
                   amplitudes=rng.uniform(0.7, 1.3, size=12))


@dataclass(frozen=True)
class Pose:
    """The subject's primitives in one frame, in world coordinates, and its body frame."""

    parts: tuple  # Ellipsoid | Capsule, in world coordinates
    root: np.ndarray  # body-frame origin in world
    rotation: np.ndarray  # body-to-world rotation

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        los, his = zip(*(p.bounds() for p in self.parts))
        return np.min(los, axis=0), np.max(his, axis=0)

    def inside(self, points: np.ndarray) -> np.ndarray:
        occupied = np.zeros(len(points), dtype=bool)
        for part in self.parts:
            occupied |= part.inside(points)
        return occupied

    def to_body(self, points: np.ndarray) -> np.ndarray:
        """World points in the body frame (the subject's texture moves with it)."""
        return (points - self.root) @ self.rotation


class Subject:
    """The articulated animal. ``pose(frame)`` places it for one frame."""

    def __init__(self, motion: Motion, center_xy: np.ndarray = np.zeros(2)):
        self.motion = motion
        self.center_xy = np.asarray(center_xy, dtype=np.float64)

    def _angles(self, frame: int) -> np.ndarray:
        # Degree of freedom k oscillates at harmonic 1 or 2 of the motion period.
        theta = 2 * np.pi * frame / MOTION_PERIOD
        harmonic = np.array([1, 1, 1, 2, 1, 1, 2, 1, 1, 1, 1, 2])
        return self.motion.amplitudes * np.sin(harmonic * theta + self.motion.phases)

    def pose(self, frame: int) -> Pose:
        a = self._angles(frame)
        gait = 2 * np.pi * frame / MOTION_PERIOD * 2  # two strides per period
        # Root: small sway on the floor, a turn of the heading, a slight pitch of the torso.
        yaw = self.motion.heading + 0.35 * a[0]
        pitch = 0.10 * a[3]
        body = rotation_z(yaw) @ rotation_y(pitch)
        root = np.array([*(self.center_xy + 0.08 * a[1:3]), HIP_HEIGHT])

        def world(p) -> np.ndarray:
            return root + body @ np.asarray(p, dtype=np.float64)

        parts: list = [Ellipsoid(root.copy(), np.array(TORSO_AXES), body)]

        # Neck and head: the neck rises forward from the chest; the head turns and nods.
        neck_base = np.array([TORSO_AXES[0] * 0.8, 0.0, 0.05])
        head_turn = rotation_z(0.45 * a[4]) @ rotation_y(-0.5 + 0.25 * a[5])
        neck_tip = neck_base + head_turn @ np.array([NECK_LENGTH, 0.0, 0.0])
        head_local = rotation_z(0.45 * a[4]) @ rotation_y(0.2 * a[6])
        head_center = neck_tip + head_local @ np.array([0.7 * HEAD_AXES[0], 0.0, 0.02])
        head_rot = body @ head_local
        parts.append(Capsule(world(neck_base), world(neck_tip), NECK_RADIUS))
        parts.append(Ellipsoid(world(head_center), np.array(HEAD_AXES), head_rot))

        # Limbs: the hip swings the upper segment fore and aft, the knee bends the lower one.
        for (x, y), phase in LIMB_ROOTS:
            swing = 0.45 * self.motion.amplitudes[7] * np.sin(gait + phase)
            knee = 0.35 + 0.3 * np.sin(gait + phase + self.motion.phases[8])
            hip = np.array([x, y, -0.03])
            knee_pt = hip + rotation_y(swing) @ np.array([0.0, 0.0, -UPPER_LIMB])
            foot = knee_pt + rotation_y(swing - knee * np.sign(x)) @ np.array([0.0, 0.0, -LOWER_LIMB])
            parts.append(Capsule(world(hip), world(knee_pt), LIMB_RADIUS))
            parts.append(Capsule(world(knee_pt), world(foot), LIMB_RADIUS * 0.85))

        # Tail: a chain that curls up and wags; each segment adds a bend.
        joint = np.array([-TORSO_AXES[0] * 0.9, 0.0, 0.04])
        direction = rotation_y(0.6) @ np.array([-1.0, 0.0, 0.0])
        for i in range(TAIL_SEGMENTS):
            bend = rotation_z(0.5 * a[9] * np.sin(gait * 0.5 + i * 0.9)) @ rotation_y(0.15 + 0.2 * a[10])
            direction = bend @ direction
            tip = joint + TAIL_LENGTH * direction
            parts.append(Capsule(world(joint), world(tip), TAIL_RADIUS * (1.0 - 0.15 * i)))
            joint = tip

        # Rest the subject just above the floor: its exact lowest point goes to FLOOR_CLEARANCE.
        lowest = min(p.bounds()[0][2] for p in parts)
        lift = np.array([0.0, 0.0, FLOOR_CLEARANCE - lowest])
        return Pose(tuple(_shifted(p, lift) for p in parts), root + lift, body)

    def motion_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Exact box over every integer frame (the motion repeats every MOTION_PERIOD frames)."""
        boxes = [self.pose(f).bounds() for f in range(MOTION_PERIOD)]
        return np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)


def _shifted(part, offset: np.ndarray):
    if isinstance(part, Ellipsoid):
        return Ellipsoid(part.center + offset, part.axes, part.rotation)
    return Capsule(part.a + offset, part.b + offset, part.radius)


# ----------------------------------------------------------------------------- the room
@dataclass(frozen=True)
class Room:
    """The interior of ``[lo, hi]`` (floor at z = 0) and distractor objects on its floor."""

    lo: np.ndarray
    hi: np.ndarray
    distractors: tuple  # Box | Cylinder | Sphere
    distractor_colors: tuple[int, ...]  # palette index of each distractor


def place_distractors(rng: np.random.Generator, center_xy: np.ndarray, clear_radius: float,
                      half_size: float, count: int = 5) -> tuple[tuple, tuple[int, ...]]:
    """Boxes, cylinders and spheres on the floor whose footprints lie outside ``clear_radius``.

    Why that guarantees exact silhouettes: every camera center and the whole ROI lie in the
    vertical cylinder of radius ``clear_radius`` around ``center_xy``, hence so does the convex
    hull of each camera and the ROI, which holds every ray from a camera to the subject. An object
    entirely outside that cylinder can therefore never occlude the subject.
    """
    shapes, colors, footprints = [], [], []
    attempts = 0
    while len(shapes) < count and attempts < 200:
        attempts += 1
        kind = rng.integers(3)
        size = rng.uniform(0.2, 0.45)
        # Radius of a circle around the footprint: half-diagonal for boxes, the radius otherwise.
        footprint = size * np.sqrt(2) if kind == 0 else size
        rho = rng.uniform(clear_radius + footprint + 0.05, half_size - footprint - 0.05) \
            if half_size - footprint - 0.05 > clear_radius + footprint + 0.05 else None
        if rho is None:
            continue
        angle = rng.uniform(0, 2 * np.pi)
        xy = center_xy + rho * np.array([np.cos(angle), np.sin(angle)])
        if any(np.linalg.norm(xy - other) < footprint + r + 0.05 for other, r in footprints):
            continue
        if kind == 0:
            height = rng.uniform(0.3, 1.2)
            shapes.append(Box(np.array([xy[0] - size, xy[1] - size, 0.0]), np.array([xy[0] + size, xy[1] + size, height])))
        elif kind == 1:
            shapes.append(Cylinder(np.array([xy[0], xy[1], 0.0]), size, rng.uniform(0.4, 1.5)))
        else:
            shapes.append(Sphere(np.array([xy[0], xy[1], size]), size))
        colors.append(int(rng.integers(6)))
        footprints.append((xy, footprint))
    return tuple(shapes), tuple(colors)


def make_room(rng: np.random.Generator, center_xy: np.ndarray, camera_centers: np.ndarray,
              roi_lo: np.ndarray, roi_hi: np.ndarray) -> Room:
    """A room around the rig: walls beyond every camera, a ceiling above them, distractors between."""
    horizontal = np.linalg.norm(camera_centers[:, :2] - center_xy, axis=1)
    roi_corners_xy = np.array([[x, y] for x in (roi_lo[0], roi_hi[0]) for y in (roi_lo[1], roi_hi[1])])
    clear_radius = max(horizontal.max(), np.linalg.norm(roi_corners_xy - center_xy, axis=1).max()) + 0.05
    half_size = clear_radius + 1.3
    height = max(camera_centers[:, 2].max() + 0.5, 2.8)
    distractors, colors = place_distractors(rng, center_xy, clear_radius, half_size)
    lo = np.array([center_xy[0] - half_size, center_xy[1] - half_size, 0.0])
    hi = np.array([center_xy[0] + half_size, center_xy[1] + half_size, height])
    return Room(lo, hi, distractors, colors)
