// #/compare/new: the comparison form (the paper's Table 1 grid). Every 422 of the API appears at
// the field it names; problems the page cannot place go to the top of the form.
import { ApiError, allPages, fieldErrors, get, post } from "../api.js";
import { clear, field, fmt, h } from "../dom.js";
import { initFromRun, specInput, specModels, specSchema } from "../spec.js";

// The spec fields the form sets for every cell, with their labels; each input's default, bounds
// and choices come from the spec's schema (GET /api/spec/schema), never typed here.
const SPEC_FIELDS = [["lambda_s", "λ_S (cross-view weight)"], ["lambda_p", "λ_P (prior weight)"], ["preset", "Model preset"],
  ["input_size", "Input size (px)"], ["iterations", "Iterations"], ["seed", "Seed"]];
const METHODS = [["no_aug", "no_aug (labeled views only)"], ["prior", "prior (hull prior)"], ["cross", "cross (cross-view supervision)"]];

// Where an API error's location lands: base_spec.lambda_s -> the lambda_s field, cells.* -> the camera grid.
function targetOf(key) {
  const parts = key.split(".");
  if (parts[0] === "base_spec") {
    const name = parts[1];
    if (SPEC_FIELDS.some(([n]) => n === name)) return name;
    return { frames: "frames", labeled_count: "labeled", model: "model", init: "init",
      backbone_weights: "backbone_weights" }[name] || "form";
  }
  if (parts[0] === "cells" || parts.includes("labeled_cameras")) return "cameras";
  return { rig: "rig", name: "name", methods: "methods", labeled: "labeled", label_pool: "cameras" }[parts[0]] || "form";
}

export async function launchPage(main, rigId) {
  const [rigs, schema] = await Promise.all([get("/api/rigs"), specSchema()]);
  const rigSelect = h("select", { name: "rig" }, rigs.map((r) => h("option", { value: r.id, selected: r.id === rigId }, r.name)));
  const name = h("input", { type: "text", name: "name", autocomplete: "off" });
  const frames = h("input", { type: "text", name: "frames", placeholder: "all", autocomplete: "off" });
  const methods = h("fieldset", { class: "methods", id: "methods", "aria-describedby": "methods-error" },
    h("legend", {}, "Methods"),
    METHODS.map(([m, label]) => h("label", { class: "check" }, h("input", { type: "checkbox", name: "method", value: m, checked: true }), ` ${label}`)),
    h("p", { class: "field-error", id: "methods-error", role: "alert" }));
  const modeCounts = h("input", { type: "radio", name: "label-mode", value: "counts", id: "mode-counts", checked: true });
  const modeCameras = h("input", { type: "radio", name: "label-mode", value: "cameras", id: "mode-cameras" });
  const labeled = h("input", { type: "text", name: "labeled", value: "2,4", autocomplete: "off" });
  const cameraGrid = h("fieldset", { class: "camera-grid", id: "cameras", "aria-describedby": "cameras-error", disabled: true },
    h("legend", {}, "Labeled cameras (one cell per method)"), h("div", { class: "cams" }),
    h("p", { class: "field-error", id: "cameras-error", role: "alert" }));
  const specInputs = SPEC_FIELDS.map(([n, label]) => [n, label, specInput(schema, n)]);
  const presetInput = specInputs.find(([n]) => n === "preset")[2];

  // Where the weights start (spec fields model, init and backbone_weights; docs/spec.md). Files
  // are the worker's own: the server never reads them and nothing is downloaded.
  const models = specModels(schema);
  const model = h("select", { name: "model" },
    models.names.map((m) => h("option", { value: m, selected: m === models.byDefault }, m)));
  const initNone = h("input", { type: "radio", name: "init-mode", value: "none", id: "init-none", checked: true });
  const initRun = h("input", { type: "radio", name: "init-mode", value: "run", id: "init-from-run" });
  const initFile = h("input", { type: "radio", name: "init-mode", value: "file", id: "init-from-file" });
  const initRunSelect = h("select", { name: "init-run", id: "init-run", "aria-label": "Finished run to start from",
    "aria-describedby": "init-error" });
  const initRunNone = h("span", { class: "muted", hidden: true }, " (this rig has no finished run yet)");
  const initPath = h("input", { type: "text", name: "init-path", id: "init-path", autocomplete: "off", size: 48,
    placeholder: "/data/checkpoints/checkpoint.pt", "aria-label": "Checkpoint file on the worker's machine",
    "aria-describedby": "init-error" });
  initRunSelect.addEventListener("change", () => { initRun.checked = true; });
  initPath.addEventListener("input", () => { initFile.checked = true; });
  const initSet = h("fieldset", { class: "init", id: "init", "aria-describedby": "init-error" },
    h("legend", {}, "Start from"),
    h("label", { class: "check" }, initNone, " nothing: random initial weights (from scratch)"),
    h("label", { class: "check" }, initRun, " a finished run of this rig"),
    h("div", { class: "indent" }, initRunSelect, initRunNone,
      h("p", { class: "hint" }, "the worker fetches its latest checkpoint from this server and starts from its model "
        + "weights (the model above must be that run's)")),
    h("label", { class: "check" }, initFile, " a checkpoint file on the worker's machine"),
    h("div", { class: "indent" }, initPath,
      h("p", { class: "hint" }, "a crossview checkpoint (.pt) that the worker reads on its own machine; nothing is "
        + "uploaded or downloaded")),
    h("p", { class: "field-error", id: "init-error", role: "alert" }));
  const backbone = h("input", { type: "text", name: "backbone_weights", autocomplete: "off", size: 48,
    placeholder: "/data/weights/resnet18-f37072fd.pth" });
  const backboneField = field("backbone_weights", "Backbone weights", backbone,
    "a torchvision weights file that the worker reads on its own machine; never downloaded; "
    + "not with Start from (which replaces every weight)");
  const modelField = field("model", "Model", model, "deeplab: crossview's own (its preset above); deeplabv3_*: "
    + "torchvision's layouts (no preset), which can start from torchvision weights");
  const torchvision = () => models.torchvision.includes(model.value);
  const setModel = () => { backboneField.hidden = !torchvision(); presetInput.disabled = torchvision(); };
  model.addEventListener("change", setModel);
  setModel();
  const formError = h("div", { class: "error", id: "form-error", role: "alert", tabindex: "-1" });
  const submit = h("button", { type: "submit" }, "Launch comparison");

  // The rig's succeeded runs, newest first: what "a finished run" offers.
  async function loadRuns() {
    const rig = rigSelect.value;
    delete initRunSelect.dataset.loaded;
    const runs = rig ? await allPages(`/api/runs?state=succeeded&rig=${encodeURIComponent(rig)}`, "runs", 1000) : [];
    if (rigSelect.value !== rig) return; // the rig changed while they loaded
    runs.sort((a, b) => b.id - a.id);
    clear(initRunSelect, runs.map((r) => h("option", { value: r.id }, `run ${r.id}: ${r.method}, ${r.labeled} labeled, `
      + `IoU ${fmt(r.iou)}${r.comparison_id != null ? ` (comparison ${r.comparison_id})` : ""}`)));
    initRunSelect.disabled = initRun.disabled = !runs.length;
    initRunNone.hidden = runs.length > 0;
    if (!runs.length && initRun.checked) initNone.checked = true;
    initRunSelect.dataset.loaded = "true";
  }

  async function loadCameras() {
    const cams = rigSelect.value ? await get(`/api/rigs/${rigSelect.value}/cameras`) : [];
    const masks = rigSelect.value ? await get(`/api/rigs/${rigSelect.value}/masks`) : [];
    const masked = new Set(masks.map((m) => m.camera));
    clear(cameraGrid.querySelector(".cams"), cams.length ? cams.map((c) => h("label", { class: `cam ${masked.has(c.name) ? "has-mask" : ""}` },
      h("input", { type: "checkbox", name: "camera", value: c.name }), ` ${c.name}`,
      masked.has(c.name) ? h("span", { class: "muted" }, " (masks)") : h("span", { class: "muted" }, " (no mask)")))
      : h("p", { class: "muted" }, "this rig has no cameras yet"));
  }
  rigSelect.addEventListener("change", () => Promise.all([loadCameras(), loadRuns()]));
  const setMode = () => { cameraGrid.disabled = !modeCameras.checked; labeled.disabled = modeCameras.checked; };
  modeCounts.addEventListener("change", setMode);
  modeCameras.addEventListener("change", setMode);

  const form = h("form", { class: "launch", novalidate: true, "aria-label": "Launch a comparison" },
    formError,
    field("rig", "Rig", rigSelect),
    field("name", "Comparison name", name, "optional"),
    field("frames", "Frames", frames, "comma-separated frame indices; empty = all frames"),
    methods,
    h("fieldset", { class: "label-mode" }, h("legend", {}, "Labeled views"),
      h("label", { class: "check" }, modeCounts, " a count per cell (labels drawn as crossview compare draws them)"),
      field("labeled", "Labeled counts", labeled, "comma-separated, e.g. 2,4"),
      h("label", { class: "check" }, modeCameras, " explicit cameras, picked below"),
      cameraGrid),
    h("div", { class: "row" }, specInputs.map(([n, label, input]) => field(n, label, input))),
    h("fieldset", { class: "weights" }, h("legend", {}, "Weights"), modelField, initSet, backboneField),
    submit);

  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    for (const el of form.querySelectorAll(".field-error")) el.textContent = "";
    for (const el of form.querySelectorAll("[aria-invalid]")) el.removeAttribute("aria-invalid");
    clear(formError);
    const numberOr = (input) => (input.value.trim() === "" ? input.value : Number(input.value));
    const baseSpec = Object.fromEntries(specInputs.map(([n, , input]) => [n, input.type === "number" ? numberOr(input) : input.value]));
    baseSpec.model = model.value;
    if (torchvision()) delete baseSpec.preset; // deeplab's; a torchvision layout has one architecture
    if (initRun.checked) baseSpec.init = initFromRun(initRunSelect.value);
    if (initFile.checked) baseSpec.init = initPath.value.trim(); // empty: the server says what it needs
    if (torchvision() && backbone.value.trim()) baseSpec.backbone_weights = backbone.value.trim();
    if (frames.value.trim()) baseSpec.frames = frames.value.split(",").map((v) => (/^\s*\d+\s*$/.test(v) ? Number(v) : v.trim()));
    const chosen = [...methods.querySelectorAll("input:checked")].map((i) => i.value);
    const body = { rig: rigSelect.value, name: name.value, base_spec: baseSpec };
    if (modeCameras.checked) {
      const cams = [...cameraGrid.querySelectorAll("input:checked")].map((i) => i.value);
      body.cells = chosen.map((m) => ({ method: m, labeled_cameras: cams }));
    } else {
      body.methods = chosen;
      body.labeled = labeled.value.split(",").filter((v) => v.trim()).map((v) => (/^\s*\d+\s*$/.test(v) ? Number(v) : v.trim()));
    }
    submit.disabled = true;
    try {
      const comparison = await post("/api/comparisons", body);
      location.hash = `#/comparisons/${comparison.id}`;
    } catch (err) {
      showErrors(err);
    } finally {
      submit.disabled = false;
    }
  });

  function showErrors(err) {
    // The API answers one entry per bad field (loc naming it), so each lands at its own field.
    const errors = err instanceof ApiError ? fieldErrors(err.detail) : {};
    const unplaced = [];
    let first = null;
    for (const [key, msg] of Object.entries(errors)) {
      const target = targetOf(key);
      const box = form.querySelector(`#${target}-error`);
      if (target === "form" || !box) { unplaced.push(key ? `${key}: ${msg}` : msg); continue; }
      box.textContent = box.textContent ? `${box.textContent}; ${msg}` : msg;
      const control = form.querySelector(`#${target}`);
      control.setAttribute("aria-invalid", "true");
      // "Start from" is a fieldset: the focus goes to the input of the choice the server refused.
      first = first || (target === "init" ? (initFile.checked ? initPath : initRun.checked ? initRunSelect : initNone) : control);
    }
    if (!Object.keys(errors).length) unplaced.push(err.message);
    if (unplaced.length) formError.append(h("p", {}, `The comparison was not created: ${unplaced.join("; ")}`));
    (first || formError).focus?.();
  }

  main.append(h("h1", {}, "New comparison"),
    h("p", { class: "hint" }, "One run per method and labeled-view count (the paper's Table 1); every cell is checked before any run is queued."),
    rigs.length ? form : h("p", {}, "No rig yet: ", h("a", { href: "#/rigs" }, "create one"), " first."));
  if (rigs.length) await Promise.all([loadCameras(), loadRuns()]);
}
