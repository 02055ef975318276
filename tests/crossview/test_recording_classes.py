"""A recording of a rig of several classes (issue 25), read back with rerun's own reader: the
annotation context names each class in its colour (crossview/classes.py) with background 0, the
class maps are segmentation images of their ids, a bool map is "any class", and a value that is
no class is refused naming the field before anything of the call is logged. One class: the
context and maps of tests/crossview/test_recording.py, unchanged."""
from __future__ import annotations

import numpy as np
import pytest

from crossview.classes import class_color
from crossview.recording import ANY_CLASS, RunRecorder, ViewLog
from tests.crossview.test_recording import column, read_chunks, rig_cameras

CLASSES = ("monkey-a", "monkey-b")


def class_view(camera: str, size: int = 32) -> ViewLog:
    labels = np.zeros((size, size), np.uint8)
    labels[4:14, 4:14] = 1
    labels[16:28, 10:30] = 2
    image = np.full((size, size, 3), 90, np.uint8)
    return ViewLog(camera=camera, frame=0, image=image, prediction=(labels > 0).astype(float), prior=labels > 0,
                   ground_truth=labels, classes=labels[::-1].copy())


def _context(chunks) -> list:
    ((context,),) = column(chunks["rig"], "AnnotationContext:context")  # one row of one instance
    return [(c["class_id"], c["class_description"]["info"]["label"], c["class_description"]["info"]["color"])
            for c in context]


def _rgba(rgb) -> int:
    r, g, b = rgb
    return (r << 24) | (g << 16) | (b << 8) | 0xFF


def _image(chunks, entity) -> np.ndarray:
    (buffer,) = column(chunks[entity], "SegmentationImage:buffer")
    (fmt,) = column(chunks[entity], "SegmentationImage:format")
    return np.array(buffer[0], np.uint8).reshape(fmt[0]["height"], fmt[0]["width"])


def test_a_class_recording_names_and_colours_each_class_and_logs_class_maps(tmp_path):
    path = tmp_path / "run.rrd"
    with RunRecorder(path, "classes-run") as recorder:
        recorder.log_rig(rig_cameras(), None, classes=CLASSES)
        recorder.log_views(0, [class_view("cam00")])
    _, chunks = read_chunks(path)
    context = _context(chunks)
    assert context == [(0, "background", _rgba((0, 0, 0))), (1, "monkey-a", _rgba(class_color(1))),
                       (2, "monkey-b", _rgba(class_color(2))), (ANY_CLASS, "any class", _rgba((255, 64, 32)))]
    view = class_view("cam00")
    np.testing.assert_array_equal(_image(chunks, "rig/cam00/ground_truth"), view.ground_truth)
    np.testing.assert_array_equal(_image(chunks, "rig/cam00/classes"), view.classes)
    np.testing.assert_array_equal(_image(chunks, "rig/cam00/prior"), np.where(view.prior, ANY_CLASS, 0))


def test_one_class_keeps_its_context_and_maps(tmp_path):
    path = tmp_path / "run.rrd"
    view = class_view("cam00")
    view.ground_truth, view.classes = view.ground_truth > 0, None
    with RunRecorder(path, "one") as recorder:
        recorder.log_rig(rig_cameras(), None)
        recorder.log_views(0, [view])
    _, chunks = read_chunks(path)
    assert [c[:2] for c in _context(chunks)] == [(0, "background"), (1, "foreground")]
    assert set(np.unique(_image(chunks, "rig/cam00/ground_truth"))) == {0, 1}
    assert "rig/cam00/classes" not in chunks


def test_a_value_that_is_no_class_is_refused_before_logging(tmp_path):
    path = tmp_path / "run.rrd"
    with RunRecorder(path, "bad") as recorder:
        recorder.log_rig(rig_cameras(), None, classes=CLASSES)
        good, bad = class_view("cam00"), class_view("cam01")
        bad.ground_truth = bad.ground_truth * 2
        with pytest.raises(ValueError, match=r"view 'cam01' frame 0: field 'ground_truth': expected bool or uint8 "
                                             r"class ids 0..2"):
            recorder.log_views(0, [good, bad])
    _, chunks = read_chunks(path)
    assert "rig/cam00/image" not in chunks  # nothing of the refused call
    with RunRecorder(tmp_path / "one.rrd", "one") as recorder:
        recorder.log_rig(rig_cameras(), None)
        with pytest.raises(ValueError, match="field 'classes': a class map needs log_rig"):
            recorder.log_views(0, [class_view("cam00")])
