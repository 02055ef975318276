"""COCO RLE and polygon fill (crossview/masks/rle.py): vectors worked out by hand from
pycocotools' rleToString / rleFrString (column-major counts, background first, deltas from two
counts back), and pixel-for-pixel equality with pycocotools itself, the reference: encode and
decode, compressed and uncompressed, on random masks and the edge cases (empty, full, 1xN, Nx1),
and frPyObjects + decode on random polygons (ties on the half-pixel grid, points outside the
image, far outside it)."""
from __future__ import annotations

import numpy as np
import pytest

from pycocotools import mask as coco_mask


from crossview.masks.rle import (counts_to_mask, counts_to_string, decode, encode, mask_to_counts, polygon_counts,
                                 polygon_mask, string_to_counts)

# pycocotools 2.0.11 under numpy 2 warns on every decode (its __array__ signature).
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

# (counts, text): one group; a count over 31 (two groups, continuation bit); deltas from the
# fourth count on, zero and negative (the sign bit 0x10 of the last group).
VECTORS = [
    ([5], "5"),
    ([3, 4, 300], "34\\9"),
    ([1, 1, 5, 2], "1151"),
    ([1, 1, 5, 1], "1150"),
    ([0, 10, 0, 1], "0:0G"),
]


@pytest.mark.parametrize("counts, text", VECTORS)
def test_known_vectors(counts, text):
    assert counts_to_string(counts) == text
    assert string_to_counts(text) == counts


def test_column_major_background_first():
    mask = np.array([[1, 0, 0],
                     [1, 1, 0]], dtype=bool)
    # Column by column: 1 1 | 0 1 | 0 0 -> 0 background, 2 fg, 1 bg, 1 fg, 2 bg.
    assert mask_to_counts(mask) == [0, 2, 1, 1, 2]
    assert mask_to_counts(np.zeros((2, 3), bool)) == [6]
    assert mask_to_counts(np.ones((2, 3), bool)) == [0, 6]
    assert (counts_to_mask([0, 2, 1, 1, 2], 2, 3) == mask).all()
    assert encode(mask) == {"size": [2, 3], "counts": counts_to_string([0, 2, 1, 1, 2])}


@pytest.mark.parametrize("shape, density", [((48, 64), 0.5), ((7, 5), 0.1), ((120, 160), 0.97), ((1, 1), 1.0),
                                            ((3, 2), 0.0)])
def test_round_trips(shape, density):
    mask = np.random.random(shape) < density  # seeded from the test name (tests/conftest.py)
    rle = encode(mask)
    assert rle["size"] == list(shape)
    for decoded in (decode(rle), decode({"size": list(shape), "counts": mask_to_counts(mask)})):
        assert decoded.dtype == bool and decoded.shape == shape and (decoded == mask).all()
    assert string_to_counts(rle["counts"]) == mask_to_counts(mask)


def test_long_runs_round_trip():
    mask = np.zeros((200, 300), bool)
    mask[50:150, 100:250] = True  # runs of thousands: several 5-bit groups, large deltas both ways
    assert (decode(encode(mask)) == mask).all()


@pytest.mark.parametrize("text, problem", [("5 ", "bad RLE character ' '"), ("\x7f", "bad RLE character"),
                                           ("P", "truncated RLE string")])
def test_bad_text_is_refused(text, problem):
    with pytest.raises(ValueError, match=problem):
        string_to_counts(text)


@pytest.mark.parametrize("counts", [[5], [7, -1], [3, 4]])
def test_counts_must_cover_the_mask(counts):
    with pytest.raises(ValueError, match="RLE counts cover"):
        counts_to_mask(counts, 2, 3)


# ------------------------------------------------------------------------------ pycocotools, the reference
def _their_rle(mask: np.ndarray) -> dict:
    return coco_mask.encode(np.asfortranarray(mask.astype(np.uint8)))


def _their_polygon(polygons: list[list[float]], height: int, width: int) -> np.ndarray:
    return coco_mask.decode(coco_mask.merge(coco_mask.frPyObjects(polygons, height, width))).astype(bool)


EDGE_MASKS = [np.zeros((4, 6), bool), np.ones((4, 6), bool), np.ones((1, 1), bool), np.zeros((1, 1), bool),
              np.array([[1, 0, 1, 1, 0, 0, 1]], bool), np.array([[0, 1, 1, 0, 1]], bool).T]


@pytest.mark.parametrize("mask", EDGE_MASKS + [None] * 20, ids=[f"edge{i}" for i in range(len(EDGE_MASKS))] +
                         [f"random{i}" for i in range(20)])
def test_encode_and_decode_equal_pycocotools(mask):
    if mask is None:
        shape = tuple(np.random.randint(1, 60, 2))
        mask = np.random.random(shape) < np.random.choice([0.02, 0.5, 0.98])
    theirs = _their_rle(mask)
    ours = encode(mask)
    assert ours == {"size": list(theirs["size"]), "counts": theirs["counts"].decode()}
    text = theirs["counts"].decode()
    assert (decode({"size": list(mask.shape), "counts": text}) == mask).all()
    # Their uncompressed counts (frPyObjects of {"size", "counts": list}) read back as ours do.
    counts = mask_to_counts(mask)
    uncompressed = coco_mask.frPyObjects({"size": list(mask.shape), "counts": counts}, *mask.shape)
    assert uncompressed["counts"].decode() == text
    assert (decode({"size": list(mask.shape), "counts": counts}) == coco_mask.decode(uncompressed).astype(bool)).all()


def _random_polygon(height: int, width: int, grid: float | None) -> list[float]:
    k = np.random.randint(3, 9)
    spread = np.random.choice([0.5, 1.0, 1.6])  # inside the image, around it, well past its sides
    points = np.random.uniform(0.5 - spread / 2, 0.5 + spread / 2, (k, 2)) * [width, height]
    if grid is not None:  # points on the pixel or half-pixel grid: every rounding tie of the fill
        points = np.round(points / grid) * grid
    return points.reshape(-1).tolist()


@pytest.mark.parametrize("grid", [None, 0.5, 1.0])
def test_polygon_fill_equals_pycocotools_on_random_polygons(grid):
    for _ in range(300):
        height, width = (int(n) for n in np.random.randint(1, 40, 2))
        polygon = _random_polygon(height, width, grid)
        expected = _their_polygon([polygon], height, width)
        np.testing.assert_array_equal(polygon_mask(polygon, height, width), expected, err_msg=str(polygon))


@pytest.mark.parametrize("polygon, height, width", [
    ([0, 0, 10, 0, 10, 5], 5, 10),                        # corners on the image's corners
    ([-3.7, -2.2, 40, 1, 12, 30], 20, 24),                # every side past the image's sides
    ([5, -100000, 6.2, 100000, 3, 100000], 16, 12),       # steep sides a million scaled steps long
    ([-100000, 3, 100000, 4.5, 100000, 9], 16, 12),       # flat sides as long
    ([2, 2, 2, 2, 8, 2, 8, 8, 8, 8, 2, 8], 10, 10),       # repeated points (edges of no length)
    ([0.25, 0.25, 0.75, 0.25, 0.75, 0.75], 3, 3),         # smaller than a pixel
    ([0, 0, 9, 0, 9, 0.5, 0, 0.5], 1, 9),                 # a 1xN image
    ([0, 0, 0.5, 0, 0.5, 9, 0, 9], 9, 1),                 # an Nx1 image
])
def test_polygon_fill_equals_pycocotools_at_the_edges(polygon, height, width):
    np.testing.assert_array_equal(polygon_mask(polygon, height, width), _their_polygon([polygon], height, width))


def test_polygon_far_outside_costs_nothing():
    """A side 2**30 pixels long is not walked step by step (pycocotools would walk 5 billion)."""
    counts = polygon_counts([-2**30, -2**30, 2**30, -2**30, 2**30, 2**30], 8, 8)
    assert sum(counts) == 64 and counts_to_mask(counts, 8, 8).any()
