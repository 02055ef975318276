"""COCO run-length encoding of binary masks, as pycocotools writes and reads it.

A mask of (H, W) is read in column-major order (down the first column, then the next) and
stored as the lengths of its alternating runs, the first run background (0 when the first pixel
is foreground): the *uncompressed* RLE, ``{"size": [H, W], "counts": [int, ...]}``. The
*compressed* RLE stores the same counts as text (pycocotools' ``rleToString``): each count from
the fourth on as its difference from the count two before, in 5-bit groups, least significant
first, with a continuation bit (0x20) and the sign in the last group's 0x10 bit, each group
written as ``chr(48 + group)``.

``crossview predict`` writes compressed RLE (:func:`encode`); the service reads both kinds from
uploaded COCO files (server/coco.py, which checks them first and names the bad field).
"""
from __future__ import annotations

import numpy as np


def mask_to_counts(mask: np.ndarray) -> list[int]:
    """The uncompressed RLE counts of a (H, W) mask (nonzero = foreground), column-major."""
    flat = np.asarray(mask, dtype=bool).flatten(order="F")
    change = np.flatnonzero(np.diff(flat.astype(np.int8))) + 1
    bounds = np.concatenate([[0], change, [flat.size]])
    counts = np.diff(bounds).tolist()
    if flat.size and flat[0]:
        counts = [0] + counts  # runs start with background
    return counts


def counts_to_mask(counts: list[int], height: int, width: int) -> np.ndarray:
    """The bool (H, W) mask of uncompressed RLE counts; ValueError unless they are >= 0 and
    cover exactly height * width pixels."""
    runs = np.asarray(counts, dtype=np.int64).reshape(-1)
    if (runs < 0).any() or int(runs.sum()) != height * width:
        raise ValueError(f"RLE counts cover {int(runs.sum())} pixels, the image has {height * width}")
    values = np.arange(runs.size) % 2 == 1  # background, foreground, background, ...
    return np.repeat(values, runs).reshape((height, width), order="F")


def counts_to_string(counts: list[int]) -> str:
    """Compressed RLE text of uncompressed counts (pycocotools' rleToString)."""
    chars = []
    for i, value in enumerate(counts):
        x = int(value) - (int(counts[i - 2]) if i > 2 else 0)
        more = True
        while more:
            c = x & 0x1F
            x >>= 5
            more = (x != -1) if (c & 0x10) else (x != 0)
            if more:
                c |= 0x20
            chars.append(chr(c + 48))
    return "".join(chars)


def string_to_counts(text: str) -> list[int]:
    """Uncompressed counts of compressed RLE text (pycocotools' rleFrString); ValueError on a
    character outside the code's 64 or a text that ends inside a count."""
    values: list[int] = []
    i = 0
    while i < len(text):
        x, k, more = 0, 0, True
        while more:
            c = ord(text[i]) - 48
            if c < 0 or c > 63:
                raise ValueError(f"bad RLE character {text[i]!r}")
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            i += 1
            k += 1
            if not more and (c & 0x10):
                x |= -1 << (5 * k)
            if more and i >= len(text):
                raise ValueError("truncated RLE string")
        if len(values) > 2:
            x += values[-2]
        values.append(x)
    return values


def encode(mask: np.ndarray) -> dict:
    """COCO compressed RLE of a (H, W) mask: ``{"size": [H, W], "counts": str}``."""
    return {"size": [int(mask.shape[0]), int(mask.shape[1])], "counts": counts_to_string(mask_to_counts(mask))}


def decode(rle: dict) -> np.ndarray:
    """The bool (H, W) mask of a COCO RLE, compressed (counts a string) or not (a list)."""
    height, width = rle["size"]
    counts = rle["counts"]
    return counts_to_mask(string_to_counts(counts) if isinstance(counts, str) else counts, height, width)
