"""Check a rig's calibration against its masks: is every view's mask inside the others' hull?

For each camera with a mask in the frame, the other cameras' masks are transferred into it
(shape transfer of binary masks: the visual hull seen from that view, paper Eq. sfs). With a
right calibration and right masks, the hull contains the view's own mask; so

* cover  = share of the view's mask, eroded by one pixel (edge pixels are resampling noise),
  that falls inside the others' hull. Low cover means this view, or a view that carves it,
  has a bad mask or a bad calibration.
* excess = share of the hull outside the view's mask: how loose the bound is (few views, or
  views that see the subject alike, leave a fat hull).

For a view with low cover the check also names its culprit: the source whose removal (its map
set to "not carved") raises the cover the most, with the cover then reached.

Exit status: 0 when every checked view has cover >= --threshold, 1 when some view does not,
2 on bad arguments or an unreadable rig folder. The table goes to stdout, progress to stderr.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np
import torch

from crossview.geometry.camera import Camera
from crossview.geometry.hull import binary_hull

DEFAULT_THRESHOLD = 0.99
# Default working resolution: views are scaled so that their longer side is this many pixels,
# as fine as the transfer stays quick on a CPU (160x120 for 640x480 cameras).
DEFAULT_LONG_SIDE = 160
METHODS = ("rectified", "direct")


@dataclass(frozen=True)
class ViewCheck:
    """The check of one view. ``cover`` is NaN when the eroded mask is empty."""

    camera: str
    mask_pixels: int
    cover: float
    excess: float
    passed: bool
    culprit: str | None = None          # source whose removal raises the cover the most
    cover_without_culprit: float | None = None

    @property
    def verdict(self) -> str:
        if self.mask_pixels == 0 or math.isnan(self.cover):
            return "EMPTY MASK"
        return "OK" if self.passed else "LOW COVER"


def erode_one_pixel(mask: np.ndarray) -> np.ndarray:
    """(H, W) bool mask eroded by a 3x3 square; pixels past the border count as foreground."""
    import cv2

    return cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0


def cover_and_excess(mask: np.ndarray, hull: np.ndarray,
                     in_image: np.ndarray | None = None) -> tuple[float, float]:
    """(cover, excess) of a view's bool ``mask`` (H, W) against the others' bool ``hull`` (H, W).

    ``in_image`` (H, W) bool: the pixels that are image (a crop's padding is not); only they
    count, in the mask's core and in the hull (default: every pixel).
    """
    mask, hull = np.asarray(mask, dtype=bool), np.asarray(hull, dtype=bool)
    if in_image is not None:
        in_image = np.asarray(in_image, dtype=bool)
        mask, hull = mask & in_image, hull & in_image
    core = erode_one_pixel(mask)
    if in_image is not None:
        # Erosion reads padding as foreground; padding itself is no mask pixel.
        core &= in_image
    cover = float(hull[core].mean()) if core.any() else float("nan")
    excess = float((hull & ~mask).sum() / hull.sum()) if hull.any() else 0.0
    return cover, excess


def check_rig(cameras: Sequence[Camera], masks: Mapping[str, np.ndarray], roi, *,
              method: str = "rectified", tolerance_px: float = 0.0,
              threshold: float = DEFAULT_THRESHOLD, find_culprits: bool = True,
              views: Sequence[str] | None = None, progress: Callable[[str], None] | None = None,
              in_image: Mapping[str, np.ndarray] | None = None) -> list[ViewCheck]:
    """Check every camera that has a mask against the hull of all the other masked cameras.

    cameras: pinhole cameras, all of one size W x H (resize first, e.g. with
        :func:`crossview.datasets.middlebury.resize_view`).
    masks: camera name -> (H, W) bool mask; cameras without one are neither checked nor carve.
    roi: ``(min_xyz, max_xyz)`` or ROI. method, tolerance_px: as :func:`shape_transfer`.
    threshold: the cover a view needs to pass.
    find_culprits: name, for each view that fails, the source whose removal helps most.
    views: names of the cameras to check (default all masked ones); all masked cameras carve.
    in_image: camera name -> (H, W) bool, the pixels that are image, for views that are crops
        reaching past their image (``crossview.geometry.roi.crop_in_image``). Padding is no
        evidence (DESIGN.md): as a source it carves nothing, as a target it is not counted.
        Default: every pixel is image.
    Returns one :class:`ViewCheck` per checked camera, in ``cameras`` order.
    """
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    if not 0.0 <= threshold <= 1.0:
        raise ValueError(f"threshold: expected a share in [0, 1], got {threshold}")
    masked = [c for c in cameras if masks.get(c.name) is not None]
    if len(masked) < 2:
        raise ValueError(f"masks: need masks of at least two cameras, got {len(masked)}")
    maps = {}
    for cam in masked:
        m = np.asarray(masks[cam.name]).astype(bool)
        if m.shape != (cam.height, cam.width):
            raise ValueError(f"masks[{cam.name!r}]: is {m.shape[1]}x{m.shape[0]}, camera is "
                             f"{cam.width}x{cam.height}")
        if in_image is not None and in_image.get(cam.name) is not None:
            # A source that holds True does not carve, exactly as outside its map.
            m = m | ~np.asarray(in_image[cam.name], dtype=bool)
        maps[cam.name] = m
    say = progress or (lambda _msg: None)
    if views is not None:
        unknown = sorted(set(views) - set(maps))
        if unknown:
            raise ValueError(f"views: no masked camera named {unknown}")
    targets = [c for c in masked if views is None or c.name in views]
    results = []
    for k, target in enumerate(targets):
        sources = [c for c in masked if c.name != target.name]
        stack = torch.from_numpy(np.stack([maps[c.name] for c in sources]))
        hull = binary_hull(target, sources, stack, roi, method=method, tolerance_px=tolerance_px).numpy()
        valid = None if in_image is None else in_image.get(target.name)
        mask = np.asarray(masks[target.name]).astype(bool)
        cover, excess = cover_and_excess(mask, hull, valid)
        if valid is not None:
            mask = mask & np.asarray(valid, dtype=bool)
        passed = not math.isnan(cover) and cover >= threshold
        culprit = best_cover = None
        if find_culprits and not passed and not math.isnan(cover):
            culprit, best_cover = find_culprit(target, sources, stack, mask, roi, method, tolerance_px, valid)
        results.append(ViewCheck(target.name, int(mask.sum()), cover, excess, passed, culprit, best_cover))
        say(f"[{k + 1}/{len(targets)}] {target.name}: cover {cover:.4f}"
            + (f", culprit {culprit}" if culprit else ""))
    return results


def find_culprit(target: Camera, sources: Sequence[Camera], stack: torch.Tensor, mask: np.ndarray,
                 roi, method: str, tolerance_px: float,
                 in_image: np.ndarray | None = None) -> tuple[str, float]:
    """The source whose removal raises ``target``'s cover the most, and that cover.

    Removing source j is setting its map to all foreground: the transfer's factor for j is then
    1 everywhere, exactly as if j were not a source. All n leave-one-out hulls go through one
    batched transfer, (n, n, H, W).
    """
    n = len(sources)
    batch = stack.unsqueeze(0).repeat(n, 1, 1, 1)
    batch[torch.arange(n), torch.arange(n)] = True
    hulls = binary_hull(target, sources, batch, roi, method=method, tolerance_px=tolerance_px).numpy()
    covers = [cover_and_excess(mask, h, in_image)[0] for h in hulls]
    best = int(np.argmax(covers))
    return sources[best].name, float(covers[best])


def format_table(results: Sequence[ViewCheck], threshold: float) -> str:
    """The per-view table printed by ``crossview check``."""
    name_w = max(6, *(len(r.camera) for r in results))
    lines = [f"{'camera':<{name_w}}  {'mask px':>8}  {'cover':>7}  {'excess':>7}  verdict"]
    for r in results:
        verdict = r.verdict
        if verdict == "LOW COVER":
            verdict += (f" (< {threshold:g}): calibration or mask of this view or of the views that "
                        f"carve it disagree")
            if r.culprit and r.cover_without_culprit >= threshold:
                verdict += (f"; carved away by {r.culprit} (cover {r.cover_without_culprit:.4f} without it): "
                            f"check its mask and calibration")
            elif r.culprit:
                verdict += (f"; no single source explains it (without {r.culprit}: "
                            f"{r.cover_without_culprit:.4f}): suspect this view's own mask or calibration")
        lines.append(f"{r.camera:<{name_w}}  {r.mask_pixels:>8d}  {r.cover:>7.4f}  {r.excess:>7.4f}  {verdict}")
    failed = sum(not r.passed for r in results)
    lines.append(f"{len(results) - failed}/{len(results)} views pass (cover >= {threshold:g})")
    return "\n".join(lines)


# ------------------------------------------------------------------------------ command line
def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size: expected WxH, e.g. 160x120, got {text!r}") from None
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"--size: width and height must be positive, got {text!r}")
    return w, h


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("rigdir", type=Path, help="rig folder (rig.json, images/, masks/)")
    parser.add_argument("--frame", type=int, default=None,
                        help="frame to check (default: the first frame with masks of two or more cameras)")
    parser.add_argument("--size", type=parse_size, default=None,
                        help=f"working resolution WxH for every view (default: each view scaled so that its "
                             f"longer side is {DEFAULT_LONG_SIDE} px; needs all masked cameras of one size)")
    parser.add_argument("--method", choices=METHODS, default="rectified", help="shape-transfer method")
    parser.add_argument("--tolerance", type=float, default=0.0,
                        help="calibration tolerance in source pixels (at the working resolution)")
    parser.add_argument("--threshold", type=float, default=DEFAULT_THRESHOLD,
                        help="cover a view needs to pass (default 0.99)")
    parser.add_argument("--crops", type=int, default=None, metavar="SIZE",
                        help="check in the training crops (the ROI's crop box at SIZE px, crop_mode clipped, "
                             "as crossview train makes them) instead of whole images at --size")
    parser.add_argument("--json", type=Path, default=None, help="also write the results as JSON here")


def working_size(cameras: Sequence[Camera], size: tuple[int, int] | None) -> tuple[int, int]:
    if size is not None:
        return size
    sizes = {c.size for c in cameras}
    if len(sizes) != 1:
        raise ValueError(f"--size: the masked cameras have several sizes ({sorted(sizes)}); pass --size WxH")
    (w, h), = sizes
    scale = min(1.0, DEFAULT_LONG_SIDE / max(w, h))
    return max(1, round(w * scale)), max(1, round(h * scale))


def run(args: argparse.Namespace) -> int:
    from crossview.datasets.middlebury import resize_view
    from crossview.formats.rig_folder import RigFolder

    if not 0.0 <= args.threshold <= 1.0:
        raise ValueError(f"--threshold: expected a share in [0, 1], got {args.threshold}")
    if not (math.isfinite(args.tolerance) and args.tolerance >= 0):
        raise ValueError(f"--tolerance: expected a number >= 0, got {args.tolerance}")
    folder = RigFolder.open(args.rigdir)
    rig = folder.rig
    if rig.roi is None:
        raise ValueError(f"{args.rigdir}: rig.json has no roi; the transfer needs the subject's box")
    frame = args.frame if args.frame is not None else default_frame(folder)
    full = {c.name: folder.read_mask(c.name, frame) for c in rig.cameras}
    masked = [c for c in rig.cameras if full[c.name] is not None]
    if len(masked) < 2:
        raise ValueError(f"--frame: frame {frame} has masks for {len(masked)} camera(s); need two or more")
    if getattr(args, "crops", None) is not None:
        cameras, masks, in_image, where = training_crop_views(args.rigdir, [c.name for c in masked], frame,
                                                              args.crops)
        size = (args.crops, args.crops)
        return _report(args, rig, frame, size, cameras, masks, in_image, where)
    size = working_size(masked, args.size)
    cameras, masks, in_image = [], {}, {}
    for cam in masked:
        # Undistorted here as the trainer undistorts at load (crossview.train.data), so that a
        # rig folder is checked exactly as it trains: one rule for both.
        mask, pinhole = cam.undistort_mask(full[cam.name].astype(np.uint8))
        small, masks[cam.name] = resize_view(pinhole, mask > 0, size, mask=True)
        if not cam.is_pinhole:
            # Where undistortion read from outside the image there is no evidence.
            in_image[cam.name] = resize_view(pinhole, cam.undistorted_in_image(), size, mask=True)[1]
        cameras.append(small)
    return _report(args, rig, frame, size, cameras, masks, in_image, f"at {size[0]}x{size[1]}")


def training_crop_views(rigdir, names: Sequence[str], frame: int, size: int):
    """The views ``names`` of ``frame`` as training sees them: cropped cameras, crop masks and
    their image pixels (``crossview.train.data.load_rig_data``, crop_mode clipped)."""
    from crossview.train.data import load_rig_data

    data, _ = load_rig_data(rigdir, list(names), size=size, frames=[frame])
    cameras, masks, in_image = [], {}, {}
    for c, name in enumerate(data.camera_names):
        if data.labeled[0, c]:
            cameras.append(data.cameras[c])
            masks[name] = data.label_masks[0, c].numpy()
            in_image[name] = data.in_image[c].numpy()
    return cameras, masks, in_image, f"in {size} px training crops"


def _report(args, rig, frame, size, cameras, masks, in_image, where: str) -> int:
    print(f"checking {len(cameras)} views of {rig.name!r}, frame {frame}, {where}, "
          f"method {args.method}, tolerance {args.tolerance:g} px", file=sys.stderr)
    results = check_rig(cameras, masks, rig.roi, method=args.method, tolerance_px=args.tolerance,
                        threshold=args.threshold, in_image=in_image or None,
                        progress=lambda msg: print(msg, file=sys.stderr, flush=True))
    print(format_table(results, args.threshold))
    passed = all(r.passed for r in results)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "rig": rig.name, "frame": frame, "size": list(size), "method": args.method,
            "tolerance_px": args.tolerance, "threshold": args.threshold, "passed": passed,
            "views": [dict(asdict(r), cover=None if math.isnan(r.cover) else r.cover, verdict=r.verdict)
                      for r in results]}, indent=1))
    return 0 if passed else 1


def default_frame(folder) -> int:
    counts: dict[int, int] = {}
    for cam in folder.rig.cameras:
        for frame in folder.mask_paths(cam.name):
            counts[frame] = counts.get(frame, 0) + 1
    frames = sorted(f for f, n in counts.items() if n >= 2)
    if not frames:
        raise ValueError(f"{folder.root}: no frame has masks of two or more cameras")
    return frames[0]
