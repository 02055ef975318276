// #/rigs: every rig with its counts, and a form to create one.
import { ApiError, fieldErrors, get, post } from "../api.js";
import { clear, errorBox, field, h } from "../dom.js";

export async function rigsPage(main) {
  const list = h("div", { id: "rig-list" });
  const nameInput = h("input", { type: "text", name: "name", autocomplete: "off", required: true });
  const formError = h("p", { class: "error", role: "alert" });
  const form = h("form", { class: "inline-form", novalidate: true, "aria-label": "Create a rig" },
    field("rig-name", "New rig name", nameInput, "letters, digits, '.', '_', '-'"),
    h("button", { type: "submit" }, "Create rig"), formError);
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    form.querySelector("#rig-name-error").textContent = formError.textContent = "";
    try {
      const rig = await post("/api/rigs", { name: nameInput.value.trim() });
      location.hash = `#/rigs/${rig.id}`;
    } catch (err) {
      const errors = err instanceof ApiError ? fieldErrors(err.detail) : {};
      if (errors.name) form.querySelector("#rig-name-error").textContent = errors.name;
      else if (err.message.startsWith("name:")) form.querySelector("#rig-name-error").textContent = err.message;
      else formError.textContent = err.message;
      nameInput.focus();
    }
  });
  main.append(h("h1", {}, "Rigs"), form, list);
  try {
    const rigs = await get("/api/rigs");
    if (!rigs.length) { list.append(h("p", { class: "muted" }, "No rig yet: create one above.")); return; }
    const rows = rigs.map((r) => h("tr", {},
      h("td", {}, h("a", { href: `#/rigs/${r.id}` }, r.name)),
      h("td", { class: "num" }, r.cameras), h("td", { class: "num" }, r.frames),
      h("td", { class: "num" }, r.images), h("td", { class: "num" }, r.masks),
      h("td", { class: "num" }, `v${r.manifest.version}`),
      h("td", {}, new Date(r.updated_at).toLocaleString())));
    clear(list, h("table", { class: "table" },
      h("caption", {}, `${rigs.length} rig(s)`),
      h("thead", {}, h("tr", {}, ["Name", "Cameras", "Frames", "Images", "Masks", "Manifest", "Updated"].map((t) => h("th", { scope: "col" }, t)))),
      h("tbody", {}, rows)));
  } catch (err) {
    list.append(errorBox(err.message));
  }
}
