"""``make_scene``: a seeded synthetic rig (cameras, ROI, moving subject, room) and its rig folder."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from crossview.formats.rig_folder import (frame_name, staged_folder, write_class_map, write_image, write_mask,
                                          write_rig_json)
from crossview.geometry import ROI, Rig
from crossview.synth.render import Renderer
from crossview.synth.limits import MAX_CALIB_NOISE, MAX_SIDE, MAX_SUBJECTS, MAX_ZOOM, MIN_SIDE, MIN_ZOOM, RIG_KINDS
from crossview.synth.rigs import make_cameras, perturb_camera
from crossview.synth.scene import ROI_MARGIN, Motion, Pose, Room, Subject, make_room

# Independent random streams, so that e.g. --calib-noise never changes the images.
STREAM_MOTION, STREAM_CAMERAS, STREAM_ROOM, STREAM_CALIB, STREAM_SENSOR, STREAM_CORRUPT = range(6)
# A corrupted mask loses the part of the subject beyond a random line through its centroid, at
# this share of the subject's extent from the centroid (a missed limb, a careless polygon).
CORRUPT_CUT = 0.15
# Several subjects (--subjects): side by side in a row, facing the first one's way, this far
# apart (m, center to center, across the body; a torso is 0.28 m wide). From the side one stands
# in front of the next; each turns and sways on its own, so heads and tails may touch, which
# never matters for the class maps (each pixel is the subject its ray meets first).
GROUP_SPACING = 0.42
CLASS_NAMES = ("animal1", "animal2", "animal3")


def _rng(seed: int, *stream: int) -> np.random.Generator:
    return np.random.default_rng([seed, *stream])


@dataclass(frozen=True, eq=False)
class SynthScene:
    """A synthetic multiview capture. See :func:`make_scene`.

    ``rig`` holds the exact cameras (those the images are rendered with) and the ROI;
    ``written_rig`` is what rig.json says (perturbed when ``calib_noise > 0``);
    ``corrupted``: names of the cameras whose WRITTEN masks are corrupted (:meth:`written_masks`);
    ``others``: the second and third subjects of a scene of several (``subjects`` > 1), each a
    class of its own (``rig.classes``): its masks are class maps (:meth:`render_classes`).
    """

    kind: str
    seed: int
    frames: int
    calib_noise: float
    rig: Rig
    written_rig: Rig
    subject: Subject
    room: Room
    renderer: Renderer
    corrupted: tuple[str, ...] = ()
    others: tuple[Subject, ...] = ()

    @property
    def classes(self) -> tuple[str, ...]:
        """The rig's class names: () for one subject, else one per subject (class k = subject k)."""
        return self.rig.classes

    def poses(self, frame: int) -> tuple[Pose, ...]:
        """Every subject's primitives in ``frame``, class order."""
        frame = self._check_frame(frame)
        return tuple(s.pose(frame) for s in (self.subject, *self.others))

    def render_classes(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """Images ``(n, H, W, 3) uint8`` and class maps ``(n, H, W) uint8`` (z-buffered: each
        pixel the subject its ray meets first, 0 background), one per camera in rig order."""
        poses = self.poses(frame)
        views = [self.renderer.render_classes(cam, poses, _rng(self.seed, STREAM_SENSOR, frame, i))
                 for i, cam in enumerate(self.rig.cameras)]
        return np.stack([v[0] for v in views]), np.stack([v[1] for v in views])

    def written_masks(self, frame: int, masks: np.ndarray) -> np.ndarray:
        """``masks`` (n, H, W) of ``frame`` as the rig folder holds them: the views of
        ``corrupted`` lose the part of their subject beyond a random line (own random stream)."""
        out = masks.copy()
        for i, cam in enumerate(self.rig.cameras):
            if cam.name not in self.corrupted or not masks[i].any():
                continue
            rng = _rng(self.seed, STREAM_CORRUPT, frame, i)
            angle = rng.uniform(0, 2 * np.pi)
            ys, xs = np.nonzero(masks[i])
            cy, cx = ys.mean(), xs.mean()
            extent = max(ys.max() - ys.min(), xs.max() - xs.min()) + 1
            yy, xx = np.mgrid[: masks.shape[1], : masks.shape[2]]
            beyond = (xx - cx) * np.cos(angle) + (yy - cy) * np.sin(angle) > CORRUPT_CUT * extent
            out[i][beyond] = 0  # False of a mask, the background of a class map
        return out

    def _check_frame(self, frame: int) -> int:
        if isinstance(frame, bool) or not isinstance(frame, (int, np.integer)) or not 0 <= frame < self.frames:
            raise ValueError(f"frame: must be an integer in [0, {self.frames}), got {frame!r}")
        return int(frame)

    def pose(self, frame: int) -> Pose:
        """The subject's primitives in ``frame`` (world coordinates); of several subjects, all
        their primitives as one (occupancy and casts of the union)."""
        if self.others:
            poses = self.poses(frame)
            return Pose(tuple(p for pose in poses for p in pose.parts), poses[0].root, poses[0].rotation)
        return self.subject.pose(self._check_frame(frame))

    def render(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """Images ``(n, H, W, 3) uint8`` and masks ``(n, H, W) bool``, one per camera in rig order
        (several subjects: the union of the classes)."""
        if self.others:
            images, labels = self.render_classes(frame)
            return images, labels > 0
        pose = self.pose(frame)
        views = [self.renderer.render_view(cam, pose, _rng(self.seed, STREAM_SENSOR, frame, i))
                 for i, cam in enumerate(self.rig.cameras)]
        return np.stack([v[0] for v in views]), np.stack([v[1] for v in views])

    def inside(self, points: np.ndarray, frame: int) -> np.ndarray:
        """Exact occupancy of the subject in ``frame``: points ``(N, 3)`` -> ``(N,) bool``."""
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points: expected shape (N, 3), got {points.shape}")
        return self.pose(frame).inside(points)

    def cast(self, origins: np.ndarray, dirs: np.ndarray, frame: int) -> np.ndarray:
        """Distance along unit rays ``(N, 3)`` to the subject in ``frame`` (inf on a miss)."""
        dirs = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
        dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
        origins = np.broadcast_to(np.asarray(origins, dtype=np.float64), dirs.shape)
        return Renderer.cast_subject(self.pose(frame), origins, dirs)[0]

    def write(self, out_dir: str | Path, *, force: bool = False,
              progress: Callable[[str], None] | None = None) -> Path:
        """Write the rig folder (docs/architecture.md): rig.json, images/<camera>/<frame>.png, masks/... .

        Refuses a non-empty ``out_dir`` unless ``force``. Everything is written to a temporary
        sibling folder that is renamed at the end, so a failed run leaves nothing half-written.
        """
        out = Path(out_dir)
        if out.exists() and not out.is_dir():
            raise ValueError(f"out_dir: {out} exists and is not a folder")
        if out.is_dir() and any(out.iterdir()) and not force:
            raise ValueError(f"out_dir: {out} is not empty (pass force=True to replace it)")
        with staged_folder(out) as tmp:
            write_rig_json(self.written_rig, tmp)
            for frame in range(self.frames):
                images, masks = self.render_classes(frame) if self.others else self.render(frame)
                masks = self.written_masks(frame, masks)
                for cam, image, mask in zip(self.rig.cameras, images, masks):
                    write_image(tmp / "images" / cam.name / f"{frame_name(frame)}.png", image)
                    if self.others:
                        write_class_map(tmp, cam.name, frame, mask, self.classes)
                    else:
                        write_mask(tmp / "masks" / cam.name / f"{frame_name(frame)}.png", mask)
                if progress is not None:
                    progress(f"frame {frame + 1}/{self.frames}: {len(self.rig)} views, "
                             f"foreground {(masks > 0).mean():.1%} of pixels")
        return out


def _check_int(name: str, value, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name}: must be an integer, got {value!r}")
    if value < low or (high is not None and value > high):
        bound = f"in [{low}, {high}]" if high is not None else f">= {low}"
        raise ValueError(f"{name}: must be {bound}, got {value}")
    return int(value)


def make_scene(rig: str = "dome", cameras: int = 8, frames: int = 2, size: tuple[int, int] = (160, 120),
               seed: int = 0, calib_noise: float = 0.0, zoom: float = 1.0,
               corrupt_masks: int = 0, subjects: int = 1) -> SynthScene:
    """A seeded synthetic capture.

    rig: ``"dome"`` | ``"ring"`` | ``"handheld"`` (see :mod:`crossview.synth.rigs`).
    cameras: number of views (>= 1), named cam00, cam01, ...
    frames: number of frames (>= 1), 0 .. frames - 1.
    size: ``(width, height)`` in pixels, each in [16, 8192].
    seed: >= 0; the same seed gives the same scene, byte for byte.
    calib_noise: SIGMA >= 0: each written camera is rotated by SIGMA degrees and moved by SIGMA
        percent of its distance to the ROI center (:func:`crossview.synth.rigs.perturb_camera`);
        the images always use the exact cameras.
    zoom: every camera's focal length times the one that fits the ROI in its image (default 1:
        the whole ROI, and so the whole subject, is in every view). Above 1 the ROI's projection
        reaches past the image and the subject fills a large part of the view and touches or
        leaves its border, as on a lab rig framed tight on its subject. Changes no random draw.
    corrupt_masks: how many cameras (drawn by the seed, own random stream) get corrupted
        WRITTEN masks: each loses the part of its subject beyond a random line through the
        mask's centroid (:meth:`SynthScene.written_masks`); ``render`` stays exact.
    subjects: 1 (default: today's scene, byte for byte) to 3 animals, each a class of its own
        (rig.json ``classes``: animal1, animal2, animal3), side by side so that they occlude
        each other (GROUP_SPACING); the masks are class maps.
    """
    if rig not in RIG_KINDS:
        raise ValueError(f"rig: unknown rig kind {rig!r} (choose from {', '.join(RIG_KINDS)})")
    cameras = _check_int("cameras", cameras, 1, 999)
    frames = _check_int("frames", frames, 1)
    seed = _check_int("seed", seed, 0)
    try:
        width, height = size
    except (TypeError, ValueError):
        raise ValueError(f"size: expected (width, height), got {size!r}") from None
    width = _check_int("size", width, MIN_SIDE, MAX_SIDE)
    height = _check_int("size", height, MIN_SIDE, MAX_SIDE)
    if isinstance(calib_noise, bool) or not isinstance(calib_noise, (int, float, np.floating)) \
            or not math.isfinite(calib_noise) or not 0 <= calib_noise <= MAX_CALIB_NOISE:
        raise ValueError(f"calib_noise: must be a number in [0, {MAX_CALIB_NOISE:g}], got {calib_noise!r}")
    corrupt_masks = _check_int("corrupt_masks", corrupt_masks, 0, cameras)
    subjects = _check_int("subjects", subjects, 1, MAX_SUBJECTS)
    if isinstance(zoom, bool) or not isinstance(zoom, (int, float, np.floating)) \
            or not math.isfinite(zoom) or not MIN_ZOOM <= zoom <= MAX_ZOOM:
        raise ValueError(f"zoom: must be a number in [{MIN_ZOOM:g}, {MAX_ZOOM:g}], got {zoom!r}")

    subject = Subject(Motion.from_seed(_rng(seed, STREAM_MOTION)))
    others: tuple[Subject, ...] = ()
    if subjects > 1:
        # Own streams (STREAM_MOTION, i): the first subject moves as it does alone, only placed;
        # the others share its heading, so that they stand side by side.
        first = Motion.from_seed(_rng(seed, STREAM_MOTION))
        motions = [first] + [dataclasses.replace(Motion.from_seed(_rng(seed, STREAM_MOTION, i)), heading=first.heading)
                             for i in range(1, subjects)]
        across = np.array([-np.sin(first.heading), np.cos(first.heading)])
        offsets = (np.arange(subjects) - (subjects - 1) / 2) * GROUP_SPACING
        group = [Subject(m, o * across) for m, o in zip(motions, offsets)]
        subject, others = group[0], tuple(group[1:])
    bounds = [s.motion_bounds() for s in (subject, *others)]
    lo, hi = np.min([b[0] for b in bounds], axis=0), np.max([b[1] for b in bounds], axis=0)
    # The margin stops at the floor: nothing of the subject is below it (FLOOR_CLEARANCE).
    roi = ROI(np.maximum(lo - ROI_MARGIN, [-np.inf, -np.inf, 0.0]), hi + ROI_MARGIN)
    cams = make_cameras(rig, cameras, roi, (width, height), _rng(seed, STREAM_CAMERAS, RIG_KINDS.index(rig)),
                        zoom=float(zoom))
    room_rng = _rng(seed, STREAM_ROOM)
    room = make_room(room_rng, np.zeros(2) if others else subject.center_xy, np.array([c.center for c in cams]),
                     roi.min, roi.max)
    renderer = Renderer(room, room_rng)
    name = f"synth-{rig}-s{seed}" + (f"-z{zoom:g}" if zoom != 1 else "") + (f"-k{subjects}" if others else "")
    classes = CLASS_NAMES[:subjects] if others else ()
    exact = Rig(name, cams, roi, classes)
    target = (roi.min + roi.max) / 2
    calib_rng = _rng(seed, STREAM_CALIB)
    written = exact if calib_noise == 0 else \
        Rig(name, tuple(perturb_camera(c, float(calib_noise), target, calib_rng) for c in cams), roi, classes)
    picked = _rng(seed, STREAM_CORRUPT).choice(cameras, size=corrupt_masks, replace=False) if corrupt_masks else []
    corrupted = tuple(exact.cameras[int(i)].name for i in sorted(picked))
    return SynthScene(rig, seed, frames, float(calib_noise), exact, written, subject, room, renderer, corrupted,
                      others)
