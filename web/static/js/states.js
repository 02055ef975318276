// A run's states and moves as the server defines them (GET /api/runs/states, from
// server/core/run_states.py): the pages ask this module instead of spelling a state's name.
// app.js loads it before the first page renders; a failed load is tried again at the next page.
import { get } from "./api.js";

let loading = null;
let machine = null;

export function loadRunStates() {
  loading ??= get("/api/runs/states").then((api) => { machine = api; }, (err) => { loading = null; throw err; });
  return loading;
}

function loaded() {
  if (!machine) throw new Error("the run states are not loaded yet (loadRunStates)");
  return machine;
}

function transition(name) {
  const t = loaded().transitions.find((x) => x.name === name);
  if (!t) throw new Error(`the server has no run transition '${name}'`);
  return t;
}

// No worker holds it yet, or again (it waits in the queue).
export const isWaiting = (state) => state === loaded().initial;
// A worker holds it and trains it now.
export const isLeased = (state) => state === loaded().leased;
// It stays as it is until a user moves it: the page stops polling it.
export const isFinal = (state) => loaded().final.includes(state);
// Whether the named move ("cancel", "retry", ...) starts from this state.
export const can = (name, state) => transition(name).sources.includes(state);
// The state the named move leads to.
export const after = (name) => transition(name).target;
