"""A run's .rrd carries its blueprint: a row of image / prediction / upper bound / ground truth per
recorded camera, the 3D rig and the loss and metric curves (read back with rerun's own reader)."""
from __future__ import annotations

import numpy as np
from rerun.chunk import RrdReader

from crossview.recording import RunRecorder, ViewLog


def view(camera: str, frame: int, *, ground_truth: bool) -> ViewLog:
    size = (8, 10)
    return ViewLog(camera, frame, np.zeros((*size, 3), np.uint8), np.full(size, 0.5),
                   upper_bound=np.ones(size), ground_truth=np.ones(size, bool) if ground_truth else None)


def blueprint_views(path) -> list[tuple[str, str, str]]:
    """(kind, name, origin) of every view in the file's blueprint."""
    reader = RrdReader(path)
    (store,) = reader.blueprints()
    out = []
    for chunk in reader.stream(store=store):
        batch = chunk.to_record_batch()
        if "ViewBlueprint:class_identifier" in batch.schema.names:
            col = lambda n: batch.column(n).to_pylist()[0][0]  # noqa: E731
            out.append((col("ViewBlueprint:class_identifier"), col("ViewBlueprint:display_name"),
                        col("ViewBlueprint:space_origin")))
    return sorted(out)


def test_blueprint_has_a_row_per_recorded_camera_and_the_curves(tmp_path):
    path = tmp_path / "run.rrd"
    with RunRecorder(path, "run-7") as recorder:
        # cam02 recorded at two frames is one entity: one row, not two.
        views = [view("cam00", 0, ground_truth=True), view("cam02", 0, ground_truth=True),
                 view("cam02", 1, ground_truth=True)]
        recorder.log_views(1, views)
        recorder.log_views(2, views)  # sent once
        recorder.log_scalars(2, {"loss/total": 1.0, "metric/iou": 0.5})
    found = blueprint_views(path)
    expected = [("2D", f"{cam} {kind}", f"rig/{cam}") for cam in ("cam00", "cam02")
                for kind in ("image", "prediction", "upper bound", "ground truth")]
    expected += [("3D", "rig and ROI", "/"), ("TimeSeries", "losses", "loss"), ("TimeSeries", "metrics", "metric")]
    assert found == sorted(expected)


def test_blueprint_leaves_out_maps_no_view_has(tmp_path):
    path = tmp_path / "run.rrd"
    with RunRecorder(path, "run-8") as recorder:
        recorder.log_views(1, [view("cam01", 0, ground_truth=False)])
    names = [name for kind, name, _ in blueprint_views(path) if kind == "2D"]
    assert names == ["cam01 image", "cam01 prediction", "cam01 upper bound"]
