// #/runs/:id: one run: state, loss and metric curves (other runs of its comparison can be overlaid),
// the log tail, downloads, and its recording in the rerun web viewer bundled with the rerun-sdk.
import { get } from "../api.js";
import { clear, errorBox, fmt, h, keepFocus } from "../dom.js";
import { PALETTE, lineChart } from "../svg.js";
import { runActions } from "./comparison.js";
import { isFinal } from "../states.js";
import { fixFromRunLink } from "../editor/links.js";
import { labelNextPanel } from "../suggest.js";

const POLL_MS = 2000;

// The run's recording as a short-lived signed link (run.recording_url: no token in it), made
// absolute for the viewer and the desktop command; refreshed before it expires.
const LINK_REFRESH_MS = { min: 30_000, max: 600_000 };

function recordingUrl(run) {
  return `${location.origin}${run.recording_url}`;
}

function refreshDelay(run) {
  const expires = Number(new URL(run.recording_url, location.origin).searchParams.get("exp")) * 1000;
  return Math.min(LINK_REFRESH_MS.max, Math.max(LINK_REFRESH_MS.min, (expires - Date.now()) / 2));
}

// Curves of one group of metrics (loss/* or metric/*) for the run and the runs overlaid on it.
function chartOf(prefix, title, yLabel, runs, metricsById, mainId, iterations) {
  const series = [];
  let i = 0;
  for (const run of runs) {
    const m = metricsById.get(run.id);
    if (!m) continue;
    // metric/views counts evaluation views, not a score: it would flatten the other curves.
    for (const s of m.series.filter((x) => x.name.startsWith(prefix) && x.name !== "metric/views")) {
      const other = run.id !== mainId;
      series.push({ name: other ? `#${run.id} ${s.name}` : s.name, color: PALETTE[i++ % PALETTE.length],
        dashed: other, opacity: other ? 0.7 : 1, points: s.iteration.map((x, k) => [x, s.value[k]]) });
    }
  }
  return lineChart(series, { title, xLabel: "iteration", yLabel, width: 560, height: 280, xMin: 0, xMax: iterations });
}

// The labeling tools' formats of GET /api/runs/{id}/predictions (server/api/routes/runs.py).
const EXPORTS = [
  ["cvat", "CVAT (CVAT for images 1.1 XML, masks)", ".xml"],
  ["labelstudio", "Label Studio (tasks with brush pre-annotations)", ".json"],
  ["coco-rle", "COCO (RLE)", ".json"],
  ["coco-polygons", "COCO (polygons)", ".json"],
];

export async function runPage(main, id) {
  let run = await get(`/api/runs/${id}`);
  const others = run.comparison_id
    ? (await get(`/api/runs?comparison=${run.comparison_id}&limit=1000`)).runs.filter((r) => r.id !== id) : [];
  const head = h("div", {}), charts = h("div", { class: "charts", id: "run-charts" });
  const log = h("pre", { class: "log", id: "run-log", tabindex: "0", "aria-label": "log tail" });
  const overlay = h("select", { id: "overlay-runs", multiple: true, size: Math.min(6, Math.max(2, others.length)) },
    others.map((r) => h("option", { value: r.id }, `#${r.id} ${r.method} L${r.labeled} (${r.state})`)));
  // Filled while the run runs on a server started with --live (run.live_url): the viewer connects
  // to rerun's gRPC proxy and receives each iteration as the worker logs it.
  const live = h("div", { id: "live-view" });
  const openViewer = h("a", { class: "button-like", id: "open-viewer", target: "_blank" }, "Open in viewer");
  const desktop = h("input", { id: "desktop-command", class: "command", readonly: true, size: 60 });
  const recordingDownload = h("a", { download: `run-${id}.rrd` }, "recording (.rrd)");
  function showLinks(r) {
    const rrd = recordingUrl(r);
    openViewer.href = `/viewer/?url=${encodeURIComponent(rrd)}`;
    desktop.value = `rerun ${rrd}`;
    recordingDownload.href = r.recording_url;
  }
  showLinks(run);
  // Predictions for a labeling tool's correction round (docs/labeling.md): the label's name and
  // each image's name as the tool knows them go into the query; the server checks both (422).
  const toolCategory = h("input", { id: "export-category", value: "subject", size: 16 });
  const toolPattern = h("input", { id: "export-pattern", value: "{camera}/{frame}.png", size: 32 });
  const toolLinks = EXPORTS.map(([format, label, suffix]) =>
    [format, h("a", { id: `export-${format}`, download: `run-${id}-predictions-${format}${suffix}` }, label)]);
  function showToolLinks() {
    for (const [format, link] of toolLinks) {
      const query = new URLSearchParams({ format, category: toolCategory.value, name_pattern: toolPattern.value });
      link.href = `/api/runs/${id}/predictions?${query}`;
    }
  }
  toolCategory.addEventListener("input", showToolLinks);
  toolPattern.addEventListener("input", showToolLinks);
  showToolLinks();
  const toolExports = h("div", { class: "tool-exports" },
    h("h3", {}, "Predictions for a labeling tool (pre-annotations)"),
    h("p", {}, h("label", { for: "export-category" }, "Label: "), toolCategory, " ",
      h("label", { for: "export-pattern" }, "Image names: "), toolPattern,
      h("span", { class: "hint" }, " ({camera}, {frame} six digits or {frame:04d}; as the tool names the images)")),
    h("ul", { class: "downloads" }, toolLinks.map(([, link]) => h("li", {}, link))));
  const downloads = h("section", { "aria-labelledby": "downloads-title" }, h("h2", { id: "downloads-title" }, "Recording and downloads"),
    h("p", {}, openViewer, " the rerun web viewer shipped with the installed rerun-sdk (also while the run goes)."),
    live,
    h("p", {}, h("label", { for: "desktop-command" }, "Desktop viewer: "), desktop,
      h("span", { class: "hint" }, " (the link is valid for a while; this page renews it)")),
    h("ul", { class: "downloads" },
      h("li", {}, recordingDownload),
      h("li", {}, h("a", { href: `/api/runs/${id}/checkpoint`, download: "" }, "checkpoint (.pt)")),
      h("li", {}, h("a", { href: `/api/runs/${id}/predictions`, download: "" }, "predicted masks (PNG in a zip)")),
      h("li", {}, h("a", { href: `/api/runs/${id}/predictions?format=coco`, download: `run-${id}-predictions.json` }, "predicted masks (COCO RLE JSON)")),
      h("li", {}, fixFromRunLink(run))),
    toolExports);
  main.append(head,
    h("section", { "aria-labelledby": "curves-title" }, h("h2", { id: "curves-title" }, "Curves"),
      others.length ? h("p", { class: "overlay-pick" }, h("label", { for: "overlay-runs" }, "Overlay runs (dashed): "), overlay) : null,
      charts),
    h("section", { "aria-labelledby": "log-title" }, h("h2", { id: "log-title" }, "Log tail"), log),
    downloads);
  // Label next (suggest.js): once the run is final, what its model suggests labeling.
  const labelNext = labelNextPanel(async () => [run]);
  let labelNextLoaded = false;
  main.append(labelNext.section);

  const cache = new Map();
  let timer = null, linkTimer = null, stopped = false;
  async function renewLinks() {
    let fresh = run;
    try {
      fresh = await get(`/api/runs/${id}`);
      showLinks(fresh);
    } catch (_) { /* the links stay; the next renewal tries again */ }
    if (!stopped) linkTimer = setTimeout(renewLinks, refreshDelay(fresh));
  }
  linkTimer = setTimeout(renewLinks, refreshDelay(run));
  async function metricsOf(r, force) {
    if (!force && cache.has(r.id)) return cache.get(r.id);
    const m = await get(`/api/runs/${r.id}/metrics?max_points=500`);
    cache.set(r.id, m);
    return m;
  }
  async function tick() {
    try {
      run = await get(`/api/runs/${id}`);
      const picked = [...overlay.selectedOptions].map((o) => others.find((r) => r.id === Number(o.value)));
      const shown = [run, ...picked];
      const metrics = new Map(await Promise.all(shown.map(async (r) => [r.id, await metricsOf(r, r.id === id && !isFinal(run.state) || !cache.has(r.id))])));
      const overall = (run.result && run.result.metrics) || {};
      // The head is redrawn only when the run moved (a keyboard user's focus stays on its buttons).
      const shows = JSON.stringify([run.state, run.attempt, run.lease_owner, run.error, overall]);
      if (head.dataset.shows !== shows) {
        head.dataset.shows = shows;
        keepFocus(head, () => clear(head, h("h1", {}, `Run #${id}: ${run.method}, ${run.labeled} labeled`),
          h("p", { class: "facts" }, h("span", { class: `state ${run.state}`, id: "run-state" }, run.state),
            ` attempt ${run.attempt} · labeled ${run.labeled_cameras.join(", ")} · ${run.spec.preset} preset, `
            + `${run.spec.iterations} iterations, input ${run.spec.input_size}, λ_S ${run.spec.lambda_s}, λ_P ${run.spec.lambda_p}, seed ${run.spec.seed}`
            + (run.lease_owner != null ? ` · worker ${run.lease_owner}` : ""),
            run.comparison_id ? [" · ", h("a", { href: `#/comparisons/${run.comparison_id}` }, `comparison ${run.comparison_id}`)] : null),
          h("p", {}, `IoU ${fmt(overall.iou)} · pixel accuracy ${fmt(overall.pixel_acc)}`, " ", runActions(run, poke)),
          run.error ? errorBox(run.error) : null));
      }
      if (live.dataset.url !== (run.live_url || "")) {
        live.dataset.url = run.live_url || "";
        keepFocus(live, () => clear(live, run.live_url ? [
          h("p", {}, h("a", { class: "button-like", id: "watch-live", href: `/viewer/?url=${encodeURIComponent(run.live_url)}`,
            target: "_blank" }, "Watch live"), " the same viewer, connected to the server's live stream: "
            + "iterations arrive as the worker logs them (every run streaming now, this one among them)."),
          h("p", {}, h("label", { for: "live-command" }, "Desktop viewer, live: "),
            h("input", { id: "live-command", class: "command", readonly: true, value: `rerun ${run.live_url}`, size: 60 }))] : []));
      }
      clear(charts, chartOf("loss/", "Losses", "loss", shown, metrics, id, run.spec.iterations),
        chartOf("metric/", "Metrics of the evaluation views", "value", shown, metrics, id, run.spec.iterations));
      log.textContent = (await get(`/api/runs/${id}/log`)) || "(no log yet)";
      log.scrollTop = log.scrollHeight;
      if (isFinal(run.state) && !labelNextLoaded) { labelNextLoaded = true; labelNext.load(); }
      main.dataset.loaded = "true";
      if (!stopped && !isFinal(run.state)) timer = setTimeout(tick, POLL_MS);
    } catch (err) {
      head.dataset.shows = "";  // redrawn (without this message) once an update works again
      head.append(errorBox(`Could not update: ${err.message}`));
      // As the comparison page does: a failed update (a restarting server) is tried again, slower.
      if (!stopped) timer = setTimeout(tick, POLL_MS * 2);
    }
  }
  function poke() { clearTimeout(timer); tick(); }
  overlay.addEventListener("change", poke);
  await tick();
  return () => { stopped = true; clearTimeout(timer); clearTimeout(linkTimer); };
}
