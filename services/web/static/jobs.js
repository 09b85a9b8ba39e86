// The jobs page: a tenant's recent jobs (GET /v1/jobs), filtered and paged, and a trend chart per part.

import { call } from "./api.js";
import { errorBox, h, num, verdictBadge } from "./dom.js";
import { trendChart } from "./trends.js";

export function renderJobs(view) {
  const filters = { label: "", state: "", verdict: "", chartBy: "part", limit: 20 };
  const cursors = [null];  // the cursor of each page seen, for "previous"
  let page = 0;
  const labelInput = h("input", { id: "f-label", type: "text", placeholder: "part=4711" });
  const stateSelect = h("select", { id: "f-state" }, ["", "queued", "running", "succeeded", "failed", "cancelled"]
    .map((s) => h("option", { value: s, text: s || "any" })));
  const verdictSelect = h("select", { id: "f-verdict" }, ["", "pass", "fail"].map((s) => h("option", { value: s, text: s || "any" })));
  const chartInput = h("input", { id: "f-chart", type: "text", value: "part" });
  const limitInput = h("input", { id: "f-limit", type: "number", min: "1", max: "200", value: "20" });
  const form = h("form.filters", { "aria-label": "Filters" },
    h("label", { for: "f-label", text: "Label" }), labelInput,
    h("label", { for: "f-state", text: "State" }), stateSelect,
    h("label", { for: "f-verdict", text: "Verdict" }), verdictSelect,
    h("label", { for: "f-chart", text: "Trends by label" }), chartInput,
    h("label", { for: "f-limit", text: "Per page" }), limitInput,
    h("button", { type: "submit", text: "Apply" }));
  const list = h("div");
  const prev = h("button", { type: "button", text: "← Previous page", disabled: true });
  const next = h("button", { type: "button", text: "Next page →", disabled: true });
  const pager = h("p.pager", {}, prev, h("span", { role: "status", text: "" }), next);
  const charts = h("section.trends", { "aria-labelledby": "trends" }, h("h2", { id: "trends", text: "Trends" }));
  view.append(h("h1", { text: "Jobs" }), form, list, pager, charts);

  const query = () => {
    const q = new URLSearchParams({ limit: String(filters.limit) });
    if (filters.label.includes("=")) {
      const [k, ...v] = filters.label.split("=");
      q.set(`label.${k.trim()}`, v.join("=").trim());
    }
    if (filters.state) q.set("state", filters.state);
    if (filters.verdict) q.set("verdict", filters.verdict);
    if (cursors[page]) q.set("cursor", cursors[page]);
    return q;
  };
  let generation = 0;  // an answer to an earlier query, arriving late, is dropped
  const load = async () => {
    const mine = ++generation;
    list.replaceChildren(h("p.note", { text: "Loading…" }));
    let answer;
    try {
      answer = await call(`/v1/jobs?${query()}`);
    } catch (error) {
      if (mine === generation) list.replaceChildren(errorBox(error));
      return;
    }
    if (mine !== generation) return;
    cursors[page + 1] = answer.next_cursor;
    prev.disabled = page === 0;
    next.disabled = !answer.next_cursor;
    pager.children[1].textContent = ` page ${page + 1} `;
    list.replaceChildren(answer.jobs.length ? jobsTable(answer.jobs) : h("p.note", { text: "No jobs match." }));
    drawTrends(charts, answer.jobs, filters.chartBy.trim());
  };
  form.addEventListener("submit", (event) => {
    event.preventDefault();
    Object.assign(filters, { label: labelInput.value.trim(), state: stateSelect.value, verdict: verdictSelect.value,
      chartBy: chartInput.value, limit: Math.min(200, Math.max(1, Number(limitInput.value) || 20)) });
    cursors.length = 1;
    page = 0;
    load();
  });
  prev.addEventListener("click", () => { page = Math.max(0, page - 1); load(); });
  next.addEventListener("click", () => { page += 1; load(); });
  load();
}

function jobsTable(jobs) {
  return h("table.jobs", {}, h("caption", { text: "Jobs, oldest first" }),
    h("thead", {}, h("tr", {}, ["Job", "Created", "State", "Labels", "Verdict", "Worst"].map((c) => h("th", { scope: "col", text: c })))),
    h("tbody", {}, jobs.map((job) => h("tr", { "data-job": job.id },
      h("th", { scope: "row" }, h("a", { href: `#/job/${job.id}`, text: job.id })),
      h("td", { text: (job.created_at || "").replace("T", " ").slice(0, 19) }),
      h("td", { text: job.state }),
      h("td", { text: Object.entries(job.labels || {}).map(([k, v]) => `${k}=${v}`).join(", ") }),
      h("td", {}, job.state === "succeeded" ? verdictBadge(job.verdict) : ""),
      h("td", { text: job.verdict ? num(job.verdict.worst_deviation) : "" })))));
}

// One chart per value of the chosen label among the listed jobs (GET /v1/trends; "no trend data" if it
// does not answer).
function drawTrends(section, jobs, by) {
  section.replaceChildren(section.firstChild);
  const values = [...new Set(jobs.map((j) => (j.labels || {})[by]).filter(Boolean))];
  if (!by || !values.length) {
    section.append(h("p.note", { text: `No listed job has a label "${by}" to chart.` }));
    return;
  }
  for (const value of values) {
    const figure = h("figure.trend", { "data-label": value }, h("figcaption", { text: `${by}=${value}: p90` }));
    section.append(figure);
    call(`/v1/trends?${new URLSearchParams({ [`label.${by}`]: value, metric: "p90" })}`)
      .then((trend) => figure.append(trendChart(trend)))
      .catch(() => figure.append(h("p.note", { text: "no trend data" })));
  }
}
