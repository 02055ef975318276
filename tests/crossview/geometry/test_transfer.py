"""Shape-belief transfer (paper Eq. maxpool / maxpool1).

Acceptance properties run on the project's synthetic rigs (:func:`crossview.synth.make_scene`,
all three kinds: dome, ring, handheld; exact calibration, float64), in network-resolution crops
of the rig's ROI, with masks rendered exactly at crop resolution: upper bound (coverage of the
true foreground), hull IoU growing with the number of sources, rectified vs direct on soft
maps, both vs voxel carving on binary maps.

The rules (rays missing the ROI, subjects leaving a source, batching and chunking, gradcheck,
float32, calibration tolerance, bad inputs) use the small analytic scene of
:mod:`crossview.synth.testing`: a few ellipsoids whose masks are exact ray tests, with cameras
placed where each rule needs them. The voxel-carving reference's own tests are in test_carving.py.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np
import pytest
import torch

from crossview.geometry import ROI, shape_transfer
from crossview.geometry.carving import (exact_hull, matched_resolution, octree_carve, render_boxes, render_occupancy,
                                        voxel_carve)
from crossview.geometry.transfer import dilate_maps
from crossview.synth import SynthScene, make_scene
from crossview.synth.testing import (RIG_CAMERAS, ROI_BOX, coverage, cropped_views, iou, look_at, make_rig,
                                     masks_of, render_mask, smooth_maps, spread_sources)

METHODS = ["direct", "rectified"]


# ------------------------------------------------------------------------------ synthetic rigs
RIG_KINDS = ["dome", "ring", "handheld"]
CROP_PX = 64  # network-resolution crop side (the project's default is 200; 64 keeps tests fast)
SOURCE_COUNTS = (2, 4, 8)
FRAMES = (0, 1)
TARGETS = (0, 4)


@functools.lru_cache(maxsize=None)
def synth_scene(kind: str, seed: int = 0) -> SynthScene:
    """A 9-camera ``make_scene`` rig of ``kind``, exact calibration, 2 frames at 160x120."""
    return make_scene(rig=kind, cameras=RIG_CAMERAS, frames=len(FRAMES), size=(160, 120), seed=seed,
                      calib_noise=0.0)


@dataclass(frozen=True)
class TransferScore:
    frame: int
    target: int
    sources: int
    coverage: float  # fraction of the target's true foreground with transferred belief >= 0.5
    iou: float  # IoU of the transferred hull (>= 0.5) with the true mask


@functools.lru_cache(maxsize=None)
def true_mask_transfers(kind: str, method: str) -> tuple[TransferScore, ...]:
    """Transfers of exact masks for every (frame, target, source count), computed once per
    (rig kind, method) and shared by the coverage and IoU tests."""
    scene = synth_scene(kind)
    scores = []
    for frame in FRAMES:
        cameras, masks = cropped_views(scene, frame, size=CROP_PX)
        for target in TARGETS:
            truth = masks[target].bool()
            for count in SOURCE_COUNTS:
                chosen = spread_sources(scene, target, count)
                out = shape_transfer(cameras[target], [cameras[i] for i in chosen], masks[chosen],
                                     scene.rig.roi, method=method)
                assert out.dtype == torch.float64 and out.shape == (CROP_PX, CROP_PX)
                scores.append(TransferScore(frame, target, count, coverage(out, truth), iou(out >= 0.5, truth)))
    return tuple(scores)


def blurred(masks: torch.Tensor, sigma_px: float = 1.5) -> torch.Tensor:
    """Soft maps: each mask Gaussian-blurred (sigma in pixels), values in [0, 1]."""
    maps = [cv2.GaussianBlur(m.numpy(), (0, 0), sigmaX=sigma_px) for m in masks]
    return torch.as_tensor(np.stack(maps), dtype=masks.dtype)


# ------------------------------------------------------------------------------ acceptance
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("kind", RIG_KINDS)
def test_transfer_of_true_masks_covers_true_foreground_in_crops(kind, method):
    scores = true_mask_transfers(kind, method)
    assert len(scores) == len(FRAMES) * len(TARGETS) * len(SOURCE_COUNTS)
    low = [s for s in scores if s.coverage < 0.995]
    assert not low, low


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("kind", RIG_KINDS)
def test_transfer_covers_true_foreground_on_full_images(kind, method):
    # Whole 80x60 images, masks as scene.render draws them (exact at pixel centers).
    scene = make_scene(rig=kind, cameras=5, frames=1, size=(80, 60), seed=1)
    _, masks = scene.render(0)
    cams = scene.rig.cameras
    probs = torch.as_tensor(masks[1:], dtype=torch.float64)
    out = shape_transfer(cams[0], cams[1:], probs, scene.rig.roi, method=method)
    assert out.shape == (60, 80)
    assert masks[0].sum() > 50  # not vacuous
    assert coverage(out, masks[0]) >= 0.995


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("kind", RIG_KINDS)
def test_hull_iou_grows_with_sources(kind, method):
    # Mean over 2 frames x 2 targets; sources spread evenly in azimuth (spread_sources).
    scores = true_mask_transfers(kind, method)
    means = [np.mean([s.iou for s in scores if s.sources == k]) for k in SOURCE_COUNTS]
    assert means[0] < means[1] < means[2], dict(zip(SOURCE_COUNTS, means))


@pytest.mark.parametrize("kind", RIG_KINDS)
def test_rectified_and_direct_agree_on_soft_maps(kind):
    scene = synth_scene(kind)
    cameras, masks = cropped_views(scene, frame=1, size=CROP_PX)
    chosen = spread_sources(scene, 0, 4)
    probs = blurred(masks[chosen])
    sources = [cameras[i] for i in chosen]
    direct = shape_transfer(cameras[0], sources, probs, scene.rig.roi, method="direct")
    rectified = shape_transfer(cameras[0], sources, probs, scene.rig.roi, method="rectified")
    assert direct.max() > 0.5 and (direct > 0.05).sum() > 100  # soft, but not vacuous
    assert (direct - rectified).abs().mean() <= 0.02


@functools.lru_cache(maxsize=None)
def carving_views(kind: str, size: int):
    """Binary exact masks of frame 0 for target cam 0 and 4 spread sources, in ``size`` px crops.

    The ROI here is the frame's own subject box (pose bounds, padded 5%), and the crops are
    taken around it: the subject fills the crop and the voxel grid stays small.
    Returns (target, sources, source masks (4, size, size), roi, target's true mask (bool)).
    """
    scene = synth_scene(kind)
    roi = ROI(*scene.pose(0).bounds()).padded(0.05)
    cameras, masks = cropped_views(scene, 0, size=size, roi=roi)
    chosen = spread_sources(scene, 0, 4)
    return cameras[0], [cameras[i] for i in chosen], masks[chosen], roi, masks[0].bool()


@functools.lru_cache(maxsize=None)
def carving_case(kind: str):
    """carving_views at 64 px and the uniform voxel-carving reference rendered into the target.

    Voxels span at most half a pixel in every view (matched_resolution, footprint 0.5), as the
    transfer samples.
    """
    target, sources, masks, roi, truth = carving_views(kind, CROP_PX)
    resolution = matched_resolution([target, *sources], roi, footprint_px=0.5)
    carved = render_occupancy(voxel_carve(sources, masks, roi, resolution), roi, target) >= 0.5
    return target, sources, masks, roi, carved, truth


# The voxel-carving acceptance test runs where the silhouettes have interior (1374-3029 px at
# 128 px crops, against 371-828 at 64): the disagreement of any two sound methods is a band on
# the silhouette's edge, and its share of IoU halves when the crop's linear resolution doubles.
CARVING_CROP_PX = 128
# Voxels at most 0.3 px wide, not 0.5: at half a pixel the reference's own grid decides the dome
# (transfer vs voxels 0.9797 on one half-pixel grid, 0.9811-0.9833 on two others,
# docs/transfer.md); at 0.3 px the worst case is 0.9839, and the test stays near 20 s.
CARVING_FOOTPRINT_PX = 0.3
CARVING_OCTREE_LEVELS = 3


def uniform_grid_by_octree(sources, masks, roi, resolution, levels: int):
    """Uniform binary voxel carving at the grid ``ceil(resolution / 2**levels) * 2**levels``,
    as the octree's kept boxes (``octree_carve``): a box is only pruned when all its voxel
    centers share its verdict, so the kept boxes are the kept voxels' union, at the cost of the
    surface's voxels instead of the volume's (test_octree_keeps_the_uniform_voxel_hull).
    Returns (boxes, the uniform grid's resolution)."""
    coarse = tuple(int(np.ceil(r / 2**levels)) for r in resolution)
    boxes = octree_carve(sources, masks, roi, coarse, levels)
    return boxes.select(boxes.kept), tuple(c * 2**levels for c in coarse)


@functools.lru_cache(maxsize=None)
def fine_carving_case(kind: str):
    """carving_views at CARVING_CROP_PX and binary voxel carving with voxels at most
    CARVING_FOOTPRINT_PX wide in every view, rendered into the target (bool)."""
    target, sources, masks, roi, _ = carving_views(kind, CARVING_CROP_PX)
    resolution = matched_resolution([target, *sources], roi, footprint_px=CARVING_FOOTPRINT_PX)
    kept, _ = uniform_grid_by_octree(sources, masks, roi, resolution, CARVING_OCTREE_LEVELS)
    return target, sources, masks, roi, render_boxes(kept, target)


@functools.lru_cache(maxsize=None)
def exact_case(kind: str) -> torch.Tensor:
    """The exact silhouette of the conservative hull in carving_case's target (no step, no voxel)."""
    target, sources, masks, roi, _, _ = carving_case(kind)
    return exact_hull(target, sources, masks, roi)


def edge_band(mask: torch.Tensor) -> torch.Tensor:
    """Pixels with an 8-neighbour of the other value (both sides of the silhouette's edge)."""
    m = mask.numpy().astype(np.uint8)
    kernel = np.ones((3, 3), np.uint8)
    return torch.as_tensor(cv2.dilate(m, kernel) != cv2.erode(m, kernel))


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("kind", RIG_KINDS)
def test_binary_transfer_differs_from_voxel_carving_only_at_the_edge(kind, method):
    target, sources, masks, roi, carved, truth = carving_case(kind)
    hull = shape_transfer(target, sources, masks, roi, method=method) >= 0.5
    assert carved.sum() > 200 and hull.sum() > 200
    differ = hull ^ carved
    # No holes, no blobs: every disagreement is one pixel off the reference's silhouette.
    assert not (differ & ~edge_band(carved)).any()
    # What the reference keeps and the transfer drops is never true foreground.
    assert not (carved & ~hull & truth).any()
    assert coverage(hull.double(), truth) >= 0.995


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("kind", RIG_KINDS)
def test_binary_transfer_matches_exact_hull(kind, method):
    # The transfer samples the ray at <= 0.5 px steps, so it can only miss crossings of the
    # hull shorter than a step: it is inside the exact answer and close to it.
    target, sources, masks, roi, _, _ = carving_case(kind)
    exact = exact_case(kind)
    hull = shape_transfer(target, sources, masks, roi, method=method) >= 0.5
    assert not (hull & ~exact).any()
    assert iou(hull, exact) >= 0.98


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("kind", RIG_KINDS)
def test_binary_transfer_matches_voxel_carving(kind, method):
    # At 128 px crops, against voxels <= 0.3 px wide in every view (fine_carving_case).
    target, sources, masks, roi, carved = fine_carving_case(kind)
    hull = shape_transfer(target, sources, masks, roi, method=method) >= 0.5
    assert carved.sum() > 1000  # the silhouette has interior, not only edge
    assert iou(hull, carved) >= 0.98


# ------------------------------------------------------------------------------ rules
@pytest.mark.parametrize("method", METHODS)
def test_rays_missing_the_roi_get_zero_and_others_are_positive(method):
    # The target looks past the box's edge: part of its rays miss it.
    target = look_at("t", (0.0, -3.5, 0.2), at=(1.2, 0.0, 0.2), size=(64, 48))
    sources = make_rig("ring", 3, seed=3, size=(64, 48))[1:]
    probs = torch.full((2, 48, 64), 0.7, dtype=torch.float64)
    out = shape_transfer(target, sources, probs, ROI(*map(np.array, ROI_BOX)), method=method)
    o, d = target.ray(target.pixel_grid().reshape(-1, 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (np.array(ROI_BOX[0]) - o) / d, (np.array(ROI_BOX[1]) - o) / d
    near = np.minimum(t0, t1).max(1)
    far = np.maximum(t0, t1).min(1)
    misses = torch.as_tensor((far < 0) | (near > far)).reshape(48, 64)
    clear_hits = torch.as_tensor((far - np.maximum(near, 0)) > 1e-3).reshape(48, 64)
    assert misses.any() and clear_hits.any()
    assert torch.all(out[misses] == 0)
    assert torch.all(out[clear_hits] > 0.48)  # 0.7^2 where both see it, 0.7 or 1 otherwise


@pytest.mark.parametrize("method", METHODS)
def test_subject_leaving_a_source_is_not_carved(method):
    # A source so close that the subject overflows its image: the hull must still cover the
    # target's true mask, because points outside that source's image are not carved by it.
    target = look_at("t", (3.4, 0.3, 0.3))
    near_source = look_at("near", (0.2, 1.6, 0.3), at=(0.0, 0.0, 0.3), f=120.0)
    other = look_at("o", (-2.0, 2.5, 1.2))
    truth_near = render_mask(near_source)
    assert truth_near[0].any() or truth_near[-1].any() or truth_near[:, 0].any() or truth_near[:, -1].any()
    sources = [near_source, other]
    out = shape_transfer(target, sources, masks_of(sources), ROI_BOX, method=method)
    assert coverage(out, render_mask(target)) >= 0.995


@pytest.mark.parametrize("method", METHODS)
def test_batch_equals_separate_calls_and_chunking_does_not_change_result(method):
    cams = make_rig("ring", 4, seed=4, size=(40, 30))
    target, sources = cams[0], cams[1:]
    probs = torch.stack([smooth_maps(3, 30, 40, seed=s) for s in range(4)]).reshape(2, 2, 3, 30, 40)
    batched = shape_transfer(target, sources, probs, ROI_BOX, method=method)
    assert batched.shape == (2, 2, 30, 40)
    for i in range(2):
        for j in range(2):
            single = shape_transfer(target, sources, probs[i, j], ROI_BOX, method=method)
            torch.testing.assert_close(batched[i, j], single, rtol=0, atol=1e-12)
    tiny = shape_transfer(target, sources, probs, ROI_BOX, method=method, max_memory_bytes=200_000)
    torch.testing.assert_close(tiny, batched, rtol=0, atol=1e-12)


@pytest.mark.parametrize("method", METHODS)
def test_gradcheck_float64(method):
    target = look_at("t", (3.0, 0.0, 0.2), f=5.0, size=(6, 6))
    sources = [look_at("a", (0.3, 3.0, 0.5), f=7.0, size=(8, 8)),
               look_at("b", (-2.2, -2.0, 0.8), f=7.0, size=(8, 8))]
    probs = (0.2 + 0.6 * torch.rand(2, 8, 8, dtype=torch.float64,
                                    generator=torch.Generator().manual_seed(0))).requires_grad_()

    def fn(p):
        return shape_transfer(target, sources, p, ROI_BOX, method=method)

    out = fn(probs)
    assert (out > 0).sum() > 10  # the case is not vacuous
    assert torch.autograd.gradcheck(fn, (probs,), eps=1e-6, atol=1e-7)


@pytest.mark.parametrize("method", METHODS)
def test_float32_matches_float64(method):
    cams = make_rig("dome", 3, seed=5, size=(48, 36))
    probs = smooth_maps(2, 36, 48, seed=1)
    out64 = shape_transfer(cams[0], cams[1:], probs, ROI_BOX, method=method)
    out32 = shape_transfer(cams[0], cams[1:], probs.float(), ROI_BOX, method=method)
    assert out32.dtype == torch.float32
    assert (out32.double() - out64).abs().mean() < 1e-3


@pytest.mark.parametrize("method", METHODS)
def test_tolerance_absorbs_calibration_error(method):
    cams = make_rig("ring", 4, seed=6)
    target, sources = cams[0], cams[1:]
    truth = render_mask(target)
    masks = masks_of(sources)
    # The masks come from the true cameras; the transfer is told slightly wrong ones.
    shifted = [c.replace(K=c.K + np.array([[0, 0, 2.0], [0, 0, -1.5], [0, 0, 0]])) for c in sources]
    exact = shape_transfer(target, shifted, masks, ROI_BOX, method=method)
    tolerant = shape_transfer(target, shifted, masks, ROI_BOX, method=method, tolerance_px=3.0)
    assert coverage(exact, truth) < 0.995
    assert coverage(tolerant, truth) >= 0.995
    assert torch.all(tolerant >= exact)


def test_bad_inputs_raise_value_error_naming_the_field():
    cams = make_rig("ring", 3, size=(16, 12))
    probs = torch.rand(2, 12, 16)
    with pytest.raises(ValueError, match="source_probs"):
        shape_transfer(cams[0], cams[1:], torch.rand(3, 12, 16), ROI_BOX)
    with pytest.raises(ValueError, match="source_probs"):
        shape_transfer(cams[0], cams[1:], torch.rand(2, 12, 15), ROI_BOX)
    with pytest.raises(ValueError, match="source_probs"):
        shape_transfer(cams[0], cams[1:], probs.long(), ROI_BOX)
    with pytest.raises(ValueError, match="sources"):
        shape_transfer(cams[0], [], probs[:0], ROI_BOX)
    with pytest.raises(ValueError, match="roi"):
        shape_transfer(cams[0], cams[1:], probs, ((0, 0, 0), (1, -1, 1)))
    with pytest.raises(ValueError, match="roi"):
        shape_transfer(cams[0], cams[1:], probs, (0, 0, 0))
    with pytest.raises(ValueError, match="method"):
        shape_transfer(cams[0], cams[1:], probs, ROI_BOX, method="voxels")
    with pytest.raises(ValueError, match="tolerance_px"):
        shape_transfer(cams[0], cams[1:], probs, ROI_BOX, tolerance_px=-1)
    with pytest.raises(ValueError, match="max_memory_bytes"):
        shape_transfer(cams[0], cams[1:], probs, ROI_BOX, max_memory_bytes=0)




@pytest.mark.parametrize("radius", [0.0, 0.7, 1.0, 1.5, 2.0, 2.9, 3.0, 4.3])
def test_dilate_maps_is_the_max_over_the_disc(radius):
    # Reference: every offset (dx, dy) with dx^2 + dy^2 <= radius^2, pixels beyond the border
    # not taking part; on random maps with ties (quantised values), values must be equal.
    g = torch.Generator().manual_seed(int(radius * 10))
    maps = torch.round(torch.rand(2, 3, 17, 23, generator=g, dtype=torch.float64) * 8) / 8
    r = int(math.floor(radius))
    expected = maps.clone()
    H, W = maps.shape[-2:]
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            if dx * dx + dy * dy > radius * radius:
                continue
            shifted = torch.full_like(maps, -math.inf)
            ys, xs = slice(max(0, -dy), min(H, H - dy)), slice(max(0, -dx), min(W, W - dx))
            yt, xt = slice(max(0, dy), min(H, H + dy)), slice(max(0, dx), min(W, W + dx))
            shifted[..., ys, xs] = maps[..., yt, xt]
            expected = torch.maximum(expected, shifted)
    assert torch.equal(dilate_maps(maps, radius), expected)
    # Differentiable: the gradient is one unit per output pixel, routed to the window's maxima.
    x = torch.rand(1, 2, 9, 11, dtype=torch.float64, requires_grad=True)
    dilate_maps(x, radius).sum().backward()
    assert torch.allclose(x.grad.sum(), torch.tensor(float(2 * 9 * 11), dtype=torch.float64))
