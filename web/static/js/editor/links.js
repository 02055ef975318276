// The ways into the mask editor (pages/editor.js) from the other pages: kept here so those pages
// each gain one line.
import { h } from "../dom.js";

// On the rig page's frames x cameras grid: draw this view's mask, or fix it.
export function editLink(rigId, camera, frame, mask) {
  return h("a", { class: "edit-mask", href: `#/rigs/${rigId}/edit/${encodeURIComponent(camera)}/${frame}`,
    "aria-label": `${mask ? "fix" : "draw"} the ${camera} mask of frame ${frame}`, title: mask ? "fix this mask" : "draw a mask" }, "✎");
}

// On the run page: the editor on the run's rig, starting from this run's predicted masks.
export function fixFromRunLink(run) {
  return h("a", { id: "fix-from-prediction", href: `#/rigs/${run.rig_id}/edit?run=${run.id}` },
    "fix masks in the browser, starting from this run's predictions");
}
