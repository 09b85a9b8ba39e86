// The API as the page calls it: the key of this tab's session, problem documents as errors, blob downloads.

const KEY = "abstand.api-key";

export const key = {
  get: () => sessionStorage.getItem(KEY) || "",
  set: (value) => value ? sessionStorage.setItem(KEY, value) : sessionStorage.removeItem(KEY),
};

export class Problem extends Error {
  constructor(status, body) {
    super(body.detail || body.title || `HTTP ${status}`);
    this.status = status;
    this.slug = (body.type || "").split("/").pop();
    this.errors = body.errors || [];
  }
}

function headers(extra = {}) {
  const k = key.get();
  return k ? { ...extra, Authorization: `Bearer ${k}` } : extra;
}

// fetch(path) with the key; a non-2xx answer throws its problem document as a Problem.
export async function call(path, { method = "GET", json, form, raw = false } = {}) {
  const init = { method, headers: headers() };
  if (json !== undefined) {
    init.body = JSON.stringify(json);
    init.headers["Content-Type"] = "application/json";
  } else if (form) {
    init.body = form;
  }
  const response = await fetch(path, init);
  if (!response.ok) {
    let body = {};
    try { body = await response.json(); } catch { /* not a problem document */ }
    throw new Problem(response.status, body);
  }
  return raw ? response : response.json();
}

export const artifactPath = (jobId, name) =>
  `/v1/jobs/${jobId}/artifacts/${name.split("/").map(encodeURIComponent).join("/")}`;

// An artifact as an object URL (for <model-viewer> and <img>, which cannot send the key themselves).
export async function objectUrl(jobId, name) {
  const response = await call(artifactPath(jobId, name), { raw: true });
  return URL.createObjectURL(await response.blob());
}

export async function artifactBytes(jobId, name) {
  const response = await call(artifactPath(jobId, name), { raw: true });
  return response.arrayBuffer();
}

// Save an artifact as a file: fetched with the key, handed to the browser as a blob.
export async function download(jobId, name) {
  const url = await objectUrl(jobId, name);
  const a = document.createElement("a");
  a.href = url;
  a.download = name.split("/").pop();
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 60000);
}
