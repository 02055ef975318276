"""Shape-belief transfer (paper Eq. maxpool / maxpool1): properties on analytic scenes.

The scenes are a few spheres and ellipsoids whose masks are rendered exactly (ray tests at
pixel centers), seen from three kinds of rigs: a ring, a dome and handheld cameras at uneven
distances and headings.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from crossview.geometry import ROI, Camera, shape_transfer

METHODS = ["direct", "rectified"]
ROI_BOX = ((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0))


# ------------------------------------------------------------------------------ analytic scene
def look_at(name, center, at=(0, 0, 0), f=70.0, size=(96, 72), up=(0, 0, 1)) -> Camera:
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


# (center, semi-axes): a body, a head, a limb, all inside ROI_BOX.
ELLIPSOIDS = [((0.0, 0.0, 0.0), (0.45, 0.3, 0.55)), ((0.1, 0.05, 0.75), (0.2, 0.2, 0.2)),
              ((0.5, -0.1, 0.1), (0.35, 0.08, 0.08))]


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
            raise ValueError(kind)
        at = rng.uniform(-0.15, 0.15, 3) if kind == "handheld" else (0, 0, 0)
        # Focal length scales with the image so the subject fills the same fraction of it.
        cams.append(look_at(f"cam{i:02d}", center, at, f=70.0 * size[0] / 96, size=size))
    return cams


def masks_of(cams, dtype=torch.float64) -> torch.Tensor:
    return torch.tensor(np.stack([render_mask(c) for c in cams]), dtype=dtype)


def coverage(transferred: torch.Tensor, truth: np.ndarray) -> float:
    truth = torch.as_tensor(truth)
    return (transferred[truth] >= 0.5).double().mean().item()


def iou(a: torch.Tensor, b) -> float:
    b = torch.as_tensor(b)
    return ((a & b).sum() / (a | b).sum()).item()


def smooth_maps(n, H, W, seed, dtype=torch.float64) -> torch.Tensor:
    """Random smooth probability maps: blurred noise squashed into (0, 1)."""
    g = torch.Generator().manual_seed(seed)
    noise = torch.randn(n, 1, H // 8 + 2, W // 8 + 2, generator=g, dtype=dtype)
    up = torch.nn.functional.interpolate(noise, size=(H, W), mode="bicubic", align_corners=True)
    return torch.sigmoid(2 * up[:, 0])


# ------------------------------------------------------------------------------ acceptance
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("kind", ["ring", "dome", "handheld"])
def test_transfer_of_true_masks_covers_true_foreground(kind, method):
    cams = make_rig(kind, 5, seed=1)
    target, sources = cams[0], cams[1:]
    truth = render_mask(target)
    for k in (2, 4):
        out = shape_transfer(target, sources[:k], masks_of(sources[:k]), ROI_BOX, method=method)
        assert out.dtype == torch.float64 and out.shape == (target.height, target.width)
        assert coverage(out, truth) >= 0.995, (kind, k)


@pytest.mark.parametrize("method", METHODS)
def test_hull_iou_grows_with_sources(method):
    cams = make_rig("dome", 9, seed=2)
    target, sources = cams[0], cams[1:]
    truth = render_mask(target)
    ious = []
    for k in (2, 4, 8):
        out = shape_transfer(target, sources[:k], masks_of(sources[:k]), ROI_BOX, method=method)
        ious.append(iou(out >= 0.5, truth))
    assert ious[0] < ious[1] < ious[2], ious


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


# ------------------------------------------------------------------------------ agreement
@pytest.mark.parametrize("kind", ["ring", "dome", "handheld"])
def test_rectified_and_direct_agree_on_soft_maps(kind):
    cams = make_rig(kind, 4, seed=7, size=(64, 48))
    probs = smooth_maps(3, 48, 64, seed=2)
    direct = shape_transfer(cams[0], cams[1:], probs, ROI_BOX, method="direct")
    rectified = shape_transfer(cams[0], cams[1:], probs, ROI_BOX, method="rectified")
    assert (direct - rectified).abs().mean() <= 0.02


@pytest.mark.parametrize("method", METHODS)
def test_binary_transfer_matches_voxel_carving(method):
    from crossview.geometry.carving import matched_resolution, render_occupancy, voxel_carve

    cams = make_rig("ring", 4, seed=1, size=(96, 72))
    masks = masks_of(cams[1:])
    # Voxels at most half a pixel wide in every view: the reference's own discretization
    # (a voxel is carved by its center, rendered by its whole extent) stays below the
    # transfer's half-pixel sampling.
    res = matched_resolution(cams, ROI_BOX, footprint_px=0.5)
    carved = render_occupancy(voxel_carve(cams[1:], masks, ROI_BOX, res), ROI_BOX, cams[0]) >= 0.5
    hull = shape_transfer(cams[0], cams[1:], masks, ROI_BOX, method=method) >= 0.5
    assert iou(hull, carved) >= 0.98
