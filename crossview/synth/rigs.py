"""Camera layouts that mimic the paper's three capture systems.

- ``dome``: cameras spread over a ceiling hemisphere, looking down at the subject on the floor
  (the monkey cage: cameras in the cage ceiling).
- ``ring``: three height layers around the subject (the dance studio: 69 cameras in three
  layers of different heights).
- ``handheld``: irregular positions, heights, look-at points, roll and focal lengths (the social
  videos: audience members holding phones).

All cameras are pinhole (``dist`` empty), square pixels, principal point at the image center.
Each camera's focal length is chosen so that the ROI's eight corners project inside the image
with a margin, so every camera sees the whole subject in every frame; ``zoom`` > 1 multiplies
the focal lengths, so the subject fills the view and reaches past its border.
"""
from __future__ import annotations

import numpy as np

from crossview.geometry import Camera, ROI
from crossview.synth.limits import RIG_KINDS

IMAGE_MARGIN_PX = 2.0  # the ROI's projection stays this far inside the image border
GOLDEN_ANGLE = np.pi * (3 - np.sqrt(5))


def look_at(center: np.ndarray, target: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """World-to-camera rotation of a camera at ``center`` looking at ``target``, world z up.

    OpenCV axes: +z forward, +x right, +y down; ``roll`` (radians) turns the image about +z.
    """
    forward = target - center
    forward = forward / np.linalg.norm(forward)
    up = np.array([0.0, 0.0, 1.0])
    if abs(forward @ up) > 0.999:  # looking straight down or up: any horizontal "up" works
        up = np.array([0.0, 1.0, 0.0])
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    R = np.stack([right, down, forward])
    c, s = np.cos(roll), np.sin(roll)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R


def fitting_focal(R: np.ndarray, center: np.ndarray, roi: ROI, width: int, height: int) -> float:
    """Largest focal length (px) that keeps the ROI's corners inside the image, centered principal point."""
    cam = (roi.corners - center) @ R.T
    if np.any(cam[:, 2] <= 0.05):
        raise ValueError("a camera is too close to the ROI to see all of it")
    half_w = (width - 1) / 2 - IMAGE_MARGIN_PX
    half_h = (height - 1) / 2 - IMAGE_MARGIN_PX
    reach_x = np.abs(cam[:, 0] / cam[:, 2]).max()
    reach_y = np.abs(cam[:, 1] / cam[:, 2]).max()
    return float(min(half_w / reach_x, half_h / reach_y))


def _camera(name: str, center: np.ndarray, target: np.ndarray, roi: ROI, size: tuple[int, int],
            roll: float = 0.0, zoom: float = 1.0) -> Camera:
    width, height = size
    R = look_at(center, target, roll)
    f = fitting_focal(R, center, roi, width, height) * zoom
    K = np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])
    return Camera(name, K, R, -R @ center, width, height)


def camera_names(count: int) -> list[str]:
    digits = max(2, len(str(count - 1)))
    return [f"cam{i:0{digits}d}" for i in range(count)]


def dome_centers(count: int, target: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A spherical cap of radius 2.2 m above the subject, 8 to 55 degrees from the zenith."""
    radius = 2.2
    cos_lo, cos_hi = np.cos(np.radians(55)), np.cos(np.radians(8))
    spin = rng.uniform(0, 2 * np.pi)
    i = np.arange(count)
    # Equal-area spiral over the cap, jittered a little so rigs differ between seeds.
    cos_polar = cos_hi - (i + 0.5) / count * (cos_hi - cos_lo) + rng.uniform(-0.01, 0.01, count)
    polar = np.arccos(np.clip(cos_polar, cos_lo, cos_hi))
    azimuth = spin + i * GOLDEN_ANGLE
    offsets = radius * np.stack([np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)], 1)
    return target + offsets


def ring_centers(count: int, target: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Three layers (0.3, 1.1, 1.9 m above the floor) on a 2.4 m circle; layers alternate."""
    heights = np.array([0.3, 1.1, 1.9])
    radius = 2.4
    spin = rng.uniform(0, 2 * np.pi)
    i = np.arange(count)
    azimuth = spin + 2 * np.pi * i / count + rng.uniform(-0.05, 0.05, count)
    z = heights[i % 3]
    return np.stack([target[0] + radius * np.cos(azimuth), target[1] + radius * np.sin(azimuth), z], 1)


def handheld_centers(count: int, target: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Audience positions: 1.6 to 3.0 m away, 0.9 to 1.8 m high, irregular azimuths."""
    azimuth = np.sort(rng.uniform(0, 2 * np.pi, count))
    radius = rng.uniform(1.6, 3.0, count)
    z = rng.uniform(0.9, 1.8, count)
    return np.stack([target[0] + radius * np.cos(azimuth), target[1] + radius * np.sin(azimuth), z], 1)


def make_cameras(kind: str, count: int, roi: ROI, size: tuple[int, int], rng: np.random.Generator,
                 zoom: float = 1.0) -> tuple[Camera, ...]:
    """``count`` cameras of layout ``kind`` around ``roi``, named cam00, cam01, ...

    ``zoom`` multiplies every focal length (1: the ROI just fits each image; above 1 it reaches
    past the border). It draws nothing from ``rng``, so the layout is the same at any zoom.
    """
    if kind not in RIG_KINDS:
        raise ValueError(f"rig: unknown rig kind {kind!r} (choose from {', '.join(RIG_KINDS)})")
    target = (roi.min + roi.max) / 2
    names = camera_names(count)
    if kind == "dome":
        centers = dome_centers(count, target, rng)
        return tuple(_camera(n, c, target, roi, size, zoom=zoom) for n, c in zip(names, centers))
    if kind == "ring":
        centers = ring_centers(count, target, rng)
        return tuple(_camera(n, c, target, roi, size, zoom=zoom) for n, c in zip(names, centers))
    centers = handheld_centers(count, target, rng)
    cameras = []
    for name, center in zip(names, centers):
        # People aim roughly at the subject, hold the phone a little crooked, and zoom differently.
        aim = target + rng.normal(0.0, 0.08, 3)
        roll = np.radians(rng.uniform(-8, 8))
        own_zoom = rng.uniform(0.55, 1.0)
        cameras.append(_camera(name, center, aim, roi, size, roll=roll, zoom=own_zoom * zoom))
    return tuple(cameras)


def perturb_camera(camera: Camera, sigma: float, target: np.ndarray, rng: np.random.Generator) -> Camera:
    """The camera as a miscalibrated rig file would describe it (``--calib-noise SIGMA``).

    The orientation is rotated by exactly ``sigma`` degrees about a uniformly random axis, and the
    center moved by exactly ``sigma`` percent of its distance to ``target`` in a uniformly random
    direction. K is kept: the error is in the extrinsics, as with drifting handheld cameras.
    """
    if sigma == 0:
        return camera
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.radians(sigma)
    cross = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    delta = np.eye(3) + np.sin(angle) * cross + (1 - np.cos(angle)) * cross @ cross  # Rodrigues
    step = rng.normal(size=3)
    step *= sigma / 100 * np.linalg.norm(camera.center - target) / np.linalg.norm(step)
    R = delta @ camera.R
    # Re-orthonormalise so the written rotation passes Camera's 1e-6 check after float round-off.
    u, _, vt = np.linalg.svd(R)
    R = u @ vt
    center = camera.center + step
    return camera.replace(R=R, t=-R @ center)
