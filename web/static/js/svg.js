// SVG drawings, hand-written so the pages work offline: line charts and the rig's camera layout.

const NS = "http://www.w3.org/2000/svg";

export function s(tag, attrs = {}, ...children) {
  const el = document.createElementNS(NS, tag);
  for (const [k, v] of Object.entries(attrs)) if (v != null) el.setAttribute(k, v);
  for (const c of children.flat()) {
    if (c == null) continue;
    el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return el;
}

export const METHOD_COLORS = { no_aug: "#7a7a7a", prior: "#2f6fd0", cross: "#d0442f" };
export const PALETTE = ["#d0442f", "#2f6fd0", "#2a9d52", "#a05bc8", "#d08a1f", "#1fa3a8", "#7a7a7a", "#c8417f"];

export function colorFor(key, i) {
  return METHOD_COLORS[key] || PALETTE[i % PALETTE.length];
}

function ticks(lo, hi, count = 5) {
  if (!(hi > lo)) return [lo];
  const raw = (hi - lo) / count;
  const mag = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 5, 10].map((m) => m * mag).find((v) => v >= raw);
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) out.push(+v.toPrecision(12));
  return out;
}

function label(v) {
  const a = Math.abs(v);
  if (a !== 0 && (a >= 1e5 || a < 1e-3)) return v.toExponential(1);
  return String(+v.toPrecision(4));
}

// Legend geometry: an upper estimate of the 11 px sans-serif font's average character width, so
// that a name never runs past the chart's edge.
const LEGEND_CHAR_PX = 6.4, LEGEND_SWATCH_PX = 22, LEGEND_MIN_PX = 100, LEGEND_MAX_PX = 230;

// series: [{name, color, points: [[x, y], ...], dashed}], a line per series with a legend.
// Options: title, xLabel, yLabel, width, height, yMin/yMax (fixed range), markers (dots).
export function lineChart(series, opts = {}) {
  const W = opts.width || 560, H = opts.height || 280;
  // Legend: one entry per distinct legend key (runs of one method share one entry), as wide as
  // its longest name needs (LEGEND_CHAR_PX per character at the chart's 11 px font) up to a cap;
  // a longer name is cut with an ellipsis and keeps its whole text as a tooltip.
  const keys = [];
  series.forEach((sr, i) => {
    const key = String(sr.legend ?? sr.name);
    if (!keys.some((k) => k.key === key)) keys.push({ key, color: sr.color || colorFor(sr.name, i), dashed: sr.dashed });
  });
  const longest = Math.max(0, ...keys.map((k) => k.key.length));
  const legendWidth = opts.legend === false ? 0
    : Math.min(LEGEND_MAX_PX, Math.max(LEGEND_MIN_PX, LEGEND_SWATCH_PX + 8 + Math.ceil(longest * LEGEND_CHAR_PX)));
  const legendChars = Math.floor((legendWidth - LEGEND_SWATCH_PX - 8) / LEGEND_CHAR_PX);
  const m = { l: 56, r: 12 + legendWidth, t: opts.title ? 26 : 10, b: 40 };
  const pts = series.flatMap((sr) => sr.points.filter((p) => p[1] != null && Number.isFinite(p[1])));
  const svg = s("svg", { viewBox: `0 0 ${W} ${H}`, width: W, height: H, class: "chart", role: "img",
    "aria-label": `${opts.title || "chart"}: ${series.map((sr) => sr.name).join(", ")}` });
  if (opts.title) svg.append(s("text", { x: m.l, y: 16, class: "chart-title" }, opts.title));
  if (!pts.length) {
    svg.append(s("text", { x: W / 2, y: H / 2, "text-anchor": "middle", class: "muted" }, opts.empty || "no data yet"));
    return svg;
  }
  let x0 = opts.xMin ?? Math.min(...pts.map((p) => p[0]));
  let x1 = opts.xMax ?? Math.max(...pts.map((p) => p[0]));
  let y0 = opts.yMin ?? Math.min(...pts.map((p) => p[1]));
  let y1 = opts.yMax ?? Math.max(...pts.map((p) => p[1]));
  if (x1 === x0) { x0 -= 1; x1 += 1; }
  if (y1 === y0) { y0 -= 0.5; y1 += 0.5; }
  // A little air above and below, so the extreme points are not drawn on the frame.
  const air = (y1 - y0) * 0.06;
  if (opts.yMin == null) y0 -= air;
  if (opts.yMax == null) y1 += air;
  const X = (x) => m.l + ((x - x0) / (x1 - x0)) * (W - m.l - m.r);
  const Y = (y) => H - m.b - ((y - y0) / (y1 - y0)) * (H - m.t - m.b);
  const axes = s("g", { class: "axes" });
  for (const t of ticks(y0, y1)) {
    axes.append(s("line", { x1: m.l, x2: W - m.r, y1: Y(t), y2: Y(t), class: "grid" }),
      s("text", { x: m.l - 6, y: Y(t) + 4, "text-anchor": "end" }, label(t)));
  }
  // Given ticks (the labeled counts) are thinned to about a dozen, so their labels stay apart.
  const given = opts.xTicks;
  const xt = given ? given.filter((_, i) => i % Math.ceil(given.length / 12) === 0) : ticks(x0, x1, 6);
  for (const t of xt) {
    axes.append(s("line", { x1: X(t), x2: X(t), y1: H - m.b, y2: H - m.b + 4, class: "tick" }),
      s("text", { x: X(t), y: H - m.b + 16, "text-anchor": "middle" }, label(t)));
  }
  axes.append(s("line", { x1: m.l, x2: W - m.r, y1: H - m.b, y2: H - m.b, class: "axis" }),
    s("line", { x1: m.l, x2: m.l, y1: m.t, y2: H - m.b, class: "axis" }));
  if (opts.xLabel) axes.append(s("text", { x: (m.l + W - m.r) / 2, y: H - 6, "text-anchor": "middle" }, opts.xLabel));
  if (opts.yLabel) axes.append(s("text", { x: 12, y: (m.t + H - m.b) / 2, "text-anchor": "middle",
    transform: `rotate(-90 12 ${(m.t + H - m.b) / 2})` }, opts.yLabel));
  svg.append(axes);
  const lines = s("g", { class: "lines" });
  series.forEach((sr, i) => {
    const color = sr.color || colorFor(sr.name, i);
    let d = "", pen = false;
    for (const [x, y] of sr.points) {
      if (y == null || !Number.isFinite(y)) { pen = false; continue; }
      d += `${pen ? "L" : "M"}${X(x).toFixed(1)},${Y(y).toFixed(1)}`;
      pen = true;
    }
    const g = s("g", { class: "series", "data-series": sr.name });
    g.append(s("path", { d, stroke: color, fill: "none", "stroke-width": sr.width || 1.6,
      "stroke-dasharray": sr.dashed ? "5 3" : null, "stroke-opacity": sr.opacity ?? 1 }, s("title", {}, sr.name)));
    // A series of a few points (an evaluation every few hundred iterations) gets its dots drawn.
    if (opts.markers || sr.points.length <= 3) {
      for (const [x, y] of sr.points) if (y != null) g.append(s("circle", { cx: X(x), cy: Y(y), r: 3.5, fill: color }));
    }
    lines.append(g);
  });
  svg.append(lines);
  const legend = s("g", { class: "legend" });
  if (legendWidth) keys.slice(0, 14).forEach((k, i) => {
    const y = m.t + 4 + i * 15, x = W - legendWidth + 4;
    const shown = k.key.length > legendChars ? `${k.key.slice(0, legendChars - 1)}…` : k.key;
    legend.append(s("g", { class: "legend-entry" }, s("title", {}, k.key),
      s("line", { x1: x, x2: x + 18, y1: y, y2: y, stroke: k.color, "stroke-width": 2.5,
        "stroke-dasharray": k.dashed ? "5 3" : null }),
      s("text", { x: x + LEGEND_SWATCH_PX, y: y + 4, "data-key": k.key }, shown)));
  });
  svg.append(legend);
  return svg;
}

// --------------------------------------------------------------------------- camera layout
const sub = (a, b) => a.map((v, i) => v - b[i]);
const dot = (a, b) => a.reduce((acc, v, i) => acc + v * b[i], 0);
const scale = (a, k) => a.map((v) => v * k);
const norm = (a) => scale(a, 1 / (Math.hypot(...a) || 1));
const cross3 = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];

// World-to-camera R, t: centre C = -R^T t; viewing direction R^T e_z; image up -R^T e_y.
export function cameraPose(cam) {
  const Rt = (j) => [cam.R[j][0], cam.R[j][1], cam.R[j][2]]; // row j of R = R^T e_j
  const center = [0, 1, 2].map((i) => -(cam.R[0][i] * cam.t[0] + cam.R[1][i] * cam.t[1] + cam.R[2][i] * cam.t[2]));
  return { center, forward: Rt(2), up: scale(Rt(1), -1) };
}

// Top-down: looking against the rig's mean "up" (the cameras' image-up directions), so a dome or
// ring reads as a circle of cameras around the ROI.
export function cameraLayout(cameras, roi, opts = {}) {
  const W = opts.width || 420, H = opts.height || 380, pad = 34;
  const poses = cameras.map((c) => ({ name: c.name, ...cameraPose(c) }));
  const svg = s("svg", { viewBox: `0 0 ${W} ${H}`, width: W, height: H, class: "layout", role: "img",
    "aria-label": `top-down camera layout: ${cameras.length} cameras${roi ? " and the ROI box" : ""}` });
  if (!poses.length) {
    svg.append(s("text", { x: W / 2, y: H / 2, "text-anchor": "middle", class: "muted" }, "no cameras yet: upload a calibration"));
    return svg;
  }
  const up = norm(poses.reduce((acc, p) => acc.map((v, i) => v + p.up[i]), [0, 0, 0]));
  // e1: the world axis most orthogonal to up, made orthogonal; e2 completes a right-handed frame.
  const axes = [[1, 0, 0], [0, 1, 0], [0, 0, 1]];
  const a = axes.reduce((best, e) => (Math.abs(dot(e, up)) < Math.abs(dot(best, up)) ? e : best));
  const e1 = norm(sub(a, scale(up, dot(a, up))));
  const e2 = cross3(up, e1);
  const P = (X) => [dot(X, e1), dot(X, e2)];
  const corners = roi ? [0, 1, 2, 3, 4, 5, 6, 7].map((k) => [0, 1, 2].map((i) => ((k >> i) & 1 ? roi.max[i] : roi.min[i]))) : [];
  const pts2 = [...poses.map((p) => P(p.center)), ...corners.map(P)];
  const xs = pts2.map((p) => p[0]), ys = pts2.map((p) => p[1]);
  const [xmin, xmax, ymin, ymax] = [Math.min(...xs), Math.max(...xs), Math.min(...ys), Math.max(...ys)];
  const span = Math.max(xmax - xmin, ymax - ymin) || 1;
  const k = (Math.min(W, H) - 2 * pad) / span;
  const cx = (xmin + xmax) / 2, cy = (ymin + ymax) / 2;
  const T = ([x, y]) => [W / 2 + (x - cx) * k, H / 2 - (y - cy) * k];
  if (roi) {
    const hull = convexHull(corners.map((c) => T(P(c))));
    svg.append(s("polygon", { points: hull.map((p) => p.join(",")).join(" "), class: "roi" }, s("title", {}, "ROI box")));
    const [lx, ly] = hull.reduce((best, p) => (p[1] > best[1] ? p : best));
    svg.append(s("text", { x: lx, y: ly + 14, "text-anchor": "middle", class: "roi-label" }, "ROI"));
  }
  const arrow = span * 0.12;
  for (const p of poses) {
    const [x, y] = T(P(p.center));
    const f = P(p.forward);
    const fl = Math.hypot(...f) || 1;
    const [tx, ty] = T(P(p.center).map((v, i) => v + (f[i] / fl) * arrow));
    svg.append(s("g", { class: "camera", "data-camera": p.name },
      s("line", { x1: x, y1: y, x2: tx, y2: ty, class: "view-dir", "marker-end": "url(#arrow)" }),
      s("circle", { cx: x, cy: y, r: 5, class: "centre" }),
      s("text", { x: x + (x - tx) * 0.6, y: y + (y - ty) * 0.6 + 4, "text-anchor": "middle" }, p.name),
      s("title", {}, `${p.name}: centre (${p.center.map((v) => v.toFixed(2)).join(", ")})`)));
  }
  svg.prepend(s("defs", {}, s("marker", { id: "arrow", viewBox: "0 0 10 10", refX: 9, refY: 5, markerWidth: 6,
    markerHeight: 6, orient: "auto-start-reverse" }, s("path", { d: "M0,0 L10,5 L0,10 z", class: "arrowhead" }))));
  svg.append(s("text", { x: 8, y: H - 8, class: "muted" }, "top-down, looking down the cameras' mean up"));
  return svg;
}

function convexHull(points) {
  const p = [...points].sort((a, b) => a[0] - b[0] || a[1] - b[1]);
  const cross = (o, a, b) => (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]);
  const lower = [], upper = [];
  for (const q of p) { while (lower.length >= 2 && cross(lower.at(-2), lower.at(-1), q) <= 0) lower.pop(); lower.push(q); }
  for (const q of p.reverse()) { while (upper.length >= 2 && cross(upper.at(-2), upper.at(-1), q) <= 0) upper.pop(); upper.push(q); }
  return lower.slice(0, -1).concat(upper.slice(0, -1));
}
