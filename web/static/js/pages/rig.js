// #/rigs/:id: the rig's summary, camera layout, uploads, frames x cameras grid and calibration check.
import { get, request, setImage } from "../api.js";
import { clear, errorBox, field, fmt, h } from "../dom.js";
import { cameraLayout } from "../svg.js";
import { uploadPanel } from "../upload.js";
import { editLink } from "../editor/links.js";
import { labelNextPanel, rigRuns } from "../suggest.js";

async function allFrames(rigId) {
  const out = [];
  for (let offset = 0; ; offset += 1000) {
    const page = await get(`/api/rigs/${rigId}/frames?offset=${offset}&limit=1000`);
    out.push(...page);
    if (page.length < 1000) return out;
  }
}

// A mask image's nonzero pixels at width x height, one 0/1 per pixel (drawn off screen). A class
// map (classMap: a rig of several classes, gray values 0..K) gives each pixel's class id instead,
// scaled by nearest neighbour so that no id is blended into another.
async function maskPixels(url, width, height, classMap = false) {
  const mask = new Image();
  await setImage(mask, url);
  await mask.decode();
  const ctx = Object.assign(document.createElement("canvas"), { width, height }).getContext("2d");
  if (classMap) ctx.imageSmoothingEnabled = false;
  ctx.drawImage(mask, 0, 0, width, height);
  const rgba = ctx.getImageData(0, 0, width, height).data;
  const on = new Uint8Array(width * height);
  for (let i = 0; i < on.length; i += 1) {
    on[i] = classMap ? rgba[4 * i] : (rgba[4 * i] + rgba[4 * i + 1] + rgba[4 * i + 2] > 0 ? 1 : 0);
  }
  return on;
}

// "#rrggbb" -> [r, g, b] (the class colours come from the API: GET /api/rigs/{id} classes).
const rgbOf = (hex) => [1, 3, 5].map((k) => parseInt(hex.slice(k, k + 2), 16));

// The rig's classes, each in its colour: the legend of the overlays (none for one class).
function classLegend(classes) {
  if (!classes.length) return null;
  return h("ul", { class: "class-legend", "aria-label": "mask classes" }, classes.map((c) =>
    h("li", { dataset: { classId: c.id } }, h("span", { class: "swatch", style: `background:${c.color}` }), ` ${c.name}`)));
}

// Mask over thumbnail: the mask's nonzero pixels in translucent red; its ignored pixels (no loss
// or metric counts them: docs/service.md "Ignored pixels") hatched in grey over everything.
// Several classes: each in its colour, its outline opaque and its inside light, so that where
// two subjects touch the border between them reads at thumbnail size and the image shows
// through. data-drawn is set once the overlay is complete.
const CLASS_INSIDE_ALPHA = 100;

// Whether pixel i's class differs from one of its 4 neighbours' (or it lies on the image's edge).
function onOutline(labels, i, width, height) {
  const x = i % width, y = (i - x) / width, v = labels[i];
  return x === 0 || y === 0 || x === width - 1 || y === height - 1
    || labels[i - 1] !== v || labels[i + 1] !== v || labels[i - width] !== v || labels[i + width] !== v;
}

async function overlay(canvas, img, maskUrl, ignoreUrl, classes = []) {
  const [width, height] = [img.naturalWidth, img.naturalHeight];
  const subject = await maskPixels(maskUrl, width, height, classes.length > 0);
  const colours = classes.map((c) => rgbOf(c.color));
  const ignored = ignoreUrl ? await maskPixels(ignoreUrl, width, height) : null;
  Object.assign(canvas, { width, height });
  const ctx = canvas.getContext("2d");
  const data = ctx.createImageData(width, height);
  for (let i = 0; i < subject.length; i += 1) {
    const x = i % width, y = Math.floor(i / width);
    if (ignored && ignored[i]) data.data.set((x + y) % 6 < 3 ? [200, 200, 200, 200] : [70, 70, 70, 120], 4 * i);
    else if (subject[i] && colours.length) {
      const colour = colours[subject[i] - 1];
      const alpha = onOutline(subject, i, width, height) ? 255 : CLASS_INSIDE_ALPHA;
      data.data.set(colour ? [...colour, alpha] : [255, 255, 255, 200], 4 * i);
    } else if (subject[i]) data.data.set([255, 40, 20, 120], 4 * i);
  }
  ctx.putImageData(data, 0, 0);
  canvas.dataset.drawn = "1";
}

function frameGrid(frames, masks, cameras, showMasks, rigId, classes = []) {
  if (!frames.length) return h("p", { class: "muted" }, "No frames yet: upload images or videos.");
  const names = cameras.length ? cameras.map((c) => c.name)
    : [...new Set(frames.flatMap((f) => f.images.map((i) => i.camera)))];
  const masked = new Map(masks.map((m) => [`${m.camera}/${m.frame}`, m]));
  const body = frames.map((f) => {
    const byCam = new Map(f.images.map((i) => [i.camera, i]));
    return h("tr", {}, h("th", { scope: "row" }, String(f.frame).padStart(6, "0")), names.map((name) => {
      const image = byCam.get(name);
      const mask = masked.get(`${name}/${f.frame}`);
      if (!image) return h("td", { class: "missing" }, h("span", { class: "muted" }, "no image"));
      const img = h("img", { alt: `${name} frame ${f.frame}${mask ? ", has a mask" : ""}`, loading: "lazy", width: 96 });
      const cell = h("td", { class: mask ? "view masked" : "view", dataset: { camera: name, frame: f.frame } },
        h("a", { href: image.url, target: "_blank", class: "thumb", "aria-label": `open the ${name} image of frame ${f.frame}` }, img),
        mask ? h("span", { class: "badge", title: `${mask.pixels} mask pixels (${mask.source})`
          + (mask.ignore_pixels ? `, ${mask.ignore_pixels} ignored pixels (hatched grey)` : "") },
          mask.ignore_pixels ? "mask + ignored" : "mask") : null,
        editLink(rigId, name, f.frame, mask));
      setImage(img, image.thumbnail_url);
      if (mask && showMasks) {
        const canvas = h("canvas", { class: "overlay", "aria-hidden": "true" });
        cell.querySelector(".thumb").append(canvas);
        img.addEventListener("load", () => overlay(canvas, img, mask.url, mask.ignore_url, classes)
          .catch(() => canvas.remove()),
          { once: true });
      }
      return cell;
    }));
  });
  return h("div", { class: "grid-scroll" }, h("table", { class: "frames" },
    h("caption", {}, `${frames.length} frame(s) x ${names.length} camera(s); ${masks.length} view(s) with a mask`),
    h("thead", {}, h("tr", {}, h("th", { scope: "col" }, "frame"), names.map((n) => h("th", { scope: "col" }, n)))),
    h("tbody", {}, body)));
}

function checkSection(rigId, cameras) {
  const out = h("div", { id: "check-result" });
  const button = h("button", { type: "button", id: "run-check" }, "Run the check");
  const section = h("section", { "aria-labelledby": "check-title" },
    h("h2", { id: "check-title" }, "Calibration and mask check"),
    h("p", { class: "hint" }, "For each view with a mask: how much of the mask the visual hull of the other masks covers "
      + "(a bad calibration or mask leaves it uncovered), and which source view carves it most."),
    button, out);
  let timer = null;
  async function poll() {
    try {
      const { status, data } = await request(`/api/rigs/${rigId}/check`);
      if (status === 202 || data.state === "queued" || data.state === "running") {
        clear(out, h("p", { role: "status" }, `Checking: ${data.done} of ${data.total} views…`),
          h("progress", { max: data.total || 1, value: data.done, "aria-label": "check progress" }));
        timer = setTimeout(poll, 1000);
        return;
      }
      if (data.state === "failed") { clear(out, errorBox(`The check failed: ${data.error}`)); return; }
      renderCheck(out, rigId, data, cameras);
    } catch (err) {
      clear(out, errorBox(err.message));
    }
  }
  button.addEventListener("click", () => { clearTimeout(timer); poll(); });
  return { section, stop: () => clearTimeout(timer), start: poll };
}

function renderCheck(out, rigId, check, cameras) {
  const views = check.views || [];
  const scored = views.filter((v) => v.cover != null);
  const worst = scored.reduce((a, v) => (a == null || v.cover < a.cover ? v : a), null);
  const rows = views.map((v) => h("tr", { class: v.passed ? "" : "bad", dataset: { camera: v.camera } },
    h("th", { scope: "row" }, v.camera), h("td", { class: "num" }, v.mask_pixels),
    h("td", { class: "num" }, fmt(v.cover)), h("td", { class: "num" }, fmt(v.excess)),
    h("td", {}, v.passed ? "✓ pass" : "✗ fail"), h("td", {}, v.verdict),
    h("td", {}, v.culprit || "–"), h("td", { class: "num" }, fmt(v.cover_without_culprit))));
  const select = h("select", {}, (cameras.length ? cameras.map((c) => c.name) : views.map((v) => v.camera))
    .map((n) => h("option", { value: n, selected: worst && n === worst.camera }, n)));
  const img = h("img", { class: "hull", alt: "" });
  const showHull = () => {
    img.alt = `visual hull of the other masks seen from ${select.value}, frame ${check.frame}`;
    setImage(img, `/api/rigs/${rigId}/frames/${check.frame}/hull?target=${encodeURIComponent(select.value)}&size=360`);
  };
  select.addEventListener("change", showHull);
  clear(out,
    h("p", { class: check.passed ? "ok-text" : "error" },
      `${check.passed ? "Every view passes" : "Some views fail"} (frame ${check.frame}, threshold ${fmt(check.threshold, 2)}, manifest v${check.manifest.version}).`),
    worst ? h("p", { id: "worst-view" }, "Worst view: ", h("strong", {}, worst.camera), ` (cover ${fmt(worst.cover)})`,
      worst.culprit ? [", carved most by ", h("strong", {}, worst.culprit),
        ` (cover ${fmt(worst.cover_without_culprit)} without it)`] : "", ".") : null,
    h("table", { class: "table", id: "check-table" },
      h("thead", {}, h("tr", {}, ["Camera", "Mask px", "Cover", "Excess", "Passed", "Verdict", "Carves most", "Cover without it"]
        .map((t) => h("th", { scope: "col" }, t)))),
      h("tbody", {}, rows)),
    h("div", { class: "hull-view" }, field("hull-camera", "Hull seen from camera", select), img));
  showHull();
}

export async function rigPage(main, rigId) {
  const head = h("div", {}), layout = h("div", { class: "layout-box" }), grid = h("div", {});
  const maskToggle = h("input", { type: "checkbox", id: "show-masks", checked: true });
  let cameras = [];
  const check = checkSection(rigId, cameras);
  const labelNext = labelNextPanel(() => rigRuns(rigId));  // suggest.js: refreshed with the rig
  async function refresh() {
    const [rig, cams, frames, masks] = await Promise.all([get(`/api/rigs/${rigId}`), get(`/api/rigs/${rigId}/cameras`),
      allFrames(rigId), get(`/api/rigs/${rigId}/masks`)]);
    cameras.splice(0, cameras.length, ...cams);
    document.title = `${rig.name} · crossview`;
    clear(head, h("h1", {}, `Rig ${rig.name}`),
      h("p", { class: "facts" }, `${rig.cameras} cameras · ${rig.frames} frames · ${rig.images} images · ${rig.masks} masks · `
        + `manifest v${rig.manifest.version} (${rig.manifest.hash.slice(0, 12)})`,
      rig.roi ? ` · ROI [${rig.roi.min.map((v) => fmt(v, 2))}] – [${rig.roi.max.map((v) => fmt(v, 2))}]` : " · no ROI yet"),
      h("p", {}, h("a", { class: "button-like", href: `#/compare/new?rig=${rig.id}` }, "Launch a comparison on this rig")));
    clear(layout, cameraLayout(cams, rig.roi));
    const classes = rig.classes || [];
    clear(grid, classLegend(classes), frameGrid(frames, masks, cams, maskToggle.checked, rigId, classes));
    labelNext.load();
    return rig;
  }
  maskToggle.addEventListener("change", () => refresh());
  main.append(head,
    h("div", { class: "two-col" },
      h("section", { "aria-labelledby": "layout-title" }, h("h2", { id: "layout-title" }, "Camera layout"), layout),
      uploadPanel(rigId, async () => { const rig = await refresh(); if (rig.masks > 0) check.start(); })),
    h("section", { "aria-labelledby": "frames-title" }, h("h2", { id: "frames-title" }, "Frames x cameras"),
      h("p", {}, maskToggle, h("label", { for: "show-masks" }, " show mask overlays")), grid),
    labelNext.section,
    check.section);
  try {
    const rig = await refresh();
    if (rig.masks > 0) check.start();
  } catch (err) {
    main.append(errorBox(err.message));
  }
  return check.stop;
}
