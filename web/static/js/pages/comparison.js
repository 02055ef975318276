// #/comparisons and #/comparisons/:id: the live runs table (polled, rows updated in place), the
// paper's Table 1 with the best per column marked, its IoU / pixel accuracy plot, and the curves of
// every run overlaid, a colour per method.
import { allPages, get, post } from "../api.js";
import { clear, duration, errorBox, fmt, h } from "../dom.js";
import { colorFor, lineChart } from "../svg.js";

const POLL_MS = 1500;
const FINISHED = new Set(["succeeded", "failed", "cancelled"]);

export async function comparisonsPage(main) {
  const page = await get("/api/comparisons?limit=200");
  main.append(h("h1", {}, "Comparisons"),
    h("p", {}, h("a", { class: "button-like", href: "#/compare/new" }, "New comparison")));
  if (!page.comparisons.length) { main.append(h("p", { class: "muted" }, "No comparison yet.")); return; }
  main.append(h("table", { class: "table" },
    h("thead", {}, h("tr", {}, ["Comparison", "Rig", "Methods", "Labeled", "Runs", "Created"].map((t) => h("th", { scope: "col" }, t)))),
    h("tbody", {}, page.comparisons.map((c) => h("tr", {},
      h("td", {}, h("a", { href: `#/comparisons/${c.id}` }, c.name || `comparison ${c.id}`)),
      h("td", {}, h("a", { href: `#/rigs/${c.rig_id}` }, `rig ${c.rig_id}`)),
      h("td", {}, c.methods.join(", ")), h("td", {}, c.labeled.join(", ")),
      h("td", {}, Object.entries(c.states).map(([s, n]) => `${n} ${s}`).join(", ")),
      h("td", {}, new Date(c.created_at).toLocaleString()))))));
}

// Progress of a run that is going: its last iteration and losses (one bucket = the last point).
export async function liveProgress(run) {
  const m = await get(`/api/runs/${run.id}/metrics?names=loss/total,metric/iou&max_points=1`);
  const last = (name) => m.series.find((s) => s.name === name);
  const loss = last("loss/total"), iou = last("metric/iou");
  return { iteration: loss ? loss.iteration.at(-1) : 0, loss: loss ? loss.value.at(-1) : null,
    iou: iou ? iou.value.at(-1) : null };
}

export function runActions(run, onChange) {
  const out = [];
  if (run.state === "queued" || run.state === "running") {
    out.push(h("button", { type: "button", class: "small", "aria-label": `Cancel run ${run.id}`,
      onclick: async (e) => { e.target.disabled = true; try { await post(`/api/runs/${run.id}/cancel`); } catch (err) { alert(err.message); } onChange(); } }, "Cancel"));
  }
  if (run.state === "failed" || run.state === "cancelled") {
    out.push(h("button", { type: "button", class: "small", "aria-label": `Retry run ${run.id}`,
      onclick: async (e) => { e.target.disabled = true; try { await post(`/api/runs/${run.id}/retry`); } catch (err) { alert(err.message); } onChange(); } }, "Retry"));
  }
  return out;
}

function runRow(run, iterations, live) {
  const it = run.state === "succeeded" ? iterations : live?.iteration ?? 0;
  const fraction = iterations ? Math.min(1, it / iterations) : 0;
  let eta = null;
  if (run.state === "running" && run.started_at && it > 0) {
    const elapsed = (Date.now() - new Date(run.started_at).getTime()) / 1000;
    eta = (elapsed / it) * (iterations - it);
  }
  const iou = run.iou ?? live?.iou;
  return [
    h("td", {}, h("a", { href: `#/runs/${run.id}` }, `#${run.id}`)),
    h("td", {}, run.method), h("td", { class: "num" }, run.labeled),
    h("td", {}, h("span", { class: `state ${run.state}` }, run.state), run.attempt > 1 ? h("span", { class: "muted" }, ` (attempt ${run.attempt})`) : null),
    h("td", {}, h("progress", { max: 1, value: fraction, "aria-label": `run ${run.id} progress` }), ` ${Math.round(fraction * 100)}%`),
    h("td", { class: "num" }, `${it} / ${iterations}`),
    h("td", { class: "num" }, run.state === "running" ? duration(eta) : "–"),
    h("td", { class: "num" }, fmt(live?.loss)),
    h("td", { class: "num" }, fmt(iou)),
    h("td", {}, live?.worker ?? (run.lease_owner != null ? `worker ${run.lease_owner}` : "–")),
    h("td", {}),
  ];
}

// Table 1: methods down, labeled counts across, IoU and pixel accuracy; best per column in bold.
function resultsTable(results) {
  const best = (key, j) => {
    const vals = results.rows.map((r) => r[key][j]).filter((v) => v != null);
    return vals.length ? Math.max(...vals) : null;
  };
  const cell = (row, key, j) => {
    const v = row[key][j];
    const isBest = v != null && v === best(key, j);
    return h("td", { class: `num${isBest ? " best" : ""}`, title: isBest ? "best in this column" : null },
      fmt(v), isBest ? h("span", { class: "sr-only" }, " (best)") : null, isBest ? " ★" : null);
  };
  return h("table", { class: "table results", id: "results-table" },
    h("caption", {}, results.complete ? "Table 1: every cell done" : "Table 1: filling in as runs succeed"),
    h("thead", {},
      h("tr", {}, h("th", { rowspan: 2, scope: "col" }, "Method"),
        h("th", { colspan: results.labeled.length, scope: "colgroup" }, "IoU"),
        h("th", { colspan: results.labeled.length, scope: "colgroup" }, "Pixel accuracy")),
      h("tr", {}, [...results.labeled, ...results.labeled].map((k) => h("th", { scope: "col" }, `${k} labeled`)))),
    h("tbody", {}, results.rows.map((row) => h("tr", { dataset: { method: row.method } },
      h("th", { scope: "row" }, row.method),
      results.labeled.map((_, j) => cell(row, "iou", j)),
      results.labeled.map((_, j) => cell(row, "pixel_acc", j))))));
}

function resultsPlot(results) {
  const series = (key) => results.rows.map((row) => ({ name: row.method,
    points: results.labeled.map((k, j) => [k, row[key][j]]) }));
  const opts = { width: 460, height: 260, xLabel: "labeled views", markers: true, xTicks: results.labeled };
  return h("div", { class: "charts", id: "results-plot" },
    lineChart(series("iou"), { ...opts, title: "IoU vs labeled views", yLabel: "IoU" }),
    lineChart(series("pixel_acc"), { ...opts, title: "Pixel accuracy vs labeled views", yLabel: "pixel accuracy" }));
}

// Curves of every run, a colour per method: the legend has one entry per method.
function curves(runs, metrics, iterations) {
  const loss = [], iou = [];
  for (const run of runs) {
    const m = metrics.get(run.id);
    if (!m) continue;
    const color = colorFor(run.method);
    for (const [name, out] of [["loss/total", loss], ["metric/iou", iou]]) {
      const s = m.series.find((x) => x.name === name);
      if (s) out.push({ name: `#${run.id} ${run.method}`, legend: run.method, color, opacity: 0.85,
        points: s.iteration.map((x, i) => [x, s.value[i]]) });
    }
  }
  return h("div", { class: "charts", id: "curves" },
    lineChart(loss, { title: "Total loss", xLabel: "iteration", yLabel: "loss", width: 560, xMin: 0, xMax: iterations }),
    lineChart(iou, { title: "IoU of the evaluation views", xLabel: "iteration", yLabel: "IoU", width: 560, xMin: 0, xMax: iterations }));
}

export async function comparisonPage(main, id) {
  const comparison = await get(`/api/comparisons/${id}`);
  const iterations = comparison.base_spec.iterations ?? 2000;
  const head = h("div", {}), tbody = h("tbody", {}), status = h("p", { role: "status", id: "runs-status" });
  const results = h("section", { "aria-labelledby": "results-title" }, h("h2", { id: "results-title" }, "Results"));
  const resultsBody = h("div", {});
  const curveBox = h("div", {});
  results.append(resultsBody, h("p", {}, h("a", { href: `/api/comparisons/${id}/results.png`, target: "_blank" }, "results.png"),
    " · ", h("a", { href: `/api/comparisons/${id}/results`, target: "_blank" }, "results JSON")));
  clear(head, h("h1", {}, comparison.name || `Comparison ${id}`),
    h("p", { class: "facts" }, `rig `, h("a", { href: `#/rigs/${comparison.rig_id}` }, `#${comparison.rig_id}`),
      ` (manifest v${comparison.manifest_version}) · methods ${comparison.methods.join(", ")} · labeled ${comparison.labeled.join(", ")} · `
      + `${comparison.base_spec.preset ?? "small"} preset, ${iterations} iterations`));
  main.append(head,
    h("section", { "aria-labelledby": "runs-title" }, h("h2", { id: "runs-title" }, "Runs"), status,
      h("div", { class: "grid-scroll" }, h("table", { class: "table runs", id: "runs-table" },
        h("thead", {}, h("tr", {}, ["Run", "Method", "Labeled", "Status", "Progress", "Iteration", "ETA", "Loss", "IoU", "Worker", "Actions"]
          .map((t) => h("th", { scope: "col" }, t)))),
        tbody))),
    results,
    h("section", { "aria-labelledby": "curves-title" }, h("h2", { id: "curves-title" }, "Curves"), curveBox));

  const rows = new Map();        // run id -> <tr>, updated in place
  const finishedMetrics = new Map(); // run id -> metrics of a finished run (they no longer change)
  let timer = null, stopped = false, lastResultsKey = "";
  async function tick() {
    try {
      const started = performance.now();
      const runs = await allPages(`/api/runs?comparison=${id}`, "runs", 1000);
      const going = runs.filter((r) => r.state === "running");
      const live = new Map(await Promise.all(going.map(async (r) => {
        const [progress, full] = await Promise.all([liveProgress(r), get(`/api/runs/${r.id}`)]);
        return [r.id, { ...progress, worker: full.lease_owner != null ? `worker ${full.lease_owner}` : null }];
      })));
      const metrics = new Map(finishedMetrics);
      await Promise.all(runs.filter((r) => r.state !== "queued" && !finishedMetrics.has(r.id)).map(async (r) => {
        const m = await get(`/api/runs/${r.id}/metrics?names=loss/total,metric/iou&max_points=300`);
        metrics.set(r.id, m);
        if (FINISHED.has(r.state)) finishedMetrics.set(r.id, m);
      }));
      const key = runs.map((r) => `${r.id}:${r.state}`).join(",");
      const table = key !== lastResultsKey ? await get(`/api/comparisons/${id}/results`) : null;
      const fetched = performance.now();
      const fragment = document.createDocumentFragment();
      for (const run of runs) {
        let tr = rows.get(run.id);
        if (!tr) { tr = h("tr", { dataset: { run: run.id } }); rows.set(run.id, tr); }
        tr.dataset.state = run.state;
        // A finished run's last loss comes from its curve (the summary carries only IoU and accuracy).
        const curve = metrics.get(run.id)?.series.find((x) => x.name === "loss/total");
        const cells = runRow(run, iterations, live.get(run.id) ?? (curve ? { loss: curve.value.at(-1) } : undefined));
        cells.at(-1).replaceChildren(...runActions(run, poke));
        tr.replaceChildren(...cells);
        fragment.append(tr);
      }
      tbody.replaceChildren(fragment);
      const counts = {};
      for (const r of runs) counts[r.state] = (counts[r.state] || 0) + 1;
      status.textContent = `${runs.length} runs: ${Object.entries(counts).map(([s, n]) => `${n} ${s}`).join(", ")} · updated ${new Date().toLocaleTimeString()}`;
      if (table) {
        clear(resultsBody, h("div", { class: "wide-scroll" }, resultsTable(table)), resultsPlot(table));
        lastResultsKey = key;
      }
      clear(curveBox, curves(runs, metrics, iterations));
      // For the browser test: how long drawing (not fetching) the table and charts took.
      window.__crossviewRender = { runs: runs.length, fetch_ms: fetched - started, render_ms: performance.now() - fetched };
      main.dataset.loaded = "true";
      if (!stopped && runs.some((r) => !FINISHED.has(r.state))) timer = setTimeout(tick, POLL_MS);
    } catch (err) {
      status.replaceChildren(errorBox(`Could not update: ${err.message}`));
      if (!stopped) timer = setTimeout(tick, POLL_MS * 2);
    }
  }
  function poke() { clearTimeout(timer); tick(); }
  await tick();
  return () => { stopped = true; clearTimeout(timer); };
}
