"""CVAT for images XML 1.1 and Label Studio JSON exports uploaded to ``POST /api/rigs/{rig}/masks``
(a real server; issue 22's acceptance, a test per format): fixtures written here to the tools'
documented formats (Label Studio's brush RLE made by its own package, label-studio-converter),
with an image listed without shapes, one with only a shape that carries no mask (a box), a
cancelled annotation, two categories and ``frame_N`` names. Each imports to exactly the expected
labeled views and pixels (polygons filled as pycocotools fills them, the reference); an image
nobody labeled never becomes a labeled empty mask; a refused upload leaves the store as it was.
The same files through ``crossview import --masks`` (offline) give the same masks."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from tests.server.rigdata import framed_rig, stored_masks
from tests.server.snapshot import unchanged

mask_utils = pytest.importorskip("pycocotools.mask")
brush = pytest.importorskip("label_studio_converter.brush")
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # pycocotools under numpy 2
CAMS = ["cam00", "cam01", "cam02", "cam03"]
W, H = 64, 48  # tests/server/conftest.py synth_folder
MONKEY = [(10.0, 8.0), (40.5, 10.0), (35.0, 30.5), (12.0, 28.0)]
PERSON = [(44.0, 20.0), (60.0, 22.0), (52.0, 40.0)]
VOID = [(0.0, 0.0), (64.0, 0.0), (64.0, 4.0), (0.0, 4.0)]  # a void border along the top: ignored, never subject


def coco_fill(points) -> np.ndarray:
    """The polygon as pycocotools fills it: the reference every polygon path of crossview.masks equals."""
    flat = [float(c) for p in points for c in p]
    return mask_utils.decode(mask_utils.merge(mask_utils.frPyObjects([flat], H, W))).astype(bool)


@pytest.fixture
def framed(api, synth_folder):
    return framed_rig(api, synth_folder, CAMS)


def ignored(api, rig) -> dict:
    """(camera, frame) -> the stored ignore mask of each view that has one."""
    return stored_masks(api, rig, url="ignore_url")


stored = stored_masks


# --- CVAT for images 1.1 ------------------------------------------------------------------------
def points(polygon) -> str:
    return ";".join(f"{x:.2f},{y:.2f}" for x, y in polygon)


def cvat_xml() -> bytes:
    """A task export: cam00 frame 0 a monkey and a person polygon, cam00 frame 1 listed without
    shapes, cam01 frame 0 only a box (no mask), cam02 frame 0 a monkey mask (CVAT's RLE: run
    lengths over its box, row-major, background first)."""
    image = '    <image id="{id}" name="{name}" width="64" height="48">\n{shapes}    </image>\n'
    two_polygons = (f'      <polygon label="monkey" source="manual" occluded="0" points="{points(MONKEY)}" z_order="0">'
                    f'</polygon>\n'
                    f'      <polygon label="person" source="manual" occluded="0" points="{points(PERSON)}" z_order="0">'
                    f'</polygon>\n'
                    f'      <polygon label="void" source="manual" occluded="0" points="{points(VOID)}" z_order="0">'
                    f'</polygon>\n')
    box = '      <box label="monkey" source="manual" occluded="0" xtl="5" ytl="5" xbr="20" ybr="20" z_order="0"></box>\n'
    mask = ('      <mask label="monkey" source="manual" occluded="0" rle="3, 5, 16" left="10" top="12" width="6" '
            'height="4" z_order="0"></mask>\n')
    images = (image.format(id=0, name="cam00/frame_000000.PNG", shapes=two_polygons)
              + image.format(id=1, name="cam00/frame_000001.PNG", shapes="")
              + image.format(id=2, name="cam01/frame_000000.PNG", shapes=box)
              + image.format(id=3, name="cam02/frame_000000.PNG", shapes=mask))
    return ("""<?xml version="1.0" encoding="utf-8"?>
<annotations>
  <version>1.1</version>
  <meta><task><name>dome</name><labels>
    <label><name>monkey</name><type>any</type></label><label><name>person</name><type>any</type></label>
    <label><name>void</name><type>any</type></label>
  </labels></task></meta>
""" + images + "</annotations>\n").encode()


def cvat_mask_of_cam02() -> np.ndarray:
    mask = np.zeros((H, W), bool)
    mask[12, 13:16] = True  # the box's first row: 3 background, then 3 subject
    mask[13, 10:12] = True  # the rest of the 5-pixel run wraps to the next row
    return mask


def test_a_cvat_xml_export_imports_only_its_labeled_views_pixel_for_pixel(api, framed):
    files = [("files", ("annotations.xml", cvat_xml(), "application/xml"))]
    with unchanged(api.services):
        refused = api.post(f"/api/rigs/{framed}/masks", files=files)
    assert refused.status_code == 422 and "monkey" in refused.json()["detail"] and "person" in refused.json()["detail"]
    reply = api.post(f"/api/rigs/{framed}/masks", files=files, data={"category": "monkey"})
    assert reply.status_code == 200, reply.text
    masks = stored(api, framed)
    # cam00 frame 1 (no shapes) and cam01 frame 0 (a box only) are unlabeled: no mask, never an empty one
    assert sorted(masks) == [("cam00", 0), ("cam02", 0)]
    np.testing.assert_array_equal(masks[("cam00", 0)], coco_fill(MONKEY))
    np.testing.assert_array_equal(masks[("cam02", 0)], cvat_mask_of_cam02())
    assert sorted(ignored(api, framed)) == [("cam00", 0)]  # the void polygon: ignored pixels, beside the mask
    np.testing.assert_array_equal(ignored(api, framed)[("cam00", 0)], coco_fill(VOID))
    person = api.post(f"/api/rigs/{framed}/masks", files=files, data={"category": "person"})
    assert person.status_code == 200, person.text
    masks = stored(api, framed)
    np.testing.assert_array_equal(masks[("cam00", 0)], coco_fill(PERSON))
    assert not masks[("cam02", 0)].any()  # labeled (it has a monkey), no person there


def test_a_cvat_dry_run_lists_each_image_and_stores_nothing(api, framed):
    files = [("files", ("annotations.xml", cvat_xml(), "application/xml"))]
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{framed}/masks", files=files, data={"category": "monkey", "dry_run": "true"})
    assert reply.status_code == 200, reply.text
    plans = reply.json()
    assert len(plans) == 4
    text = json.dumps(plans)
    assert "frame_000001.PNG" in text and "cam01/frame_000000.PNG" in text


# --- Label Studio JSON --------------------------------------------------------------------------
def percent(polygon) -> list[list[float]]:
    return [[100 * x / W, 100 * y / H] for x, y in polygon]


def from_percent(polygon) -> list[tuple[float, float]]:
    """Label Studio's documented conversion back to pixels (percent of original_width / _height),
    as a reader must do it: the reference fill is made from these, not from the drawn floats."""
    return [(x * W / 100, y * H / 100) for x, y in percent(polygon)]


def result(kind: str, value: dict) -> dict:
    return {"id": f"r{len(json.dumps(value)) % 997}", "type": kind, "from_name": "tag", "to_name": "image",
            "original_width": W, "original_height": H, "image_rotation": 0, "value": value}


def blob() -> np.ndarray:
    ys, xs = np.mgrid[0:H, 0:W]
    return ((xs - 30) ** 2 + (ys - 20) ** 2) < 64


def labelstudio_json() -> bytes:
    """A project export (Label Studio's "JSON"): cam00 frame 0 a monkey polygon and a person brush,
    cam01 frame 0 an empty result, cam02 frame 0 a cancelled annotation, cam03 frame 0 a monkey
    brush (Label Studio's brush RLE, made by label-studio-converter)."""
    def task(tid, camera, annotations):
        return {"id": tid, "data": {"image": f"/data/local-files/?d=dome/{camera}/000000.png"},
                "annotations": annotations, "predictions": []}

    def brushed(mask, label):
        return result("brushlabels", {"format": "rle", "rle": brush.mask2rle(mask.astype(np.uint8) * 255),
                                      "brushlabels": [label]})

    polygon = result("polygonlabels", {"points": percent(MONKEY), "closed": True, "polygonlabels": ["monkey"]})
    tasks = [
        task(1, "cam00", [{"id": 11, "was_cancelled": False, "ground_truth": False,
                           "result": [polygon, brushed(coco_fill(PERSON), "person")]}]),
        task(2, "cam01", [{"id": 12, "was_cancelled": False, "ground_truth": False, "result": []}]),
        task(3, "cam02", [{"id": 13, "was_cancelled": True, "ground_truth": False, "result": [brushed(blob(), "monkey")]}]),
        task(4, "cam03", [{"id": 14, "was_cancelled": False, "ground_truth": False, "result": [
            brushed(blob(), "monkey"),
            result("polygonlabels", {"points": percent(VOID), "closed": True, "polygonlabels": ["void"]})]}]),
    ]
    return json.dumps(tasks).encode()


def test_a_label_studio_export_imports_only_its_labeled_views_pixel_for_pixel(api, framed):
    files = [("files", ("project-1-at-2026-12-20.json", labelstudio_json(), "application/json"))]
    with unchanged(api.services):
        refused = api.post(f"/api/rigs/{framed}/masks", files=files)
    assert refused.status_code == 422 and "monkey" in refused.json()["detail"] and "person" in refused.json()["detail"]
    reply = api.post(f"/api/rigs/{framed}/masks", files=files, data={"category": "monkey"})
    assert reply.status_code == 200, reply.text
    masks = stored(api, framed)
    # the empty result (cam01) and the cancelled annotation (cam02) are unlabeled
    assert sorted(masks) == [("cam00", 0), ("cam03", 0)]
    np.testing.assert_array_equal(masks[("cam00", 0)], coco_fill(from_percent(MONKEY)))
    np.testing.assert_array_equal(masks[("cam03", 0)], blob())
    assert sorted(ignored(api, framed)) == [("cam03", 0)]
    np.testing.assert_array_equal(ignored(api, framed)[("cam03", 0)], coco_fill(from_percent(VOID)))


def bitmask(mask: np.ndarray, label: str, size: tuple[int, int] | None = None) -> dict:
    """A BitmaskLabels result: its PNG (RGBA, opaque where painted) as a data URL, as Label Studio exports it."""
    import base64

    import cv2

    rgba = np.zeros(mask.shape + (4,), np.uint8)
    rgba[..., 3] = np.where(mask, 255, 0)
    png = cv2.imencode(".png", rgba)[1].tobytes()
    item = result("bitmasklabels", {"imageDataURL": "data:image/png;base64," + base64.b64encode(png).decode(),
                                    "bitmasklabels": [label]})
    if size is not None:
        item["original_width"], item["original_height"] = size
    return item


def test_label_studio_bitmasks_import_pixel_for_pixel_and_a_mismatched_one_changes_nothing(api, framed):
    def export(*items) -> list:
        return [("files", ("project.json", json.dumps([
            {"id": k + 1, "data": {"image": f"/data/local-files/?d=dome/{camera}/000000.png"},
             "annotations": [{"id": k + 10, "was_cancelled": False, "ground_truth": False, "result": [item]}]}
            for k, (camera, item) in enumerate(items)]).encode(), "application/json"))]

    # A PNG of another size than the result says (its IHDR, read before decoding): refused whole,
    # the good task beside it stored neither.
    wrong = bitmask(np.ones((H * 2, W * 2), bool), "monkey", size=(W, H))
    with unchanged(api.services):
        refused = api.post(f"/api/rigs/{framed}/masks", files=export(("cam00", bitmask(blob(), "monkey")),
                                                                     ("cam01", wrong)), data={"category": "monkey"})
    assert refused.status_code == 422, refused.text
    assert "tasks[1] (id 2) annotations[0] result[0] (bitmasklabels): value.imageDataURL: a 128x96 PNG, the " \
           "result's original size is 64x48" in refused.json()["detail"]
    reply = api.post(f"/api/rigs/{framed}/masks", files=export(("cam00", bitmask(blob(), "monkey")),
                                                               ("cam01", bitmask(coco_fill(PERSON), "monkey"))),
                     data={"category": "monkey"})
    assert reply.status_code == 200, reply.text
    masks = stored(api, framed)
    assert sorted(masks) == [("cam00", 0), ("cam01", 0)]
    np.testing.assert_array_equal(masks[("cam00", 0)], blob())
    np.testing.assert_array_equal(masks[("cam01", 0)], coco_fill(PERSON))


def test_the_same_exports_import_offline_to_the_same_masks(synth_folder, tmp_path):
    """``crossview import --masks`` reads a folder's exports, or one export file, through the same module."""
    from crossview.formats.rig_folder import RigFolder
    from crossview.importer import MaskOptions, import_rig, parse_roi

    for name, data, expected in (("annotations.xml", cvat_xml(), {("cam00", 0): coco_fill(MONKEY),
                                                                    ("cam02", 0): cvat_mask_of_cam02()}),
                                 ("project.json", labelstudio_json(), {("cam00", 0): coco_fill(from_percent(MONKEY)),
                                                                       ("cam03", 0): blob()})):
        masks = tmp_path / name.split(".")[0]
        masks.mkdir()
        (masks / name).write_bytes(data)
        out = tmp_path / f"rig-{name.split('.')[0]}"
        given = masks if name.endswith(".xml") else masks / name  # a folder of exports, or the one file
        import_rig(synth_folder / "rig.json", synth_folder / "images", out, masks=given,
                   options=MaskOptions(category="monkey"), roi=parse_roi("-1,-1,-1,1,1,1"))
        folder = RigFolder.open(out)
        got = {(c, f): folder.read_mask(c, f) for c in CAMS for f in (0, 1) if folder.read_mask(c, f) is not None}
        assert sorted(got) == sorted(expected), name
        for view, mask in expected.items():
            np.testing.assert_array_equal(got[view], mask, err_msg=f"{name} {view}")


def cvat_video_task_coco() -> bytes:
    """A CVAT video task of one camera exported as COCO: images named by frame alone."""
    doc = {"categories": [{"id": 1, "name": "monkey", "supercategory": ""}], "annotations": [], "images": [
        {"id": 1, "width": W, "height": H, "file_name": "frame_000000.PNG"},
        {"id": 2, "width": W, "height": H, "file_name": "frame_000001.PNG"}]}
    flat = [c for p in MONKEY for c in p]
    doc["annotations"].append({"id": 1, "image_id": 1, "category_id": 1, "segmentation": [flat], "iscrowd": 0,
                               "area": 0, "bbox": [0, 0, 0, 0]})
    return json.dumps(doc).encode()


def test_a_one_camera_video_task_maps_to_the_camera_the_upload_names(api, framed):
    files = [("files", ("instances_default.json", cvat_video_task_coco(), "application/json"))]
    with unchanged(api.services):
        unnamed = api.post(f"/api/rigs/{framed}/masks", files=files)
        hostile = api.post(f"/api/rigs/{framed}/masks", files=files, data={"export_camera": "../cam01"})
        unknown = api.post(f"/api/rigs/{framed}/masks", files=files, data={"export_camera": "cam09"})
    assert unnamed.status_code == 422 and "frame_000000.PNG" in unnamed.json()["detail"]
    assert hostile.status_code == 422 and hostile.json()["detail"].startswith("export_camera: '../cam01' is not a name")
    assert unknown.status_code == 422 and "cam09" in unknown.json()["detail"]
    reply = api.post(f"/api/rigs/{framed}/masks", files=files, data={"export_camera": "cam01"})
    assert reply.status_code == 200, reply.text
    masks = stored(api, framed)
    assert sorted(masks) == [("cam01", 0)]  # frame 1 is listed without annotations: unlabeled
    np.testing.assert_array_equal(masks[("cam01", 0)], coco_fill(MONKEY))
