"""Camera: projection conventions, crops, undistortion and validation errors."""
import numpy as np
import pytest
import torch

from crossview.errors import CalibrationError
from crossview.geometry import ROI, Camera, Rig, crop_homography, crop_image


def look_at_camera(name="cam", center=(0.0, -3.0, 1.0), target=(0.0, 0.0, 0.5), f=200.0, size=(160, 120)):
    c, tgt = np.asarray(center, float), np.asarray(target, float)
    z = tgt - c
    z /= np.linalg.norm(z)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    w, h = size
    K = [[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]]
    return Camera(name, K, R, -R @ c, w, h)


def test_projection_matches_matrix_and_unprojects():
    cam = look_at_camera()
    rng = np.random.default_rng(0)
    X = rng.uniform(-0.5, 0.5, (50, 3)) + [0, 0, 0.5]
    uv, depth = cam.project(X)
    Xh = np.c_[X, np.ones(len(X))] @ cam.P.T
    np.testing.assert_allclose(uv, Xh[:, :2] / Xh[:, 2:], rtol=1e-12)
    np.testing.assert_allclose(cam.unproject(uv, depth), X, atol=1e-9)
    origin, d = cam.ray(uv)
    np.testing.assert_allclose(origin, cam.center)
    along = X - origin
    np.testing.assert_allclose(np.cross(along, d), 0, atol=1e-9)


def test_torch_and_numpy_projection_agree():
    cam = look_at_camera()
    X = np.random.default_rng(1).normal(size=(10, 3))
    uv_np, d_np = cam.project(X)
    uv_t, d_t = cam.project(torch.tensor(X))
    np.testing.assert_allclose(uv_t.numpy(), uv_np, rtol=1e-12)
    np.testing.assert_allclose(d_t.numpy(), d_np, rtol=1e-12)


def test_principal_point_and_pixel_centers_follow_opencv():
    cam = look_at_camera(size=(101, 81))
    uv, _ = cam.project(cam.center + cam.R[2] * 2.0)  # a point straight ahead
    np.testing.assert_allclose(uv, [50.0, 40.0], atol=1e-9)


def test_cropped_camera_matches_cropped_image():
    cam = look_at_camera(size=(160, 120))
    box = (30.0, 10.0, 130.0, 110.0)
    crop_cam = cam.cropped(box, 80)
    assert (crop_cam.width, crop_cam.height) == (80, 80)
    np.testing.assert_allclose(crop_cam.K, crop_homography(box, 80) @ cam.K)
    # An image whose value is its own pixel coordinate is linear, so bilinear resampling is exact:
    # each crop pixel must read the original coordinate that the cropped camera says it sees.
    grid = cam.pixel_grid().astype(np.float32)
    crop = crop_image(grid, box, 80)
    X = crop_cam.unproject(crop_cam.pixel_grid()[20:60:7, 20:60:7], np.full((6, 6), 2.5))
    uv_orig, _ = cam.project(X)
    uv_crop, _ = crop_cam.project(X)
    np.testing.assert_allclose(uv_crop, crop_cam.pixel_grid()[20:60:7, 20:60:7], atol=1e-9)
    np.testing.assert_allclose(crop[20:60:7, 20:60:7], uv_orig, atol=1e-3)


def test_crop_box_edges_map_to_output_edges():
    H = crop_homography((-0.5, -0.5, 159.5, 119.5), (80, 60))
    corner = H @ [-0.5, -0.5, 1]
    np.testing.assert_allclose(corner[:2], [-0.5, -0.5])
    corner = H @ [159.5, 119.5, 1]
    np.testing.assert_allclose(corner[:2], [79.5, 59.5])


def test_undistort_removes_distortion():
    cam = look_at_camera(size=(160, 120)).replace(dist=np.array([-0.2, 0.05, 0.001, -0.001, 0.0]))
    X = np.array([[0.3, 0.1, 0.9]])
    uv_d, _ = cam.project(X, distort=True)
    image = np.zeros((120, 160), np.uint8)
    u, v = np.round(uv_d[0]).astype(int)
    image[v - 1:v + 2, u - 1:u + 2] = 255
    undistorted, pinhole = cam.undistort_mask(image)
    assert pinhole.is_pinhole
    uv_p, _ = pinhole.project(X)
    ys, xs = np.nonzero(undistorted)
    assert abs(xs.mean() - uv_p[0, 0]) < 1.0 and abs(ys.mean() - uv_p[0, 1]) < 1.0


@pytest.mark.parametrize("field,kwargs,needle", [
    ("K", {"K": [[-5, 0, 1], [0, 5, 1], [0, 0, 1]]}, "focal"),
    ("K", {"K": [[5, 0, 1], [0, 5, 1]]}, "shape"),
    ("K", {"K": [[5, 0, np.nan], [0, 5, 1], [0, 0, 1]]}, "NaN"),
    ("R", {"R": np.diag([1.0, 1.0, -1.0])}, "det"),
    ("R", {"R": np.eye(3) * 1.001}, "rotation"),
    ("R", {"R": np.eye(3) + 1e-4}, "rotation"),
    ("t", {"t": [0, 0, np.inf]}, "NaN or infinite"),
    ("t", {"t": [0, 0]}, "shape"),
    ("width", {"width": 0}, "positive"),
    ("height", {"height": -3}, "positive"),
    ("dist", {"dist": [0.1, 0.2, 0.3]}, "unknown distortion model"),
])
def test_bad_camera_fields_are_named(field, kwargs, needle):
    args = dict(name="cam07", K=np.eye(3) * [5, 5, 1], R=np.eye(3), t=np.zeros(3), width=10, height=10)
    args.update(kwargs)
    with pytest.raises(CalibrationError) as info:
        Camera(**args)
    assert info.value.camera == "cam07" and info.value.field == field
    assert "cam07" in str(info.value) and field in str(info.value) and needle in str(info.value)


def test_rotation_within_float_parsing_tolerance_is_accepted():
    R = np.round(look_at_camera().R, 8)  # what a text file with 8 decimals gives back
    error = np.abs(R @ R.T - np.eye(3)).max()
    assert 0 < error <= 1e-6  # not exactly a rotation, within the tolerance
    cam = Camera("c", np.eye(3) * [5, 5, 1], R, np.zeros(3), 10, 10)
    np.testing.assert_array_equal(cam.R, R)  # kept as read, not re-orthonormalised


def test_rig_rejects_duplicate_names_and_roi_checks_extent():
    cam = look_at_camera("a")
    with pytest.raises(CalibrationError, match="duplicate"):
        Rig("r", (cam, cam))
    with pytest.raises(CalibrationError, match="roi"):
        ROI([0, 0, 0], [1, 0, 1])
    roi = ROI([0, 0, 0], [1, 2, 3])
    assert roi.corners.shape == (8, 3) and roi.corners.max(0).tolist() == [1, 2, 3]
