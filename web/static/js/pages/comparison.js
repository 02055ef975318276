// #/comparisons and #/comparisons/:id: the live runs table (polled, rows updated in place), the
// paper's Table 1 with the best per column marked, its IoU / pixel accuracy plot, and the curves of
// every run overlaid, a colour per method.
import { allPages, get, post } from "../api.js";
import { clear, duration, errorBox, fmt, h, keepFocus } from "../dom.js";
import { specDefault, specSchema } from "../spec.js";
import { after, can, isFinal, isLeased, isWaiting } from "../states.js";
import { colorFor, lineChart } from "../svg.js";

const POLL_MS = 1500;

// The curves' last loss iteration and last IoU are the listing's (the run's last points).
function curvesEndAt(m, run) {
  const last = (name, key) => m.series.find((x) => x.name === name)?.[key].at(-1) ?? null;
  return last("loss/total", "iteration") === (run.iteration ?? null) && last("metric/iou", "value") === (run.eval_iou ?? null);
}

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

export function runActions(run, onChange) {
  const out = [];
  if (can("cancel", run.state)) {
    out.push(h("button", { type: "button", class: "small", "aria-label": `Cancel run ${run.id}`,
      onclick: async (e) => { e.target.disabled = true; try { await post(`/api/runs/${run.id}/cancel`); } catch (err) { alert(err.message); } onChange(); } }, "Cancel"));
  }
  if (can("retry", run.state)) {
    out.push(h("button", { type: "button", class: "small", "aria-label": `Retry run ${run.id}`,
      onclick: async (e) => { e.target.disabled = true; try { await post(`/api/runs/${run.id}/retry`); } catch (err) { alert(err.message); } onChange(); } }, "Retry"));
  }
  return out;
}

// The listing carries what a row shows (last loss point, evaluation IoU, worker): no request per run.
function runRow(run, iterations) {
  const it = run.state === after("succeed") ? iterations : run.iteration ?? 0;
  const fraction = iterations ? Math.min(1, it / iterations) : 0;
  let eta = null;
  if (isLeased(run.state) && run.started_at && it > 0) {
    const elapsed = (Date.now() - new Date(run.started_at).getTime()) / 1000;
    eta = (elapsed / it) * (iterations - it);
  }
  return [
    h("td", {}, h("a", { href: `#/runs/${run.id}` }, `#${run.id}`)),
    h("td", {}, run.method), h("td", { class: "num" }, run.labeled),
    h("td", {}, h("span", { class: `state ${run.state}` }, run.state), run.attempt > 1 ? h("span", { class: "muted" }, ` (attempt ${run.attempt})`) : null),
    h("td", {}, h("progress", { max: 1, value: fraction, "aria-label": `run ${run.id} progress` }), ` ${Math.round(fraction * 100)}%`),
    h("td", { class: "num" }, `${it} / ${iterations}`),
    h("td", { class: "num" }, isLeased(run.state) ? duration(eta) : "–"),
    h("td", { class: "num" }, fmt(run.loss)),
    h("td", { class: "num" }, fmt(run.iou ?? run.eval_iou)),
    h("td", {}, run.worker ?? "–"),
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

const listing = (id) => allPages(`/api/runs?comparison=${id}`, "runs", 1000);
// Every run's loss and IoU curves of a comparison (or of the runs given) in one request.
const curvesUrl = (id, runs) => `/api/comparisons/${id}/metrics?names=loss/total,metric/iou&max_points=300`
  + (runs ? `&runs=${runs.join(",")}` : "");

export async function comparisonPage(main, id) {
  const started = performance.now();
  // The first load asks for everything at once: the comparison's facts, its runs, every run's
  // curves and Table 1 (none needs another's answer); later polls ask only for what moved.
  let first = [listing(id), get(curvesUrl(id)), get(`/api/comparisons/${id}/results`)];
  for (const p of first) p.catch(() => {}); // a failure is reported by the first tick, which awaits them
  const [comparison, schema] = await Promise.all([get(`/api/comparisons/${id}`), specSchema()]);
  // A field the base spec leaves out is the spec's default, read from its schema.
  const specValue = (name) => comparison.base_spec[name] ?? specDefault(schema, name);
  const iterations = specValue("iterations");
  const head = h("div", {}), tbody = h("tbody", {}), status = h("p", { role: "status", id: "runs-status" });
  const results = h("section", { "aria-labelledby": "results-title" }, h("h2", { id: "results-title" }, "Results"));
  const resultsBody = h("div", {});
  const curveBox = h("div", {});
  results.append(resultsBody, h("p", {}, h("a", { href: `/api/comparisons/${id}/results.png`, target: "_blank" }, "results.png"),
    " · ", h("a", { href: `/api/comparisons/${id}/results`, target: "_blank" }, "results JSON")));
  clear(head, h("h1", {}, comparison.name || `Comparison ${id}`),
    h("p", { class: "facts" }, `rig `, h("a", { href: `#/rigs/${comparison.rig_id}` }, `#${comparison.rig_id}`),
      ` (manifest v${comparison.manifest_version}) · methods ${comparison.methods.join(", ")} · labeled ${comparison.labeled.join(", ")} · `
      + `${specValue("preset")} preset, ${iterations} iterations`));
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
      const began = performance.now();
      let runs, batch, table, key;
      if (first) {
        [runs, batch, table] = await Promise.all(first);
        first = null;
        key = runs.map((r) => `${r.id}:${r.state}`).join(",");
      } else {
        // Every run's curves in one request: only those not finished when last read (a finished
        // run's curves no longer change); Table 1 beside it when a state moved.
        runs = await listing(id);
        const wanted = runs.filter((r) => !isWaiting(r.state) && !finishedMetrics.has(r.id));
        key = runs.map((r) => `${r.id}:${r.state}`).join(",");
        [batch, table] = await Promise.all([
          wanted.length ? get(curvesUrl(id, wanted.map((r) => r.id))) : null,
          key !== lastResultsKey ? get(`/api/comparisons/${id}/results`) : null]);
      }
      const metrics = new Map(finishedMetrics);
      const byId = new Map(runs.map((r) => [r.id, r]));
      for (const m of batch ? batch.runs : []) {
        metrics.set(m.run, m);
        // Kept for good once finished, and only if the curves end where the listing says (the first
        // load reads both at once, so a run may have finished between the two reads).
        const run = byId.get(m.run);
        if (run && isFinal(run.state) && curvesEndAt(m, run)) finishedMetrics.set(m.run, m);
      }
      const fetched = performance.now();
      keepFocus(tbody, () => {
        const fragment = document.createDocumentFragment();
        for (const run of runs) {
          let tr = rows.get(run.id);
          if (!tr) { tr = h("tr", { dataset: { run: run.id } }); rows.set(run.id, tr); }
          // A row is redrawn only when what it shows moved (a queued row stays as it is).
          const shows = JSON.stringify([run.state, run.attempt, run.iteration, run.loss, run.iou, run.eval_iou, run.worker]);
          if (tr.dataset.shows !== shows || isLeased(run.state)) {
            tr.dataset.state = run.state;
            tr.dataset.shows = shows;
            const cells = runRow(run, iterations);
            cells.at(-1).replaceChildren(...runActions(run, poke));
            tr.replaceChildren(...cells);
          }
          fragment.append(tr);
        }
        tbody.replaceChildren(fragment);
      });
      const counts = {};
      for (const r of runs) counts[r.state] = (counts[r.state] || 0) + 1;
      status.textContent = `${runs.length} runs: ${Object.entries(counts).map(([s, n]) => `${n} ${s}`).join(", ")} · updated ${new Date().toLocaleTimeString()}`;
      if (table) {
        clear(resultsBody, h("div", { class: "wide-scroll" }, resultsTable(table)), resultsPlot(table));
        lastResultsKey = key;
      }
      clear(curveBox, curves(runs, metrics, iterations));
      // User Timing entries (the browser's own performance timeline, read by the developer tools
      // and by tests/web/test_scale.py): fetching, drawing (table, Table 1, charts), and the page
      // from entering it to all of it drawn.
      const done = performance.now();
      performance.measure("crossview:fetch", { start: began, end: fetched });
      performance.measure("crossview:render", { start: fetched, end: done });
      performance.measure("crossview:page", { start: started, end: done, detail: { runs: runs.length } });
      main.dataset.loaded = "true";
      if (!stopped && runs.some((r) => !isFinal(r.state))) timer = setTimeout(tick, POLL_MS);
    } catch (err) {
      status.replaceChildren(errorBox(`Could not update: ${err.message}`));
      if (!stopped) timer = setTimeout(tick, POLL_MS * 2);
    }
  }
  function poke() { clearTimeout(timer); tick(); }
  await tick();
  return () => { stopped = true; clearTimeout(timer); };
}
