// #/rigs/:id/edit/:camera/:frame[?run=N]: draw or fix one view's mask over its full-resolution image,
// starting from the view's current mask, a run's predicted mask of it, or nothing; saved through
// POST /api/rigs/{rig}/masks as a new manifest version (runs launched before keep theirs).
// #/rigs/:id/edit?run=N opens the rig's first view (the run page links there).
// A rig of several classes edits the view's class map: a class picker (keys 1..K), each class in
// the colour the API gives it (the rig page's legend), saved as a gray PNG of class ids.
import { ApiError, get, request, token } from "../api.js";
import { clear, errorBox, field, h } from "../dom.js";
import { MaskEditor, RADIUS, TOOLS } from "../editor/editor.js";

// What the help overlay lists, and what the key handler below does: one table for both. A rig of
// classes: the digits 1..K pick a class, so one image pixel per screen pixel is A there (on a rig
// of one class, 1 or A).
const shortcutsOf = (classes) => [
  ...(classes.length ? [[classes.length > 1 ? `1–${classes.length}` : "1",
    `pick the class the brush and the polygon paint: ${classes.map((c) => `${c.id} ${c.name}`).join(", ")}`]] : []),
  ["P", "polygon tool: click to add a vertex, drag a vertex to move it, right-click it to delete it"],
  ["B", classes.length ? "brush: paint the picked class" : "brush: paint the subject"],
  ["E", "eraser: paint background"],
  ["[  ]", "brush and eraser radius down / up (with Shift: by 10)"],
  ["Enter", `close the polygon: its pixels become ${classes.length ? "the picked class" : "subject"} (a click on its first vertex does the same)`],
  ["Shift+Enter", "close the polygon as background, cutting it out (Shift+click on the first vertex too)"],
  ["Delete, Backspace", "delete the polygon's vertex under the pointer (else its last)"],
  ["Esc", "cancel the polygon being drawn; close this help"],
  ["Ctrl+Z", "undo (while drawing a polygon: its last vertex)"],
  ["Ctrl+Shift+Z, Ctrl+Y", "redo"],
  ["S, Ctrl+S", "save the mask (a new manifest version)"],
  ["wheel", "zoom at the pointer"],
  ["Space+drag, middle drag", "pan"],
  ["0 or F", "fit the image"],
  [classes.length ? "A" : "1 or A", "one image pixel per screen pixel"],
  ["+  −", "zoom in / out at the view's center"],
  ["M", "hide or show the mask"],
  ["?", "this help"],
];

async function fetchBitmap(url, what) {
  const t = token();
  const response = await fetch(url, { headers: t ? { Authorization: `Bearer ${t}` } : {} });
  if (!response.ok) {
    let detail = `HTTP ${response.status}`;
    try { detail = (await response.json()).detail ?? detail; } catch (_) { /* not JSON */ }
    throw new ApiError(response.status, `${what}: ${typeof detail === "string" ? detail : JSON.stringify(detail)}`);
  }
  // No color management, no premultiplying: a mask's 0 stays 0 (server rule: nonzero is subject).
  return createImageBitmap(await response.blob(), { colorSpaceConversion: "none", premultiplyAlpha: "none" });
}

// A mask PNG as 0/1 of the image's size: nonzero in red, green or blue is subject. The server stores
// every mask as a gray 0/255 PNG and predictions are the same; a canvas gives each pixel an alpha
// of 255, which is not the mask's (read as "any channel", it would make every pixel subject).
function pixelsOf(bitmap, w, h, what) {
  if (bitmap.width !== w || bitmap.height !== h) {
    throw new Error(`${what} is ${bitmap.width}x${bitmap.height}, the image is ${w}x${h}`);
  }
  const c = document.createElement("canvas");
  c.width = w; c.height = h;
  const ctx = c.getContext("2d", { willReadFrequently: true });
  ctx.drawImage(bitmap, 0, 0);
  return new Uint32Array(ctx.getImageData(0, 0, w, h).data.buffer);
}

function maskOf(bitmap, w, h, what) {
  const px = pixelsOf(bitmap, w, h, what);
  const mask = new Uint8Array(w * h);
  for (let i = 0; i < mask.length; i++) mask[i] = (px[i] & 0x00ffffff) !== 0 ? 1 : 0;  // bytes R G B A, little-endian
  return mask;
}

// A class rig's mask PNG as class ids of the image's size (a gray PNG: its value, read in red).
// A value over K is no class: refused, naming it. With `binary` (a run's prediction), a 0/255
// mask, which says subject but not which class, becomes `binary.as`; the answer says so.
function classMapOf(bitmap, w, h, what, k, binary = null) {
  const px = pixelsOf(bitmap, w, h, what);
  const mask = new Uint8Array(w * h);
  let over = -1;
  for (let i = 0; i < mask.length; i++) {
    mask[i] = px[i] & 0xff;
    if (mask[i] > k && over < 0) over = i;
  }
  if (over < 0) return { mask, binary: false };
  if (binary && mask.every((v) => v === 0 || v === 255)) {
    for (let i = 0; i < mask.length; i++) if (mask[i]) mask[i] = binary.as;
    return { mask, binary: true };
  }
  throw new Error(`${what}: value ${mask[over]} at (${over % w}, ${Math.floor(over / w)}) is not a class id `
    + `(0 background, 1..${k})`);
}

async function framesOf(rigId) {
  const out = [];
  for (let offset = 0; ; offset += 1000) {
    const page = await get(`/api/rigs/${rigId}/frames?offset=${offset}&limit=1000`);
    out.push(...page);
    if (page.length < 1000) return out;
  }
}

// Succeeded runs of this rig (the ones that can have predictions), newest first, at most 200.
async function finishedRuns(rigId) {
  const page = await get("/api/runs?state=succeeded&limit=1000");
  return page.runs.filter((r) => r.rig_id === rigId).reverse().slice(0, 200);
}

function editHash(rigId, camera, frame, run) {
  return `#/rigs/${rigId}/edit/${encodeURIComponent(camera)}/${frame}${run ? `?run=${run}` : ""}`;
}

export async function editorPage(main, rigId, camera, frame, runId) {
  const [rig, frames, masks, runs] = await Promise.all([get(`/api/rigs/${rigId}`), framesOf(rigId),
    get(`/api/rigs/${rigId}/masks`), finishedRuns(rigId)]);
  if (!frames.length) { main.append(errorBox("This rig has no frames yet: upload images first.")); return null; }
  if (camera == null) {  // the rig's first view; from a run, its first view the run did not train on
    const labeled = runId ? (await get(`/api/runs/${runId}`)).labeled_cameras : [];
    const views = frames.flatMap((f) => f.images.map((i) => [i.camera, f.frame]));
    [camera, frame] = views.find(([c]) => !labeled.includes(c)) || views[0];
    history.replaceState(null, "", editHash(rigId, camera, frame, runId));  // a reload comes back here (no hashchange)
  }
  const image = frames.find((f) => f.frame === frame)?.images.find((i) => i.camera === camera);
  if (!image) {
    main.append(errorBox(`The rig has no image of camera ${camera} at frame ${frame}.`),
      h("p", {}, h("a", { href: `#/rigs/${rigId}` }, `Back to rig ${rig.name}`)));
    return null;
  }
  let current = masks.find((m) => m.camera === camera && m.frame === frame);
  const classes = rig.classes || [];
  const SHORTCUTS = shortcutsOf(classes);
  document.title = `${camera} frame ${frame} · ${rig.name} · crossview`;

  // --- controls ---------------------------------------------------------------------------------
  const cameraSelect = h("select", {}, [...new Set(frames.flatMap((f) => f.images.map((i) => i.camera)))]
    .map((c) => h("option", { value: c, selected: c === camera }, c)));
  const frameSelect = h("select", {}, frames.map((f) => h("option", { value: f.frame, selected: f.frame === frame },
    String(f.frame).padStart(6, "0"))));
  const sources = [["empty", "an empty mask"]];
  if (current) sources.unshift(["current", `the current mask (${current.pixels} px, ${current.source})`]);
  const runIds = new Set(runs.map((r) => r.id));
  if (runId && !runIds.has(runId)) sources.push([`run:${runId}`, `run #${runId}'s prediction`]);
  for (const r of runs) sources.push([`run:${r.id}`, `run #${r.id}'s prediction (${r.method}, ${r.labeled} labeled)`]);
  const initial = runId ? `run:${runId}` : current ? "current" : "empty";
  const sourceSelect = h("select", {}, sources.map(([v, t]) => h("option", { value: v, selected: v === initial }, t)));
  const toolButtons = TOOLS.map((t) => h("button", { type: "button", class: "small tool", dataset: { tool: t },
    "aria-pressed": "false", title: `${t} (${t[0].toUpperCase()})` }, `${t[0].toUpperCase()}${t.slice(1)} (${t[0].toUpperCase()})`));
  // A rig of classes: one button per class, its colour and name (the rig page's legend).
  const classButtons = classes.map((c) => h("button", { type: "button", class: "small class-pick",
    dataset: { classId: c.id }, "aria-pressed": "false", title: `paint ${c.name} (${c.id})` },
  h("span", { class: "swatch", style: `background:${c.color}` }), ` ${c.id} ${c.name}`));
  const radius = h("input", { type: "number", min: RADIUS.min, max: RADIUS.max, step: 1, value: 8, size: 4 });
  const undo = h("button", { type: "button", class: "small", id: "editor-undo" }, "Undo");
  const redo = h("button", { type: "button", class: "small", id: "editor-redo" }, "Redo");
  const fit = h("button", { type: "button", class: "small", id: "editor-fit" }, "Fit");
  const actual = h("button", { type: "button", class: "small", id: "editor-actual" }, "1:1");
  const showMask = h("input", { type: "checkbox", id: "editor-show-mask", checked: true });
  const helpButton = h("button", { type: "button", class: "small", id: "editor-help-button", "aria-haspopup": "dialog" }, "Shortcuts (?)");
  const save = h("button", { type: "button", id: "editor-save" }, "Save mask (S)");
  const status = h("p", { class: "editor-status", id: "editor-status", role: "status" });
  const version = h("span", { id: "editor-version" }, `manifest v${rig.manifest.version}`);
  const message = h("p", { id: "editor-message", "aria-live": "polite" });
  const notice = h("p", { id: "editor-notice", class: "hint", "aria-live": "polite" });
  const canvas = h("canvas", { class: "editor-canvas", id: "editor-canvas", tabindex: "0",
    "aria-label": `mask of ${camera} frame ${frame} over its image; tools by keyboard: press ? for the shortcuts` });
  const help = h("dialog", { id: "editor-help", "aria-labelledby": "editor-help-title" },
    h("h2", { id: "editor-help-title" }, "Mask editor shortcuts"),
    h("table", { class: "table" }, h("tbody", {}, SHORTCUTS.map(([k, what]) => h("tr", {}, h("th", { scope: "row" }, h("kbd", {}, k)), h("td", {}, what))))),
    h("p", { class: "hint" }, "Vertices and brush points sit on pixel centers; a polygon takes the pixels whose centers it holds."),
    h("form", { method: "dialog" }, h("button", { type: "submit" }, "Close")));

  main.append(
    h("h1", {}, `Mask of ${camera}, frame ${frame}`),
    h("p", { class: "facts" }, `Rig `, h("a", { href: `#/rigs/${rigId}` }, rig.name),
      ` · image ${image.width}x${image.height} · `, version),
    h("div", { class: "editor-bar" },
      field("editor-camera", "Camera", cameraSelect), field("editor-frame", "Frame", frameSelect),
      field("editor-source", "Start from", sourceSelect)),
    h("div", { class: "editor-bar", role: "toolbar", "aria-label": "mask tools" },
      h("span", { class: "tools" }, toolButtons),
      classes.length ? h("span", { class: "tools classes", role: "group", "aria-label": "class to paint" }, classButtons) : null,
      h("label", { class: "radius" }, "Radius (px) ", radius),
      undo, redo, fit, actual,
      h("span", {}, showMask, h("label", { for: "editor-show-mask" }, " mask")),
      helpButton, save),
    canvas, status, message, notice, help);

  // --- the editor -------------------------------------------------------------------------------
  let saving = false;
  const editor = new MaskEditor(canvas, { onChange: (_, kind) => show(kind), classes });
  function show(kind = "state") {
    for (const b of toolButtons) b.setAttribute("aria-pressed", String(b.dataset.tool === editor.tool));
    for (const b of classButtons) b.setAttribute("aria-pressed", String(Number(b.dataset.classId) === editor.value));
    if (document.activeElement !== radius) radius.value = editor.radius;
    undo.disabled = !editor.vertices.length && !editor.history.done.length;
    redo.disabled = !editor.history.undone.length;
    showMask.checked = editor.showMask;
    if (!editor.image) return;
    const at = editor.pointer ? editor.pixelAt(...editor.pointer) : null;
    const inside = at && at[0] >= 0 && at[1] >= 0 && at[0] < editor.w && at[1] < editor.h;
    status.textContent = [inside ? `x ${at[0]}, y ${at[1]}` : null, `zoom ${Math.round(editor.scale * 100)}%`,
      editor.vertices.length ? `polygon: ${editor.vertices.length} vertices (Enter closes)` : null,
      editor.dirty ? "unsaved changes" : "saved"].filter(Boolean).join(" · ");
    // The state a test (and a curious user) reads: the view's transform and the edit history.
    Object.assign(canvas.dataset, { tool: editor.tool, radius: editor.radius, scale: editor.scale, ox: editor.ox,
      oy: editor.oy, width: editor.w, height: editor.h, vertices: JSON.stringify(editor.vertices),
      undo: editor.history.done.length, redo: editor.history.undone.length, dirty: String(editor.dirty) });
    if (kind === "state") canvas.dataset.pixels = editor.pixels;  // a pass over the mask: not on every pointer move
    if (classes.length) {
      canvas.dataset.classId = editor.value;
      if (kind === "state") canvas.dataset.classPixels = JSON.stringify(editor.classPixels());
    }
  }

  async function load(source) {
    clear(message, h("span", { class: "muted" }, "Loading…"));
    delete main.dataset.loaded;
    try {
      const photo = await fetchBitmap(image.url, "the image");
      let mask = null, said = "";
      const read = (bitmap, what, binary) => {
        if (!classes.length) return maskOf(bitmap, photo.width, photo.height, what);
        const out = classMapOf(bitmap, photo.width, photo.height, what, classes.length, binary);
        if (out.binary) {
          const c = classes[binary.as - 1];
          said = `${what} is binary (subject or background, no class): its subject starts as class ${c.id} (${c.name}).`;
        }
        return out.mask;
      };
      if (source === "current") {
        mask = read(await fetchBitmap(current.url, "the current mask"), "the current mask", null);
      } else if (source.startsWith("run:")) {
        const run = source.slice(4);
        const what = `run #${run}'s prediction`;
        mask = read(await fetchBitmap(`/api/runs/${run}/predictions/${encodeURIComponent(camera)}/${frame}.png`, what),
          what, { as: editor.value });
      }
      notice.textContent = said;
      editor.load(photo, mask);
      if (source !== "current") editor.saved = -1;  // a prediction or an empty mask is not saved yet
      clear(message);
      canvas.dataset.source = source;
      main.dataset.loaded = "true";
      show();
    } catch (err) {
      notice.textContent = "";
      clear(message, errorBox(err.message));
      main.dataset.loaded = "true";
    }
  }

  async function doSave() {
    if (saving || !editor.image) return;
    if (!editor.dirty) { clear(message, h("span", { class: "muted" }, "Nothing to save: the stored mask is this one.")); return; }
    if (editor.vertices.length >= 3) editor.closePolygon();  // a drawn polygon is part of what is saved
    saving = true;
    save.disabled = true;
    clear(message, h("span", { class: "muted" }, "Saving…"));
    try {
      // A mask uploaded alone replaces its view's ignored pixels too (docs/service.md "Ignored
      // pixels"): the view's stored ignore mask goes with the edited mask, so an edit keeps it.
      const ignoreUrl = current && current.ignore_url;
      let ignore = null;
      if (ignoreUrl) {
        const reply = await fetch(ignoreUrl, { headers: token() ? { Authorization: `Bearer ${token()}` } : {} });
        if (!reply.ok) throw new Error(`the view's ignored pixels could not be read (HTTP ${reply.status}); nothing was saved`);
        ignore = await reply.blob();
      }
      const form = new FormData();
      const name = `${camera}-${String(frame).padStart(6, "0")}`;
      form.append("files", await editor.png(), `${name}.png`);
      form.append("camera", camera);
      form.append("frame", String(frame));
      if (ignore) {
        form.append("kind", "mask");
        form.append("files", ignore, `${name}.ignore.png`);
        form.append("camera", camera);
        form.append("frame", String(frame));
        form.append("kind", "ignore");
      }
      const { data } = await request(`/api/rigs/${rigId}/masks`, { method: "POST", body: form });
      editor.markSaved();
      // What is stored now is the view's current mask: "Start from" says so (a reload starts there).
      if (![...sourceSelect.options].some((o) => o.value === "current")) sourceSelect.prepend(h("option", { value: "current" }));
      Object.assign(sourceSelect.options[0], { text: `the current mask (${editor.pixels} px, saved here)`, selected: true });
      clear(message, h("span", { class: "ok-text", id: "editor-saved", dataset: { version: data.version } },
        `Saved: ${editor.pixels} mask pixels, manifest v${data.version}. Runs launched before keep the version they were launched on.`));
      version.textContent = `manifest v${data.version}`;
      // The stored mask's URL, for a later "start from the current mask" (a failure here is no failed save).
      get(`/api/rigs/${rigId}/masks`).then((all) => { current = all.find((m) => m.camera === camera && m.frame === frame) || current; },
        () => {});
    } catch (err) {
      clear(message, errorBox(`Not saved: ${err.message}`));
    } finally {
      saving = false;
      save.disabled = false;
      show();
    }
  }

  function leaveFor(hash) {
    if (editor.dirty && !confirm("Leave this view? Its unsaved changes are lost.")) return false;
    editor.saved = editor.history.done.length;  // asked once
    editor.vertices = [];
    location.hash = hash;
    return true;
  }

  // --- wiring ---------------------------------------------------------------------------------
  classButtons.forEach((b) => b.addEventListener("click", () => { editor.setClass(Number(b.dataset.classId)); canvas.focus(); }));
  toolButtons.forEach((b) => b.addEventListener("click", () => { editor.setTool(b.dataset.tool); canvas.focus(); }));
  radius.addEventListener("change", () => editor.setRadius(Number(radius.value) || editor.radius));
  undo.addEventListener("click", () => editor.undo());
  redo.addEventListener("click", () => editor.redo());
  fit.addEventListener("click", () => editor.fit());
  actual.addEventListener("click", () => editor.actualSize());
  showMask.addEventListener("change", () => editor.toggleMask());
  helpButton.addEventListener("click", () => help.showModal());
  save.addEventListener("click", doSave);
  const here = () => editHash(rigId, cameraSelect.value, Number(frameSelect.value), runId);
  cameraSelect.addEventListener("change", () => { if (!leaveFor(here())) cameraSelect.value = camera; });
  frameSelect.addEventListener("change", () => { if (!leaveFor(here())) frameSelect.value = frame; });
  sourceSelect.addEventListener("change", () => {
    if (editor.dirty && !confirm("Start over from this mask? Unsaved changes are lost.")) return;
    load(sourceSelect.value);
  });

  const typing = (el) => el && (el.tagName === "INPUT" || el.tagName === "SELECT" || el.tagName === "TEXTAREA");
  function keydown(e) {
    if (help.open) return;  // the dialog has the keyboard (Esc closes it)
    const ctrl = e.ctrlKey || e.metaKey, key = e.key;
    if (ctrl && (key === "s" || key === "S")) { e.preventDefault(); doSave(); return; }
    if (typing(e.target)) return;
    let done = true;
    if (ctrl && (key === "z" || key === "Z")) (e.shiftKey ? editor.redo() : editor.undo());
    else if (ctrl && (key === "y" || key === "Y")) editor.redo();
    else if (ctrl || e.altKey) done = false;
    else if (key === " " && e.target.tagName !== "BUTTON") { editor.space = true; canvas.classList.add("pan-ready"); }
    else if (key === "p" || key === "P") editor.setTool("polygon");
    else if (key === "b" || key === "B") editor.setTool("brush");
    else if (key === "e" || key === "E") editor.setTool("eraser");
    else if (key === "[" || key === "{") editor.setRadius(editor.radius - (e.shiftKey ? 10 : 1));
    else if (key === "]" || key === "}") editor.setRadius(editor.radius + (e.shiftKey ? 10 : 1));
    else if (key === "Enter" && editor.vertices.length >= 3 && e.target.tagName !== "BUTTON" && e.target.tagName !== "A") editor.closePolygon(e.shiftKey);
    else if (key === "Escape") editor.cancel();
    else if (key === "Delete" || key === "Backspace") done = editor.deleteVertex();
    else if (key === "s" || key === "S") doSave();
    else if (classes.length && /^[1-9]$/.test(key)) done = editor.setClass(Number(key));
    else if (key === "0" || key === "f" || key === "F") editor.fit();
    else if (key === "1" || key === "a" || key === "A") editor.actualSize();
    else if (key === "+" || key === "=") editor.zoomAt(canvas.width / 2, canvas.height / 2, 1.25);
    else if (key === "-" || key === "_") editor.zoomAt(canvas.width / 2, canvas.height / 2, 0.8);
    else if (key === "m" || key === "M") editor.toggleMask();
    else if (key === "?") help.showModal();
    else done = false;
    if (done) e.preventDefault();
  }
  function keyup(e) {
    if (e.key === " ") { editor.space = false; canvas.classList.remove("pan-ready"); }
  }
  function beforeunload(e) { if (editor.dirty) { e.preventDefault(); e.returnValue = ""; } }
  // A link to another page of the UI (the nav, the rig's name) asks too; the router cannot wait.
  function linkClick(e) {
    const a = e.target.closest && e.target.closest("a[href^='#']");
    if (a && editor.dirty && !confirm("Leave this view? Its unsaved changes are lost.")) e.preventDefault();
  }
  document.addEventListener("click", linkClick, true);
  document.addEventListener("keydown", keydown);
  document.addEventListener("keyup", keyup);
  window.addEventListener("beforeunload", beforeunload);

  await load(initial);
  canvas.focus();
  return () => {
    editor.destroy();
    document.removeEventListener("keydown", keydown);
    document.removeEventListener("keyup", keyup);
    window.removeEventListener("beforeunload", beforeunload);
    document.removeEventListener("click", linkClick, true);
  };
}

export { editHash };
