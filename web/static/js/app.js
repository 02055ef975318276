// The single page: a hash router (#/rigs/3) choosing one page module; each page renders into
// <main> and returns a function that stops its polling when the page is left.
import { setToken, token } from "./api.js";
import { clear, errorBox } from "./dom.js";
import { loadRunStates } from "./states.js";
import { rigsPage } from "./pages/rigs.js";
import { rigPage } from "./pages/rig.js";
import { launchPage } from "./pages/launch.js";
import { comparisonsPage, comparisonPage } from "./pages/comparison.js";
import { runPage } from "./pages/run.js";
import { editorPage } from "./pages/editor.js";

const ROUTES = [
  [/^#\/rigs$/, () => rigsPage],
  [/^#\/rigs\/(\d+)$/, (m) => (main) => rigPage(main, Number(m[1]))],
  [/^#\/rigs\/(\d+)\/edit(?:\/([A-Za-z0-9._-]+)\/(\d+))?(?:\?run=(\d+))?$/,
    (m) => (main) => editorPage(main, Number(m[1]), m[2] ?? null, m[3] != null ? Number(m[3]) : null, m[4] ? Number(m[4]) : null)],
  [/^#\/compare\/new(?:\?rig=(\d+))?$/, (m) => (main) => launchPage(main, m[1] ? Number(m[1]) : null)],
  [/^#\/comparisons$/, () => comparisonsPage],
  [/^#\/comparisons\/(\d+)$/, (m) => (main) => comparisonPage(main, Number(m[1]))],
  [/^#\/runs\/(\d+)$/, (m) => (main) => runPage(main, Number(m[1]))],
];

let leave = null;

async function route() {
  const main = document.getElementById("main");
  if (leave) { leave(); leave = null; }
  // data-loaded says the page now shown has loaded: the page left behind must not keep saying so
  // while the next one fetches (a test waiting on it read a run page with its log still empty).
  delete main.dataset.loaded;
  const hash = location.hash || "#/rigs";
  for (const a of document.querySelectorAll("nav a")) {
    a.toggleAttribute("aria-current", hash.startsWith(a.getAttribute("href")));
  }
  for (const [pattern, make] of ROUTES) {
    const m = hash.match(pattern);
    if (!m) continue;
    clear(main);
    try {
      await loadRunStates();
      leave = (await make(m)(main)) || null;
    } catch (err) {
      main.append(errorBox(`This page could not load: ${err.message}`));
    }
    return;
  }
  clear(main, errorBox(`No page at ${hash}`));
}

const tokenInput = document.getElementById("api-token");
tokenInput.value = token();
tokenInput.addEventListener("change", () => { setToken(tokenInput.value.trim()); route(); });
window.addEventListener("hashchange", route);
if (!location.hash) location.replace("#/rigs");
else route();
