// The mask editor's canvas: one image at full resolution under its mask, a view (zoom and pan),
// and the tools (polygon, brush, eraser) that edit the mask with undo and redo. It knows nothing
// of the API: the page (pages/editor.js) gives it the image and the starting mask and saves.
//
// A rig of several classes (crossview/classes.py) edits a class map: each pixel its class id, 0
// background, 1..K the rig's classes, each drawn in its colour; the brush and a polygon paint the
// picked class, the eraser and a Shift-closed polygon background, and it is saved as a gray PNG of
// class ids (png.js). A rig of one class edits a 0/1 mask in red, saved as before.
//
// The view maps an image point u (pixel centers at integers) to the canvas point
// s = offset + scale * (u + 0.5); the inverse rounds to the nearest pixel center, so every vertex
// and brush point sits on a pixel and what is drawn is exactly raster.js's rule.
import { History, countOn, fillPolygon, paintSegment, unionBox } from "./raster.js";
import { grayPng } from "./png.js";

export const TOOLS = ["polygon", "brush", "eraser"];
export const RADIUS = { min: 1, max: 200 };
const ZOOM_PER_DELTA = 0.002;    // wheel: scale *= exp(-deltaY * 0.002): one 100-px notch is x1.22
const MAX_SCALE = 32;            // 32 screen px per image pixel
const GRAB_PX = 7;               // a vertex under the pointer within 7 screen px is grabbed
// The mask in red (drawn translucent), as the rig page's thumbnails: RGBA 255 40 20 255 as one
// little-endian 32-bit pixel (ImageData's bytes are R, G, B, A in memory order).
const pixel32 = (r, g, b) => new Uint32Array(new Uint8ClampedArray([r, g, b, 255]).buffer)[0];
const OVERLAY = pixel32(255, 40, 20);
// "#rrggbb" -> [r, g, b] (the class colours come from the API: GET /api/rigs/{id} classes).
const rgbOf = (hex) => [1, 3, 5].map((k) => parseInt(hex.slice(k, k + 2), 16));

export class MaskEditor {
  // `classes`: the rig's [{id, name, color}] (GET /api/rigs/{id}), empty for a rig of one class.
  constructor(canvas, { onChange, classes = [] } = {}) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.onChange = onChange || (() => {});
    this.classes = classes;
    this.value = 1;              // the value the brush and a polygon paint: the picked class id
    // The overlay's colour of each value, indexed by it (0, background, is never drawn).
    this.colors = new Uint32Array(Math.max(2, classes.length + 1));
    if (classes.length) classes.forEach((c) => { this.colors[c.id] = pixel32(...rgbOf(c.color)); });
    else this.colors[1] = OVERLAY;
    this.tool = "polygon";
    this.radius = 8;
    this.opacity = 0.45;
    this.showMask = true;
    this.vertices = [];          // the polygon being drawn, image coordinates
    this.history = new History();
    this.scale = 1; this.ox = 0; this.oy = 0;
    this.fitted = false;         // the view is the fitted one (a resize refits it)
    this.pointer = null;         // last pointer position on the canvas (screen px)
    this.drag = null;            // {kind: pan | vertex | stroke, ...} while a button is down
    this.space = false;
    this.saved = 0;              // history length at the last save (dirty when it differs)
    this.frame = 0;
    this.listeners = [];
    this.listen(canvas, "pointerdown", (e) => this.down(e));
    this.listen(canvas, "pointermove", (e) => this.move(e));
    this.listen(canvas, "pointerup", (e) => this.up(e));
    this.listen(canvas, "pointercancel", (e) => this.up(e));
    this.listen(canvas, "pointerleave", () => { this.pointer = null; this.draw(); });
    this.listen(canvas, "wheel", (e) => this.wheel(e), { passive: false });
    this.listen(canvas, "contextmenu", (e) => e.preventDefault());
    // The middle button's autoscroll would take the drag.
    this.listen(canvas, "mousedown", (e) => { if (e.button === 1) e.preventDefault(); });
    this.resizer = new ResizeObserver(() => this.resize());
    this.resizer.observe(canvas);
  }

  listen(target, type, fn, opts) {
    target.addEventListener(type, fn, opts);
    this.listeners.push(() => target.removeEventListener(type, fn, opts));
  }

  destroy() {
    this.resizer.disconnect();
    for (const off of this.listeners) off();
    cancelAnimationFrame(this.frame);
  }

  // --- content ------------------------------------------------------------------------------
  // `image` is an ImageBitmap of the view's image; `mask` a Uint8Array of its size (or null: empty).
  load(image, mask) {
    this.image = image;
    this.w = image.width;   // an ImageBitmap
    this.h = image.height;
    this.mask = mask || new Uint8Array(this.w * this.h);
    this.history = new History();
    this.saved = 0;
    this.vertices = [];
    this.overlay = document.createElement("canvas");
    this.overlay.width = this.w;
    this.overlay.height = this.h;
    this.refresh({ x0: 0, y0: 0, x1: this.w, y1: this.h });
    this.resize();
    this.fit();
  }

  get dirty() { return this.history.done.length !== this.saved || this.vertices.length > 0; }
  get pixels() { return countOn(this.mask); }
  // Each class's pixels, {id: count} (a rig of classes).
  classPixels() {
    const counts = new Array(this.colors.length).fill(0);
    for (let i = 0; i < this.mask.length; i++) counts[this.mask[i]]++;
    return Object.fromEntries(this.classes.map((c) => [String(c.id), counts[c.id] || 0]));
  }
  markSaved() { this.saved = this.history.done.length; this.changed(); }

  // The overlay canvas follows the mask in the box that changed.
  refresh(box) {
    if (!box || box.x0 >= box.x1 || box.y0 >= box.y1) return;
    const bw = box.x1 - box.x0, bh = box.y1 - box.y0;
    const data = new ImageData(bw, bh), px = new Uint32Array(data.data.buffer);
    for (let y = 0; y < bh; y++) {
      const row = (box.y0 + y) * this.w + box.x0;
      for (let x = 0; x < bw; x++) if (this.mask[row + x]) px[y * bw + x] = this.colors[this.mask[row + x]];
    }
    this.overlay.getContext("2d").putImageData(data, box.x0, box.y0);
  }

  // A rig of classes: the class map as an 8-bit gray PNG of class ids (the form the server stores).
  // The mask as a PNG: subject (255, 255, 255, 255), background fully transparent (0, 0, 0, 0), so
  // "nonzero in any channel" (the server's rule, server/services/images.py) is exactly the mask.
  async png() {
    if (this.classes.length) return grayPng(this.mask, this.w, this.h);
    const out = document.createElement("canvas");
    out.width = this.w; out.height = this.h;
    const data = new ImageData(this.w, this.h), px = new Uint32Array(data.data.buffer);
    for (let i = 0; i < this.mask.length; i++) if (this.mask[i]) px[i] = 0xffffffff;
    out.getContext("2d").putImageData(data, 0, 0);
    return new Promise((resolve, reject) => out.toBlob((b) => (b ? resolve(b) : reject(new Error("PNG encoding failed"))), "image/png"));
  }

  // --- the view -------------------------------------------------------------------------------
  resize() {
    const r = this.canvas.getBoundingClientRect();
    const w = Math.max(1, Math.round(r.width)), h = Math.max(1, Math.round(r.height));
    if (this.canvas.width !== w || this.canvas.height !== h) {
      this.canvas.width = w; this.canvas.height = h;
      if (this.fitted && this.image) this.fit();  // a fitted view stays fitted; a zoomed one stays put
    }
    this.draw();
  }

  // The whole image in view, centered.
  fit() {
    if (!this.image) return;
    const cw = this.canvas.width, ch = this.canvas.height;
    this.scale = Math.min(cw / this.w, ch / this.h);
    this.ox = (cw - this.w * this.scale) / 2;
    this.oy = (ch - this.h * this.scale) / 2;
    this.fitted = true;
    this.changed();
  }

  // One image pixel per screen pixel, the view's center kept.
  actualSize() { this.zoomAt(this.canvas.width / 2, this.canvas.height / 2, 1 / this.scale); }

  zoomAt(sx, sy, factor) {
    const scale = Math.min(MAX_SCALE, Math.max(this.minScale(), this.scale * factor));
    // The image point under (sx, sy) stays there: offset' = s - (s - offset) * scale' / scale.
    this.ox = sx - (sx - this.ox) * (scale / this.scale);
    this.oy = sy - (sy - this.oy) * (scale / this.scale);
    this.scale = scale;
    this.fitted = false;
    this.changed();
  }

  minScale() { return Math.min(1, Math.min(this.canvas.width / this.w, this.canvas.height / this.h) / 4); }

  toImage(sx, sy) { return [(sx - this.ox) / this.scale - 0.5, (sy - this.oy) / this.scale - 0.5]; }
  toScreen(u, v) { return [this.ox + this.scale * (u + 0.5), this.oy + this.scale * (v + 0.5)]; }
  pixelAt(sx, sy) { return this.toImage(sx, sy).map(Math.round); }

  // --- tools ----------------------------------------------------------------------------------
  setTool(tool) {
    if (!TOOLS.includes(tool)) return;
    if (tool !== "polygon") this.vertices = [];
    this.tool = tool;
    this.changed();
  }

  // Pick the class the brush and a polygon paint (1..K; a rig of one class has only 1).
  setClass(id) {
    if (!Number.isInteger(id) || id < 1 || id > Math.max(1, this.classes.length)) return false;
    this.value = id;
    this.changed();
    return true;
  }

  setRadius(r) {
    this.radius = Math.min(RADIUS.max, Math.max(RADIUS.min, Math.round(r)));
    this.changed();
  }

  // Close the polygon: its pixels become the picked class (or background with `erase`), one undo step.
  closePolygon(erase = false) {
    if (this.vertices.length < 3) return false;
    const before = this.mask.slice();
    const box = fillPolygon(this.mask, this.w, this.h, this.vertices, erase ? 0 : this.value);
    this.vertices = [];
    this.history.record(before, this.mask, this.w, box);
    this.refresh(box);
    this.changed();
    return true;
  }

  cancel() {
    if (this.drag && this.drag.kind === "stroke") this.endStroke();
    this.vertices = [];
    this.changed();
  }

  // The vertex under the pointer, else the last one.
  deleteVertex(index = this.vertexNear(this.pointer)) {
    if (!this.vertices.length) return false;
    this.vertices.splice(index ?? this.vertices.length - 1, 1);
    this.changed();
    return true;
  }

  vertexNear(p) {
    if (!p) return null;
    let best = null, bestD = GRAB_PX * GRAB_PX;
    this.vertices.forEach(([u, v], i) => {
      const [x, y] = this.toScreen(u, v);
      const d = (x - p[0]) ** 2 + (y - p[1]) ** 2;
      if (d <= bestD) { best = i; bestD = d; }
    });
    return best;
  }

  // Undo: while a polygon is drawn, its last vertex; else the last edit.
  undo() {
    if (this.drag) return;  // not in the middle of a stroke or a drag
    if (this.vertices.length) { this.vertices.pop(); this.changed(); return; }
    const box = this.history.undo(this.mask, this.w);
    if (box) { this.refresh(box); this.changed(); }
  }

  redo() {
    if (this.drag) return;
    const box = this.history.redo(this.mask, this.w);
    if (box) { this.refresh(box); this.changed(); }
  }

  toggleMask() { this.showMask = !this.showMask; this.changed(); }

  // --- pointer --------------------------------------------------------------------------------
  at(e) {
    const r = this.canvas.getBoundingClientRect();
    return [e.clientX - r.left, e.clientY - r.top];
  }

  down(e) {
    if (!this.image) return;
    const p = this.at(e);
    this.pointer = p;
    this.canvas.setPointerCapture?.(e.pointerId);
    if (e.button === 1 || (e.button === 0 && this.space)) {
      e.preventDefault();
      this.drag = { kind: "pan", from: p, ox: this.ox, oy: this.oy };
      this.canvas.classList.add("panning");
      return;
    }
    if (this.tool === "polygon") {
      const near = this.vertexNear(p);
      if (e.button === 2) { if (near != null) this.deleteVertex(near); return; }
      if (e.button !== 0) return;
      if (near != null) { this.drag = { kind: "vertex", index: near, from: p, moved: false }; return; }
      this.vertices.push(this.pixelAt(...p));
      this.changed();
      return;
    }
    if (e.button !== 0) return;
    const q = this.pixelAt(...p);
    this.drag = { kind: "stroke", before: this.mask.slice(), last: q, box: null, points: [q] };
    this.paint(q, q);
  }

  move(e) {
    const p = this.at(e);
    this.pointer = p;
    const d = this.drag;
    if (d && d.kind === "pan") {
      this.ox = d.ox + p[0] - d.from[0];
      this.oy = d.oy + p[1] - d.from[1];
      this.fitted = false;
      this.changed();
    } else if (d && d.kind === "vertex") {
      if (Math.hypot(p[0] - d.from[0], p[1] - d.from[1]) >= 3) d.moved = true;
      if (d.moved) this.vertices[d.index] = this.pixelAt(...p);
      this.changed();
    } else if (d && d.kind === "stroke") {
      const q = this.pixelAt(...p);
      if (q[0] !== d.last[0] || q[1] !== d.last[1]) {
        this.paint(d.last, q);
        d.last = q;
        d.points.push(q);
      }
    } else {
      this.draw();
      this.onChange(this, "pointer");
    }
  }

  up(e) {
    const d = this.drag;
    this.drag = null;
    this.canvas.classList.remove("panning");
    if (!d) return;
    if (d.kind === "vertex" && !d.moved && d.index === 0 && this.vertices.length >= 3) this.closePolygon(e.shiftKey);
    if (d.kind === "stroke") this.endStroke(d);
    this.changed();
  }

  paint(a, b) {
    const box = paintSegment(this.mask, this.w, this.h, a, b, this.radius, this.tool === "eraser" ? 0 : this.value);
    this.drag.box = unionBox(this.drag.box, box);
    this.refresh(box);
    this.draw();
  }

  endStroke(d = this.drag) {
    this.drag = null;
    this.history.record(d.before, this.mask, this.w, d.box);
    this.lastStroke = d.points;
  }

  wheel(e) {
    if (!this.image) return;
    e.preventDefault();
    const [sx, sy] = this.at(e);
    const delta = e.deltaMode === 1 ? e.deltaY * 33 : e.deltaY;  // lines -> px, as Chromium's notch
    this.zoomAt(sx, sy, Math.exp(-delta * ZOOM_PER_DELTA));
  }

  // --- drawing --------------------------------------------------------------------------------
  changed() {
    this.draw();
    this.onChange(this, "state");
  }

  draw() {
    cancelAnimationFrame(this.frame);
    this.frame = requestAnimationFrame(() => this.paintNow());
  }

  paintNow() {
    const { ctx, canvas } = this;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = "#2b3036";
    ctx.fillRect(0, 0, canvas.width, canvas.height);
    if (!this.image) return;
    // Zoomed in, pixels are squares (what the mask is made of), not a blur.
    ctx.imageSmoothingEnabled = this.scale < 2;
    ctx.setTransform(this.scale, 0, 0, this.scale, this.ox, this.oy);
    ctx.drawImage(this.image, 0, 0);
    if (this.showMask) {
      ctx.globalAlpha = this.opacity;
      ctx.drawImage(this.overlay, 0, 0);
      ctx.globalAlpha = 1;
    }
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    this.drawPolygon();
    this.drawCursor();
  }

  drawPolygon() {
    if (!this.vertices.length) return;
    const { ctx } = this;
    const pts = this.vertices.map(([u, v]) => this.toScreen(u, v));
    ctx.beginPath();
    pts.forEach(([x, y], i) => (i ? ctx.lineTo(x, y) : ctx.moveTo(x, y)));
    if (this.pointer && !this.drag && this.tool === "polygon") ctx.lineTo(...this.pointer);
    ctx.strokeStyle = "#ffd21f";
    ctx.lineWidth = 1.5;
    ctx.stroke();
    const hot = this.vertexNear(this.pointer);
    pts.forEach(([x, y], i) => {
      ctx.beginPath();
      ctx.arc(x, y, i === 0 ? 5 : 4, 0, 2 * Math.PI);
      ctx.fillStyle = i === hot ? "#ffffff" : i === 0 ? "#ffd21f" : "#1f6fd0";
      ctx.fill();
      ctx.strokeStyle = "#000";
      ctx.lineWidth = 1;
      ctx.stroke();
    });
  }

  drawCursor() {
    if (!this.pointer || this.tool === "polygon" || (this.drag && this.drag.kind === "pan")) return;
    const [u, v] = this.pixelAt(...this.pointer);
    const [x, y] = this.toScreen(u, v);
    const { ctx } = this;
    ctx.beginPath();
    ctx.arc(x, y, Math.max(1, this.radius * this.scale), 0, 2 * Math.PI);
    const brushColor = this.classes.length ? this.classes[this.value - 1].color : "#ff5a3c";
    ctx.strokeStyle = this.tool === "eraser" ? "#ffffff" : brushColor;
    ctx.setLineDash(this.tool === "eraser" ? [4, 3] : []);
    ctx.lineWidth = 1.5;
    ctx.stroke();
    ctx.setLineDash([]);
  }
}
