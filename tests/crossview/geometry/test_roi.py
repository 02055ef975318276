"""ROI estimation from masks and square crop boxes (crossview.geometry.roi)."""
from __future__ import annotations

import numpy as np
import pytest

from crossview.geometry.camera import Camera, crop_image
from crossview.geometry.rig import ROI, Rig
from crossview.geometry.roi import crop_box, crop_boxes, crop_camera, default_search_box, estimate_roi

# Two spheres (center, radius): a subject that is not itself a box.
SPHERES = [(np.array([0.2, -0.1, 0.1]), 0.35), (np.array([-0.3, 0.25, -0.1]), 0.25)]
RESOLUTION = 24


def look_at(name: str, center, target=(0.0, 0.0, 0.0), *, f=140.0, size=(160, 120)) -> Camera:
    center, target = np.asarray(center, dtype=np.float64), np.asarray(target, dtype=np.float64)
    z = (target - center) / np.linalg.norm(target - center)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    w, h = size
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]])
    return Camera(name=name, K=K, R=R, t=-R @ center, width=w, height=h)


def ring(n=8, radius=4.0, height=1.0) -> list[Camera]:
    angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return [look_at(f"cam{i:02d}", (radius * np.cos(a), radius * np.sin(a), height * (-1) ** i))
            for i, a in enumerate(angles)]


def sphere_mask(camera: Camera) -> np.ndarray:
    """Pixels whose center's ray meets a sphere (analytic silhouette)."""
    origin, dirs = camera.ray(camera.pixel_grid())
    mask = np.zeros((camera.height, camera.width), dtype=bool)
    for center, radius in SPHERES:
        along = dirs @ (center - origin)
        closest = origin + dirs * along[..., None]
        mask |= (along > 0) & (np.linalg.norm(closest - center, axis=-1) <= radius)
    return mask


def spheres_box() -> tuple[np.ndarray, np.ndarray]:
    lo = np.min([c - r for c, r in SPHERES], axis=0)
    hi = np.max([c + r for c, r in SPHERES], axis=0)
    return lo, hi


def hull_box_brute_force(cameras, masks, lo, hi, n=72) -> tuple[np.ndarray, np.ndarray]:
    """Bounding box of the hull's points on a fine grid (point tests, written independently)."""
    axes = [np.linspace(lo[k], hi[k], n) for k in range(3)]
    X = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    inside = np.ones(len(X), dtype=bool)
    seen = np.zeros(len(X), dtype=int)
    for cam, mask in zip(cameras, masks):
        uv, depth = cam.project(X)
        px = np.round(uv).astype(int)
        visible = (depth > 0) & (px[:, 0] >= 0) & (px[:, 0] < cam.width) & (px[:, 1] >= 0) & (px[:, 1] < cam.height)
        fg = np.zeros(len(X), dtype=bool)
        fg[visible] = mask[px[visible, 1], px[visible, 0]]
        inside &= fg | ~visible
        seen += visible
    points = X[inside & (seen >= 2)]
    return points.min(axis=0), points.max(axis=0), X, inside & (seen >= 2)


@pytest.fixture(scope="module")
def views():
    cameras = ring()
    return cameras, [sphere_mask(c) for c in cameras]


@pytest.fixture(scope="module")
def estimated(views):
    cameras, masks = views
    return estimate_roi(cameras, masks, resolution=RESOLUTION, margin=0.05)


# ----------------------------------------------------------------------------- estimate_roi
def test_estimated_roi_contains_the_object(views, estimated):
    lo, hi = spheres_box()
    assert np.all(estimated.min <= lo) and np.all(estimated.max >= hi)


def test_estimated_roi_is_the_hull_box_within_margin_and_voxels(views, estimated):
    cameras, masks = views
    s_lo, s_hi = spheres_box()
    pad = 0.4 * (s_hi - s_lo)
    h_lo, h_hi, X, inside = hull_box_brute_force(cameras, masks, s_lo - pad, s_hi + pad)
    # The brute-force grid must reach beyond the hull, or its box would be clipped.
    grid_lo, grid_hi = X.min(axis=0), X.max(axis=0)
    assert np.all(h_lo > grid_lo) and np.all(h_hi < grid_hi)
    grid_step = (grid_hi - grid_lo) / 71
    # The setup is meaningful: 8 views make the hull close to the spheres' own box (which it
    # holds up to the grid step and the half-pixel sampling of the masks, 4 units / 140 px / 2).
    tol = grid_step + 4.5 / 140 / 2
    assert np.all(h_lo <= s_lo + tol) and np.all(h_hi >= s_hi - tol)
    assert np.all((h_hi - h_lo) < 1.25 * (s_hi - s_lo))
    # Undo the 5 % margin, then compare with the hull's box.
    extent = (estimated.max - estimated.min) / 1.1
    core_lo, core_hi = estimated.min + 0.05 * extent, estimated.max - 0.05 * extent
    assert np.all(core_lo <= h_lo + grid_step) and np.all(core_hi >= h_hi - grid_step)
    # Final voxels are about extent / RESOLUTION; allow two of them per side.
    voxel = (h_hi - h_lo) / RESOLUTION * 1.2
    assert np.all(core_lo >= h_lo - 2 * voxel - grid_step), (core_lo, h_lo, voxel)
    assert np.all(core_hi <= h_hi + 2 * voxel + grid_step), (core_hi, h_hi, voxel)


def test_estimate_with_an_explicit_search_box(views):
    cameras, masks = views
    s_lo, s_hi = spheres_box()
    roi = estimate_roi(cameras, masks, search=ROI([-2, -2, -2], [2, 2, 2]), resolution=16,
                       refinements=1, margin=0.0)
    assert np.all(roi.min <= s_lo) and np.all(roi.max >= s_hi)
    assert np.all(roi.max - roi.min < 1.5 * (s_hi - s_lo))


def test_default_search_box_holds_cameras_and_their_convergence_point():
    cameras = ring()
    box = default_search_box(cameras)
    for point in [c.center for c in cameras] + [np.zeros(3)]:
        assert np.all(box.min < point) and np.all(box.max > point)


def test_estimate_rejects_bad_inputs(views):
    cameras, masks = views
    bad = list(masks)
    bad[3] = masks[3][:-1]
    with pytest.raises(ValueError, match="cam03"):
        estimate_roi(cameras, bad, resolution=8)
    with pytest.raises(ValueError, match="masks"):
        estimate_roi(cameras, masks[:-1], resolution=8)
    with pytest.raises(ValueError, match="at least 2"):
        estimate_roi(cameras[:1], masks[:1], resolution=8)
    with pytest.raises(ValueError, match="empty"):
        estimate_roi(cameras, [np.zeros_like(m) for m in masks], resolution=8)
    with pytest.raises(ValueError, match="resolution"):
        estimate_roi(cameras, masks, resolution=1)


# ----------------------------------------------------------------------------- crop boxes
ROI_BOX = ROI([-0.5, -0.4, -0.3], [0.6, 0.5, 0.45])


def edges_contain(box, uv, tol=1e-9) -> bool:
    x0, y0, x1, y1 = box
    tol *= x1 - x0  # rounding of the box edges
    x0, y0, x1, y1 = x0 - tol, y0 - tol, x1 + tol, y1 + tol
    return bool(np.all((uv[:, 0] >= x0) & (uv[:, 0] <= x1) & (uv[:, 1] >= y0) & (uv[:, 1] <= y1)))


@pytest.mark.parametrize("margin", [0.0, 0.1, 0.5])
def test_crop_boxes_are_square_and_hold_the_roi(margin):
    rig = Rig("ring", tuple(ring()), ROI_BOX)
    boxes = crop_boxes(rig, margin=margin)
    assert set(boxes) == set(rig.names)
    for cam in rig:
        box = boxes[cam.name]
        x0, y0, x1, y1 = box
        assert x1 - x0 == pytest.approx(y1 - y0, rel=1e-12)
        uv, _ = cam.project(ROI_BOX.corners)
        assert edges_contain(box, uv)
        # Side is the larger projected extent grown by the margin on both sides.
        extent = (uv.max(axis=0) - uv.min(axis=0)).max()
        assert x1 - x0 == pytest.approx(extent * (1 + 2 * margin), rel=1e-12)
        cropped, same_box = crop_camera(cam, ROI_BOX, size=200, margin=margin)
        assert same_box == box and cropped.size == (200, 200)
        uv_c, _ = cropped.project(ROI_BOX.corners)
        assert np.all(uv_c >= -0.5 - 1e-9) and np.all(uv_c <= 199.5 + 1e-9)


@pytest.mark.parametrize("look_x", [2.2, 2.6])
def test_crop_box_slides_into_the_image_without_losing_the_roi(look_x):
    # The ROI projects near the left edge of a wide image: the square, centered, would stick
    # out (2.2: the projection itself is inside the image; 2.6: it is cut by the edge).
    cam = look_at("edge", (0.0, -4.0, 0.0), (look_x, 0.0, 0.0), size=(400, 300), f=300)
    roi = ROI([-0.3, -0.3, -0.3], [0.3, 0.3, 0.3])
    uv, _ = cam.project(roi.corners)
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    side = (hi - lo).max() * 1.2
    centered_x0 = (lo[0] + hi[0]) / 2 - side / 2
    assert centered_x0 < -0.5  # the centered box would need padding
    x0, y0, x1, y1 = crop_box(cam, roi, margin=0.1)
    assert x1 - x0 == pytest.approx(side)
    assert edges_contain((x0, y0, x1, y1), uv)
    if lo[0] >= -0.5:
        assert x0 == pytest.approx(-0.5)  # slid right up to the edge: no padding at all
    else:
        assert x0 == pytest.approx(lo[0])  # slid as far as the projection allows
    # Vertically the square fits and the projection is central: it stays centered.
    assert (y0 + y1) / 2 == pytest.approx((lo[1] + hi[1]) / 2)
    assert y0 >= -0.5 and y1 <= 299.5


def test_crop_box_larger_than_the_image_covers_it():
    cam = look_at("close", (0.0, -2.0, 0.0), size=(120, 90), f=100)
    roi = ROI([-1.0, -0.5, -0.8], [1.0, 0.5, 0.8])
    x0, y0, x1, y1 = crop_box(cam, roi, margin=0.1)
    assert x1 - x0 > 120
    assert x0 <= -0.5 and x1 >= 119.5 and y0 <= -0.5 and y1 >= 89.5
    uv, _ = cam.project(roi.corners)
    assert edges_contain((x0, y0, x1, y1), uv)


def test_crop_image_agrees_with_the_cropped_camera():
    cam = look_at("img", (0.5, -4.0, 0.8), size=(320, 240), f=260)
    points = np.array([[0.1, 0.2, -0.1], [-0.3, -0.2, 0.2], [0.4, 0.1, 0.3]])
    uv, _ = cam.project(points)
    yy, xx = np.mgrid[0:cam.height, 0:cam.width].astype(np.float64)
    sigma = 2.5
    cropped, box = crop_camera(cam, ROI_BOX, size=100, margin=0.1)
    uv_c, _ = cropped.project(points)
    for (u, v), (uc, vc) in zip(uv, uv_c):
        # A Gaussian blob on the projected point; its centroid marks the feature in the crop.
        image = np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * sigma**2)).astype(np.float32)
        crop = crop_image(image, box, 100).astype(np.float64)
        gy, gx = np.mgrid[0:100, 0:100]
        near = (gx - uc) ** 2 + (gy - vc) ** 2 < (4 * sigma * cropped.K[0, 0] / cam.K[0, 0]) ** 2
        weights = crop * near
        centroid = np.array([(weights * gx).sum(), (weights * gy).sum()]) / weights.sum()
        np.testing.assert_allclose(centroid, [uc, vc], atol=0.1)


def test_crop_box_rejects_bad_inputs():
    cam = look_at("front", (0.0, -4.0, 0.0))
    behind = ROI([-0.2, -6.0, -0.2], [0.2, -5.0, 0.2])
    with pytest.raises(ValueError, match="'front'"):
        crop_box(cam, behind)
    with pytest.raises(ValueError, match="margin"):
        crop_box(cam, ROI_BOX, margin=-0.1)
    with pytest.raises(ValueError, match="roi"):
        crop_box(cam, "box")
    with pytest.raises(ValueError, match="no ROI"):
        crop_boxes(Rig("bare", (cam,)))


def test_estimate_on_the_middlebury_dino(middlebury_dir):
    """Real masks (the data set's own thresholding recipe) from 15 narrow-FOV ring views."""
    import cv2

    from crossview.formats.middlebury import read_middlebury_par

    folder = middlebury_dir / "dinoSparseRing"
    rig = read_middlebury_par(folder / "dinoSR_par.txt")
    good = set((folder / "dinoSR_good_silhouette_images.txt").read_text().split())
    cameras, masks = [], []
    for cam in rig:
        if f"{cam.name}.png" not in good:
            continue
        image = cv2.imread(str(folder / f"{cam.name}.png")).astype(np.float32) / 255
        mask = (image.max(axis=2) > 0.19).astype(np.uint8)
        mask = cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (21, 21)))
        mask = cv2.erode(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (15, 15)))
        cameras.append(cam)
        masks.append(mask > 0)
    # The README's tight bounding box of the dinosaur.
    tight_lo = np.array([-0.061897, -0.018874, -0.057845])
    tight_hi = np.array([0.010897, 0.068227, 0.015495])
    roi = estimate_roi(cameras, masks, resolution=32, margin=0.0, min_views=8)
    assert np.all(roi.min <= tight_lo) and np.all(roi.max >= tight_hi)
    assert np.all(roi.max - roi.min < 2.0 * (tight_hi - tight_lo))
