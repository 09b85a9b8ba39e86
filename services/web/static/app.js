// The page's router: #/ (new comparison), #/job/<id> (a job's result), #/jobs (the list), #/batch[/<id>].

import { key } from "./api.js";
import { renderCompare } from "./compare.js";
import { renderJob } from "./result.js";
import { renderJobs } from "./jobs.js";
import { renderBatch } from "./batch.js";

const view = document.getElementById("view");
let leave = () => {};

function route() {
  leave();  // stops the polling of the page left
  leave = () => {};
  view.replaceChildren();
  const [page, arg] = location.hash.replace(/^#\/?/, "").split("/");
  for (const a of document.querySelectorAll("nav a")) {
    const here = a.getAttribute("href").replace(/^#\/?/, "") === (page === "job" ? "jobs" : page || "");
    if (here) a.setAttribute("aria-current", "page"); else a.removeAttribute("aria-current");
  }
  if (!key.get()) {
    const p = document.createElement("p");
    p.className = "note";
    p.textContent = "Enter your API key above: it is kept for this tab only and sent with every request.";
    view.append(p);
  }
  const pages = { "": renderCompare, job: renderJob, jobs: renderJobs, batch: renderBatch };
  const render = pages[page] || renderCompare;
  const stop = render(view, arg ? decodeURIComponent(arg) : undefined);
  if (typeof stop === "function") leave = stop;
}

function showKeyState() {
  document.getElementById("key-state").textContent = key.get() ? "key set for this tab" : "no key";
}

document.getElementById("key-form").addEventListener("submit", (event) => {
  event.preventDefault();
  const input = document.getElementById("api-key");
  key.set(input.value.trim());
  input.value = "";
  showKeyState();
  route();
});
document.getElementById("key-forget").addEventListener("click", () => {
  key.set("");
  showKeyState();
  route();
});
window.addEventListener("hashchange", route);
showKeyState();
route();
