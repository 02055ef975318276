"""Label Studio JSON (crossview/masks/labelstudio.py, brush_rle.py): a project export as Label
Studio writes it, its brush RLE made and read by label-studio-converter; unannotated, cancelled
and empty tasks stay unlabeled; hostile JSON refused naming the task and item; pre-annotations
read back bit for bit."""
from __future__ import annotations

import json

import numpy as np
import pytest
from label_studio_converter import brush

from crossview.masks import brush_rle
from crossview.masks.labelstudio import image_name, read_labelstudio, write_predictions
from tests.crossview.masks.shapes import rendered

LIMITS = dict(max_pixels=10_000, max_parse_bytes=1 << 22)
H, W = 12, 16


def monkey_mask() -> np.ndarray:
    m = np.zeros((H, W), bool)
    m[2:9, 3:11] = True
    m[4:6, 5:7] = False  # a hole
    return m


def brush_result(mask: np.ndarray, label: str, rid: str = "b1") -> dict:
    """A brushlabels result as Label Studio exports it, its RLE made by label-studio-converter."""
    return {"id": rid, "type": "brushlabels", "from_name": "tag", "to_name": "image", "origin": "manual",
            "original_width": mask.shape[1], "original_height": mask.shape[0], "image_rotation": 0,
            "value": {"format": "rle", "rle": brush.mask2rle(mask.astype(np.uint8) * 255), "brushlabels": [label]}}


def polygon_result(points_px, label: str) -> dict:
    return {"id": "p1", "type": "polygonlabels", "from_name": "poly", "to_name": "image", "origin": "manual",
            "original_width": W, "original_height": H, "image_rotation": 0,
            "value": {"points": [[100.0 * x / W, 100.0 * y / H] for x, y in points_px], "closed": True,
                      "polygonlabels": [label]}}


def task(tid: int, name: str, annotations: list, **extra) -> dict:
    return {"id": tid, "data": {"image": f"/data/upload/3/{tid:08x}-{name}"}, "annotations": annotations,
            "predictions": extra.pop("predictions", []), "file_upload": f"{tid:08x}-{name}", "drafts": [],
            "meta": {}, "project": 3, **extra}


def annotation(aid: int, result: list, **extra) -> dict:
    return {"id": aid, "completed_by": 1, "result": result, "was_cancelled": False, "ground_truth": False,
            "lead_time": 12.5, "task": 1, **extra}


SQUARE = [(1, 1), (5, 1), (5, 4), (1, 4)]
EXPORT = [
    task(1, "frame_000000.png", [annotation(1, [brush_result(monkey_mask(), "monkey"),
                                                polygon_result(SQUARE, "cage bar")])]),
    task(2, "frame_000001.png", []),  # nobody opened it
    task(3, "frame_000002.png", [annotation(2, [brush_result(monkey_mask(), "monkey")], was_cancelled=True)]),
    task(4, "frame_000003.png", [annotation(3, [])]),  # submitted with nothing drawn
    task(5, "frame_000004.png", [annotation(4, [brush_result(monkey_mask(), "monkey")], was_cancelled=True),
                                 annotation(5, [polygon_result(SQUARE, "monkey")])]),
    task(6, "frame_000005.png", [annotation(6, [{"id": "r", "type": "rectanglelabels", "original_width": W,
                                                 "original_height": H, "value": {"x": 1, "y": 1, "width": 5,
                                                                                 "height": 5,
                                                                                 "rectanglelabels": ["monkey"]}}])]),
    task(7, "frame_000006.png", [], predictions=[{"model_version": "m", "result": [brush_result(monkey_mask(),
                                                                                                "monkey")]}]),
]


def read(document, **limits) -> list:
    return read_labelstudio(json.dumps(document).encode(), "export.json", **{**LIMITS, **limits})


def test_a_project_export_reads_to_the_expected_tasks_shapes_and_pixels():
    images = read(EXPORT)
    assert [(i.source, i.annotated, i.where) for i in images] == [
        ("frame_000000.png", True, "tasks[0] (id 1)"), ("frame_000001.png", False, "tasks[1] (id 2)"),
        ("frame_000002.png", False, "tasks[2] (id 3)"), ("frame_000003.png", False, "tasks[3] (id 4)"),
        ("frame_000004.png", True, "tasks[4] (id 5)"), ("frame_000005.png", False, "tasks[5] (id 6)"),
        ("frame_000006.png", False, "tasks[6] (id 7)")]  # a model's predictions in an export are no label
    first = images[0]
    assert (first.height, first.width) == (H, W)
    assert [(s.category, s.kind) for s in first.shapes] == [("monkey", "bitmap"), ("cage bar", "polygon")]
    assert (rendered(first, "monkey") == monkey_mask()).all()
    square = np.zeros((H, W), bool)
    square[1:4, 1:5] = True
    assert (rendered(first, "cage bar") == square).all()
    assert (rendered(images[4], "monkey") == square).all()  # the annotation not cancelled


def test_unannotated_cancelled_and_empty_tasks_never_become_labeled_empty_masks():
    for image in read(EXPORT)[1:4]:
        assert image.annotated is False and image.shapes == () and (image.height, image.width) == (0, 0)


def test_the_ground_truth_annotation_is_read_when_several_are():
    both = [task(1, "a.png", [annotation(1, [polygon_result(SQUARE, "monkey")], ground_truth=True),
                              annotation(2, [brush_result(monkey_mask(), "monkey")])])]
    (image,) = read(both)
    assert [s.kind for s in image.shapes] == ["polygon"]


@pytest.mark.parametrize("url, name", [
    ("/data/upload/3/0badf00d-frame_000012.png", "frame_000012.png"),
    ("/data/local-files/?d=rig/cam00/frame_000012.png", "rig/cam00/frame_000012.png"),
    ("https://bucket.example/labs/cam%2000/000012.png?X-Amz=1", "labs/cam 00/000012.png"),
    ("s3://bucket/cam00/000012.png", "cam00/000012.png"),
])
def test_image_urls_name_the_file_given_to_label_studio(url, name):
    assert image_name(url) == name


def test_brush_rle_equals_label_studio_converters_both_ways():
    rng = np.random.default_rng(5)
    for shape in ((1, 1), (12, 16), (37, 53), (300, 300)):
        for density in (0.0, 0.02, 0.5, 1.0):
            mask = rng.random(shape) < density
            mask[: shape[0] // 2, : shape[1] // 3] = density > 0
            theirs = brush.mask2rle(mask.astype(np.uint8) * 255)
            assert (brush_rle.decode_alpha(bytes(theirs), *shape, "x") == mask).all()
            mine = brush_rle.encode_mask(mask)
            assert ((brush.decode_rle(mine).reshape(*shape, 4)[:, :, 3] > 0) == mask).all()
            assert len(mine) <= len(theirs)


def test_long_runs_past_a_16_bit_field_equal_the_converters():
    mask = np.zeros((300, 400), bool)
    mask[150:, :] = True  # runs of 4 x 60,000 values
    theirs = brush.mask2rle(mask.astype(np.uint8) * 255)
    assert (brush_rle.decode_alpha(bytes(theirs), 300, 400, "x") == mask).all()
    assert ((brush.decode_rle(brush_rle.encode_mask(mask)).reshape(300, 400, 4)[:, :, 3] > 0) == mask).all()


def one(result_item=None, **task_extra) -> list:
    item = result_item if result_item is not None else brush_result(monkey_mask(), "monkey")
    return [task(9, "a.png", [annotation(1, [polygon_result(SQUARE, "m"), item])], **task_extra)]


def with_value(**value) -> dict:
    item = brush_result(monkey_mask(), "monkey")
    item["value"].update(value)
    return item


def header(count: int, records: str = "") -> list[int]:
    """A brush RLE stream: its header (word size 8, Label Studio's field sizes) and record bits."""
    bits = f"{count:032b}{7:05b}" + "".join(f"{s - 1:04b}" for s in (3, 4, 8, 16)) + records
    bits += "0" * (-len(bits) % 8)
    return list(int(bits, 2).to_bytes(len(bits) // 8, "big"))


AT = "export.json: tasks[0] (id 9) annotations[0] result[1] (brushlabels)"


def deep(n: int) -> bytes:
    return b"[" * n + b"]" * n


@pytest.mark.parametrize("document, message", [
    (deep(100_000), "export.json: nests deeper than json reads"),
    (b"[" + b"1" * 5000 + b"]", "export.json: not JSON"),
    (b'{"not": "tasks"}', "export.json: expected a list of tasks"),
    (one(with_value(rle=header(4 * 10_000 * 10_000))),
     f"{AT}: rle: holds 400000000 values, the image's 16x12 RGBA pixels are 768"),
    (one(with_value(rle=header(H * W * 4, "1" + "11" + "1" * 16 + "1" * 8))),  # 2**16 values of 255
     f"{AT}: rle: a run of 65536 at value 0 runs past the image's 768 values"),
    (one(with_value(rle=header(H * W * 4)[:6])), f"{AT}: rle: the stream ends inside a record"),
    (one(with_value(rle=[1, 2, 300])), f"{AT}: rle: expected a list of integers 0..255"),
    (one(with_value(rle=[1.5, 2])), f"{AT}: rle: expected a list of integers 0..255"),
    (one({**brush_result(monkey_mask(), "monkey"), "original_width": 10 ** 30}),
     f"{AT}: original_width: {10 ** 30} is outside [1, 65536]"),
    (one({**brush_result(monkey_mask(), "monkey"), "original_width": 200, "original_height": 200}),
     f"{AT}: 200x200 is 40000 pixels, at most 10000"),
    (one({**polygon_result(SQUARE, "m"), "value": {"points": [[1, 1], [2, 1e309], [3, 3]],
                                                   "polygonlabels": ["m"]}}),
     "export.json: tasks[0] (id 9) annotations[0] result[1] (polygonlabels): value.points[1][1]: inf is outside"),
    (one({**polygon_result(SQUARE, "m"), "value": {"points": [[1, 1], [2, 2]], "polygonlabels": ["m"]}}),
     "export.json: tasks[0] (id 9) annotations[0] result[1] (polygonlabels): value.points: expected a list of 3"),
    (one(with_value(brushlabels=[])), f"{AT}: value.brushlabels: expected a list of 1 to 100 label names"),
    (one({**brush_result(monkey_mask(), "monkey"), "image_rotation": 90}), f"{AT}: image_rotation: 90"),
    (one({**brush_result(monkey_mask()[:6], "monkey")}),
     f"{AT}: original size 16x6, an earlier result says 16x12"),
    ([{"id": 1, "data": {"image": "a.png"}}, {"id": 2, "data": {"image": "/data/upload/1/00000000-a.png"}}],
     "export.json: tasks[1] (id 2): image 'a.png' is also tasks[0] (id 1)"),
    ([{"id": 1, "data": {"a": "x.png", "b": "y.png"}}], "export.json: tasks[0] (id 1): data: no 'image' key"),
], ids=lambda v: str(v)[:50] if isinstance(v, (bytes, str)) else None)
def test_hostile_json_is_refused_naming_the_task_and_item(document, message):
    data = document if isinstance(document, bytes) else json.dumps(document).encode()
    with pytest.raises(ValueError) as caught:
        read_labelstudio(data, "export.json", **LIMITS)
    assert str(caught.value).startswith(message), str(caught.value)


def test_brushes_decoding_past_the_files_pixel_budget_are_refused():
    whole = brush_result(np.ones((100, 100), bool), "monkey")
    tasks = [{"id": k, "data": {"image": f"f{k}.png"}, "annotations": [annotation(k, [whole])]} for k in range(70)]
    with pytest.raises(ValueError, match=r"^export.json: tasks\[64\] \(id 64\) annotations\[0\] result\[0\] "
                                         r"\(brushlabels\): the file's masks decode to more than the 640000"):
        read(tasks, max_decoded_pixels=640_000)
    small = [{**t, "annotations": [annotation(1, [brush_result(np.pad(np.ones((2, 2), bool), 49), "m")])]}
             for t in tasks]
    assert len(read(small, max_decoded_pixels=640_000)) == 70  # a bitmap is kept to its box: 4 pixels each


def test_pre_annotations_read_back_bit_for_bit():
    rng = np.random.default_rng(6)
    views = [(f"cam{c:02d}/frame_{f:06d}.png", rng.random((20, 30)) < 0.4) for c in range(2) for f in range(2)]
    views.append(("cam02/frame_000000.png", np.zeros((20, 30), bool)))
    data = write_predictions(views, "monkey", image_root="/data/local-files/?d=rig/")
    tasks = json.loads(data)
    assert tasks[0]["data"]["image"] == "/data/local-files/?d=rig/cam00/frame_000000.png"
    assert tasks[0]["predictions"][0]["result"][0]["value"]["brushlabels"] == ["monkey"]
    images = read_labelstudio(data, "tasks.json", **LIMITS)
    assert [i.source for i in images] == ["rig/" + name for name, _ in views]
    for image, (_, mask) in zip(images, views):
        assert image.annotated is bool(mask.any())
        if mask.any():
            assert (rendered(image, "monkey") == mask).all()
    # and label-studio-converter reads what was written
    rle = tasks[1]["predictions"][0]["result"][0]["value"]["rle"]
    assert ((brush.decode_rle(rle).reshape(20, 30, 4)[:, :, 3] > 0) == views[1][1]).all()


def test_literal_records_of_coloured_pixels_decode_as_the_converter_does():
    # Painted pixels in the label's colour (R, G, B differ, alpha 255): no runs inside a pixel, so
    # the stream holds literal records, one value each (label-studio-converter's encode_rle) or
    # many (rle-pack's), both decoded by the converter to the same values.
    image = np.zeros((30, 40, 4), np.uint8)
    image[5:25, 8:30] = [10, 200, 30, 255]
    singles = brush.encode_rle(image.reshape(-1))
    grouped = header(image.size, "".join(
        "0" + "11" + f"{len(chunk) - 1:016b}" + "".join(f"{v:08b}" for v in chunk)
        for chunk in np.array_split(image.reshape(-1), 3)))
    for stream in (singles, grouped):
        assert (brush.decode_rle(stream) == image.reshape(-1)).all()
        assert (brush_rle.decode_alpha(bytes(stream), 30, 40, "x") == (image[:, :, 3] > 0)).all()


def test_a_brush_claiming_a_huge_image_allocates_nothing_before_it_is_refused():
    import tracemalloc

    # 60000 x 60000 RGBA is past the header's 32-bit count: whatever it claims, the image's own
    # count is checked first, and nothing of the claimed size is allocated.
    brush_item = {**with_value(rle=header(0xFFFFFFFF)), "original_width": 60_000, "original_height": 60_000}
    claim = [task(9, "a.png", [annotation(1, [brush_item])])]
    data = json.dumps(claim).encode()
    tracemalloc.start()
    with pytest.raises(ValueError, match=r"rle: holds 4294967295 values, the image's 60000x60000 RGBA pixels"):
        read_labelstudio(data, "export.json", max_pixels=4_000_000_000, max_parse_bytes=1 << 22)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 4 << 20, peak  # no buffer of the claimed image


# --- BitmaskLabels: value.imageDataURL, a PNG data URL, black pixels on a transparent background
def bitmask_png(mask: np.ndarray, *, channels: int = 4, color: int = 0) -> bytes:
    """The PNG a Bitmask region exports (its canvas's toDataURL): RGBA, opaque where painted."""
    import cv2

    rgba = np.zeros(mask.shape + (4,), np.uint8)
    rgba[..., :3] = color
    rgba[..., 3] = np.where(mask, 255, 0)
    image = rgba if channels == 4 else (mask.astype(np.uint8) * 255 if channels == 1 else rgba[..., :3])
    ok, encoded = cv2.imencode(".png", image)
    assert ok
    return encoded.tobytes()


def data_url(png: bytes) -> str:
    import base64

    return "data:image/png;base64," + base64.b64encode(png).decode()


def bitmask_result(mask: np.ndarray, label: str, *, url: str | None = None, rid: str = "m1") -> dict:
    return {"id": rid, "type": "bitmasklabels", "from_name": "labels", "to_name": "image", "origin": "manual",
            "original_width": mask.shape[1], "original_height": mask.shape[0], "image_rotation": 0,
            "value": {"imageDataURL": url if url is not None else data_url(bitmask_png(mask)),
                      "bitmasklabels": [label]}}


def shape_pixels(shape, height: int, width: int) -> np.ndarray:
    out = np.zeros((height, width), bool)
    out[shape.top:shape.top + shape.data.shape[0], shape.left:shape.left + shape.data.shape[1]] = shape.data
    return out


def test_bitmask_labels_read_as_their_painted_pixels():
    other = np.zeros((H, W), bool)
    other[9:12, 0:4] = True
    export = [task(1, "frame_000000.png", [annotation(1, [bitmask_result(monkey_mask(), "monkey"),
                                                          bitmask_result(other, "cage bar", rid="m2")])]),
              task(2, "frame_000001.png", [annotation(2, [bitmask_result(np.zeros((H, W), bool), "monkey")])])]
    first, erased = read(export)
    assert (first.height, first.width, first.annotated) == (H, W, True)
    assert [(s.category, s.kind) for s in first.shapes] == [("monkey", "bitmap"), ("cage bar", "bitmap")]
    assert np.array_equal(shape_pixels(first.shapes[0], H, W), monkey_mask())
    assert np.array_equal(shape_pixels(first.shapes[1], H, W), other)
    # Painted and then erased to nothing: no shape, so the task is not annotated.
    assert (erased.shapes, erased.annotated) == ((), False)


def test_a_bitmask_whose_colour_is_not_black_still_reads_by_its_alpha():
    # The mask is where the canvas is opaque; a label's colour, if a tool keeps it, changes nothing.
    image, = read([task(1, "a.png", [annotation(1, [bitmask_result(
        monkey_mask(), "monkey", url=data_url(bitmask_png(monkey_mask(), color=200)))])])])
    assert np.array_equal(shape_pixels(image.shapes[0], H, W), monkey_mask())


MAT = "export.json: tasks[0] (id 9) annotations[0] result[1] (bitmasklabels)"


def one_bitmask(**value) -> list:
    item = bitmask_result(monkey_mask(), "monkey")
    item["value"].update(value)
    return [task(9, "a.png", [annotation(1, [polygon_result(SQUARE, "m"), item])])]


@pytest.mark.parametrize("document, message", [
    (one_bitmask(imageDataURL=None), f"{MAT}: value.imageDataURL: expected a 'data:image/png;base64,' URL"),
    (one_bitmask(imageDataURL="https://example.org/mask.png"),
     f"{MAT}: value.imageDataURL: expected a 'data:image/png;base64,' URL"),
    (one_bitmask(imageDataURL="data:image/png;base64,@@@@"), f"{MAT}: value.imageDataURL: not base64"),
    (one_bitmask(imageDataURL=data_url(b"GIF89a" + b"\0" * 40)), f"{MAT}: value.imageDataURL: not a PNG"),
    (one_bitmask(imageDataURL=data_url(bitmask_png(np.ones((H + 1, W), bool)))),
     f"{MAT}: value.imageDataURL: a 16x13 PNG, the result's original size is 16x12"),
    (one_bitmask(imageDataURL=data_url(bitmask_png(monkey_mask(), channels=3))),
     f"{MAT}: value.imageDataURL: a PNG without alpha"),
    (one_bitmask(imageDataURL=data_url(bitmask_png(monkey_mask())[:40])), f"{MAT}: value.imageDataURL: unreadable PNG"),
    (one_bitmask(bitmasklabels=[]), f"{MAT}: value.bitmasklabels: expected a list of 1 to 100 label names"),
], ids=lambda v: str(v)[:50] if isinstance(v, str) else None)
def test_hostile_bitmasks_are_refused_naming_the_task_item_and_field(document, message):
    with pytest.raises(ValueError) as caught:
        read(document)
    assert str(caught.value).startswith(message), str(caught.value)


def test_a_bitmask_claiming_a_huge_png_allocates_nothing_before_it_is_refused():
    import struct
    import tracemalloc
    import zlib

    # A few hundred bytes of PNG whose IHDR says 60000 x 60000: refused on the header, against the
    # result's own size, before anything is decoded.
    ihdr = struct.pack(">IIBBBBB", 60_000, 60_000, 8, 6, 0, 0, 0)
    chunk = lambda kind, body: struct.pack(">I", len(body)) + kind + body + struct.pack(  # noqa: E731
        ">I", zlib.crc32(kind + body))
    bomb = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 100_000)) + \
        chunk(b"IEND", b"")
    data = json.dumps(one_bitmask(imageDataURL=data_url(bomb))).encode()
    tracemalloc.start()
    with pytest.raises(ValueError, match=r"a 60000x60000 PNG, the result's original size is 16x12"):
        read_labelstudio(data, "export.json", **LIMITS)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 4 << 20, peak

