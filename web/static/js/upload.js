// Drag-and-drop / file-picker upload of a rig's calibration, images, videos and masks: every file
// is its own request, with its own progress bar and its own error, and the others go on.
import { describe, upload } from "./api.js";
import { h } from "./dom.js";

const IMAGE = /\.(png|jpe?g)$/i;
const VIDEO = /\.(mp4|avi|mov|mkv|webm|m4v)$/i;
const CALIBRATION = /\.(json|txt|ya?ml|xml|npz|csv)$/i;
// <camera>/<frame>.png (a folder) or <camera>_<frame>.png / <camera>-<frame>.png (flat names).
const IN_FOLDER = /(?:^|\/)([^/]+)\/(\d+)\.[a-z0-9]+$/i;
const FLAT = /^(.+)[_-](\d+)\.[a-z0-9]+$/i;
const ORDER = { calibration: 0, image: 1, video: 1, mask: 2, ignore: 3 };
// masks/<camera>/<frame>.ignore.png: a view's ignored pixels, sent after its mask with kind=ignore.
const IGNORE = /(?:^|\/)([^/]+)\/(\d+)\.ignore\.png$/i;

export function pathOf(file) {
  return file.relativePath || file.webkitRelativePath || file.name;
}

// What a file is and where it goes, from its path: masks/..., images/..., a calibration, a COCO file.
export function classify(file, forced = "auto") {
  const path = pathOf(file);
  const parts = path.split("/");
  let kind = forced;
  if (kind === "auto") {
    if (parts.includes("masks")) kind = "mask";
    else if (parts.includes("images")) kind = IMAGE.test(path) ? "image" : "unknown";
    else if (VIDEO.test(path)) kind = "video";
    else if (/\.json$/i.test(path) && /coco|annotation|instances|mask/i.test(file.name)) kind = "mask";
    else if (CALIBRATION.test(path)) kind = "calibration";
    else if (IMAGE.test(path)) kind = "image";
    else kind = "unknown";
  }
  const entry = { file, path, kind, camera: null, frame: null, problem: null };
  const ignore = kind === "mask" ? path.match(IGNORE) : null;
  if (ignore) {
    Object.assign(entry, { kind: "ignore", camera: ignore[1], frame: Number(ignore[2]) });
  } else if (kind === "image" || (kind === "mask" && IMAGE.test(path))) {
    const m = path.match(IN_FOLDER) || file.name.match(FLAT);
    if (m) { entry.camera = m[1]; entry.frame = Number(m[2]); }
    else entry.problem = "cannot tell camera and frame: name it <camera>/<frame>.png or <camera>_<frame>.png";
  } else if (kind === "video") {
    entry.camera = file.name.replace(/\.[^.]+$/, "");
  } else if (kind === "unknown") {
    entry.problem = "not a calibration, image, video or mask file";
  }
  return entry;
}

// COLMAP's cameras.txt and images.txt are one calibration: they go in one request.
function pairColmap(entries) {
  const cams = entries.find((e) => e.kind === "calibration" && e.file.name === "cameras.txt");
  const imgs = entries.find((e) => e.kind === "calibration" && e.file.name === "images.txt");
  if (!cams || !imgs) return entries;
  cams.extra = [imgs.file];
  cams.path = `${cams.path} + images.txt`;
  return entries.filter((e) => e !== imgs);
}

function requestFor(rigId, entry) {
  const form = new FormData();
  for (const f of [entry.file, ...(entry.extra || [])]) form.append("files", f, f.name);
  if (entry.kind === "calibration") return [`/api/rigs/${rigId}/calibration`, form];
  if (entry.camera != null) form.append("camera", entry.camera);
  if (entry.kind === "video") return [`/api/rigs/${rigId}/videos`, form];
  if (entry.frame != null) form.append("frame", String(entry.frame));
  if (entry.kind === "ignore") form.append("kind", "ignore");
  return [`/api/rigs/${rigId}/${entry.kind === "mask" || entry.kind === "ignore" ? "masks" : "frames"}`, form];
}

// Files of a drop, folders walked (DataTransferItem.webkitGetAsEntry).
export async function droppedFiles(dataTransfer) {
  const items = [...(dataTransfer.items || [])].map((i) => i.webkitGetAsEntry && i.webkitGetAsEntry()).filter(Boolean);
  if (!items.length) return [...dataTransfer.files];
  const out = [];
  async function walk(entry, prefix) {
    if (entry.isFile) {
      const file = await new Promise((res, rej) => entry.file(res, rej));
      file.relativePath = prefix + file.name;
      out.push(file);
    } else if (entry.isDirectory) {
      const reader = entry.createReader();
      for (;;) {
        const batch = await new Promise((res, rej) => reader.readEntries(res, rej));
        if (!batch.length) break;
        for (const child of batch) await walk(child, `${prefix}${entry.name}/`);
      }
    }
  }
  for (const entry of items) await walk(entry, "");
  return out;
}

// The upload panel; onDone() runs after every batch (the rig page then refreshes).
export function uploadPanel(rigId, onDone) {
  const kind = h("select", { id: "upload-kind" },
    ["auto", "calibration", "image", "video", "mask"].map((k) => h("option", { value: k }, k === "auto" ? "detect from the path" : k)));
  const picker = h("input", { type: "file", id: "upload-files", multiple: true });
  const folder = h("input", { type: "file", id: "upload-folder", multiple: true, webkitdirectory: true });
  const rows = h("tbody", {});
  const summary = h("p", { class: "upload-summary", role: "status" });
  const zone = h("div", { class: "dropzone", id: "dropzone" },
    h("p", {}, "Drop a rig folder (rig.json, images/<camera>/<frame>.png, masks/<camera>/<frame>.png), "
      + "calibration files, videos (named <camera>.mp4), PNG masks or COCO JSON here, or choose them:"),
    h("div", { class: "pickers" },
      picker, h("label", { for: "upload-files", class: "button-like" }, "Choose files…"),
      folder, h("label", { for: "upload-folder", class: "button-like" }, "Choose a folder…"),
      h("label", { for: "upload-kind" }, "Upload as"), kind));
  for (const ev of ["dragenter", "dragover"]) zone.addEventListener(ev, (e) => { e.preventDefault(); zone.classList.add("over"); });
  zone.addEventListener("dragleave", () => zone.classList.remove("over"));
  zone.addEventListener("drop", async (e) => {
    e.preventDefault();
    zone.classList.remove("over");
    start(await droppedFiles(e.dataTransfer));
  });
  picker.addEventListener("change", () => { start([...picker.files]); picker.value = ""; });
  folder.addEventListener("change", () => { start([...folder.files]); folder.value = ""; });

  async function send(entry, row) {
    const bar = row.querySelector("progress"), status = row.querySelector(".status");
    const [path, form] = requestFor(rigId, entry);
    for (let attempt = 0; ; attempt++) {
      try {
        await upload(path, form, (f) => { bar.value = f; });
        bar.value = 1;
        status.textContent = "uploaded";
        row.classList.add("ok");
        return true;
      } catch (err) {
        // 409: another upload of this batch changed the rig at the same moment; send it again.
        if (err.status === 409 && attempt < 8) { await new Promise((r) => setTimeout(r, 100 + 150 * attempt)); continue; }
        status.textContent = describe(err.detail) || err.message;
        row.classList.add("failed");
        return false;
      }
    }
  }

  let batches = 0, allOk = 0, allFailed = 0;  // over every batch dropped or chosen on this page

  async function start(files) {
    const entries = pairColmap(files.filter((f) => !f.name.startsWith(".")).map((f) => classify(f, kind.value)))
      .sort((a, b) => (ORDER[a.kind] ?? 3) - (ORDER[b.kind] ?? 3) || a.path.localeCompare(b.path));
    const jobs = entries.map((entry) => {
      const row = h("tr", { dataset: { file: entry.path } },
        h("td", {}, entry.path), h("td", {}, entry.kind),
        h("td", {}, entry.camera ?? ""), h("td", { class: "num" }, entry.frame ?? ""),
        h("td", {}, h("progress", { max: 1, value: 0, "aria-label": `progress of ${entry.path}` })),
        h("td", { class: "status" }, entry.problem || "waiting"));
      rows.append(row);
      return { entry, row };
    });
    let ok = 0, failed = 0;
    const tally = () => { summary.textContent = `${ok} uploaded, ${failed} failed, ${jobs.length - ok - failed} to go`; };
    tally();
    // Calibration first (frames need cameras), then images and videos, then masks (they need images);
    // within a group two at a time.
    for (const group of [0, 1, 2, 3]) {
      const queue = jobs.filter((j) => (ORDER[j.entry.kind] ?? 3) === group);
      const worker = async () => {
        for (let job = queue.shift(); job; job = queue.shift()) {
          if (job.entry.problem) { job.row.classList.add("failed"); failed++; tally(); continue; }
          job.row.querySelector(".status").textContent = "uploading";
          (await send(job.entry, job.row)) ? ok++ : failed++;
          tally();
        }
      };
      await Promise.all([worker(), worker()]);
      if (group === 0 && queue.length === 0 && jobs.some((j) => j.entry.kind === "calibration")) await onDone();
    }
    // The table keeps every batch's rows; the summary names this batch and, after the first, the
    // whole table, so "done: 1 uploaded" under six uploaded rows reads as what it is.
    batches += 1; allOk += ok; allFailed += failed;
    summary.textContent = `done: ${ok} uploaded, ${failed} failed`
      + (batches > 1 ? ` (${allOk} uploaded, ${allFailed} failed in ${batches} batches)` : "");
    await onDone();
  }

  return h("section", { class: "upload", "aria-labelledby": "upload-title" },
    h("h2", { id: "upload-title" }, "Upload"), zone, summary,
    h("div", { class: "uploads-scroll" }, h("table", { class: "table uploads" },
      h("thead", {}, h("tr", {}, ["File", "As", "Camera", "Frame", "Progress", "Result"].map((t) => h("th", { scope: "col" }, t)))),
      rows)));
}
