// A tiny element builder: h("a", {href: "#/x"}, "text", child) -> HTMLElement.

export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v == null || v === false) continue;
    if (k.startsWith("on")) el.addEventListener(k.slice(2), v);
    else if (k === "class") el.className = v;
    else if (k === "dataset") Object.assign(el.dataset, v);
    else if (v === true) el.setAttribute(k, "");
    else el.setAttribute(k, v);
  }
  append(el, children);
  return el;
}

function append(el, children) {
  for (const c of children.flat(Infinity)) {
    if (c == null || c === false) continue;
    el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
}

export function clear(el, ...children) {
  el.replaceChildren();
  append(el, children);
  return el;
}

export function fmt(value, digits = 3) {
  if (value == null || Number.isNaN(value)) return "–";
  return typeof value === "number" ? value.toFixed(digits) : String(value);
}

export function duration(seconds) {
  if (seconds == null || !Number.isFinite(seconds)) return "–";
  seconds = Math.max(0, Math.round(seconds));
  if (seconds < 60) return `${seconds} s`;
  const m = Math.floor(seconds / 60);
  if (m < 60) return `${m} min ${seconds % 60} s`;
  return `${Math.floor(m / 60)} h ${m % 60} min`;
}

// A labelled form field: label + control + the place where its API error appears.
export function field(id, label, control, hint) {
  control.id = id;
  const error = h("p", { class: "field-error", id: `${id}-error`, role: "alert" });
  control.setAttribute("aria-describedby", `${id}-error`);
  return h("div", { class: "field", dataset: { field: id } },
    h("label", { for: id }, label), control, hint ? h("p", { class: "hint" }, hint) : null, error);
}

export function errorBox(message) {
  return h("p", { class: "error", role: "alert" }, message);
}

// Polling pages re-render parts of themselves; a keyboard user's focus on a replaced control would
// fall back to the body (and the next Enter would do nothing). The focused control is found again
// in the new content by its id, aria-label or href, and focused.
export function keepFocus(container, render) {
  const el = document.activeElement;
  let key = null;
  if (el && el !== document.body && container.contains(el)) {
    for (const attr of ["id", "aria-label", "href"]) {
      const v = el.getAttribute(attr);
      if (v) { key = `${el.tagName}[${attr}="${CSS.escape(v)}"]`; break; }
    }
  }
  const out = render();
  if (key && !container.contains(el)) container.querySelector(key)?.focus();
  return out;
}
