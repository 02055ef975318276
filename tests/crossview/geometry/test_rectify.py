"""Stereo rectification of camera pairs and homography warps (crossview.geometry.rectify)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from crossview.geometry.camera import Camera
from crossview.geometry.rectify import Rectification, rectify_pair, warp_map


def look_at(name: str, center, target, *, up=(0.0, 0.0, 1.0), f=300.0, size=(320, 240),
            principal=None) -> Camera:
    """A pinhole camera at ``center`` whose +z axis looks at ``target`` (+y roughly -up)."""
    center, target, up = (np.asarray(v, dtype=np.float64) for v in (center, target, up))
    z = target - center
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    w, h = size
    cx, cy = principal if principal is not None else ((w - 1) / 2, (h - 1) / 2)
    K = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1]])
    return Camera(name=name, K=K, R=R, t=-R @ center, width=w, height=h)


def random_pair(rng: np.random.Generator) -> tuple[Camera, Camera]:
    """Two cameras 2.5-3.5 units from the origin, looking near it, 25 to 80 degrees apart.

    The angle keeps each epipole well outside the other image (closer pairs are the degenerate
    case, tested on its own).
    """
    while True:
        dirs = rng.normal(size=(2, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        if np.cos(np.radians(80)) < dirs[0] @ dirs[1] < np.cos(np.radians(25)):
            break
    cams = []
    for i, d in enumerate(dirs):
        w, h = int(rng.integers(100, 400)), int(rng.integers(100, 400))
        cams.append(look_at(f"cam{i}", d * rng.uniform(2.5, 3.5), rng.normal(scale=0.1, size=3),
                            up=rng.normal(size=3), f=rng.uniform(250, 600), size=(w, h),
                            principal=(w / 2 + rng.normal(scale=5), h / 2 + rng.normal(scale=5))))
    return cams[0], cams[1]


def homogeneous_apply(H: np.ndarray, uv: np.ndarray) -> np.ndarray:
    p = np.concatenate([uv, np.ones(uv.shape[:-1] + (1,))], axis=-1) @ H.T
    return p[..., :2] / p[..., 2:]


def points_near_origin(rng, n=200, spread=0.5) -> np.ndarray:
    return rng.uniform(-spread, spread, size=(n, 3))


@pytest.fixture(params=range(12))
def pair(request) -> tuple[Camera, Camera, Rectification]:
    rng = np.random.default_rng(1000 + request.param)
    target, source = random_pair(rng)
    return target, source, rectify_pair(target, source)


def test_points_project_to_the_same_row_with_positive_disparity(pair):
    target, source, rect = pair
    X = points_near_origin(np.random.default_rng(7))
    uv_t, z_t = rect.target_rect.project(X)
    uv_s, z_s = rect.source_rect.project(X)
    assert np.all(z_t > 0) and np.all(z_s > 0)
    np.testing.assert_allclose(uv_t[:, 1], uv_s[:, 1], rtol=0, atol=1e-9)
    disparity = uv_t[:, 0] - uv_s[:, 0]
    assert np.all(disparity > 0)
    # Both rectified cameras share R_rect, so the target's rectified depth is the one to use.
    np.testing.assert_allclose(disparity, rect.disparity(z_t), rtol=1e-9)


def test_rectified_cameras_keep_centers_and_share_intrinsics(pair):
    target, source, rect = pair
    np.testing.assert_allclose(rect.target_rect.center, target.center, atol=1e-12)
    np.testing.assert_allclose(rect.source_rect.center, source.center, atol=1e-12)
    for cam in (rect.target_rect, rect.source_rect):
        assert isinstance(cam, Camera)  # construction validated K and R
        np.testing.assert_array_equal(cam.K, rect.K_rect)
        np.testing.assert_array_equal(cam.R, rect.R_rect)
        assert cam.is_pinhole
    assert rect.K_rect[0, 0] == rect.K_rect[1, 1]
    assert rect.target_size == target.size
    # x axis is the baseline, pointing to the source.
    baseline = source.center - target.center
    np.testing.assert_allclose(rect.R_rect[0], baseline / np.linalg.norm(baseline), atol=1e-12)
    assert rect.baseline == pytest.approx(np.linalg.norm(baseline))
    # The rectified view stays close to the target's: z axes within 90 degrees.
    assert rect.R_rect[2] @ target.R[2] > 0


def test_homographies_map_original_projections_to_rectified_projections(pair):
    target, source, rect = pair
    X = points_near_origin(np.random.default_rng(3))
    for original, rectified, H in ((target, rect.target_rect, rect.target_H),
                                   (source, rect.source_rect, rect.source_H)):
        uv, _ = original.project(X)
        expected, _ = rectified.project(X)
        np.testing.assert_allclose(homogeneous_apply(H, uv), expected, rtol=0, atol=1e-7)


def test_target_image_lands_inside_the_rectified_image_tightly(pair):
    target, _, rect = pair
    w, h = rect.target_size
    edges = np.array([[-0.5, -0.5], [target.width - 0.5, -0.5],
                      [target.width - 0.5, target.height - 0.5], [-0.5, target.height - 0.5]])
    # Points along the border too: a homography maps the border's segments to segments, so
    # the corners suffice, but the samples check the claim rather than assume it.
    s = np.linspace(0, 1, 50)[:, None]
    border = np.concatenate([a + s * (b - a) for a, b in zip(edges, np.roll(edges, -1, axis=0))])
    mapped = homogeneous_apply(rect.target_H, border)
    tol = 1e-7
    assert np.all(mapped[:, 0] >= -0.5 - tol) and np.all(mapped[:, 0] <= w - 0.5 + tol)
    assert np.all(mapped[:, 1] >= -0.5 - tol) and np.all(mapped[:, 1] <= h - 0.5 + tol)
    # Nothing wasted: the image spans the full width or the full height.
    span = mapped.max(axis=0) - mapped.min(axis=0)
    assert max(span[0] / w, span[1] / h) == pytest.approx(1.0, abs=1e-9)


def test_fit_source_keeps_both_images_inside():
    rng = np.random.default_rng(5)
    target, source = random_pair(rng)
    rect = rectify_pair(target, source, size=(150, 120), fit_source=True)
    assert rect.target_size == rect.source_size == (150, 120)
    for cam, H in ((target, rect.target_H), (source, rect.source_H)):
        corners = np.array([[-0.5, -0.5], [cam.width - 0.5, -0.5], [cam.width - 0.5, cam.height - 0.5],
                            [-0.5, cam.height - 0.5]])
        mapped = homogeneous_apply(H, corners)
        assert np.all(mapped >= -0.5 - 1e-7) and np.all(mapped <= np.array([149.5, 119.5]) + 1e-7)


def test_source_on_the_left_still_gives_positive_disparity():
    target = look_at("t", (0, -3, 0), (0, 0, 0))
    left = look_at("s", (-1, -3, 0), (0, 0, 0))  # camera x points to world +x: source on the left
    rect = rectify_pair(target, left)
    X = points_near_origin(np.random.default_rng(0), spread=0.3)
    uv_t, _ = rect.target_rect.project(X)
    uv_s, _ = rect.source_rect.project(X)
    assert np.all(uv_t[:, 0] - uv_s[:, 0] > 0)
    np.testing.assert_allclose(uv_t[:, 1], uv_s[:, 1], atol=1e-9)


def test_degenerate_pairs_raise():
    target = look_at("front", (0, -3, 0), (0, 0, 0))
    behind = look_at("behind", (0, -2, 0), (0, 0, 0))  # baseline along the viewing direction
    with pytest.raises(ValueError, match="parallel"):
        rectify_pair(target, behind)
    with pytest.raises(ValueError, match="coincide"):
        rectify_pair(target, look_at("same", (0, -3, 0), (0, 0, 1)))
    # Epipole inside the image (mostly forward motion): the image cannot be rectified uncut.
    ahead = look_at("ahead", (0.2, -2, 0), (0, 0, 0))
    with pytest.raises(ValueError, match="'front'"):
        rectify_pair(target, ahead)
    with pytest.raises(ValueError, match="size"):
        rectify_pair(target, look_at("side", (1, -3, 0), (0, 0, 0)), size=(0, 10))


# ----------------------------------------------------------------------------- warp_map
def test_warp_identity_returns_input():
    prob = torch.rand(2, 3, 17, 23, dtype=torch.float64)
    out = warp_map(prob, np.eye(3), (23, 17))
    torch.testing.assert_close(out, prob, rtol=0, atol=1e-12)


def test_warp_integer_translation_is_a_shift_with_fill():
    prob = torch.rand(19, 25, dtype=torch.float32)
    H = np.array([[1.0, 0, 3], [0, 1, -2], [0, 0, 1]])  # input (u, v) -> output (u + 3, v - 2)
    out = warp_map(prob, H, (25, 19), fill=-1.0)
    assert out.dtype == torch.float32
    # grid_sample takes its grid in the maps' dtype, and a float32 coordinate normalised to
    # [-1, 1] and back lands up to (size - 1) ulps of 1.0 off the integer; bilinear weights
    # turn that into the same fraction of a neighbour difference (< 1 for maps in [0, 1]).
    # A wrong shift is off by a whole neighbour difference, ~0.3 on average.
    coordinate_error = (25 - 1) * torch.finfo(torch.float32).eps
    torch.testing.assert_close(out[:17, 3:], prob[2:, :22], rtol=0, atol=coordinate_error)
    assert torch.all(out[:, :3] == -1.0) and torch.all(out[17:, :] == -1.0)


def test_warp_half_pixel_translation_interpolates_bilinearly():
    prob = torch.rand(10, 12, dtype=torch.float64)
    H = np.array([[1.0, 0, 0.5], [0, 1, 0], [0, 0, 1]])
    out = warp_map(prob, H, (12, 10))
    # Output pixel u samples input u - 0.5, halfway between columns u - 1 and u.
    torch.testing.assert_close(out[:, 1:], (prob[:, :-1] + prob[:, 1:]) / 2, rtol=0, atol=1e-12)
    # Output column 0 samples -0.5: the image edge, holding the border value.
    torch.testing.assert_close(out[:, 0], prob[:, 0], rtol=0, atol=1e-12)


def test_warp_by_rectification_is_exact_on_linear_maps():
    rng = np.random.default_rng(11)
    target, source = random_pair(rng)
    rect = rectify_pair(target, source)
    # A map linear in pixel coordinates is reproduced exactly by bilinear sampling.
    a, b, c = 0.3, -0.7, 5.0
    grid = torch.as_tensor(target.pixel_grid())
    prob = a * grid[..., 0] + b * grid[..., 1] + c
    out = warp_map(prob, rect.target_H, rect.target_size, fill=float("nan"))
    pre = homogeneous_apply(np.linalg.inv(rect.target_H), rect.target_rect.pixel_grid())
    inside = ((pre[..., 0] >= -0.5) & (pre[..., 0] <= target.width - 0.5)
              & (pre[..., 1] >= -0.5) & (pre[..., 1] <= target.height - 0.5))
    assert inside.mean() > 0.2  # the test must sample a real part of the image
    np.testing.assert_array_equal(torch.isnan(out).numpy(), ~inside)
    # Inside, away from the half-pixel border band where the edge value is held.
    interior = ((pre[..., 0] >= 0) & (pre[..., 0] <= target.width - 1)
                & (pre[..., 1] >= 0) & (pre[..., 1] <= target.height - 1))
    expected = a * pre[..., 0] + b * pre[..., 1] + c
    np.testing.assert_allclose(out.numpy()[interior], expected[interior], rtol=0, atol=1e-8)


def test_warp_batched_per_map_homographies():
    prob = torch.rand(3, 8, 9, dtype=torch.float64)
    Hs = np.stack([np.array([[1.0, 0, k], [0, 1, 0], [0, 0, 1]]) for k in (0, 1, 2)])
    out = warp_map(prob, Hs, (9, 8), fill=0.0)
    for k in range(3):
        torch.testing.assert_close(out[k, :, k:], prob[k, :, :9 - k], rtol=0, atol=1e-12)
        assert torch.all(out[k, :, :k] == 0)


def test_warp_gradcheck_float64():
    prob = torch.rand(2, 6, 7, dtype=torch.float64, requires_grad=True)
    H = np.array([[0.9, 0.1, 0.7], [-0.05, 1.1, -0.3], [0.01, -0.02, 1.0]])
    assert torch.autograd.gradcheck(lambda p: warp_map(p, H, (8, 5), fill=0.25), (prob,))


def test_warp_rejects_bad_inputs():
    prob = torch.rand(4, 5)
    with pytest.raises(ValueError, match="H must be"):
        warp_map(prob, np.eye(2), (5, 4))
    with pytest.raises(ValueError, match="out_size"):
        warp_map(prob, np.eye(3), (0, 4))
    with pytest.raises(ValueError, match="float32 or float64"):
        warp_map(prob.to(torch.int64), np.eye(3), (5, 4))
