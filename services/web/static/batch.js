// The batch page: a batch's progress and its fleet summary, worst first (GET /v1/batches/{id}).

import { call } from "./api.js";
import { errorBox, h, num, verdictBadge } from "./dom.js";

export function renderBatch(view, batchId) {
  const input = h("input", { id: "batch-id", type: "text", value: batchId || "", spellcheck: "false" });
  const form = h("form.filters", {}, h("label", { for: "batch-id", text: "Batch id" }), input,
    h("button", { type: "submit", text: "Show" }));
  form.addEventListener("submit", (event) => { event.preventDefault(); location.hash = `#/batch/${input.value.trim()}`; });
  const body = h("div");
  view.append(h("h1", { text: "Batch" }), form, body);
  if (!batchId) {
    body.append(h("p.note", { text: "Submit a batch with POST /v1/batches; its id shows its fleet here." }));
    return undefined;
  }
  let timer = null;
  const load = async () => {
    let batch;
    try {
      batch = await call(`/v1/batches/${encodeURIComponent(batchId)}`);
    } catch (error) {
      body.replaceChildren(errorBox(error));
      return;
    }
    const p = batch.progress;
    body.replaceChildren(
      h("p.state", { role: "status", text: `${batch.state}: ${p.jobs} jobs, ${Math.round(100 * p.overall)} % · `
        + `pass ${p.outcomes.pass}, fail ${p.outcomes.fail}, no result ${p.outcomes["no-result"]}` }),
      h("table.fleet", {}, h("caption", { text: "Fleet, worst first" }),
        h("thead", {}, h("tr", {}, ["Pair", "Outcome", "Max deviation", "State", "Job"].map((c) => h("th", { scope: "col", text: c })))),
        h("tbody", {}, batch.fleet.map((row) => h("tr", { "data-outcome": row.outcome },
          h("th", { scope: "row", text: row.key }),
          h("td", {}, row.verdict ? verdictBadge(row.verdict) : row.outcome),
          h("td", { text: num(row.max_deviation) }), h("td", { text: row.state }),
          h("td", {}, h("a", { href: `#/job/${row.job_id}`, text: row.job_id })))))),
      batch.unmatched && batch.unmatched.length ? h("p.note", { text: `Unmatched: ${batch.unmatched.join(", ")}` }) : "");
    if (batch.state !== "done") timer = setTimeout(load, 1000);
  };
  load();
  return () => clearTimeout(timer);
}
