"""COCO RLE: round trips of random masks, and vectors worked out by hand from pycocotools'
rleToString / rleFrString (column-major counts, background first, deltas from two counts back)."""
from __future__ import annotations

import numpy as np
import pytest

from crossview.formats.coco_rle import (counts_to_mask, counts_to_string, decode, encode, mask_to_counts,
                                        string_to_counts)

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
