"""The library's geometry on a manifest: ROI estimate, calibration-and-mask check, hull picture.

Views are undistorted (masks and images are stored as uploaded) and scaled to one working size,
as ``crossview check`` does. The check runs in the background, one at a time, and its table is
kept per manifest and frame: since issue 24 it takes seconds on a 40-view rig at the default
working size (docs/benchmarks.md, "The calibration check"), on the threads torch is given (its
targets in parallel; the table does not depend on them), and it reports progress per view in
camera order as before.
"""
from __future__ import annotations

import logging
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict

import numpy as np

from crossview.check import DEFAULT_LONG_SIDE, DEFAULT_THRESHOLD, check_rig, first_frame_with_two_masks, working_views
from crossview.geometry import Camera, ROI

from crossview.server.core.domain import CheckRecord, Invalid, Manifest
from crossview.server.services.images import decode_image, decode_mask, encode_png
from crossview.server.store.check_results import CheckStore

log = logging.getLogger("crossview.server.checks")


def masked_frames(manifest: Manifest) -> dict[int, list[str]]:
    out: dict[int, list[str]] = {}
    for m in manifest.masks:
        out.setdefault(m.frame, []).append(m.camera)
    return out


def default_frame(manifest: Manifest, what: str) -> int:
    try:
        return first_frame_with_two_masks((m.frame for m in manifest.masks), what)
    except ValueError as exc:
        raise Invalid(str(exc)) from None


def common_size(cameras: list[Camera], long_side: int) -> tuple[int, int]:
    """One working size for all views (sources are stacked): the first camera's, scaled."""
    w, h = cameras[0].width, cameras[0].height
    scale = min(1.0, long_side / max(w, h))
    return max(1, round(w * scale)), max(1, round(h * scale))


def scaled(camera: Camera, size: tuple[int, int]) -> Camera:
    return camera.cropped((-0.5, -0.5, camera.width - 0.5, camera.height - 0.5), size)


def load_views(services, manifest: Manifest, frame: int, size: tuple[int, int] | None = None,
               long_side: int = DEFAULT_LONG_SIDE, on_view=None, ignored_as_subject: bool = False
               ) -> tuple[list[Camera], dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The masked views of ``frame`` as the library's check takes them (crossview.check.working_views):
    undistorted, scaled to one size, and for each distorted view where it is image (undistortion
    fill is no evidence). Returns (cameras, name -> bool mask, name -> bool in_image).
    ``on_view(name)`` is called before each view's mask is read. A view's ignored pixels are no
    evidence (not in_image) or, with ``ignored_as_subject`` (the ROI estimate), part of its mask:
    both keep them from carving."""
    limit = services.settings.max_image_pixels
    names = {m.camera for m in manifest.masks if m.frame == frame}
    cams = [c for c in manifest.cameras if c.name in names]  # camera order
    if not cams:
        return [], {}, {}
    size = size or common_size(cams, long_side)
    masks, ignore = {}, {}
    for cam in cams:
        if on_view is not None:
            on_view(cam.name)
        entry = manifest.mask(cam.name, frame)
        masks[cam.name] = decode_mask(services.blobs.read_bytes(entry.sha256), limit, f"mask {cam.name}/{frame}")
        if entry.ignore_sha256:  # its ignored pixels neither carve nor count (crossview.check.working_views)
            ignored = decode_mask(services.blobs.read_bytes(entry.ignore_sha256), limit,
                                  f"ignore mask {cam.name}/{frame}")
            if ignored_as_subject:
                masks[cam.name] = masks[cam.name] | ignored
            else:
                ignore[cam.name] = ignored
    return working_views(cams, masks, size, ignore)


# ------------------------------------------------------------------------------ ROI
def estimate_manifest_roi(services, manifest: Manifest, frame: int | None) -> ROI:
    from crossview.geometry.roi import estimate_roi

    frame = default_frame(manifest, "frame") if frame is None else frame
    cameras, masks, _ = load_views(services, manifest, frame, long_side=320, ignored_as_subject=True)
    if len(cameras) < 2:
        raise Invalid(f"frame: frame {frame} has masks of {len(cameras)} camera(s); the estimate needs two or more")
    # As crossview import: a voxel must be seen by most masked views (a phantom cone survives "two").
    try:
        return estimate_roi(cameras, [masks[c.name] for c in cameras], min_views=max(2, (len(cameras) + 1) // 2))
    except ValueError as exc:
        raise Invalid(f"roi: {exc}") from None


# ------------------------------------------------------------------------------ check
def check_error(frame: int, view: str | None, exc: Exception) -> str:
    """What a client reads of a failed check: the frame, the view, and what went wrong in one
    short line (a domain error's own message; of anything else only its kind, since its text may
    hold the server's paths); the traceback is in the server's log."""
    what = exc.detail if isinstance(exc, Invalid) and isinstance(exc.detail, str) else type(exc).__name__
    where = f"frame {frame}" + (f", view {view}" if view else "")
    return " ".join(f"the check failed at {where}: {what} (the server's log has the details)".split())[:300]


def check_table(results, frame: int, size, threshold: float) -> dict:
    return {"frame": frame, "size": list(size), "threshold": threshold,
            "passed": all(r.passed for r in results),
            "views": [dict(asdict(r), cover=None if math.isnan(r.cover) else r.cover, verdict=r.verdict)
                      for r in results]}


class CheckRunner:
    """Runs checks in one background thread; their progress and tables go to the store."""

    def __init__(self, services):
        self.services = services
        self.store = CheckStore(services.db)
        self.store.forget_unfinished()
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="crossview-check")

    def request(self, manifest: Manifest, frame: int | None) -> CheckRecord:
        frame = default_frame(manifest, "frame") if frame is None else frame
        masked = masked_frames(manifest).get(frame, [])
        if len(masked) < 2:
            raise Invalid(f"frame: frame {frame} has masks of {len(masked)} camera(s); the check needs two or more")
        if manifest.roi is None:
            raise Invalid("roi: the rig has no ROI; set it (PATCH) or estimate it (POST .../roi/estimate) first")
        record, queued = self.store.get_or_queue(manifest.id, frame, len(masked))
        if queued:
            self.pool.submit(self._run, manifest, frame)
        return record

    def _run(self, manifest: Manifest, frame: int) -> None:
        view: list[str | None] = [None]  # the view being read or checked, for the error message

        def reading(name: str) -> None:
            view[0] = name

        try:
            cameras, masks, in_image = load_views(self.services, manifest, frame, on_view=reading)
            total = len(cameras)
            self.store.progress(manifest.id, frame, 0, total)
            done = [0]
            view[0] = cameras[0].name if cameras else None

            def progress(_message: str) -> None:  # once per view checked, in camera order
                done[0] += 1
                view[0] = cameras[done[0]].name if done[0] < total else None
                self.store.progress(manifest.id, frame, done[0], total)

            results = check_rig(cameras, masks, manifest.roi, threshold=DEFAULT_THRESHOLD, progress=progress,
                                in_image=in_image or None)
            size = (cameras[0].width, cameras[0].height)
            self.store.finish(manifest.id, frame, check_table(results, frame, size, DEFAULT_THRESHOLD), None)
        except Exception as exc:  # noqa: BLE001 - the traceback to the log, a short message to the client
            log.exception("check of manifest %s frame %s failed (view %s)", manifest.id, frame, view[0])
            self.store.finish(manifest.id, frame, None, check_error(frame, view[0], exc))

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


# ------------------------------------------------------------------------------ hull picture
def hull_png(services, manifest: Manifest, frame: int, target: str, long_side: int) -> bytes:
    """The visual hull of the other masks at ``frame`` seen from ``target``, red over its image."""
    import torch

    from crossview.geometry import binary_hull

    cam = manifest.camera(target)
    if cam is None:
        raise Invalid(f"target: the rig has no camera {target!r}")
    image = manifest.image(target, frame)
    if image is None:
        raise Invalid(f"target: the rig has no image of camera {target!r} at frame {frame}")
    if manifest.roi is None:
        raise Invalid("roi: the rig has no ROI; set it or estimate it first")
    size = common_size([cam], long_side)
    sources, masks, in_image = load_views(services, manifest, frame, size=size)
    keep = [i for i, c in enumerate(sources) if c.name != target]
    if not keep:
        raise Invalid(f"frame: frame {frame} has no mask of a camera other than {target!r}")
    sources = [sources[i] for i in keep]
    # Undistortion fill carves nothing, as in the check.
    stack = torch.from_numpy(np.stack([masks[c.name] | ~in_image[c.name] if c.name in in_image else masks[c.name]
                                       for c in sources]))
    _, rgb = decode_image(services.blobs.read_bytes(image.sha256), services.settings.max_image_pixels, "image")
    if not cam.is_pinhole:
        rgb, cam = cam.undistort_image(np.ascontiguousarray(rgb))
    target_cam = scaled(cam, size)
    hull = binary_hull(target_cam, sources, stack, manifest.roi).numpy()
    import cv2

    picture = cv2.resize(np.ascontiguousarray(rgb), size, interpolation=cv2.INTER_AREA).astype(np.float32)
    red = np.array([255.0, 0.0, 0.0], np.float32)
    picture[hull] = 0.5 * picture[hull] + 0.5 * red
    return encode_png(np.ascontiguousarray(picture.round().astype(np.uint8)[:, :, ::-1]))
