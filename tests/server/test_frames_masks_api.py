"""Frames, videos and masks over HTTP; every manifest change is a new version; refusals change nothing."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from crossview.masks.rle import counts_to_string, mask_to_counts
from tests.server.rigdata import (create_rig, files_of, image_path, loaded_rig, mask_path, png_bomb,
                                  upload_calibration, upload_frames, upload_masks)
from tests.server.snapshot import unchanged

CAMS = ["cam00", "cam01", "cam02", "cam03"]


@pytest.fixture
def calibrated(api, synth_folder):
    rig = create_rig(api, "dome")
    upload_calibration(api, rig["id"], synth_folder)
    return rig["id"]


def test_frames_upload_list_with_thumbnails_and_download(api, synth_folder, calibrated):
    change = upload_frames(api, calibrated, synth_folder, CAMS, [0, 1])
    assert (change["version"], change["images"]) == (3, 8)
    frames = api.get(f"/api/rigs/{calibrated}/frames").json()
    assert [f["frame"] for f in frames] == [0, 1]
    assert [i["camera"] for i in frames[0]["images"]] == CAMS
    first = frames[0]["images"][0]
    original = image_path(synth_folder, "cam00", 0).read_bytes()
    blob = api.get(first["url"])
    assert (blob.status_code, blob.headers["content-type"], blob.content) == (200, "image/png", original)
    assert api.get(first["url"], headers={"If-None-Match": blob.headers["etag"]}).status_code == 304
    thumb = api.get(first["thumbnail_url"])
    assert thumb.headers["content-type"] == "image/jpeg"
    small = cv2.imdecode(np.frombuffer(thumb.content, np.uint8), cv2.IMREAD_COLOR)
    assert small.shape == (48, 64, 3)  # already under the 128 px thumbnail size
    rig = api.get(f"/api/rigs/{calibrated}").json()
    assert (rig["frames"], rig["images"]) == (2, 8)
    assert api.get(f"/api/rigs/{calibrated}/frames", params={"offset": 1, "limit": 1}).json()[0]["frame"] == 1


def test_same_content_same_hash_and_no_new_version(api, synth_folder, calibrated):
    first = upload_frames(api, calibrated, synth_folder, ["cam00"], [0])
    again = upload_frames(api, calibrated, synth_folder, ["cam00"], [0])
    assert again == first


def _post_frames(api, rig, files, cameras, frames):
    return api.post(f"/api/rigs/{rig}/frames", files=files,
                    data={"camera": cameras, "frame": [str(f) for f in frames]})


@pytest.mark.parametrize("case, detail", [
    ("unknown camera", "camera[0]: the rig has no camera 'cam99' (cameras: cam00, cam01, cam02, cam03)"),
    ("wrong size", "files[0] (000000.png): image is 32x24, camera 'cam00' is calibrated at 64x48"),
    ("not an image", "files[0] (000000.png): not a PNG or JPEG image (checked by content, not by name)"),
    ("png bomb", "files[0] (bomb.png): image is 10000x10000 = 100000000 pixels, over the limit of 40000000 "
                  "(CROSSVIEW_MAX_IMAGE_PIXELS)"),
    ("truncated", "files[0] (000000.png): unreadable image/png image"),
    ("traversal", "files[0]: file name '../../000000.png' is not a plain file name (no folders, no '..')"),
    ("counts differ", "camera, frame: give one camera and one frame per file (2 file(s), 1 camera(s), 2 frame(s))"),
    ("twice", "files[1]: camera 'cam00' frame 0 is given twice"),
    ("negative frame", "frame[0]: a frame index is >= 0, got -1"),
])
def test_refused_frames_change_nothing(api, synth_folder, calibrated, case, detail):
    upload_frames(api, calibrated, synth_folder, ["cam01"], [0])
    good = image_path(synth_folder, "cam00", 0).read_bytes()
    small = cv2.imencode(".png", np.zeros((24, 32, 3), np.uint8))[1].tobytes()
    files, cameras, frames = [("files", ("000000.png", good, "image/png"))], ["cam00"], [0]
    if case == "unknown camera":
        cameras = ["cam99"]
    elif case == "wrong size":
        files = [("files", ("000000.png", small, "image/png"))]
    elif case == "not an image":
        files = [("files", ("000000.png", b"GIF89a not really", "image/png"))]
    elif case == "png bomb":
        files = [("files", ("bomb.png", png_bomb(10000, 10000), "image/png"))]
    elif case == "truncated":
        files = [("files", ("000000.png", good[: len(good) // 2], "image/png"))]
    elif case == "traversal":
        files = [("files", ("../../000000.png", good, "image/png"))]
    elif case == "counts differ":
        files = files * 2
        frames = [0, 1]
    elif case == "twice":
        files, cameras, frames = files * 2, cameras * 2, [0, 0]
    elif case == "negative frame":
        frames = [-1]
    with unchanged(api.services):
        reply = _post_frames(api, calibrated, files, cameras, frames)
    assert (reply.status_code, reply.json()["detail"]) == (422, detail)


def test_frames_without_their_fields_answer_422(api, calibrated):
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{calibrated}/frames", files=[("files", ("a.png", b"x", "image/png"))])
    assert reply.status_code == 422
    assert {e["loc"][-1] for e in reply.json()["detail"]} == {"camera", "frame"}


def test_deleting_a_frame_keeps_it_in_older_manifests(api, synth_folder, calibrated):
    upload_frames(api, calibrated, synth_folder, CAMS, [0, 1])
    before = api.get(f"/api/rigs/{calibrated}/manifest").json()
    change = api.delete(f"/api/rigs/{calibrated}/frames/1").json()
    assert change["images"] == 4
    old = api.get(f"/api/manifests/{before['hash']}").json()
    assert old["version"] == before["version"] and len(old["images"]) == 8
    with unchanged(api.services):
        reply = api.delete(f"/api/rigs/{calibrated}/frames/1")
    assert (reply.status_code, reply.json()["detail"]) == (404, "frame: the rig has no frame 1")


# ------------------------------------------------------------------------------ videos
def _video(path, frames: list[np.ndarray]) -> bytes:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (frames[0].shape[1], frames[0].shape[0]))
    assert writer.isOpened()
    for f in frames:
        writer.write(f)
    writer.release()
    return path.read_bytes()


def _levels(n, value_step=40):
    return [np.full((48, 64, 3), 20 + value_step * k, np.uint8) for k in range(n)]


def test_videos_decode_into_frames_with_stride_and_offsets(api, calibrated, tmp_path):
    a = _video(tmp_path / "a.avi", _levels(6))
    b = _video(tmp_path / "b.avi", _levels(6))
    reply = api.post(f"/api/rigs/{calibrated}/videos",
                     files=[("files", ("a.avi", a, "video/x-msvideo")), ("files", ("b.avi", b, "video/x-msvideo"))],
                     data={"camera": ["cam00", "cam01"], "offset": ["0", "1"], "stride": "2", "first_frame": "10"})
    assert reply.status_code == 200, reply.text
    frames = api.get(f"/api/rigs/{calibrated}/frames").json()
    # cam00: video frames 0, 2, 4 -> rig frames 10, 11, 12; cam01: video frames 1, 3, 5 -> 10, 11, 12.
    assert [f["frame"] for f in frames] == [10, 11, 12]
    for f, (k0, k1) in zip(frames, [(0, 1), (2, 3), (4, 5)]):
        by_cam = {i["camera"]: i for i in f["images"]}
        for cam, k in (("cam00", k0), ("cam01", k1)):
            png = api.get(by_cam[cam]["url"]).content
            value = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).mean()
            assert abs(value - (20 + 40 * k)) < 3, (cam, f["frame"], value)


@pytest.mark.parametrize("case, detail", [
    ("not a video", "files[0] (a.avi): OpenCV cannot decode this video"),
    ("wrong size", "files[0] (a.avi): video is 32x24, camera 'cam00' is calibrated at 64x48"),
    ("offset past the end", "files[0] (a.avi): no frame decoded at offset 50"),
    ("unknown camera", "camera[0]: the rig has no camera 'cam9' (cameras: cam00, cam01, cam02, cam03)"),
])
def test_refused_videos_change_nothing(api, calibrated, tmp_path, case, detail):
    content = _video(tmp_path / "a.avi", _levels(3))
    data = {"camera": ["cam00"]}
    if case == "not a video":
        content = b"RIFF....AVI not at all"
    elif case == "wrong size":
        content = _video(tmp_path / "s.avi", [np.zeros((24, 32, 3), np.uint8)] * 2)
    elif case == "offset past the end":
        data["offset"] = ["50"]
    elif case == "unknown camera":
        data["camera"] = ["cam9"]
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{calibrated}/videos", files=[("files", ("a.avi", content, "video/x-msvideo"))],
                         data=data)
    assert (reply.status_code, reply.json()["detail"]) == (422, detail)


# ------------------------------------------------------------------------------ masks
def _mask(folder, cam, frame) -> np.ndarray:
    return cv2.imread(str(mask_path(folder, cam, frame)), cv2.IMREAD_GRAYSCALE) > 0


def _stored_mask(api, entry) -> np.ndarray:
    png = api.get(entry["url"]).content
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE) > 0


def test_png_masks_upload_list_and_delete(api, synth_folder, calibrated):
    upload_frames(api, calibrated, synth_folder, CAMS, [0])
    change = upload_masks(api, calibrated, synth_folder, CAMS[:2], [0])
    assert change["masks"] == 2
    masks = api.get(f"/api/rigs/{calibrated}/masks").json()
    assert [(m["camera"], m["frame"], m["source"]) for m in masks] == [("cam00", 0, "png"), ("cam01", 0, "png")]
    for m in masks:
        expected = _mask(synth_folder, m["camera"], 0)
        assert m["pixels"] == expected.sum() > 0
        np.testing.assert_array_equal(_stored_mask(api, m), expected)
    gone = api.delete(f"/api/rigs/{calibrated}/masks/cam01/0")
    assert (gone.status_code, gone.json()["masks"]) == (200, 1)
    with unchanged(api.services):
        again = api.delete(f"/api/rigs/{calibrated}/masks/cam01/0")
    assert (again.status_code, again.json()["detail"]) == (404, "camera, frame: the rig has no mask of camera "
                                                                "'cam01' at frame 0")


def _coco(synth_folder, style: str) -> bytes:
    images, annotations = [], []
    for k, cam in enumerate(CAMS[:3]):
        mask = _mask(synth_folder, cam, 0)
        images.append({"id": k + 1, "file_name": f"task/{cam}/000000.png", "width": 64, "height": 48})
        if style == "polygons":
            contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            seg = [c.reshape(-1).astype(float).tolist() for c in contours if len(c) >= 3]
        else:
            counts = mask_to_counts(mask)
            seg = {"size": [48, 64], "counts": counts_to_string(counts) if style == "rle-string" else counts}
        annotations.append({"id": k + 1, "image_id": k + 1, "category_id": 1, "segmentation": seg,
                            "iscrowd": int(style != "polygons")})
    return json.dumps({"images": images, "annotations": annotations,
                       "categories": [{"id": 1, "name": "subject"}]}).encode()


@pytest.mark.parametrize("style", ["rle-string", "rle-counts", "polygons"])
def test_coco_masks_map_to_camera_and_frame_by_file_name(api, synth_folder, calibrated, style):
    upload_frames(api, calibrated, synth_folder, CAMS, [0])
    reply = api.post(f"/api/rigs/{calibrated}/masks",
                     files=[("files", ("annotations.json", _coco(synth_folder, style), "application/json"))])
    assert reply.status_code == 200, reply.text
    masks = api.get(f"/api/rigs/{calibrated}/masks").json()
    assert [(m["camera"], m["frame"], m["source"]) for m in masks] == [(c, 0, "coco") for c in CAMS[:3]]
    doc = json.loads(_coco(synth_folder, style))
    polygons = {image["file_name"].split("/")[1]: ann["segmentation"]
                for image, ann in zip(doc["images"], doc["annotations"])}
    for m in masks:
        expected, stored = _mask(synth_folder, m["camera"], 0), _stored_mask(api, m)
        if style == "polygons":
            # The contours run through the boundary pixels' indices, which COCO reads as their top-left
            # corners: the fill is pycocotools' (the reference), pixel for pixel, not the mask traced.
            from pycocotools import mask as coco_mask

            expected = coco_mask.decode(coco_mask.merge(coco_mask.frPyObjects(polygons[m["camera"]], 48, 64)))
            np.testing.assert_array_equal(stored, expected.astype(bool))
        else:
            np.testing.assert_array_equal(stored, expected)


@pytest.mark.parametrize("case, detail", [
    ("size mismatch", "files[0] (m.png): mask is 32x24, the image of camera 'cam00' frame 0 is 64x48"),
    ("unknown frame", "files[0] (m.png): the rig has no image of camera 'cam00' at frame 5; upload the frame first"),
    ("unknown camera", "files[0] (m.png): the rig has no camera 'cam77' (cameras: cam00, cam01, cam02, cam03)"),
    ("jpeg mask", "files[0] (m.png): a mask must be a PNG (JPEG compression changes its edges)"),
    ("coco size", "files[0] (a.json): task/cam00/000000.png: mask is 32x24, the image of camera 'cam00' frame 0 "
                  "is 64x48"),
    ("coco name", "files[0] (a.json): images[0]: file_name '../../etc/passwd' is not <camera>/<frame>.<ext>"),
    ("coco rle", "files[0] (a.json): annotations[0]: RLE counts cover 10 pixels, the image has 3072"),
    ("coco bomb", "files[0] (a.json): images[0]: 100000x100000 is over the limit of 40000000 pixels "
                  "(CROSSVIEW_MAX_IMAGE_PIXELS)"),
])
def test_refused_masks_change_nothing(api, synth_folder, calibrated, case, detail):
    upload_frames(api, calibrated, synth_folder, CAMS, [0])
    good = mask_path(synth_folder, "cam00", 0).read_bytes()
    name, content, data = "m.png", good, {"camera": ["cam00"], "frame": ["0"]}
    coco = {"images": [{"id": 1, "file_name": "task/cam00/000000.png", "width": 64, "height": 48}],
            "annotations": [{"id": 1, "image_id": 1, "segmentation": {"size": [48, 64], "counts": [3072]}}]}
    if case == "size mismatch":
        content = cv2.imencode(".png", np.zeros((24, 32), np.uint8))[1].tobytes()
    elif case == "unknown frame":
        data["frame"] = ["5"]
    elif case == "unknown camera":
        data["camera"] = ["cam77"]
    elif case == "jpeg mask":
        content = cv2.imencode(".jpg", np.zeros((48, 64), np.uint8))[1].tobytes()
    else:
        name, data = "a.json", {}
        if case == "coco size":
            coco["images"][0].update(width=32, height=24)
            coco["annotations"][0]["segmentation"] = {"size": [24, 32], "counts": [768]}
        elif case == "coco name":
            coco["images"][0]["file_name"] = "../../etc/passwd"
        elif case == "coco rle":
            coco["annotations"][0]["segmentation"]["counts"] = [4, 6]
        elif case == "coco bomb":
            coco["images"][0].update(width=100000, height=100000)
        content = json.dumps(coco).encode()
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{calibrated}/masks", files=[("files", (name, content, "image/png"))], data=data)
    assert (reply.status_code, reply.json()["detail"]) == (422, detail)


def test_manifests_are_immutable_versions_named_by_their_hash(api, synth_folder):
    rig = loaded_rig(api, synth_folder)
    before = api.get(f"/api/rigs/{rig['id']}/manifest").json()
    api.delete(f"/api/rigs/{rig['id']}/masks/cam02/1")
    after = api.get(f"/api/rigs/{rig['id']}/manifest").json()
    assert after["version"] == before["version"] + 1 and after["hash"] != before["hash"]
    assert api.get(f"/api/manifests/{before['hash']}").json() == before
    # Putting the mask back gives back the content, hence the hash, in a new version.
    upload_masks(api, rig["id"], synth_folder, ["cam02"], [1])
    restored = api.get(f"/api/rigs/{rig['id']}/manifest").json()
    assert (restored["version"], restored["hash"]) == (after["version"] + 1, before["hash"])
    assert api.get("/api/manifests/" + "0" * 64).status_code == 404
    history = api.get(f"/api/rigs/{rig['id']}/manifests").json()
    assert [h["version"] for h in history] == list(range(1, restored["version"] + 1))
    assert [h["change"] for h in history][:2] == ["created", "calibration: 4 camera(s)"]
    assert history[-1]["hash"] == history[-3]["hash"] == before["hash"]
