// The mask editor's pixels: a mask is a Uint8Array of width x height, 1 = subject, 0 = background,
// row-major (a rig of several classes: each value a class id, 0 background). Coordinates are image pixels with pixel centers at integers (docs/architecture.md
// "Geometry conventions"). Every operation is exact and its rule is written down, so a test can
// compute the same pixels from the coordinates it drove (tests/web/test_mask_editor.py).

// A box of touched pixels: x0 <= x < x1, y0 <= y < y1 (empty when x0 >= x1 or y0 >= y1).
function clampBox(w, h, x0, y0, x1, y1) {
  return { x0: Math.max(0, x0), y0: Math.max(0, y0), x1: Math.min(w, x1), y1: Math.min(h, y1) };
}

export function emptyBox(box) {
  return box.x0 >= box.x1 || box.y0 >= box.y1;
}

export function unionBox(a, b) {
  if (!a || emptyBox(a)) return b;
  if (!b || emptyBox(b)) return a;
  return { x0: Math.min(a.x0, b.x0), y0: Math.min(a.y0, b.y0), x1: Math.max(a.x1, b.x1), y1: Math.max(a.y1, b.y1) };
}

// Polygon fill, even-odd: pixel (x, y) is inside when, on its row, an odd number of edges cross
// at an xc with x < xc; an edge from (xi, yi) to (xj, yj) crosses row y when
// (yi > y) != (yj > y), at xc = (xj - xi) * (y - yi) / (yj - yi) + xi. (The classic PNPOLY
// test, run a row at a time: pixels on a left or top edge are in, on a right or bottom edge out,
// so two polygons sharing an edge never both paint it.) Returns the touched box.
export function fillPolygon(mask, w, h, points, value) {
  if (points.length < 3) return { x0: 0, y0: 0, x1: 0, y1: 0 };
  const ys = points.map((p) => p[1]), xs = points.map((p) => p[0]);
  const box = clampBox(w, h, Math.floor(Math.min(...xs)), Math.floor(Math.min(...ys)),
    Math.ceil(Math.max(...xs)) + 1, Math.ceil(Math.max(...ys)) + 1);
  const n = points.length;
  const cross = [];
  for (let y = box.y0; y < box.y1; y++) {
    cross.length = 0;
    for (let i = 0, j = n - 1; i < n; j = i++) {
      const [xi, yi] = points[i], [xj, yj] = points[j];
      if ((yi > y) !== (yj > y)) cross.push((xj - xi) * (y - yi) / (yj - yi) + xi);
    }
    cross.sort((a, b) => a - b);
    // Between crossings 2k and 2k+1: the pixels x with cross[2k] <= x < cross[2k+1].
    for (let k = 0; k + 1 < cross.length; k += 2) {
      const from = Math.max(box.x0, Math.ceil(cross[k]));
      let to = Math.min(box.x1 - 1, Math.ceil(cross[k + 1]) - 1);
      const row = y * w;
      for (let x = from; x <= to; x++) mask[row + x] = value;
    }
  }
  return box;
}

// Brush and eraser: pixel p is painted when its squared distance to the segment a-b is at most
// r * r, the distance to the segment's closest point a + t (b - a), t = clamp(((p - a) . (b - a))
// / |b - a|^2, 0, 1) (a disc when a = b). A stroke is its segments between the points the pointer
// gave, each rounded to a pixel center. Returns the touched box.
export function paintSegment(mask, w, h, a, b, r, value) {
  const box = clampBox(w, h, Math.floor(Math.min(a[0], b[0]) - r), Math.floor(Math.min(a[1], b[1]) - r),
    Math.ceil(Math.max(a[0], b[0]) + r) + 1, Math.ceil(Math.max(a[1], b[1]) + r) + 1);
  const dx = b[0] - a[0], dy = b[1] - a[1], len2 = dx * dx + dy * dy, r2 = r * r;
  for (let y = box.y0; y < box.y1; y++) {
    for (let x = box.x0; x < box.x1; x++) {
      const px = x - a[0], py = y - a[1];
      const t = len2 > 0 ? Math.min(1, Math.max(0, (px * dx + py * dy) / len2)) : 0;
      const ex = px - t * dx, ey = py - t * dy;
      if (ex * ex + ey * ey <= r2) mask[y * w + x] = value;
    }
  }
  return box;
}

// The pixels that are not background (a 0/1 mask's sum; a class map's nonzero ids).
export function countOn(mask) {
  let n = 0;
  for (let i = 0; i < mask.length; i++) if (mask[i]) n++;
  return n;
}

// Undo and redo as patches: each edit keeps its box's pixels before and after (a 1920x1080 mask
// is 2 MB; a brush stroke's box is a few KB), at most `limit` edits back.
export class History {
  constructor(limit = 200) {
    this.limit = limit;
    this.done = [];
    this.undone = [];
  }

  // `before` is a whole copy of the mask taken when the edit began; `mask` is after it.
  record(before, mask, w, box) {
    if (!box || emptyBox(box)) return false;
    const patch = { box, before: crop(before, w, box), after: crop(mask, w, box) };
    if (patch.before.every((v, i) => v === patch.after[i])) return false;  // nothing changed
    this.done.push(patch);
    if (this.done.length > this.limit) this.done.shift();
    this.undone.length = 0;
    return true;
  }

  undo(mask, w) {
    const patch = this.done.pop();
    if (!patch) return null;
    paste(mask, w, patch.box, patch.before);
    this.undone.push(patch);
    return patch.box;
  }

  redo(mask, w) {
    const patch = this.undone.pop();
    if (!patch) return null;
    paste(mask, w, patch.box, patch.after);
    this.done.push(patch);
    return patch.box;
  }
}

function crop(mask, w, box) {
  const bw = box.x1 - box.x0, out = new Uint8Array(bw * (box.y1 - box.y0));
  for (let y = box.y0; y < box.y1; y++) out.set(mask.subarray(y * w + box.x0, y * w + box.x1), (y - box.y0) * bw);
  return out;
}

function paste(mask, w, box, data) {
  const bw = box.x1 - box.x0;
  for (let y = box.y0; y < box.y1; y++) mask.set(data.subarray((y - box.y0) * bw, (y - box.y0 + 1) * bw), y * w + box.x0);
}
