"""Scenes, maps and scores for checking the shape transfer, shared by tests and benchmarks.

Two kinds of scene:

* the project's synthetic rigs (:func:`crossview.synth.make_scene`) seen in network-resolution
  crops of their ROI, with masks cast exactly at crop resolution (:func:`cropped_views`), and
  sources spread evenly around a target (:func:`spread_sources`);
* a small analytic scene: a few ellipsoids in ``ROI_BOX`` whose masks are exact ray tests
  (:func:`render_mask`), seen by cameras placed where a check needs them (:func:`look_at`,
  :func:`make_rig`), with random smooth beliefs (:func:`smooth_maps`).

``tests/crossview/geometry`` and ``benchmarks/`` (transfer.py, overlap.py) import them from
here, so a benchmark measures the scene the tests check without importing the tests.
"""
from __future__ import annotations

import numpy as np
import torch

from crossview.geometry.camera import Camera
from crossview.geometry.rig import ROI
from crossview.geometry.roi import crop_camera
from crossview.synth.make import SynthScene


# ------------------------------------------------------------------------------ scores
def coverage(transferred: torch.Tensor, truth: np.ndarray) -> float:
    """Fraction of the true foreground with transferred belief >= 0.5 (1 for an upper bound)."""
    truth = torch.as_tensor(truth)
    return (transferred[truth] >= 0.5).double().mean().item()


def iou(a: torch.Tensor, b) -> float:
    """Intersection over union of two bool maps."""
    b = torch.as_tensor(b)
    return ((a & b).sum() / (a | b).sum()).item()


# ------------------------------------------------------------------------------ synthetic rigs
# Cameras of the transfer tests' synthetic rigs (and benchmarks/overlap.py's): a target and up
# to 8 sources.
RIG_CAMERAS = 9


def exact_mask(scene: SynthScene, camera: Camera, frame: int) -> np.ndarray:
    """(H, W) bool: the subject's exact silhouette in ``camera``, cast through its pixel centers.

    Used for cropped cameras instead of ``crop_image(mask=True)`` of a full render: a
    nearest-neighbour resize of an exact mask is not the exact mask of the cropped camera (at
    64 px crops of 160x120 renders, 4 to 42 of 130 to 320 foreground pixels differ), and the
    upper bound is a statement about exact masks.
    """
    origin, dirs = camera.ray(camera.pixel_grid().reshape(-1, 2))
    return np.isfinite(scene.cast(origin, dirs, frame)).reshape(camera.height, camera.width)


def cropped_views(scene: SynthScene, frame: int, size: int = 64, roi: ROI | None = None,
                  ) -> tuple[list[Camera], torch.Tensor]:
    """Every camera cropped to the square box around ``roi``'s projection (default: the rig's
    ROI, margin 0.1) and resized to ``size``; and their exact masks, (n, size, size) float64."""
    roi = scene.rig.roi if roi is None else roi
    cameras = [crop_camera(cam, roi, size=size)[0] for cam in scene.rig.cameras]
    masks = np.stack([exact_mask(scene, cam, frame) for cam in cameras])
    return cameras, torch.as_tensor(masks, dtype=torch.float64)


def spread_sources(scene: SynthScene, target: int, count: int) -> list[int]:
    """Indices of ``count`` sources spread evenly in azimuth around camera ``target``.

    The other m cameras are sorted by azimuth about the vertical axis through the ROI's center,
    counted from the target's; the sources are those at sorted positions
    ``floor((j + 1/2) m / count)``, j < count. With m = 8: 2 sources -> positions {2, 6}
    (roughly 90 and 270 degrees from the target on a ring), 4 -> {1, 3, 5, 7}, 8 -> all.
    The sets are not nested: each count gets its own well-spread views, as a rig would.
    """
    roi = scene.rig.roi
    middle = (roi.min + roi.max) / 2
    azimuth = np.array([np.arctan2(*(cam.center - middle)[1::-1]) for cam in scene.rig.cameras])
    others = [i for i in range(len(azimuth)) if i != target]
    offsets = [(azimuth[i] - azimuth[target]) % (2 * np.pi) for i in others]
    ordered = [others[k] for k in np.argsort(offsets, kind="stable")]
    m = len(ordered)
    if not 1 <= count <= m:
        raise ValueError(f"count: expected 1..{m}, got {count}")
    return [ordered[int((j + 0.5) * m / count)] for j in range(count)]


# ------------------------------------------------------------------------------ analytic scene
ROI_BOX = ((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0))
# (center, semi-axes): a body, a head, a limb, all inside ROI_BOX.
ELLIPSOIDS = [((0.0, 0.0, 0.0), (0.45, 0.3, 0.55)), ((0.1, 0.05, 0.75), (0.2, 0.2, 0.2)),
              ((0.5, -0.1, 0.1), (0.35, 0.08, 0.08))]


def look_at(name, center, at=(0, 0, 0), f=70.0, size=(96, 72), up=(0, 0, 1)) -> Camera:
    """A pinhole camera at ``center`` looking at ``at``, principal point at the image center."""
    center, at = np.asarray(center, float), np.asarray(at, float)
    z = at - center
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, (0, 1, 0))
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    W, H = size
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]])
    return Camera(name, K, R, -R @ center, W, H)


def render_mask(cam: Camera, ellipsoids=ELLIPSOIDS) -> np.ndarray:
    """(H, W) bool: the ray through each pixel center hits an ellipsoid in front of the camera."""
    o, d = cam.ray(cam.pixel_grid().reshape(-1, 2))
    hit = np.zeros(d.shape[0], bool)
    for c, axes in ellipsoids:
        oc = (o - np.asarray(c)) / np.asarray(axes)
        dd = d / np.asarray(axes)
        a, b, q = (dd * dd).sum(1), dd @ oc, oc @ oc - 1
        disc = b * b - a * q
        hit |= (disc >= 0) & ((-b + np.sqrt(np.maximum(disc, 0))) > 0)
    return hit.reshape(cam.height, cam.width)


def make_rig(kind: str, n: int, seed: int = 0, size=(96, 72)) -> list[Camera]:
    """n cameras around the analytic scene: ``ring``, ``dome`` or ``handheld`` (seeded)."""
    rng = np.random.default_rng(seed)
    cams = []
    for i in range(n):
        if kind == "ring":
            a = 2 * np.pi * i / n
            center = (3.2 * np.cos(a), 3.2 * np.sin(a), 0.3)
        elif kind == "dome":
            a = 2 * np.pi * i / n + 0.4 * (i % 2)
            elev = np.deg2rad(15 + 50 * ((i * 0.618) % 1.0))
            center = 3.5 * np.array([np.cos(elev) * np.cos(a), np.cos(elev) * np.sin(a), np.sin(elev)])
        elif kind == "handheld":
            a = 2 * np.pi * i / n + rng.uniform(-0.3, 0.3)
            r = rng.uniform(2.6, 4.5)
            center = (r * np.cos(a), r * np.sin(a), rng.uniform(-0.4, 1.0))
        else:
            raise ValueError(f"kind: expected ring, dome or handheld, got {kind!r}")
        at = rng.uniform(-0.15, 0.15, 3) if kind == "handheld" else (0, 0, 0)
        # Focal length scales with the image so the subject fills the same fraction of it.
        cams.append(look_at(f"cam{i:02d}", center, at, f=70.0 * size[0] / 96, size=size))
    return cams


def masks_of(cams, dtype=torch.float64) -> torch.Tensor:
    """(n, H, W) exact masks of the analytic scene in each camera."""
    return torch.tensor(np.stack([render_mask(c) for c in cams]), dtype=dtype)


def smooth_maps(n, H, W, seed, dtype=torch.float64) -> torch.Tensor:
    """(n, H, W) random smooth probability maps: blurred noise squashed into (0, 1)."""
    g = torch.Generator().manual_seed(seed)
    noise = torch.randn(n, 1, H // 8 + 2, W // 8 + 2, generator=g, dtype=dtype)
    up = torch.nn.functional.interpolate(noise, size=(H, W), mode="bicubic", align_corners=True)
    return torch.sigmoid(2 * up[:, 0])


# ------------------------------------------------------------------------------ analytic scene, several subjects
# Subjects of an analytic class scene (class k = index + 1), each a few ellipsoids inside
# ROI_BOX, placed so that from most directions one stands partly in front of another.
CLASS_SUBJECTS = [
    [((0.0, 0.0, 0.0), (0.35, 0.3, 0.5)), ((0.05, 0.0, 0.62), (0.17, 0.17, 0.17))],
    [((0.42, 0.25, -0.1), (0.22, 0.2, 0.55))],
    [((-0.4, -0.35, 0.15), (0.25, 0.25, 0.3)), ((-0.2, -0.45, -0.4), (0.3, 0.08, 0.08))],
]


def _first_hits(origins: np.ndarray, dirs: np.ndarray, ellipsoids) -> np.ndarray:
    """(N,) distance along each ray to its first hit of ``ellipsoids`` in front of it, inf on a miss."""
    best = np.full(dirs.shape[0], np.inf)
    for c, axes in ellipsoids:
        oc = (origins - np.asarray(c)) / np.asarray(axes)
        dd = dirs / np.asarray(axes)
        a, b, q = (dd * dd).sum(1), (dd * oc).sum(1), (oc * oc).sum(1) - 1
        disc = b * b - a * q
        root = np.sqrt(np.maximum(disc, 0))
        near, far = (-b - root) / a, (-b + root) / a
        t = np.where(near > 0, near, far)
        best = np.where((disc >= 0) & (t > 0), np.minimum(best, t), best)
    return best


def render_classes(cam: Camera, subjects=CLASS_SUBJECTS) -> tuple[np.ndarray, np.ndarray]:
    """``(visible, silhouettes)`` of an analytic scene of several subjects in ``cam``:
    visible (H, W) uint8, the class whose surface each pixel's ray meets first (z-buffered, 0
    background), and silhouettes (K, H, W) bool, each class's silhouette as if it stood alone."""
    o, d = cam.ray(cam.pixel_grid().reshape(-1, 2))
    o = np.broadcast_to(o, d.shape)
    t = np.stack([_first_hits(o, d, parts) for parts in subjects])  # (K, N)
    silhouettes = np.isfinite(t)
    visible = np.where(silhouettes.any(0), t.argmin(0) + 1, 0).astype(np.uint8)
    shape = (cam.height, cam.width)
    return visible.reshape(shape), silhouettes.reshape(len(subjects), *shape)
