"""RunRecorder writes recordings that rerun's own reader (rerun.chunk.RrdReader) reads back."""
from __future__ import annotations

import shutil
import warnings
from collections import defaultdict

import numpy as np
import pytest
from rerun.chunk import RrdReader

from crossview import recording
from crossview.geometry.camera import Camera
from crossview.geometry.rig import ROI
from crossview.recording import RunRecorder, ViewLog

SIZE = 200
CAMERAS = ("cam00", "cam01", "cam02", "cam03")


def ring_camera(name: str, angle: float, size: int = SIZE) -> Camera:
    """A camera on a circle of radius 3 around the origin, looking at it (OpenCV axes)."""
    center = np.array([3 * np.cos(angle), 3 * np.sin(angle), 0.5])
    forward = -center / np.linalg.norm(center)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    R = np.stack([right, down, forward])
    K = [[1.1 * size, 0, size / 2 - 3.25], [0, 1.2 * size, size / 2 + 1.75], [0, 0, 1]]
    return Camera(name, K, R, -R @ center, size, size)


def rig_cameras() -> list[Camera]:
    return [ring_camera(name, i * np.pi / 2 + 0.3) for i, name in enumerate(CAMERAS)]


def synthetic_view(rng: np.random.Generator, camera: str, frame: int, size: int = SIZE) -> ViewLog:
    """A view whose image is textured noise: a hard case for JPEG, so sizes are pessimistic."""
    v, u = np.mgrid[0:size, 0:size]
    disc = (u - size / 2 - rng.uniform(-20, 20)) ** 2 + (v - size / 2) ** 2 < (size / 4) ** 2
    image = np.clip(rng.normal(110, 40, (size, size, 3)) + 80 * disc[..., None], 0, 255).astype(np.uint8)
    prediction = np.clip(disc * 0.8 + rng.uniform(0, 0.2, disc.shape), 0, 1)
    upper = np.clip(disc * 0.9 + rng.uniform(0, 0.1, disc.shape), 0, 1)
    return ViewLog(camera=camera, frame=frame, image=image, prediction=prediction,
                   upper_bound=upper, prior=disc | (rng.uniform(size=disc.shape) < 0.01),
                   ground_truth=disc)


def log_run(recorder: RunRecorder, rng: np.random.Generator, iterations, *,
            view_every: int = 100, scalar_every: int = 10) -> None:
    for it in iterations:
        if it % scalar_every == 0:
            recorder.log_scalars(it, {"loss/total": 1.0 / (it + 1), "loss/cross": 0.5, "metric/iou": 0.1,
                                      "lr": 1e-3})
        if it % view_every == 0:
            recorder.log_views(it, [synthetic_view(rng, cam, frame=it // 7) for cam in CAMERAS])


def read_chunks(path, *, partial: bool = False):
    """All chunks of the file's first recording, grouped by entity path (leading '/' removed)."""
    with warnings.catch_warnings():
        # A copy taken mid-run has no footer yet; the reader warns and scans the whole file.
        if partial:
            warnings.filterwarnings("ignore", message=".*no footer.*")
        reader = RrdReader(path)
        entries = reader.recordings()
        by_entity = defaultdict(list)
        for chunk in reader.stream():
            by_entity[chunk.entity_path.lstrip("/")].append(chunk)
    return entries, by_entity


def column(chunks, name: str) -> list:
    """Concatenated values of one component column (e.g. 'Pinhole:image_from_camera')."""
    values = []
    for chunk in chunks:
        batch = chunk.to_record_batch()
        if name in batch.schema.names:
            values.extend(batch.column(name).to_pylist())
    return values


def single(chunks, name: str):
    """The one instance of the one row of a static component column."""
    (row,) = column(chunks, name)
    (instance,) = row
    return instance


def test_recording_holds_documented_entities_and_run_id(tmp_path):
    path = tmp_path / "run.rrd"
    cameras = rig_cameras()
    roi = ROI([-0.5, -0.4, 0.0], [0.5, 0.4, 1.2])
    rng = np.random.default_rng(0)
    with RunRecorder(path, "run-0042") as recorder:
        recorder.log_rig(cameras, roi)
        log_run(recorder, rng, range(0, 201, 10))

    entries, chunks = read_chunks(path)
    assert [e.recording_id for e in entries] == ["run-0042"]
    assert entries[0].application_id == "crossview"
    # The finished file has a footer, so the random-access store opens too.
    assert len(RrdReader(path).store()) > 0

    for camera in cameras:
        entity = recording.camera_entity(camera.name)
        assert entity == f"rig/{camera.name}"
        assert all(c.is_static for c in chunks[entity])
        # rerun stores Mat3x3 column-major.
        K_logged = np.array(single(chunks[entity], "Pinhole:image_from_camera")).reshape(3, 3).T
        expected = camera.K.copy()
        expected[:2, 2] += 0.5  # pixel centers at integers (crossview) vs at +0.5 (rerun)
        np.testing.assert_allclose(K_logged, expected, rtol=1e-6)
        assert single(chunks[entity], "Pinhole:resolution") == [float(SIZE), float(SIZE)]
        # The Transform3D maps the camera frame to the world: its origin lands at the center.
        translation = single(chunks[entity], "Transform3D:translation")
        mat = np.array(single(chunks[entity], "Transform3D:mat3x3")).reshape(3, 3).T
        np.testing.assert_allclose(translation, camera.center, atol=1e-6)
        np.testing.assert_allclose(mat, camera.R.T, atol=1e-6)

        for kind in ("image", "prediction", "upper_bound", "prior", "ground_truth", "frame"):
            path_ = recording.view_entity(camera.name, kind)
            assert path_ == f"rig/{camera.name}/{kind}"
            assert path_ in chunks, f"missing {path_}"
            iterations = sorted(column(chunks[path_], recording.TIMELINE))
            assert iterations == [0, 100, 200], (path_, iterations)
        assert sorted(v[0] for v in column(chunks[recording.view_entity(camera.name, "frame")], "Scalars:scalars")) \
            == [0.0, 14.0, 28.0]
        media = column(chunks[recording.view_entity(camera.name, "image")], "EncodedImage:media_type")
        assert set(m[0] for m in media) == {"image/jpeg"}

    center = np.array(single(chunks["roi"], "Boxes3D:centers"))
    half = np.array(single(chunks["roi"], "Boxes3D:half_sizes"))
    np.testing.assert_allclose(center - half, roi.min, atol=1e-6)
    np.testing.assert_allclose(center + half, roi.max, atol=1e-6)
    assert column(chunks["rig"], "AnnotationContext:context"), "annotation context missing"

    for name in ("loss/total", "loss/cross", "metric/iou", "lr"):
        assert sorted(column(chunks[name], recording.TIMELINE)) == list(range(0, 201, 10))
    logged = {it: v[0] for it, v in zip(column(chunks["loss/total"], recording.TIMELINE),
                                           column(chunks["loss/total"], "Scalars:scalars"))}
    assert logged[100] == pytest.approx(1.0 / 101)


def test_prediction_round_trips_through_png(tmp_path):
    import cv2

    rng = np.random.default_rng(1)
    view = synthetic_view(rng, "cam00", 3, size=64)
    path = tmp_path / "run.rrd"
    with RunRecorder(path, "png-run") as recorder:
        recorder.log_views(0, [view])
    _, chunks = read_chunks(path)
    (blob,) = column(chunks["rig/cam00/prediction"], "EncodedImage:blob")
    decoded = cv2.imdecode(np.array(blob[0], dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    assert decoded.shape == (64, 64) and decoded.dtype == np.uint8
    assert np.abs(decoded / 255.0 - view.prediction).max() <= 0.5 / 255 + 1e-9


def test_recording_is_readable_while_running(tmp_path):
    path = tmp_path / "live.rrd"
    rng = np.random.default_rng(2)
    recorder = RunRecorder(path, "live-run")
    recorder.log_rig(rig_cameras(), ROI([-1, -1, 0], [1, 1, 2]))
    log_run(recorder, rng, range(0, 101, 10))
    recorder.flush()

    copy = tmp_path / "copy.rrd"
    shutil.copyfile(path, copy)
    entries, chunks = read_chunks(copy, partial=True)
    assert [e.recording_id for e in entries] == ["live-run"]
    for camera in CAMERAS:
        assert "Pinhole:image_from_camera" in {n for c in chunks[f"rig/{camera}"] for n in c.to_record_batch().schema.names}
        assert sorted(column(chunks[f"rig/{camera}/prediction"], recording.TIMELINE)) == [0, 100]
    assert "roi" in chunks and "loss/total" in chunks

    # The run goes on after the copy was read, and the finished file holds everything.
    log_run(recorder, rng, range(110, 201, 10))
    recorder.close()
    assert recorder.closed
    _, chunks = read_chunks(path)
    assert sorted(column(chunks["rig/cam03/image"], recording.TIMELINE)) == [0, 100, 200]
    with pytest.raises(RuntimeError, match="closed"):
        recorder.log_scalars(300, {"loss/total": 0.0})


def test_run_of_2000_iterations_stays_under_200_mb(tmp_path):
    """20 logged iterations x 4 views at 200x200 (a 2,000-iteration run at the default intervals)."""
    path = tmp_path / "size.rrd"
    rng = np.random.default_rng(3)
    with RunRecorder(path, "size-run") as recorder:
        recorder.log_rig(rig_cameras(), ROI([-1, -1, 0], [1, 1, 2]))
        recorder.flush()
        static_bytes = path.stat().st_size
        simulated = range(0, 2000, 10)  # views every 100 -> 20 logged iterations
        log_run(recorder, rng, simulated)
    total = path.stat().st_size
    logged_view_iterations = len([i for i in simulated if i % 100 == 0])
    assert logged_view_iterations == 20
    per_logged_iteration = (total - static_bytes) / logged_view_iterations
    extrapolated = static_bytes + per_logged_iteration * (2000 // 100)
    print(f"\nstatic {static_bytes} B, per logged iteration (4 views + 10 scalar steps) "
          f"{per_logged_iteration / 1e3:.1f} kB, 2000 iterations {extrapolated / 1e6:.2f} MB")
    assert extrapolated < 200e6
    # Compression actually happened: raw RGB + two float maps + two masks would be far bigger.
    raw_per_view = SIZE * SIZE * (3 + 2 * 4 + 2)
    assert per_logged_iteration < 4 * raw_per_view / 2


def test_bad_views_and_names_are_rejected(tmp_path):
    rng = np.random.default_rng(4)
    with RunRecorder(tmp_path / "bad.rrd", "bad-run") as recorder:
        view = synthetic_view(rng, "cam00", 0, size=32)
        view.prediction = view.prediction[:-1]
        with pytest.raises(ValueError, match="'prediction'"):
            recorder.log_views(0, [view])
        view = synthetic_view(rng, "cam00", 0, size=32)
        view.image = view.image.astype(np.float32)
        with pytest.raises(ValueError, match="'image'"):
            recorder.log_views(0, [view])
        with pytest.raises(ValueError, match="scalar name"):
            recorder.log_scalars(0, {"rig/cam00/x": 1.0})
    with pytest.raises(ValueError, match="run_id"):
        RunRecorder(tmp_path / "x.rrd", "")
