"""COCO run-length encoding of binary masks, and COCO's polygon fill, as pycocotools has them.

The one implementation in crossview (issue 22): ``crossview predict`` writes with it, the COCO
reader (crossview/masks/coco.py) and through it ``crossview import`` and the server read with
it, and the tests make fixtures with it. tests/crossview/masks/test_rle.py holds it pixel for
pixel equal to pycocotools (``mask.encode``/``decode``, ``frPyObjects``), the reference.

A mask of (H, W) is read in column-major order (down the first column, then the next) and
stored as the lengths of its alternating runs, the first run background (0 when the first pixel
is foreground): the *uncompressed* RLE, ``{"size": [H, W], "counts": [int, ...]}``. The
*compressed* RLE stores the same counts as text (pycocotools' ``rleToString``): each count from
the fourth on as its difference from the count two before, in 5-bit groups, least significant
first, with a continuation bit (0x20) and the sign in the last group's 0x10 bit, each group
written as ``chr(48 + group)``.

A polygon is filled as pycocotools' ``rleFrPoly`` fills it (:func:`polygon_counts`): the outline
is walked at 5 times the resolution and a pixel is inside when its center is, with that
function's rounding at the edges, so a polygon drawn in a labeling tool gives the pixels every
COCO reader gives (cv2.fillPoly of rounded points differs at edge pixels).
"""
from __future__ import annotations

import numpy as np

# pycocotools' rleFrPoly walks the outline at this many points per pixel.
POLY_SCALE = 5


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


# ------------------------------------------------------------------------------ polygons
def _c_int(values: np.ndarray) -> np.ndarray:
    """C's ``(int)`` of doubles: toward zero (pycocotools rounds with ``(int)(v + .5)``)."""
    return np.trunc(values).astype(np.int64)


def _crossings(xs: int, ys: int, xe: int, ye: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Where one outline edge (scaled, integer end points) crosses a pixel column's center:
    (column, min of the two walked rows) for each such crossing inside the image's columns.

    rleFrPoly walks the edge one scaled step at a time along its major axis and records a
    crossing between consecutive points whose x differ and whose smaller x is 5n + 2 (the
    center of column n). The same crossings are found here without the walk, which has a point
    per scaled step (billions for a polygon far outside the image): for each column n, the step
    where the walk crosses its center, found from the line's equation and checked against the
    walk's own arithmetic at that step and its neighbours.
    """
    dx, dy = abs(xe - xs), abs(ys - ye)
    flip = (dx >= dy and xs > xe) or (dx < dy and ys > ye)
    if flip:  # the walk runs from the smaller end, so rounding is the same both ways
        xs, xe, ys, ye = xe, xs, ye, ys
    empty = np.zeros(0, np.int64)
    if dx == 0 and dy == 0:
        return empty, empty  # one point: nothing crosses (rleFrPoly divides 0 by 0 there, unused)
    # Columns whose center 5n + 2 .. 5n + 3 lies between the edge's smaller and larger x.
    lo, hi = min(xs, xe), max(xs, xe)
    first = max(0, -(-(lo - 2) // POLY_SCALE))
    last = min(width - 1, (hi - 3) // POLY_SCALE)
    if last < first:
        return empty, empty
    columns = np.arange(first, last + 1, dtype=np.int64)
    if dx >= dy:
        s = (ye - ys) / dx
        t = POLY_SCALE * columns + 2 - xs  # the walk's step at x = 5n + 2; the next is at 5n + 3
        v0 = _c_int(ys + s * t.astype(np.float64) + .5)
        v1 = _c_int(ys + s * (t + 1).astype(np.float64) + .5)
        return columns, np.minimum(v0, v1)
    # Steep edge: y steps by one, x = (int)(xs + s t + .5) changes at most by one a step. The step
    # where it passes 5n + 2.5 is solved for, then the walk's own x is evaluated around it.
    s = (xe - xs) / dy
    center = (POLY_SCALE * columns + 2.5 - xs) / s
    window = np.arange(-3, 4, dtype=np.int64)
    t = np.clip(np.floor(center).astype(np.int64)[:, None] + window[None, :], 0, dy - 1)
    u0 = _c_int(xs + s * t.astype(np.float64) + .5)
    u1 = _c_int(xs + s * (t + 1).astype(np.float64) + .5)
    hit = (u0 != u1) & (np.minimum(u0, u1) == (POLY_SCALE * columns + 2)[:, None])
    # The walk is monotone in x, so each column is crossed once; the clipped window may repeat a
    # step, so one hit per (column, step) is kept.
    rows, cols = np.nonzero(hit)
    steps = t[rows, cols]
    keep = np.ones(len(rows), bool)
    keep[1:] = (rows[1:] != rows[:-1]) | (steps[1:] != steps[:-1])
    rows, steps = rows[keep], steps[keep]
    return columns[rows], ys + steps  # the smaller of the two rows: the walk's y is ys + t


def polygon_counts(xy, height: int, width: int) -> list[int]:
    """The uncompressed RLE counts of one polygon (flat x, y, ... in pixel coordinates, (0, 0)
    the top-left corner of the top-left pixel) filled as pycocotools' ``frPyObjects`` fills it.

    Equal to pycocotools wherever it is defined (coordinates whose scaled value fits C's int,
    |x| < 429,496,729); time and memory grow with the polygon's points and the image's columns,
    never with how far outside the image a point lies.
    """
    points = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    x = _c_int(POLY_SCALE * points[:, 0] + .5)
    y = _c_int(POLY_SCALE * points[:, 1] + .5)
    xs_all, ys_all = [], []
    for j in range(len(points)):
        k = (j + 1) % len(points)
        cx, cy = _crossings(int(x[j]), int(y[j]), int(x[k]), int(y[k]), width)
        xs_all.append(cx)
        ys_all.append(cy)
    columns = np.concatenate(xs_all) if xs_all else np.zeros(0, np.int64)
    walked = np.concatenate(ys_all) if ys_all else np.zeros(0, np.int64)
    # The crossing's row: the walked row back at pixel scale, clipped to [0, H], rounded up.
    rows = np.ceil(np.clip((walked.astype(np.float64) + .5) / POLY_SCALE - .5, 0, height)).astype(np.int64)
    # Each crossing toggles inside/outside at its column-major index; a toggle twice at one index
    # is none (rleFrPoly merges the empty run between them).
    index, times = np.unique(columns * height + rows, return_counts=True)
    toggles = index[(times % 2 == 1) & (index < height * width)]
    return np.diff(np.concatenate([[0], toggles, [height * width]])).tolist()


def polygon_mask(xy, height: int, width: int) -> np.ndarray:
    """bool (H, W) of one polygon, filled as pycocotools fills it (:func:`polygon_counts`)."""
    return counts_to_mask(polygon_counts(xy, height, width), height, width)


def rle_counts(counts: list[int] | str) -> list[int]:
    """Uncompressed counts of either kind of COCO ``counts`` (a list, or compressed text)."""
    return string_to_counts(counts) if isinstance(counts, str) else list(counts)
