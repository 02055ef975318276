"""Rerun recordings of training runs: one ``.rrd`` file per run, recording id = run id.

The training loop knows nothing of rerun; it calls a :class:`RunRecorder` (docs/architecture.md, "Rerun
recordings"). The entity layout, documented in ``docs/recordings.md``:

========================== ===================================== ===========================
entity                     archetype                             when
========================== ===================================== ===========================
``rig``                    AnnotationContext (0 bg, 1 fg)        static
``rig/<camera>``           Transform3D (camera to world) +       static
                           Pinhole (cropped, network-resolution
                           camera)
``roi``                    Boxes3D                               static
``rig/<camera>/image``     EncodedImage, JPEG                    ``iteration`` timeline
``rig/<camera>/prediction`` EncodedImage, 8-bit grayscale PNG    ``iteration``
``rig/<camera>/upper_bound`` EncodedImage, 8-bit grayscale PNG   ``iteration`` (cross)
``rig/<camera>/prior``     SegmentationImage (0/1)               ``iteration`` (prior/cross)
``rig/<camera>/ground_truth`` SegmentationImage (0/1)            ``iteration`` (eval views)
``rig/<camera>/classes``   SegmentationImage (class ids)         ``iteration`` (a rig of classes)
``rig/<camera>/frame``     Scalars: the frame number of the view ``iteration``
``<name>`` e.g. ``loss/total`` Scalars                           ``iteration``
========================== ===================================== ===========================

**A rig of several classes** (``log_rig(..., classes=...)``, issue 25): the annotation context
holds 0 background and each class k in its colour (crossview/classes.py CLASS_COLORS) under its
name, and :data:`ANY_CLASS` for a map that says subject without a class (a bool prior or hull);
``ground_truth`` and ``prior`` given as uint8 class maps keep their ids, and the predicted class
map of each view (``ViewLog.classes``) is ``rig/<camera>/classes``. A rig of one class logs what
it always did.

The recording carries a blueprint (:func:`run_blueprint`, sent with the first logged views, when
the recorded cameras are known), so it opens laid out for this work: per recorded camera one row
of image, prediction, upper bound and ground truth at the same iteration; the loss and metric
curves; the 3D rig with the ROI.

With ``live_url`` (a worker of ``crossview serve --live``), everything is also sent to that
rerun gRPC proxy as it is logged, by a second stream with the same recording id, so a viewer
connected to the proxy sees the run as it trains. The file's stream is the same either way
(the file is the recording of record); the live one never blocks logging and is dropped, with
one warning, on its first error (:meth:`RunRecorder.stop_live` drops it on request).

Files are written by rerun's streaming file sink and flushed after every :meth:`log_views`, so
a copy taken while the run is still going is a valid (footer-less) recording that
``rerun.chunk.RrdReader(...).stream()`` and the viewer read; :meth:`RunRecorder.close` writes
the footer that makes the finished file randomly accessible (``RrdReader(...).store()``).
"""
from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Mapping, Sequence

import cv2
import numpy as np
import rerun as rr

from crossview.geometry.camera import Camera
from crossview.geometry.rig import ROI

TIMELINE = "iteration"
RIG_ENTITY = "rig"
ROI_ENTITY = "roi"
# Children of ``rig/<camera>``; the camera entity itself holds Transform3D and Pinhole so that
# every child image lives in that camera's image plane in the 3D view.
IMAGE = "image"
PREDICTION = "prediction"
UPPER_BOUND = "upper_bound"
PRIOR = "prior"
GROUND_TRUTH = "ground_truth"
FRAME = "frame"

CLASSES = "classes"

BACKGROUND_CLASS = 0
FOREGROUND_CLASS = 1
CLASS_COLORS = {BACKGROUND_CLASS: (0, 0, 0), FOREGROUND_CLASS: (255, 64, 32)}
# A rig of several classes: the id of "some class" (a bool map: the union of the classes), in the
# one-class foreground colour; never a class id (at most MAX_CLASSES).
ANY_CLASS = 255
JPEG_QUALITY = 90

log = logging.getLogger("crossview.recording")


def camera_entity(camera: str) -> str:
    """``rig/<camera>``: the entity that holds the camera's Transform3D and Pinhole."""
    return f"{RIG_ENTITY}/{camera}"


def view_entity(camera: str, kind: str) -> str:
    """``rig/<camera>/<kind>`` for kind in image, prediction, upper_bound, prior, ground_truth, frame."""
    return f"{camera_entity(camera)}/{kind}"


def rerun_intrinsics(camera: Camera) -> np.ndarray:
    """The 3x3 ``image_from_camera`` matrix rerun needs to show ``camera``'s images in place.

    crossview puts pixel centers at integer coordinates (OpenCV); rerun's image space puts the
    top-left pixel's corner at (0, 0), so its center is at (0.5, 0.5). The principal point
    therefore moves by half a pixel; focal lengths and skew are unchanged.
    """
    K = camera.K.copy()
    K[0, 2] += 0.5
    K[1, 2] += 0.5
    return K


@dataclass
class ViewLog:
    """What one view shows at one logged iteration (all maps at network resolution H x W).

    image: (H, W, 3) uint8 RGB. prediction: (H, W) float, predicted foreground probability in
    [0, 1]. upper_bound: (H, W) float in [0, 1], the transferred shape belief (cross only).
    prior: (H, W) binary hull prior (prior/cross). ground_truth: (H, W) bool, evaluation views.
    A rig of several classes: ``ground_truth`` and ``prior`` may be uint8 class maps, and
    ``classes`` the (H, W) uint8 predicted class ids (0 background, 1..K).
    """

    camera: str
    frame: int
    image: np.ndarray
    prediction: np.ndarray
    upper_bound: np.ndarray | None = None
    prior: np.ndarray | None = None
    ground_truth: np.ndarray | None = None
    classes: np.ndarray | None = None

    def check(self) -> None:
        """Raise ValueError naming the first field whose shape or type is wrong."""
        where = f"view {self.camera!r} frame {self.frame}"
        image = np.asarray(self.image)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"{where}: field 'image': expected (H, W, 3) uint8, got {image.shape} {image.dtype}")
        size = image.shape[:2]
        for name in ("prediction", "upper_bound", "prior", "ground_truth", "classes"):
            value = getattr(self, name)
            if value is None:
                continue
            value = np.asarray(value)
            if value.shape != size:
                raise ValueError(f"{where}: field {name!r}: expected shape {size} like the image, got {value.shape}")
            if name in ("prediction", "upper_bound") and not np.all(np.isfinite(value)):
                raise ValueError(f"{where}: field {name!r}: contains NaN or infinite values")


def _encode(array: np.ndarray, extension: str, params: Sequence[int] = ()) -> bytes:
    ok, buffer = cv2.imencode(extension, array, list(params))
    if not ok:
        raise ValueError(f"could not encode a {array.shape} {array.dtype} image as {extension}")
    return buffer.tobytes()


def encoded_rgb(image: np.ndarray, quality: int = JPEG_QUALITY) -> rr.EncodedImage:
    """JPEG of an (H, W, 3) uint8 RGB image (cv2 encodes BGR, hence the channel flip)."""
    data = _encode(np.ascontiguousarray(image[..., ::-1]), ".jpg", (cv2.IMWRITE_JPEG_QUALITY, quality))
    return rr.EncodedImage(contents=data, media_type="image/jpeg")


def encoded_probability(probability: np.ndarray) -> rr.EncodedImage:
    """Lossless 8-bit grayscale PNG of an (H, W) map in [0, 1] (value v is stored as round(255 v))."""
    gray = np.rint(np.clip(np.asarray(probability, dtype=np.float64), 0.0, 1.0) * 255).astype(np.uint8)
    return rr.EncodedImage(contents=_encode(gray, ".png"), media_type="image/png")


def segmentation(mask: np.ndarray, classes: Sequence[str] = (), what: str = "mask") -> rr.SegmentationImage:
    """(H, W) mask as class ids colored by the annotation context: 0 background, 1 foreground;
    in a rig of ``classes`` a uint8 class map keeps its ids (ValueError naming ``what`` for a
    value that is none) and a bool map is :data:`ANY_CLASS` where set."""
    mask = np.asarray(mask)
    if not classes or mask.dtype == bool:
        subject = ANY_CLASS if classes else FOREGROUND_CLASS
        return rr.SegmentationImage(np.where(mask != 0, subject, BACKGROUND_CLASS).astype(np.uint8))
    if mask.dtype != np.uint8 or int(mask.max(initial=0)) > len(classes):
        raise ValueError(f"{what}: expected bool or uint8 class ids 0..{len(classes)}, got {mask.dtype} with "
                         f"maximum {mask.max(initial=0)}")
    return rr.SegmentationImage(mask)


def annotation_context(classes: Sequence[str] = ()) -> rr.AnnotationContext:
    """The recording's class ids, names and colours (one class: background and foreground)."""
    if not classes:
        return rr.AnnotationContext([(BACKGROUND_CLASS, "background", CLASS_COLORS[BACKGROUND_CLASS]),
                                     (FOREGROUND_CLASS, "foreground", CLASS_COLORS[FOREGROUND_CLASS])])
    from crossview.classes import class_color

    return rr.AnnotationContext([(BACKGROUND_CLASS, "background", CLASS_COLORS[BACKGROUND_CLASS])]
                                + [(k + 1, name, class_color(k + 1)) for k, name in enumerate(classes)]
                                + [(ANY_CLASS, "any class", CLASS_COLORS[FOREGROUND_CLASS])])


def run_blueprint(cameras: Sequence[str], *, upper_bound: bool = True, ground_truth: bool = True,
                  classes: bool = False):
    """The viewer layout of a run: a row per recorded camera (image, prediction, upper bound,
    ground truth, each a 2D view in that camera's image plane), beside the 3D rig with the ROI
    above the loss and metric curves."""
    import rerun.blueprint as rrb

    kinds = [IMAGE, PREDICTION] + ([CLASSES] if classes else []) + ([UPPER_BOUND] if upper_bound else []) \
        + ([GROUND_TRUTH] if ground_truth else [])
    rows = [rrb.Horizontal(*[rrb.Spatial2DView(origin=camera_entity(camera), contents=f"$origin/{kind}",
                                               name=f"{camera} {kind.replace('_', ' ')}") for kind in kinds],
                           name=camera)
            for camera in cameras]
    side = rrb.Vertical(
        rrb.Spatial3DView(origin="/", contents=[f"{RIG_ENTITY}/**", ROI_ENTITY], name="rig and ROI"),
        rrb.TimeSeriesView(origin="loss", name="losses"),
        rrb.TimeSeriesView(origin="metric", name="metrics"),
        row_shares=[2, 1, 1])
    # The side panels start collapsed, so the views get the window; the time panel stays, to scrub iterations.
    return rrb.Blueprint(rrb.Horizontal(rrb.Vertical(*rows, name="views"), side, column_shares=[3, 2]),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"))


class RunRecorder:
    """Streams one run's rig, views and scalars into ``path`` (a ``.rrd`` file).

    The recording's id is ``run_id`` and its application id ``application_id``, so recordings
    of runs of one comparison open side by side in one viewer. Use as a context manager or call
    :meth:`close`; logging after close raises RuntimeError.
    """

    def __init__(self, path: str | Path, run_id: str, *, application_id: str = "crossview",
                 live_url: str | None = None):
        if not isinstance(run_id, str) or not run_id:
            raise ValueError(f"field 'run_id': must be a non-empty string, got {run_id!r}")
        self.path = Path(path)
        self.run_id = run_id
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # An explicit stream (never the global one) so that two recorders in one process, e.g.
        # a worker running two runs, cannot mix their data.
        self._stream: rr.RecordingStream | None = rr.RecordingStream(application_id, recording_id=run_id)
        self._stream.send_recording_name(run_id)
        self._stream.save(self.path)
        self._blueprint_sent = False
        self.classes: tuple[str, ...] = ()  # set by log_rig
        # The live tee: a stream of its own (not a second sink of the file's stream), so the
        # file is written exactly as without it, and a proxy that goes away costs the file nothing.
        self.live_url = live_url
        self._live_stream: rr.RecordingStream | None = None
        if live_url:
            try:
                live = rr.RecordingStream(application_id, recording_id=run_id)
                live.send_recording_name(run_id)
                live.connect_grpc(live_url)
                self._live_stream = live
            except Exception as exc:  # noqa: BLE001 - the live view is optional, the file is not
                log.warning("recording %s: cannot stream to %s: %s (the file is still written)", run_id, live_url, exc)

    # ----------------------------------------------------------------- logging
    def log_rig(self, cameras: Sequence[Camera], roi: ROI | tuple | None, classes: Sequence[str] = ()) -> None:
        """Static: each (cropped, network-resolution) camera, the ROI box, the annotation context
        (a rig of several ``classes``: each in its colour, under its name)."""
        self._open_stream()
        self.classes = tuple(classes)
        self._log(RIG_ENTITY, annotation_context(self.classes), static=True)
        for camera in cameras:
            entity = camera_entity(camera.name)
            # Transform3D maps camera coordinates to world ones: X_world = R^T X_cam + center.
            self._log(entity, rr.Transform3D(translation=camera.center, mat3x3=camera.R.T), static=True)
            self._log(entity, rr.Pinhole(image_from_camera=rerun_intrinsics(camera),
                                         resolution=[camera.width, camera.height],
                                         camera_xyz=rr.ViewCoordinates.RDF), static=True)
        if roi is not None:
            lo, hi = roi.as_tuple() if isinstance(roi, ROI) else roi
            roi = ROI(lo, hi)  # validates a tuple the same way as a rig's ROI
            self._log(ROI_ENTITY, rr.Boxes3D(mins=roi.min, sizes=roi.max - roi.min), static=True)
        self.flush()

    def log_views(self, iteration: int, views: Sequence[ViewLog]) -> None:
        """Every view's image and maps at ``iteration``; flushed so a mid-run copy holds them."""
        self._open_stream()
        for view in views:
            view.check()
            self._check_class_maps(view)  # before anything of this call is logged
        if not self._blueprint_sent and views:
            # A camera recorded at two frames is one entity, so one row.
            blueprint = run_blueprint(list(dict.fromkeys(v.camera for v in views)),
                                      upper_bound=any(v.upper_bound is not None for v in views),
                                      ground_truth=any(v.ground_truth is not None for v in views),
                                      classes=any(v.classes is not None for v in views))
            self._each("send_blueprint", blueprint)
            self._blueprint_sent = True
        self._each("set_time", TIMELINE, sequence=int(iteration))
        for view in views:
            self._log(view_entity(view.camera, IMAGE), encoded_rgb(np.asarray(view.image)))
            self._log(view_entity(view.camera, PREDICTION), encoded_probability(view.prediction))
            if view.upper_bound is not None:
                self._log(view_entity(view.camera, UPPER_BOUND), encoded_probability(view.upper_bound))
            where = f"view {view.camera!r} frame {view.frame}"
            if view.classes is not None:
                self._log(view_entity(view.camera, CLASSES), segmentation(view.classes, self.classes,
                                                                         f"{where}: field 'classes'"))
            if view.prior is not None:
                self._log(view_entity(view.camera, PRIOR), segmentation(view.prior, self.classes,
                                                                       f"{where}: field 'prior'"))
            if view.ground_truth is not None:
                self._log(view_entity(view.camera, GROUND_TRUTH),
                          segmentation(view.ground_truth, self.classes, f"{where}: field 'ground_truth'"))
            self._log(view_entity(view.camera, FRAME), rr.Scalars(float(view.frame)))
        self.flush()

    def _check_class_maps(self, view: ViewLog) -> None:
        where = f"view {view.camera!r} frame {view.frame}"
        if view.classes is not None and not self.classes:
            raise ValueError(f"{where}: field 'classes': a class map needs log_rig(..., classes=...)")
        for name in ("classes", "prior", "ground_truth"):
            value = getattr(view, name)
            if value is not None and self.classes:
                segmentation(value, self.classes, f"{where}: field {name!r}")

    def log_scalars(self, iteration: int, values: Mapping[str, float]) -> None:
        """Each value at entity ``<name>`` (e.g. ``loss/total``) on the iteration timeline."""
        self._open_stream()
        for name in values:
            if not name or name.startswith("/") or name.startswith(RIG_ENTITY + "/"):
                raise ValueError(f"scalar name {name!r}: must be a relative path outside {RIG_ENTITY}/")
        self._each("set_time", TIMELINE, sequence=int(iteration))
        for name, value in values.items():
            self._log(name, rr.Scalars(float(value)))

    # ----------------------------------------------------------------- lifetime
    def flush(self) -> None:
        """Block until everything logged so far is in the file (the live stream: started, not waited for)."""
        self._open_stream().flush()
        self._each_live("flush", timeout_sec=0.0)

    def close(self) -> None:
        """Flush, write the footer and close the file. Closing twice is harmless."""
        if self._stream is None:
            return
        self._stream.flush()
        self._stream.disconnect()
        self._stream = None
        self.stop_live(reason=None)

    @property
    def streaming_live(self) -> bool:
        return self._live_stream is not None

    def stop_live(self, reason: str | None = "stopped") -> None:
        """Stop the live tee (if any); the file goes on. The proxy's connection is closed in a
        thread of its own: rerun waits up to 5 s there for a proxy it cannot reach."""
        live, self._live_stream = self._live_stream, None
        if live is None:
            return
        if reason:
            log.warning("recording %s: no longer streaming to %s: %s (the file is still written)",
                        self.run_id, self.live_url, reason)
        threading.Thread(target=_close_quietly, args=(live,), name=f"live-close-{self.run_id}", daemon=True).start()

    # ----------------------------------------------------------------- the streams
    def _log(self, entity: str, value, static: bool = False) -> None:
        self._stream.log(entity, value, static=static)
        self._each_live("log", entity, value, static=static)

    def _each(self, method: str, *args, **kwargs) -> None:
        getattr(self._stream, method)(*args, **kwargs)
        self._each_live(method, *args, **kwargs)

    def _each_live(self, method: str, *args, **kwargs) -> None:
        if self._live_stream is None:
            return
        try:
            getattr(self._live_stream, method)(*args, **kwargs)
        except Exception as exc:  # noqa: BLE001 - the live view is optional, the file is not
            self.stop_live(reason=f"{type(exc).__name__}: {exc}")

    @property
    def closed(self) -> bool:
        return self._stream is None

    def __enter__(self) -> "RunRecorder":
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def _open_stream(self) -> rr.RecordingStream:
        """The file's stream (raises once closed)."""
        if self._stream is None:
            raise RuntimeError(f"recorder for run {self.run_id!r} is closed ({self.path})")
        return self._stream


def _close_quietly(stream: rr.RecordingStream) -> None:
    try:
        stream.flush(timeout_sec=5.0)
    except Exception:  # noqa: BLE001 - a proxy gone away: what it did not get is in the file
        pass
    try:
        stream.disconnect()
    except Exception:  # noqa: BLE001
        pass
