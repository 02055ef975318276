// The HTTP API, and nothing else: every page reads and writes through these helpers.

const TOKEN_KEY = "crossview-token";

export function token() {
  return localStorage.getItem(TOKEN_KEY) || "";
}

export function setToken(value) {
  if (value) localStorage.setItem(TOKEN_KEY, value);
  else localStorage.removeItem(TOKEN_KEY);
}

function headers(extra = {}) {
  const t = token();
  return t ? { ...extra, Authorization: `Bearer ${t}` } : extra;
}

export class ApiError extends Error {
  constructor(status, detail) {
    super(describe(detail) || `HTTP ${status}`);
    this.status = status;
    this.detail = detail;
  }
}

// A detail is a string, a list of {loc, msg} (validation) or an object with a message.
export function describe(detail) {
  if (detail == null) return "";
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) return detail.map((d) => d.msg || JSON.stringify(d)).join("; ");
  if (detail.message) return detail.message;
  return JSON.stringify(detail);
}

async function parse(response) {
  const type = response.headers.get("content-type") || "";
  if (response.status === 204) return null;
  if (type.includes("application/json")) return response.json();
  return response.text();
}

export async function request(path, { method = "GET", json, body, signal } = {}) {
  const init = { method, headers: headers(), signal };
  if (json !== undefined) {
    init.body = JSON.stringify(json);
    init.headers["Content-Type"] = "application/json";
  } else if (body !== undefined) {
    init.body = body;
  }
  const response = await fetch(path, init);
  const data = await parse(response);
  if (!response.ok) throw new ApiError(response.status, data && data.detail !== undefined ? data.detail : data);
  return { status: response.status, data };
}

export async function get(path, opts) {
  return (await request(path, opts)).data;
}

export async function post(path, json) {
  return (await request(path, { method: "POST", json })).data;
}

// Multipart upload with progress (fetch reports no upload progress; XMLHttpRequest does).
export function upload(path, form, onProgress) {
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    xhr.open("POST", path);
    const t = token();
    if (t) xhr.setRequestHeader("Authorization", `Bearer ${t}`);
    xhr.upload.onprogress = (e) => e.lengthComputable && onProgress && onProgress(e.loaded / e.total);
    xhr.onerror = () => reject(new ApiError(0, "network error: the server did not answer"));
    xhr.onload = () => {
      let data = xhr.responseText;
      try { data = JSON.parse(xhr.responseText); } catch (_) { /* plain text */ }
      if (xhr.status >= 200 && xhr.status < 300) resolve(data);
      else reject(new ApiError(xhr.status, data && data.detail !== undefined ? data.detail : data));
    };
    xhr.send(form);
  });
}

// An image from the API: a plain URL without tokens; with a token, fetched with its header.
export async function setImage(img, url) {
  if (!token()) { img.src = url; return; }
  const response = await fetch(url, { headers: headers() });
  if (response.ok) img.src = URL.createObjectURL(await response.blob());
}

// Validation problems as {field path -> message}: loc ["body", "base_spec", "lambda_s"] -> "base_spec.lambda_s".
export function fieldErrors(detail) {
  const out = {};
  if (!Array.isArray(detail)) return out;
  for (const d of detail) {
    const loc = (d.loc || []).filter((p, i) => !(i === 0 && (p === "body" || p === "query")));
    const key = loc.filter((p) => typeof p === "string").join(".");
    out[key] = out[key] ? `${out[key]}; ${d.msg}` : d.msg;
  }
  return out;
}

// Every page of a cursor-paginated listing.
export async function allPages(path, key, limit = 200) {
  const out = [];
  let cursor = null;
  for (;;) {
    const sep = path.includes("?") ? "&" : "?";
    const page = await get(`${path}${sep}limit=${limit}${cursor != null ? `&cursor=${cursor}` : ""}`);
    out.push(...page[key]);
    if (page.next_cursor == null) return out;
    cursor = page.next_cursor;
  }
}
