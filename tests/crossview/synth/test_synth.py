"""Synthetic scenes: determinism, rigs, exact silhouettes, motion, the CLI, calibration noise, and
the independent visual-hull check that every mask is consistent with its calibration."""
from __future__ import annotations

import json

import numpy as np
import pytest

from crossview.cli import main
from crossview.formats.rig_folder import RigFolder, frame_name
from crossview.synth import SynthScene, make_scene
from crossview.synth.scene import MOTION_PERIOD

SMALL = (64, 48)


@pytest.fixture(scope="module")
def dome() -> SynthScene:
    return make_scene(rig="dome", cameras=6, frames=2, size=(120, 90), seed=3)


def _run_cli(*args: str) -> int:
    return main(["synth", *args])


def _files(root) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_writes_byte_identical_files(tmp_path):
    args = ["--rig", "handheld", "--cameras", "3", "--frames", "2", "--size", "64x48"]
    assert _run_cli(*args, "--seed", "5", "--out", str(tmp_path / "a")) == 0
    assert _run_cli(*args, "--seed", "5", "--out", str(tmp_path / "b")) == 0
    assert _run_cli(*args, "--seed", "6", "--out", str(tmp_path / "c")) == 0
    a, b, c = _files(tmp_path / "a"), _files(tmp_path / "b"), _files(tmp_path / "c")
    assert a == b
    assert a.keys() == c.keys()
    assert a["images/cam00/000000.png"] != c["images/cam00/000000.png"]


@pytest.mark.parametrize("kind", ["dome", "ring", "handheld"])
def test_every_rig_sees_the_whole_subject_in_every_view(kind):
    scene = make_scene(rig=kind, cameras=5, frames=2, size=SMALL, seed=1)
    assert scene.rig.names == ["cam00", "cam01", "cam02", "cam03", "cam04"]
    assert scene.written_rig is scene.rig
    for frame in range(2):
        images, masks = scene.render(frame)
        assert images.shape == (5, 48, 64, 3) and images.dtype == np.uint8
        assert masks.shape == (5, 48, 64) and masks.dtype == bool
        assert masks.reshape(5, -1).any(axis=1).all(), "a view has an empty mask"
        # The silhouette never touches the border: the whole subject is in view.
        border = masks[:, 0].any() | masks[:, -1].any() | masks[:, :, 0].any() | masks[:, :, -1].any()
        assert not border
    for cam in scene.rig:
        assert cam.is_pinhole
        uv, depth = cam.project(scene.rig.roi.corners)
        assert np.all(depth > 0)
        assert np.all((uv >= 0) & (uv <= [cam.width - 1, cam.height - 1]))


def test_rig_kinds_differ_in_layout():
    heights = {kind: np.array([c.center[2] for c in make_scene(rig=kind, cameras=9, size=SMALL, seed=0).rig])
               for kind in ("dome", "ring", "handheld")}
    roi_top = make_scene(rig="dome", cameras=9, size=SMALL, seed=0).rig.roi.max[2]
    assert np.all(heights["dome"] > roi_top)  # cameras above the subject, looking down
    assert len(np.unique(np.round(heights["ring"], 6))) == 3  # three layers
    focals = [c.K[0, 0] for c in make_scene(rig="handheld", cameras=9, size=SMALL, seed=0).rig]
    assert np.ptp(focals) / np.mean(focals) > 0.1  # handheld zooms differ


def test_roi_holds_the_subject_in_every_frame(dome):
    long_scene = make_scene(rig="dome", cameras=2, frames=2 * MOTION_PERIOD + 7, size=SMALL, seed=3)
    roi = long_scene.rig.roi
    assert np.allclose(roi.min, dome.rig.roi.min) and np.allclose(roi.max, dome.rig.roi.max)
    rng = np.random.default_rng(0)
    for frame in range(0, long_scene.frames, 5):
        lo, hi = long_scene.pose(frame).bounds()
        assert np.all(lo > roi.min) and np.all(hi < roi.max)
        # Occupancy agrees: nothing of the subject outside the ROI (points in a shell around it).
        outside = rng.uniform(roi.min - 0.3, roi.max + 0.3, size=(4000, 3))
        outside = outside[np.any((outside < roi.min) | (outside > roi.max), axis=1)]
        assert not long_scene.inside(outside, frame).any()


def test_masks_are_exact_silhouettes_of_the_occupancy(dome):
    images, masks = dome.render(1)
    rng = np.random.default_rng(1)
    roi = dome.rig.roi
    for cam, mask in zip(dome.rig, masks):
        # Interior foreground pixels (3x3 all foreground) and arbitrary background pixels.
        interior = mask[1:-1, 1:-1] & mask[:-2, 1:-1] & mask[2:, 1:-1] & mask[1:-1, :-2] & mask[1:-1, 2:]
        fg = np.argwhere(interior) + 1
        bg = np.argwhere(~mask)
        picks = np.concatenate([fg[rng.choice(len(fg), 10)], bg[rng.choice(len(bg), 30)]])
        uv = picks[:, ::-1].astype(np.float64)
        origin, dirs = cam.ray(uv)
        # March each ray through the ROI at 2 mm steps and ask the exact occupancy.
        near, far = _ray_box(origin, dirs, roi.min, roi.max)
        steps = np.linspace(0, 1, 1500)
        t = near[:, None] + (far - near)[:, None] * steps
        points = origin + t[..., None] * dirs[:, None]
        occupied = dome.inside(points.reshape(-1, 3), 1).reshape(len(picks), -1).any(axis=1)
        assert np.array_equal(occupied, mask[picks[:, 0], picks[:, 1]])
        # The cast distance lands exactly on the surface: just before is empty, just after is inside.
        t_hit = dome.cast(origin, dirs[:10], 1)
        assert np.all(np.isfinite(t_hit))
        assert not dome.inside(origin + (t_hit - 1e-6)[:, None] * dirs[:10], 1).any()
        assert dome.inside(origin + (t_hit + 1e-6)[:, None] * dirs[:10], 1).all()


def _ray_box(origin, dirs, lo, hi):
    t1, t2 = (lo - origin) / dirs, (hi - origin) / dirs
    return np.minimum(t1, t2).max(axis=1), np.maximum(t1, t2).min(axis=1)


def test_subject_moves_between_frames(dome):
    _, masks0 = dome.render(0)
    _, masks1 = dome.render(1)
    changed = (masks0 != masks1).reshape(len(masks0), -1).mean(axis=1)
    assert np.all(changed > 0.001)
    lo, hi = dome.rig.roi.min, dome.rig.roi.max
    grid = np.stack(np.meshgrid(*[np.linspace(a, b, 40) for a, b in zip(lo, hi)], indexing="ij"), -1).reshape(-1, 3)
    assert (dome.inside(grid, 0) != dome.inside(grid, 1)).sum() > 50


def test_cli_writes_the_rig_folder_layout(tmp_path, capsys):
    out = tmp_path / "rig"
    assert _run_cli("--rig", "ring", "--cameras", "3", "--frames", "2", "--size", "64x48", "--seed", "2",
                    "--out", str(out)) == 0
    assert "frame 2/2" in capsys.readouterr().out
    folder = RigFolder.open(out)
    scene = make_scene(rig="ring", cameras=3, frames=2, size=SMALL, seed=2)
    assert folder.rig.names == scene.rig.names == ["cam00", "cam01", "cam02"]
    assert np.allclose(folder.rig.roi.min, scene.rig.roi.min) and np.allclose(folder.rig.roi.max, scene.rig.roi.max)
    assert folder.frames() == [0, 1]
    for frame in (0, 1):
        images, masks = scene.render(frame)
        for i, cam in enumerate(folder.rig):
            assert (out / "images" / cam.name / f"{frame_name(frame)}.png").is_file()
            assert np.allclose(cam.P, scene.rig.cameras[i].P)
            assert np.array_equal(folder.read_image(cam.name, frame), images[i])
            assert np.array_equal(folder.read_mask(cam.name, frame), masks[i])
    # Non-empty output: refused without --force, replaced with it; no temporary folder left behind.
    assert _run_cli("--cameras", "2", "--frames", "1", "--size", "64x48", "--out", str(out)) == 2
    assert "--out" in capsys.readouterr().err
    assert RigFolder.open(out).rig.names == ["cam00", "cam01", "cam02"]
    assert _run_cli("--cameras", "2", "--frames", "1", "--size", "64x48", "--out", str(out), "--force") == 0
    assert RigFolder.open(out).rig.names == ["cam00", "cam01"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rig"]


def test_a_failed_write_leaves_nothing_behind(tmp_path, monkeypatch):
    import crossview.synth.make as make

    scene = make_scene(cameras=2, frames=3, size=SMALL, seed=0)
    calls = []

    def failing_write_mask(path, mask):
        calls.append(path)
        if len(calls) == 3:
            raise OSError("disk full")

    monkeypatch.setattr(make, "write_mask", failing_write_mask)
    with pytest.raises(OSError, match="disk full"):
        scene.write(tmp_path / "rig")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("flag, value", [
    ("--cameras", "0"), ("--cameras", "two"), ("--frames", "-1"), ("--size", "10x10"), ("--size", "64by48"),
    ("--seed", "-3"), ("--calib-noise", "nan"), ("--calib-noise", "-1"), ("--rig", "cube"),
])
def test_cli_refuses_bad_arguments_naming_the_flag(tmp_path, capsys, flag, value):
    with pytest.raises(SystemExit) as exc:
        _run_cli(flag, value, "--out", str(tmp_path / "out"))
    assert exc.value.code == 2
    assert flag in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_api_refuses_bad_arguments_naming_the_field():
    for kwargs, field in [({"rig": "cube"}, "rig"), ({"cameras": 0}, "cameras"), ({"frames": 1.5}, "frames"),
                          ({"size": (8, 8)}, "size"), ({"seed": -1}, "seed"), ({"calib_noise": -2.0}, "calib_noise")]:
        with pytest.raises(ValueError, match=field):
            make_scene(**kwargs)
    with pytest.raises(ValueError, match="frame"):
        make_scene(frames=2).render(2)


def test_calib_noise_perturbs_the_written_rig_only():
    sigma = 2.0
    exact = make_scene(rig="ring", cameras=4, frames=1, size=SMALL, seed=4)
    noisy = make_scene(rig="ring", cameras=4, frames=1, size=SMALL, seed=4, calib_noise=sigma)
    assert np.array_equal(exact.render(0)[0], noisy.render(0)[0])
    assert np.array_equal(exact.render(0)[1], noisy.render(0)[1])
    target = (noisy.rig.roi.min + noisy.rig.roi.max) / 2
    for true, written, reference in zip(noisy.rig, noisy.written_rig, exact.rig):
        assert np.allclose(true.P, reference.P)
        assert np.allclose(written.K, true.K)
        cos_angle = (np.trace(written.R @ true.R.T) - 1) / 2
        assert np.degrees(np.arccos(np.clip(cos_angle, -1, 1))) == pytest.approx(sigma, abs=1e-4)
        moved = np.linalg.norm(written.center - true.center) / np.linalg.norm(true.center - target)
        assert moved == pytest.approx(sigma / 100, rel=1e-6)


def test_written_calibration_matches_rig_json(tmp_path):
    scene = make_scene(rig="dome", cameras=2, frames=1, size=SMALL, seed=0, calib_noise=1.0)
    scene.write(tmp_path / "rig")
    data = json.loads((tmp_path / "rig" / "rig.json").read_text())
    for entry, cam in zip(data["cameras"], scene.written_rig):
        assert np.allclose(entry["R"], cam.R) and np.allclose(entry["t"], cam.t) and entry["dist"] == []


# ----------------------------------------------------------------------------- visual-hull check
def _carve(rig, masks, voxel):
    """Voxel centers over the ROI kept iff they project inside every mask (plain numpy)."""
    lo, hi = rig.roi.min, rig.roi.max
    axes = [np.arange(a + voxel / 2, b, voxel) for a, b in zip(lo, hi)]
    centers = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    keep = np.ones(len(centers), dtype=bool)
    for cam, mask in zip(rig, masks):
        uv, depth = cam.project(centers[keep])
        pix = np.rint(uv).astype(np.int64)
        ok = (depth > 0) & (pix[:, 0] >= 0) & (pix[:, 0] < cam.width) & (pix[:, 1] >= 0) & (pix[:, 1] < cam.height)
        inside = np.zeros(len(pix), dtype=bool)
        inside[ok] = mask[pix[ok, 1], pix[ok, 0]]
        keep[np.nonzero(keep)[0][~inside]] = False
    return centers[keep]


def _splat(cam, centers, voxel):
    """Pixels whose square overlaps the projected bounding box of a voxel (cube of side ``voxel``).

    Pixel (u, v) is the square [u - 0.5, u + 0.5] x [v - 0.5, v + 0.5]: the same convention as
    the carving, where a center counts as inside a mask when it falls in a foreground pixel's square.
    """
    offsets = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * voxel / 2
    uv, _ = cam.project(centers[:, None, :] + offsets)
    u0 = np.clip(np.ceil(uv[..., 0].min(1) - 0.5), 0, cam.width).astype(int)
    u1 = np.clip(np.floor(uv[..., 0].max(1) + 0.5), -1, cam.width - 1).astype(int)
    v0 = np.clip(np.ceil(uv[..., 1].min(1) - 0.5), 0, cam.height).astype(int)
    v1 = np.clip(np.floor(uv[..., 1].max(1) + 0.5), -1, cam.height - 1).astype(int)
    valid = (u1 >= u0) & (v1 >= v0)
    u0, u1, v0, v1 = u0[valid], u1[valid], v0[valid], v1[valid]
    # 2D difference array: +1 at each box's top-left, -1 past its right and bottom edges.
    diff = np.zeros((cam.height + 1, cam.width + 1))
    np.add.at(diff, (v0, u0), 1)
    np.add.at(diff, (v0, u1 + 1), -1)
    np.add.at(diff, (v1 + 1, u0), -1)
    np.add.at(diff, (v1 + 1, u1 + 1), 1)
    return diff.cumsum(0).cumsum(1)[:-1, :-1] > 0


def _hull_coverage(rig, masks) -> np.ndarray:
    """Per view: the fraction of mask pixels covered by the reprojected carved hull."""
    # Voxels of about half the finest pixel footprint at the ROI center, so thin limbs survive.
    center = (rig.roi.min + rig.roi.max) / 2
    voxel = 0.5 * min(np.linalg.norm(c.center - center) / c.K[0, 0] for c in rig)
    kept = _carve(rig, masks, voxel)
    return np.array([(_splat(cam, kept, voxel) & mask).sum() / mask.sum() for cam, mask in zip(rig, masks)])


@pytest.mark.parametrize("kind", ["dome", "ring", "handheld"])
def test_carved_hull_covers_every_mask(kind):
    scene = make_scene(rig=kind, cameras=6, frames=1, size=(160, 120), seed=7)
    _, masks = scene.render(0)
    coverage = _hull_coverage(scene.rig, masks)
    assert coverage.min() >= 0.995, f"coverage per view: {np.round(coverage, 4)}"


def test_carving_detects_a_wrong_calibration():
    # The same check on the perturbed calibration must fail: it can tell right from wrong.
    scene = make_scene(rig="ring", cameras=6, frames=1, size=(160, 120), seed=7, calib_noise=3.0)
    _, masks = scene.render(0)
    assert _hull_coverage(scene.written_rig, masks).min() < 0.9
