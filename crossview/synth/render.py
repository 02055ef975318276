"""Ray casting: exact silhouettes and simply shaded, textured images.

One ray per pixel, through the pixel CENTER (integer coordinates, the Camera convention). The
mask is foreground iff that ray hits the subject; the color is the nearest surface's procedural
texture, shaded Lambert + ambient under one directional light, plus a little sensor noise.

Textures share one seeded palette between the subject and the room, so color alone does not
segment the subject: its bands reuse the floor's and the walls' colors.
"""
from __future__ import annotations

import colorsys

import numpy as np

from crossview.geometry import Camera
from crossview.synth.scene import Pose, Room
from crossview.synth.shapes import room_exit

PALETTE_SIZE = 6
AMBIENT, DIFFUSE = 0.35, 0.65
LIGHT = np.array([0.4, 0.25, 1.0]) / np.linalg.norm([0.4, 0.25, 1.0])  # toward the light
SENSOR_NOISE = 1.5  # standard deviation, 8-bit levels
# Palette indices: which surfaces reuse which colors (the subject shares 0 with the floor, 2 with the walls).
FLOOR_COLORS, WALL_COLORS, CEILING_COLOR, SUBJECT_COLORS = (0, 1), (2, 3, 1), 4, (0, 2, 5)
# The bands of each subject of a scene of several (class k wears entry k - 1; the first is
# SUBJECT_COLORS): other combinations of the same palette, so a class is told by its pattern of
# colours, not by a colour that nothing else in the room has.
CLASS_COLORS = (SUBJECT_COLORS, (1, 4, 3), (5, 3, 0))


def make_palette(rng: np.random.Generator) -> np.ndarray:
    """(PALETTE_SIZE, 3) RGB in [0, 1]: evenly spread hues from a random start, mid saturation."""
    start = rng.uniform()
    colors = []
    for k in range(PALETTE_SIZE):
        hue = (start + k / PALETTE_SIZE + rng.uniform(-0.04, 0.04)) % 1.0
        colors.append(colorsys.hsv_to_rgb(hue, rng.uniform(0.35, 0.7), rng.uniform(0.5, 0.9)))
    return np.array(colors)


class Noise:
    """Smooth pseudo-random field in [-1, 1]: a mean of seeded plane waves (wavelengths 0.1-0.6 m)."""

    def __init__(self, rng: np.random.Generator, waves: int = 6):
        direction = rng.normal(size=(waves, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        self.frequencies = direction * (2 * np.pi / rng.uniform(0.1, 0.6, size=(waves, 1)))
        self.phases = rng.uniform(0, 2 * np.pi, waves)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        return np.sin(points @ self.frequencies.T + self.phases).mean(axis=1)


def _bands(coordinate: np.ndarray, width: float, colors: tuple[int, ...]) -> np.ndarray:
    return np.asarray(colors)[np.floor(coordinate / width).astype(np.int64) % len(colors)]


class Renderer:
    """Casts the rays of a rig's cameras through a room and a posed subject."""

    def __init__(self, room: Room, rng: np.random.Generator):
        self.room = room
        self.palette = make_palette(rng)
        self.pattern_noise = Noise(rng)
        self.shade_noise = Noise(rng)
        self._views: dict[int, tuple] = {}

    # ------------------------------------------------------------------ per-camera cache
    def _view(self, camera: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(dirs (H*W, 3), t_background (H*W,), background color (H*W, 3))`` of a camera.

        The room and the distractors never move, so each camera's background is cast and shaded
        once; a frame then only casts the rays near the subject.
        """
        key = id(camera)
        if key not in self._views:
            _, dirs = camera.ray(camera.pixel_grid().reshape(-1, 2))
            dirs = np.ascontiguousarray(dirs)
            origin = camera.center
            t, surface = self.cast_background(origin, dirs)
            points = origin + t[:, None] * dirs
            albedo = self._room_albedo(points, surface)
            normals = self._room_normals(points, dirs, surface)
            color = self._shade(albedo, normals, dirs, 0.85 + 0.15 * self.shade_noise(points))
            # Keep the camera itself alive so that its id stays unique while cached.
            self._views[key] = (camera, dirs, t, color)
        return self._views[key][1:]

    def rays(self, camera: Camera) -> np.ndarray:
        """(H*W, 3) unit world directions through pixel centers, row-major."""
        return self._view(camera)[0]

    # ------------------------------------------------------------------ casting
    @staticmethod
    def cast_subject(pose: Pose, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest subject hit: ``(t (N,), part (N,) int)``, ``t = inf`` and ``part = -1`` on a miss.

        Rays that miss the subject's bounding sphere skip the per-part tests (exact culling: a
        ray that hits a part hits the sphere around all parts).
        """
        origins = np.asarray(origins, dtype=np.float64)
        if origins.ndim == 1 or origins.strides[0] == 0:
            # One camera center for all rays (the render path): the first cull is a mat-vec.
            lo, hi = pose.bounds()
            to_center = (lo + hi) / 2 - origins.reshape(-1, 3)[0]
            radius = np.linalg.norm(hi - lo) / 2
            along = dirs @ to_center
            miss2 = to_center @ to_center - along * along
            candidates = np.nonzero((miss2 <= radius * radius * (1 + 1e-9) + 1e-12) & (along + radius > 0))[0]
        else:
            candidates = _rays_near_box(origins, dirs, *pose.bounds())
        origins = np.broadcast_to(origins, dirs.shape)
        t = np.full(len(dirs), np.inf)
        part = np.full(len(dirs), -1)
        o, d = np.ascontiguousarray(origins[candidates]), dirs[candidates]
        best = np.full(len(candidates), np.inf)
        best_part = np.full(len(candidates), -1)
        for k, shape in enumerate(pose.parts):
            # Second, per-part cull: most candidate rays pass far from any one limb.
            near = _rays_near_box(o, d, *shape.bounds())
            tk = shape.intersect(o[near], d[near])
            closer = tk < best[near]
            best[near[closer]] = tk[closer]
            best_part[near[closer]] = k
        t[candidates], part[candidates] = best, best_part
        return t, part

    def cast_background(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest room surface: ``(t, surface)``; surface 0-5 = room faces, 6 + k = distractor k."""
        origins = np.broadcast_to(origins, dirs.shape)
        t, surface = room_exit(origins, dirs, self.room.lo, self.room.hi)
        for k, shape in enumerate(self.room.distractors):
            tk = shape.intersect(origins, dirs)
            closer = tk < t
            t = np.where(closer, tk, t)
            surface = np.where(closer, 6 + k, surface)
        return t, surface

    # ------------------------------------------------------------------ shading
    def _room_albedo(self, points: np.ndarray, surface: np.ndarray) -> np.ndarray:
        index = np.full(len(points), CEILING_COLOR)
        floor = surface == 4  # axis z, low wall
        checks = np.floor(points[:, 0] / 0.4).astype(np.int64) + np.floor(points[:, 1] / 0.4).astype(np.int64)
        index = np.where(floor, np.asarray(FLOOR_COLORS)[checks % 2], index)
        walls = surface < 4
        along_wall = np.where(surface < 2, points[:, 1], points[:, 0]) + 0.15 * self.pattern_noise(points)
        index = np.where(walls, _bands(along_wall, 0.3, WALL_COLORS), index)
        for k, color in enumerate(self.room.distractor_colors):
            on = surface == 6 + k
            checks = np.floor(points / 0.15).astype(np.int64).sum(axis=1) % 2
            index = np.where(on, np.where(checks == 0, color, (color + 3) % PALETTE_SIZE), index)
        return self.palette[index]

    def _room_normals(self, points: np.ndarray, dirs: np.ndarray, surface: np.ndarray) -> np.ndarray:
        normals = np.zeros_like(points)
        walls = surface < 6
        axis = surface[walls] // 2
        # A room face's normal points into the room, against the ray.
        normals[np.nonzero(walls)[0], axis] = -np.sign(dirs[np.nonzero(walls)[0], axis])
        for k, shape in enumerate(self.room.distractors):
            on = np.nonzero(surface == 6 + k)[0]
            if len(on):
                normals[on] = shape.normal(points[on])
        return normals

    def _subject_albedo(self, pose: Pose, points: np.ndarray, colors: tuple[int, ...] = SUBJECT_COLORS) -> np.ndarray:
        body = pose.to_body(points)
        # Bands across the body (they wrap the limbs too), wobbled by noise so edges are not straight.
        bands = _bands(body[:, 0] + 0.35 * body[:, 2] + 0.05 * self.pattern_noise(body), 0.11, colors)
        return self.palette[bands]

    @staticmethod
    def _shade(albedo: np.ndarray, normals: np.ndarray, dirs: np.ndarray, modulation: np.ndarray) -> np.ndarray:
        facing = np.where(np.einsum("ij,ij->i", normals, dirs)[:, None] > 0, -normals, normals)
        lambert = np.clip(facing @ LIGHT, 0.0, None)
        return albedo * (AMBIENT + DIFFUSE * lambert)[:, None] * modulation[:, None]

    def render_view(self, camera: Camera, pose: Pose, noise_rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """One camera's ``(image (H, W, 3) uint8, mask (H, W) bool)`` of the posed subject."""
        image, labels = self.render_classes(camera, (pose,), noise_rng)
        return image, labels > 0

    def render_classes(self, camera: Camera, poses: tuple[Pose, ...],
                       noise_rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """One camera's ``(image (H, W, 3) uint8, class map (H, W) uint8)`` of several posed
        subjects: each pixel shows, and is labeled with, the subject its ray meets first
        (z-buffered; subject i is class i + 1, 0 the background). One pose renders exactly what
        :meth:`render_view` always has."""
        dirs, t_background, background = self._view(camera)
        origin = camera.center
        t_subject = np.full(len(dirs), np.inf)
        part = np.full(len(dirs), -1)
        owner = np.full(len(dirs), -1)
        for i, pose in enumerate(poses):
            t_i, part_i = self.cast_subject(pose, origin, dirs)
            closer = t_i < t_subject
            t_subject = np.where(closer, t_i, t_subject)
            part = np.where(closer, part_i, part)
            owner = np.where(closer, i, owner)
        mask = np.isfinite(t_subject)
        if np.any(t_background[mask] < t_subject[mask]):
            # The scene is built so this cannot happen (place_distractors); fail loudly if it does.
            raise RuntimeError(f"camera {camera.name}: a background surface occludes the subject")

        color = background.copy()
        for i, pose in enumerate(poses):
            fg = np.nonzero(owner == i)[0]
            points = origin + t_subject[fg, None] * dirs[fg]
            normals = np.empty_like(points)
            for k, shape in enumerate(pose.parts):
                on = np.nonzero(part[fg] == k)[0]
                if len(on):
                    normals[on] = shape.normal(points[on])
            modulation = 0.85 + 0.15 * self.shade_noise(pose.to_body(points))
            colors = SUBJECT_COLORS if len(poses) == 1 else CLASS_COLORS[i]
            color[fg] = self._shade(self._subject_albedo(pose, points, colors), normals, dirs[fg], modulation)

        levels = color * 255 + noise_rng.normal(0.0, SENSOR_NOISE, color.shape)
        image = np.clip(np.rint(levels), 0, 255).astype(np.uint8)
        labels = np.where(mask, owner + 1, 0).astype(np.uint8)
        return image.reshape(camera.height, camera.width, 3), labels.reshape(camera.height, camera.width)


def _rays_near_box(origins: np.ndarray, dirs: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Indices of the rays that pass within the sphere circumscribing the box ``[lo, hi]``.

    Conservative (every ray that hits something inside the box is kept), which keeps the
    culling exact.
    """
    center, radius = (lo + hi) / 2, np.linalg.norm(hi - lo) / 2
    to_center = center - origins
    along = np.einsum("ij,ij->i", to_center, dirs)
    miss2 = np.einsum("ij,ij->i", to_center, to_center) - along * along
    return np.nonzero((miss2 <= radius * radius * (1 + 1e-9) + 1e-12) & (along + radius > 0))[0]
