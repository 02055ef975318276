"""The Middlebury multi-view sparse rings (dinoSparseRing, templeSparseRing) as crossview data.

A ring folder holds 16 photographs (640x480) of one object on a black background, the
calibration ``<prefix>_par.txt`` (``x ~ K [R | t]``, world-to-camera, pixel origin top-left,
which is crossview's convention as is; read by :func:`crossview.formats.middlebury.read_middlebury_par`,
which snaps the printed rotations to the nearest rotation), a README with the object's tight bounding box and, for
the dino, the list of views whose silhouettes the authors could cut.

No masks ship with the data. :func:`silhouette_mask` cuts them by the authors' recipe (dino
README): threshold at 0.19 of full scale, dilate by 10 px, erode by 7 px. Our reading of it:

- threshold on the brightest channel (``max(R, G, B) > 0.19 * 255``): a pixel is object when any
  channel is bright. The README asks to "be conservative if using thresholding to detect
  background"; the brightest channel keeps the dark-shadowed, coloured parts of the object that a
  luminance threshold would drop.
- dilate then erode with OpenCV elliptical (disk) structuring elements of radius 10 and 7
  (21x21 and 15x15 kernels), Matlab's ``strel('disk', r)``. The pair is a closing that fills the
  shadow holes, followed by a net 3 px growth: the mask errs on the side of foreground, so a
  visual hull carved from it stays an upper bound on the object.

Working at lower resolution (160x120, 320x240): :func:`resize_view` scales a camera and its
image or mask together. The camera is ``camera.cropped(full image box, size)`` (``K' = H K``),
and pixels are resampled with ``cv2.INTER_AREA``, which uses the same half-pixel-center mapping;
a mask keeps a low-resolution pixel when at least half of the full-resolution pixels it covers
are foreground (area-preserving majority rule).
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from crossview.errors import CalibrationError, RigFormatError
from crossview.formats.middlebury import read_middlebury_par
from crossview.formats.rig_folder import frame_name, write_image, write_mask, write_rig_json
from crossview.geometry.camera import Camera
from crossview.geometry.rig import ROI, Rig

THRESHOLD = 0.19  # of full scale, authors' recipe
DILATE_PX = 10
ERODE_PX = 7
# The tight boxes are the object itself; a small pad keeps a ray's object points inside the ROI
# despite calibration error and the masks' deliberate 3 px growth.
ROI_PAD_FRACTION = 0.05

_TRIPLE = re.compile(r"\(\s*([-+0-9.eE]+)[\s,]+([-+0-9.eE]+)[\s,]+([-+0-9.eE]+)\s*\)")


@dataclass(frozen=True, eq=False)
class MiddleburyRing:
    """One ring: its rig (ROI set), RGB images and recipe masks by camera name, the good views.

    images: camera name -> (H, W, 3) uint8 RGB. masks: camera name -> (H, W) bool.
    good: cameras whose silhouettes the authors trust (all cameras when the ring has no list).
    """

    name: str
    folder: Path
    rig: Rig
    images: dict[str, np.ndarray]
    masks: dict[str, np.ndarray]
    good: tuple[str, ...]
    roi_source: str = field(default="readme")

    @property
    def cameras(self) -> tuple[Camera, ...]:
        return self.rig.cameras

    def resized(self, size: tuple[int, int]) -> "MiddleburyRing":
        """The same ring with every view at ``size = (width, height)``, cameras scaled to match."""
        cameras, images, masks = [], {}, {}
        for cam in self.rig.cameras:
            small_cam, images[cam.name] = resize_view(cam, self.images[cam.name], size)
            _, masks[cam.name] = resize_view(cam, self.masks[cam.name], size, mask=True)
            cameras.append(small_cam)
        rig = Rig(self.rig.name, tuple(cameras), self.rig.roi)
        return MiddleburyRing(self.name, self.folder, rig, images, masks, self.good, self.roi_source)


def silhouette_mask(rgb: np.ndarray, threshold: float = THRESHOLD, dilate_px: int = DILATE_PX,
                    erode_px: int = ERODE_PX) -> np.ndarray:
    """The authors' silhouette recipe (module docstring) on ``rgb`` (H, W, 3) uint8 -> (H, W) bool."""
    import cv2

    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb: expected (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    bright = (rgb.max(axis=2) > threshold * 255).astype(np.uint8)
    if dilate_px > 0:
        bright = cv2.dilate(bright, _disk(dilate_px))
    if erode_px > 0:
        # Pixels past the border count as foreground here, so an object cut by the image edge
        # is not eaten from the edge inwards (cv2's default border for erode is the maximum).
        bright = cv2.erode(bright, _disk(erode_px))
    return bright > 0


def _disk(radius: int) -> np.ndarray:
    import cv2

    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def resize_view(camera: Camera, image: np.ndarray, size: tuple[int, int], *,
                mask: bool = False) -> tuple[Camera, np.ndarray]:
    """Scale a view to ``size = (width, height)``: the camera and its image (or mask) together.

    camera: a pinhole camera whose width x height is ``image``'s size.
    image: (H, W[, C]) uint8 image, or (H, W) bool mask when ``mask=True``.
    Returns ``(camera', image')`` with ``camera' = camera.cropped((-0.5, -0.5, W - 0.5, H - 0.5),
    size)`` and ``image'`` area-resampled (a mask: majority of covered area, then bool).
    """
    import cv2

    image = np.asarray(image)
    if image.shape[:2] != (camera.height, camera.width):
        raise CalibrationError(camera.name, "width", f"image is {image.shape[1]}x{image.shape[0]}, "
                               f"calibration says {camera.width}x{camera.height}")
    width, height = (int(v) for v in size)
    if width <= 0 or height <= 0:
        raise ValueError(f"size: must be positive (width, height), got {size}")
    box = (-0.5, -0.5, camera.width - 0.5, camera.height - 0.5)
    small = camera.cropped(box, (width, height))
    if mask:
        area = cv2.resize(image.astype(np.float32), (width, height), interpolation=cv2.INTER_AREA)
        return small, area >= 0.5
    return small, cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)


def readme_bounding_box(readme: str | Path) -> ROI | None:
    """The "(tight) bounding box" of a ring's README.txt: the first two ``(x y z)`` triples."""
    readme = Path(readme)
    if not readme.exists():
        return None
    triples = _TRIPLE.findall(readme.read_text())
    if len(triples) < 2:
        return None
    lo, hi = (np.array([float(v) for v in t]) for t in triples[:2])
    return ROI(np.minimum(lo, hi), np.maximum(lo, hi))


def load_ring(folder: str | Path, *, roi_pad: float = ROI_PAD_FRACTION) -> MiddleburyRing:
    """Load a Middlebury ring folder: calibration, images, recipe masks, good views and ROI.

    The ROI is the README's tight bounding box padded by ``roi_pad`` of its extent per side;
    a ring whose README gives none falls back to
    :func:`crossview.geometry.roi.estimate_roi` on the masks.
    """
    import cv2

    folder = Path(folder)
    pars = sorted(folder.glob("*_par.txt"))
    if len(pars) != 1:
        raise RigFormatError(f"{folder}: expected one *_par.txt, found {len(pars)}")
    prefix = pars[0].name.removesuffix("_par.txt")
    rig = read_middlebury_par(pars[0])  # image sizes from the PNGs next to it
    images, masks, cameras = {}, {}, []
    for cam in rig.cameras:
        path = folder / f"{cam.name}.png"
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise RigFormatError(f"{path}: missing or unreadable image for camera {cam.name!r}")
        rgb = bgr[:, :, ::-1].copy()
        cameras.append(cam)
        images[cam.name] = rgb
        masks[cam.name] = silhouette_mask(rgb)
    good_list = folder / f"{prefix}_good_silhouette_images.txt"
    names = [c.name for c in cameras]
    if good_list.exists():
        good = tuple(Path(ln.strip()).stem for ln in good_list.read_text().splitlines() if ln.strip())
        unknown = [g for g in good if g not in names]
        if unknown:
            raise RigFormatError(f"{good_list}: names no camera of the ring: {unknown}")
    else:
        good = tuple(names)
    roi, roi_source = readme_bounding_box(folder / "README.txt"), "readme"
    if roi is not None:
        roi = roi.padded(roi_pad)
    else:
        from crossview.geometry.roi import estimate_roi

        roi, roi_source = estimate_roi(cameras, [masks[n] for n in names]), "estimated from masks"
    rig = Rig(prefix, tuple(cameras), roi)
    return MiddleburyRing(prefix, folder, rig, images, masks, good, roi_source)


def write_rig_folder(ring: MiddleburyRing, out: str | Path, *, frame: int = 0,
                     cameras: Sequence[str] | None = None) -> Path:
    """Export ``ring`` as a rig folder (docs/architecture.md): rig.json, images/<cam>/<frame>.png, masks/...

    ``cameras`` limits the masks written (every camera keeps its image), e.g. to the good views.
    Returns the folder.
    """
    out = Path(out)
    write_rig_json(ring.rig, out)
    with_mask = set(ring.rig.names if cameras is None else cameras)
    for cam in ring.rig.cameras:
        write_image(out / "images" / cam.name / f"{frame_name(frame)}.png", ring.images[cam.name])
        if cam.name in with_mask:
            write_mask(out / "masks" / cam.name / f"{frame_name(frame)}.png", ring.masks[cam.name])
    return out
