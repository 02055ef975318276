// The experiment spec's JSON Schema (GET /api/spec/schema): the defaults, bounds and choices of
// crossview's ExperimentSpec, where they are typed once. Pages build their spec inputs from it and
// type no default of their own. Fetched once per page load; a failed fetch is tried again next time.
import { get } from "./api.js";
import { h } from "./dom.js";

let pending = null;

export function specSchema() {
  if (!pending) pending = get("/api/spec/schema").catch((err) => { pending = null; throw err; });
  return pending;
}

// A field's schema; a nullable field (anyOf [{...}, {type: "null"}]) by its other branch.
function property(schema, name) {
  const prop = schema.properties[name];
  if (!prop) throw new Error(`the experiment spec has no field ${name}`);
  const branch = (prop.anyOf || []).find((b) => b.type !== "null");
  return { ...branch, ...prop };
}

export function specDefault(schema, name) {
  return property(schema, name).default;
}

// The input of a spec field, its default filled in: a select of its choices (enum), else a number
// input with its bounds (min / max; an integer's exclusive bound too) and step 1 for integers.
export function specInput(schema, name) {
  const p = property(schema, name);
  if (p.enum) return h("select", { name }, p.enum.map((v) => h("option", { value: v, selected: v === p.default }, v)));
  const integer = p.type === "integer";
  const min = p.minimum ?? (integer && p.exclusiveMinimum !== undefined ? p.exclusiveMinimum + 1 : null);
  const max = p.maximum ?? (integer && p.exclusiveMaximum !== undefined ? p.exclusiveMaximum - 1 : null);
  return h("input", { type: "number", name, value: String(p.default), step: integer ? "1" : "any", min, max });
}

// The models a spec may name (the model field's examples, crossview's model registry; the default
// first) and those a backbone_weights file fits (that field's x-models, the torchvision layouts).
export function specModels(schema) {
  const model = property(schema, "model");
  return { names: model.examples || [model.default], byDefault: model.default,
    torchvision: property(schema, "backbone_weights")["x-models"] || [] };
}

// The spec's "run:ID": init naming a run of the service (crossview/train/spec/init.py RUN_PREFIX).
export function initFromRun(runId) {
  return `run:${runId}`;
}
