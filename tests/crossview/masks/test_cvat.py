"""CVAT for images 1.1 XML (crossview/masks/cvat.py): a task export as CVAT writes it, read to the
expected shapes and pixels; unannotated images stay unlabeled; hostile XML refused naming the
element; the writer's masks read back bit for bit."""
from __future__ import annotations

import time
import tracemalloc

import numpy as np
import pytest

from crossview.masks.cvat import mask_rle, read_cvat, write_cvat
from tests.crossview.masks.shapes import rendered

LIMITS = dict(max_pixels=10_000, max_parse_bytes=1 << 20)

# As CVAT 2.x writes a video task's "CVAT for images 1.1" export (frame_N names, every frame
# listed, labeled or not): two labels, a polygon, a mask (CVAT's RLE: row-major in its box, the
# first run background, width = right - left + 1), a box.
TASK = b"""<?xml version="1.0" encoding="utf-8"?>
<annotations>
  <version>1.1</version>
  <meta>
    <task>
      <id>7</id><size>4</size><mode>interpolation</mode>
      <labels>
        <label><name>monkey</name><color>#fa3253</color><type>any</type><attributes></attributes></label>
        <label><name>cage bar</name><color>#33ddff</color><type>any</type><attributes></attributes></label>
      </labels>
    </task>
    <dumped>2026-12-20 10:00:00.000000+00:00</dumped>
  </meta>
  <image id="0" name="frame_000000.PNG" width="8" height="6">
    <polygon label="monkey" source="manual" occluded="0" points="1.00,1.00;5.00,1.00;5.00,4.00;1.00,4.00" z_order="0">
    </polygon>
    <mask label="cage bar" source="manual" occluded="0" rle="1, 2, 1, 2" left="6" top="3" width="2" height="3" z_order="0">
    </mask>
  </image>
  <image id="1" name="frame_000001.PNG" width="8" height="6">
  </image>
  <image id="2" name="frame_000002.PNG" width="8" height="6">
    <mask label="monkey" source="manual" occluded="0" rle="0, 3, 2, 1" left="2" top="2" width="3" height="2" z_order="0">
      <attribute name="note">x</attribute>
    </mask>
    <box label="monkey" source="manual" occluded="0" xtl="0.00" ytl="0.00" xbr="2.00" ybr="2.00" z_order="0">
    </box>
  </image>
  <image id="3" name="frame_000003.PNG" width="8" height="6">
    <box label="cage bar" source="manual" occluded="0" xtl="0.00" ytl="0.00" xbr="2.00" ybr="2.00" z_order="0">
    </box>
  </image>
</annotations>
"""


def test_a_task_export_reads_to_the_expected_images_shapes_and_pixels():
    images = read_cvat(TASK, "annotations.xml", **LIMITS)
    assert [(i.source, i.annotated, i.where) for i in images] == [
        ("frame_000000.PNG", True, '<image id="0">'), ("frame_000001.PNG", False, '<image id="1">'),
        ("frame_000002.PNG", True, '<image id="2">'), ("frame_000003.PNG", False, '<image id="3">')]
    assert all((i.height, i.width) == (6, 8) for i in images)
    assert [[(s.category, s.kind) for s in i.shapes] for i in images] == [
        [("monkey", "polygon"), ("cage bar", "bitmap")], [], [("monkey", "bitmap")], []]
    monkey = np.zeros((6, 8), bool)
    monkey[1:4, 1:5] = True
    assert (rendered(images[0], "monkey") == monkey).all()
    bar = np.zeros((6, 8), bool)
    bar[3:6, 6:8] = np.array([[0, 1], [1, 0], [1, 1]], bool)  # runs 1 bg, 2 fg, 1 bg, 2 fg, row-major
    assert (rendered(images[0], "cage bar") == bar).all()
    second = np.zeros((6, 8), bool)
    second[2:4, 2:5] = np.array([[1, 1, 1], [0, 0, 1]], bool)
    assert (rendered(images[2], "monkey") == second).all()
    assert not rendered(images[2], "cage bar").any()


def test_an_unannotated_image_is_never_a_labeled_empty_mask():
    images = {i.source: i for i in read_cvat(TASK, "annotations.xml", **LIMITS)}
    assert images["frame_000001.PNG"].annotated is False and images["frame_000001.PNG"].shapes == ()
    assert images["frame_000003.PNG"].annotated is False  # a box is no mask


def hostile(body: str) -> bytes:
    return ('<?xml version="1.0"?>\n<annotations><version>1.1</version>' + body + "</annotations>").encode()


LAUGHS = b"""<?xml version="1.0"?>
<!DOCTYPE lolz [<!ENTITY lol "lol"><!ENTITY lol2 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">
<!ENTITY lol3 "&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;">]>
<annotations><version>1.1</version><image id="0" name="&lol3;" width="8" height="6"/></annotations>"""
EXTERNAL = b"""<?xml version="1.0"?><!doctype a [<!entity x SYSTEM "file:///etc/passwd">]><annotations>&x;</annotations>"""


@pytest.mark.parametrize("data, message", [
    (LAUGHS, "annotations.xml: a DOCTYPE or entity declaration"),
    (EXTERNAL, "annotations.xml: a DOCTYPE or entity declaration"),
    ('<?xml version="1.0" encoding="utf-16"?><!DOCTYPE a [<!ENTITY x "y">]><annotations/>'.encode("utf-16"),
     "annotations.xml: not UTF-8"),
    (b'<?xml version="1.0" encoding="latin-1"?><annotations/>', "annotations.xml: not UTF-8"),
    (b'<annotations>\xff</annotations>', "annotations.xml: not UTF-8 (byte 13)"),
    (b"<annotations><version>1.1</version>" + b"<a>" * 40 + b"</a>" * 40 + b"</annotations>",
     "annotations.xml: <a>: elements nest deeper than 16"),
    (hostile('<image id="4" name="a.png" width="99999999999999999999" height="6"/>'),
     'annotations.xml: <image id="4">: width: expected an integer'),
    (hostile('<image id="4" name="a.png" width="70000" height="6"/>'),
     'annotations.xml: <image id="4">: width: 70000 is outside [1, 65536]'),
    (hostile('<image id="4" name="a.png" width="200" height="200"/>'),
     'annotations.xml: <image id="4">: 200x200 is 40000 pixels, at most 10000'),
    (hostile('<image id="4" name="a.png" width="8" height="6"><polygon label="m" points="1,1;2,2;3,3"/>'
             '<polygon label="m" points="1,1;2,1e308;3,3"/></image>'),
     'annotations.xml: <image id="4"> <polygon #2>: points: point 2: y: 1e+308 is outside [-1.0, 7.0]'),
    (hostile('<image id="4" name="a.png" width="8" height="6"><polygon label="m" points="1,1;nan,2;3,3"/></image>'),
     'annotations.xml: <image id="4"> <polygon #1>: points: point 2: x: nan is outside [-1.0, 9.0]'),
    (hostile('<image id="4" name="a.png" width="8" height="6"><polygon label="m" points="1,1;2,2"/></image>'),
     'annotations.xml: <image id="4"> <polygon #1>: points: a polygon has at least 3 points, got 2'),
    (hostile('<image id="4" name="a.png" width="8" height="6"><mask label="m" rle="0, 7" left="6" top="0" '
             'width="3" height="2"/></image>'),
     'annotations.xml: <image id="4"> <mask #1>: the mask\'s box 3x2 at (6, 0) runs past the 8x6 image'),
    (hostile('<image id="4" name="a.png" width="8" height="6"><mask label="m" rle="0, 4000000000" left="0" '
             'top="0" width="2" height="2"/></image>'),
     'annotations.xml: <image id="4"> <mask #1>: rle: the runs cover 4000000000 pixels, the mask\'s 2x2 box has 4'),
    (hostile('<image id="4" name="a.png" width="8" height="6"><mask label="m" rle="0, -1, 5" left="0" '
             'top="0" width="2" height="2"/></image>'),
     'annotations.xml: <image id="4"> <mask #1>: rle: expected comma-separated run lengths'),
    (hostile('<image id="4" name="a.png" width="8" height="6"><polygon points="1,1;2,2;3,3"/></image>'),
     'annotations.xml: <image id="4"> <polygon #1>: no label attribute'),
    (hostile('<track id="0" label="m"/>'), "annotations.xml: <track>: a CVAT for video export"),
    (b'<annotations><version>1.0</version></annotations>', "annotations.xml: <version>: '1.0'"),
    (b'<annotations><image id="0" name="a" width="2" height="2"/></annotations>', "annotations.xml: no <version>"),
    (b"<annotations><version>1.1</version><image", "annotations.xml: not well-formed XML"),
    (hostile('<image id="1" name="a.png" width="8" height="6"/><image id="2" name="a.png" width="8" height="6"/>'),
     "annotations.xml: <image id=\"2\">: name 'a.png' is listed twice (also <image id=\"1\">)"),
], ids=lambda v: v[:60].decode(errors="replace") if isinstance(v, bytes) else None)
def test_hostile_xml_is_refused_naming_the_element(data, message):
    with pytest.raises(ValueError) as caught:
        read_cvat(data, "annotations.xml", **LIMITS)
    assert str(caught.value).startswith(message), str(caught.value)


def test_a_file_over_the_parse_limit_is_refused_before_parsing():
    with pytest.raises(ValueError, match=r"^annotations.xml: 1048577 bytes, at most 1048576 are read$"):
        read_cvat(b" " * ((1 << 20) + 1), "annotations.xml", **LIMITS)


def test_masks_decoding_past_the_files_pixel_budget_are_refused_before_allocation():
    # Each mask a few bytes of RLE for a whole 100x100 box: 300 of them would be 3 million pixels.
    masks = "".join(f'<image id="{k}" name="f{k}.png" width="100" height="100"><mask label="m" rle="0, 10000" '
                    f'left="0" top="0" width="100" height="100"/></image>' for k in range(300))
    tracemalloc.start()
    with pytest.raises(ValueError, match=r"^annotations.xml: <image id=\"64\"> <mask #1>: the file's masks decode to more than the 640000 pixels"):
        read_cvat(hostile(masks), "annotations.xml", max_pixels=10_000, max_parse_bytes=1 << 20,
                  max_decoded_pixels=640_000)
    with pytest.raises(ValueError, match=r"^annotations.xml: <image id=\"104\"> <mask #1>: the file's masks decode "
                                         r"to more than the 1048576 pixels"):  # the default: max_parse_bytes
        read_cvat(hostile(masks), "annotations.xml", max_pixels=10_000, max_parse_bytes=1 << 20)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 8 << 20, peak


def random_mask(rng, h, w):
    m = rng.random((h, w)) < 0.3
    m[h // 4: h // 2, w // 4: w // 2] = True
    return m


def test_written_masks_read_back_bit_for_bit():
    rng = np.random.default_rng(3)
    views = [(f"cam{c:02d}/frame_{f:06d}.png", random_mask(rng, 30, 40)) for c in range(2) for f in range(3)]
    views.append(("cam02/frame_000000.png", np.zeros((30, 40), bool)))
    corner = np.zeros((30, 40), bool)
    corner[0, 0] = corner[29, 39] = True
    views.append(("cam02/frame_000001.png", corner))
    data = write_cvat(views, "monkey & co")
    images = read_cvat(data, "out.xml", max_pixels=10_000, max_parse_bytes=1 << 22)
    assert [i.source for i in images] == [name for name, _ in views]
    for image, (_, mask) in zip(images, views):
        assert image.annotated is bool(mask.any())  # an empty prediction reads back unlabeled
        assert (rendered(image, "monkey & co") == mask).all()


def test_written_polygons_read_back_exactly_through_pycocotools():
    rng = np.random.default_rng(4)
    views = [(f"f{k}.png", random_mask(rng, 30, 40)) for k in range(3)]
    images = read_cvat(write_cvat(views, "monkey", polygons=True), "out.xml", max_pixels=10_000,
                       max_parse_bytes=1 << 22)
    for image, (_, mask) in zip(images, views):
        assert {s.kind for s in image.shapes} == {"polygon"}
        assert (rendered(image, "monkey") == mask).all()  # the tolerance of crossview/masks/polygons.py: 0


def test_mask_rle_is_cvats_row_major_box_encoding():
    m = np.zeros((5, 6), bool)
    m[1, 2] = m[1, 3] = m[2, 4] = True
    assert mask_rle(m) == ("0, 2, 3, 1", 2, 1, 3, 2)
    assert mask_rle(np.zeros((2, 2), bool)) is None


def test_a_large_task_reads_in_bounded_time():
    body = "".join(f'<image id="{k}" name="frame_{k:06d}.PNG" width="640" height="480"/>' for k in range(5000))
    started = time.perf_counter()
    images = read_cvat(hostile(body), "annotations.xml", max_pixels=640 * 480, max_parse_bytes=1 << 22)
    assert len(images) == 5000 and not any(i.annotated for i in images)
    assert time.perf_counter() - started < 5


PROJECT = b"""<?xml version="1.0" encoding="utf-8"?>
<annotations>
  <version>1.1</version>
  <meta>
    <project>
      <id>2</id><name>monkeys</name>
      <tasks>
        <task><id>11</id><name>cam00</name><size>2</size><mode>interpolation</mode></task>
        <task><id>12</id><name>cam01</name><size>2</size><mode>interpolation</mode></task>
      </tasks>
      <labels><label><name>monkey</name><type>any</type><attributes></attributes></label></labels>
    </project>
  </meta>
  <image id="0" name="frame_000000.PNG" subset="default" task_id="11" width="8" height="6">
    <polygon label="monkey" source="manual" occluded="0" points="1.00,1.00;5.00,1.00;5.00,4.00" z_order="0"/>
  </image>
  <image id="1" name="frame_000001.PNG" subset="default" task_id="11" width="8" height="6"></image>
  <image id="2" name="frame_000000.PNG" subset="default" task_id="12" width="8" height="6"></image>
</annotations>
"""


def test_a_project_export_names_each_frame_by_its_task():
    images = read_cvat(PROJECT, "annotations.xml", **LIMITS)
    assert [(i.source, i.annotated) for i in images] == [
        ("cam00/frame_000000.PNG", True), ("cam00/frame_000001.PNG", False), ("cam01/frame_000000.PNG", False)]
    with pytest.raises(ValueError, match=r"^annotations.xml: <image id=\"2\">: task_id '13' is no task of <meta>$"):
        read_cvat(PROJECT.replace(b'task_id="12"', b'task_id="13"'), "annotations.xml", **LIMITS)
