// "Label next": the views a run suggests labeling (GET /api/runs/{id}/suggestions, docs/suggest.md),
// each with its thumbnail and reason and whether the rig's latest manifest has its mask yet, and
// one button that launches the run's comparison again with those views labeled
// (POST /api/comparisons/{id}/relaunch). Shown on the run page (that run) and on the rig page (a
// succeeded run of the rig's latest comparison, the best IoU first).
import { allPages, post, get, setImage } from "./api.js";
import { clear, errorBox, fmt, h } from "./dom.js";
import { after } from "./states.js";

const COUNT = 5;

// A section that fills itself; `runs()` says which succeeded runs it may show (the first is shown).
export function labelNextPanel(runs) {
  const body = h("div", { id: "label-next-body" }, h("p", { class: "hint" }, "Suggestions come with a succeeded run's final model."));
  const section = h("section", { id: "label-next", "aria-labelledby": "label-next-title" },
    h("h2", { id: "label-next-title" }, "Label next"), body);

  async function show(run) {
    let answer, masks;
    try {
      [answer, masks] = await Promise.all([get(`/api/runs/${run.id}/suggestions?count=${COUNT}`),
        get(`/api/rigs/${run.rig_id}/masks`)]);
    } catch (err) {
      clear(body, h("p", { class: "hint", id: "label-next-none" }, err.message));
      section.dataset.loaded = "true";
      return;
    }
    const masked = new Set(masks.map((m) => `${m.camera}/${m.frame}`));
    const labeled = new Set(answer.labeled_cameras);
    const ready = answer.suggestions.filter((s) => masked.has(`${s.camera}/${s.frame}`) && !labeled.has(s.camera));
    const list = h("ol", { class: "label-next-list" }, answer.suggestions.map((s) => {
      const img = h("img", { alt: `frame ${s.frame}, camera ${s.camera}`, width: 120, loading: "lazy" });
      if (s.thumbnail_url) setImage(img, s.thumbnail_url);
      const has = masked.has(`${s.camera}/${s.frame}`);
      // Inline layout (thumbnail beside its text): this panel's look stays in its own file.
      return h("li", { class: "label-next-item", dataset: { camera: s.camera, frame: String(s.frame) },
        style: "display:flex;gap:1em;align-items:flex-start;margin:0.5em 0" },
        img,
        h("div", { style: "margin:0" },
          h("p", {}, h("strong", {}, `${s.camera} · frame ${s.frame}`), ` score ${fmt(s.score)}`),
          h("p", { class: "label-next-reason" }, s.reason),
          h("p", { class: has ? "label-next-masked" : "hint" },
            has ? "mask uploaded" : "no mask yet: upload or draw it on the rig page")));
    }));
    const result = h("p", { id: "label-next-result", role: "status" });
    const button = h("button", { id: "label-next-launch", type: "button", disabled: !run.comparison_id || !ready.length },
      run.comparison_id ? `Launch comparison #${run.comparison_id} again with ${ready.length} more labeled`
        : "This run is in no comparison: nothing to launch again");
    button.addEventListener("click", async () => {
      button.disabled = true;
      try {
        const made = await post(`/api/comparisons/${run.comparison_id}/relaunch`,
          { add_labeled: [...new Set(ready.map((s) => s.camera))] });
        clear(result, "Launched ", h("a", { href: `#/comparisons/${made.id}` }, `comparison #${made.id}`),
          ` (${made.runs.length} run${made.runs.length === 1 ? "" : "s"} on manifest v${made.manifest_version})`);
      } catch (err) {
        clear(result, errorBox(err.message));
        button.disabled = false;
      }
    });
    clear(body, h("p", { class: "hint" }, `Run #${run.id} (${run.method}, labeled ${answer.labeled_cameras.join(", ")}) `
      + "ranks these views by the expected gain of labeling them."), list, h("p", {}, button), result);
  }

  async function load() {
    let candidates;
    try {
      candidates = await runs();
    } catch (err) {
      clear(body, errorBox(err.message));
      return;
    }
    if (!candidates.length) {
      clear(body, h("p", { class: "hint", id: "label-next-none" }, "No succeeded run to suggest from yet."));
      section.dataset.loaded = "true";
      return;
    }
    await show(candidates[0]);
    section.dataset.loaded = "true";
  }
  return { section, load };
}

// The rig page's runs: the succeeded runs of the rig's latest comparison, best IoU first.
// A run has succeeded when it is in the state the worker's "succeed" move leads to (states.js:
// the pages never spell a state).
export async function rigRuns(rigId) {
  const comparisons = await allPages(`/api/comparisons?rig=${rigId}`, "comparisons");
  const latest = comparisons.reduce((a, c) => (!a || c.id > a.id ? c : a), null);
  if (!latest) return [];
  return latest.runs.filter((r) => r.state === after("succeed")).sort((a, b) => (b.iou ?? -1) - (a.iou ?? -1) || a.id - b.id);
}
