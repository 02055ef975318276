// #/compare/new: the comparison form (the paper's Table 1 grid). Every 422 of the API appears at
// the field it names; problems the page cannot place go to the top of the form.
import { ApiError, fieldErrors, get, post } from "../api.js";
import { clear, field, h } from "../dom.js";
import { specInput, specSchema } from "../spec.js";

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
    return { frames: "frames", labeled_count: "labeled" }[name] || "form";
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
  const formError = h("div", { class: "error", id: "form-error", role: "alert", tabindex: "-1" });
  const submit = h("button", { type: "submit" }, "Launch comparison");

  async function loadCameras() {
    const cams = rigSelect.value ? await get(`/api/rigs/${rigSelect.value}/cameras`) : [];
    const masks = rigSelect.value ? await get(`/api/rigs/${rigSelect.value}/masks`) : [];
    const masked = new Set(masks.map((m) => m.camera));
    clear(cameraGrid.querySelector(".cams"), cams.length ? cams.map((c) => h("label", { class: `cam ${masked.has(c.name) ? "has-mask" : ""}` },
      h("input", { type: "checkbox", name: "camera", value: c.name }), ` ${c.name}`,
      masked.has(c.name) ? h("span", { class: "muted" }, " (masks)") : h("span", { class: "muted" }, " (no mask)")))
      : h("p", { class: "muted" }, "this rig has no cameras yet"));
  }
  rigSelect.addEventListener("change", loadCameras);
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
    submit);

  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    for (const el of form.querySelectorAll(".field-error")) el.textContent = "";
    for (const el of form.querySelectorAll("[aria-invalid]")) el.removeAttribute("aria-invalid");
    clear(formError);
    const numberOr = (input) => (input.value.trim() === "" ? input.value : Number(input.value));
    const baseSpec = Object.fromEntries(specInputs.map(([n, , input]) => [n, input.type === "number" ? numberOr(input) : input.value]));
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
      first = first || control;
    }
    if (!Object.keys(errors).length) unplaced.push(err.message);
    if (unplaced.length) formError.append(h("p", {}, `The comparison was not created: ${unplaced.join("; ")}`));
    (first || formError).focus?.();
  }

  main.append(h("h1", {}, "New comparison"),
    h("p", { class: "hint" }, "One run per method and labeled-view count (the paper's Table 1); every cell is checked before any run is queued."),
    rigs.length ? form : h("p", {}, "No rig yet: ", h("a", { href: "#/rigs" }, "create one"), " first."));
  if (rigs.length) await loadCameras();
}
