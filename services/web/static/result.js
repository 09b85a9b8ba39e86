// A job's page: its stages while it runs, then the result: 3D view with hover read-out, legend,
// histogram (its bins show and hide the glyph groups), statistics, verdict, alignment, regions, downloads.

import { artifactBytes, call, download, objectUrl } from "./api.js";
import { errorBox, h, num, pct, table, verdictBadge } from "./dom.js";
import { surfaceDistances, nearest } from "./glb.js";
import { histogram } from "./histogram.js";

const STAGES = ["fetching", "loading", "sampling", "distances", "statistics", "exporting", "uploading"];
const TERMINAL = new Set(["succeeded", "failed", "cancelled"]);
const ORBIT = "30deg 55deg auto";  // the first view and the reset one: from above, at an angle

export function renderJob(view, jobId) {
  let timer = null;
  let stopped = false;
  const title = h("h1", { text: `Job ${jobId}` });
  const stages = h("ol.stages", { "aria-label": "Stages" });
  const state = h("p.state", { role: "status", "aria-live": "polite" });
  const body = h("div");
  view.append(title, state, stages, body);

  const poll = async () => {
    let job;
    try {
      job = await call(`/v1/jobs/${jobId}`);
    } catch (error) {
      state.replaceChildren(errorBox(error));
      return;
    }
    if (stopped) return;
    showStages(stages, job);
    state.textContent = `${job.state}${job.progress && !TERMINAL.has(job.state) ? ` · ${job.progress.stage} · ${Math.round(100 * job.progress.overall)} %` : ""}`;
    if (!TERMINAL.has(job.state)) {
      timer = setTimeout(poll, 500);
      return;
    }
    if (job.state === "succeeded" && job.exports === "writing") {
      // the numbers are final; the 3D view, preview and downloads wait for the exports to be stored
      state.textContent = "succeeded · writing the exports";
      timer = setTimeout(poll, 500);
      return;
    }
    if (job.state === "succeeded") showResult(body, job);
    else body.append(errorBox(new Error(job.error ? `${job.error.type}: ${job.error.detail || ""}` : job.state)));
  };
  poll();
  return () => { stopped = true; clearTimeout(timer); };
}

function showStages(list, job) {
  // a succeeded job still writing its exports (the per-sample arrays, the pictures) is still at work
  const writing = job.state === "succeeded" && job.exports === "writing";
  const current = writing ? "exporting" : job.progress ? job.progress.stage : null;
  const at = job.state === "succeeded" && !writing ? STAGES.length : STAGES.indexOf(current);
  const names = current && !STAGES.includes(current) ? [...STAGES, current] : STAGES;
  const working = writing || !TERMINAL.has(job.state);
  list.replaceChildren(...names.map((name, i) => {
    const status = i < at ? "done" : i === at && working ? "running" : job.state === "queued"
      ? "waiting" : i === at ? job.state : "waiting";
    const fraction = i === at && job.progress && !writing ? ` ${Math.round(100 * job.progress.fraction)} %` : "";
    return h(`li.${status}`, { "data-stage": name, text: `${name}: ${status}${fraction}` });
  }));
}

function showResult(body, job) {
  const summary = job.summary || {};
  const names = new Set(job.artifacts.map((a) => a.name));
  const units = ((summary.preset || {}).legend || {}).units || "";
  body.append(...[
    verdictSection(summary.verdict, units),
    h("section.result", { "aria-label": "3D view" }, names.has("scene.glb") ? viewer(job, summary, names, units)
      : h("p.note", { text: job.exports === "failed" && job.exports_error
        ? `The exports failed (${job.exports_error.type}): ${job.exports_error.detail || ""}`
        : "This job exported no scene.glb (export.formats)." })),
    statisticsSection(summary),
    alignmentSection(summary.alignment),
    regionsSection(summary.regions),
    downloads(job)].filter(Boolean));
}


function verdictSection(verdict, units) {
  if (!verdict) return h("section.verdict", { "aria-label": "Verdict" }, verdictBadge(null));
  return h("section.verdict", { "aria-label": "Verdict" }, verdictBadge(verdict),
    h("span", { text: ` band [${num(verdict.lower)}, ${num(verdict.upper)}]${units && ` ${units}`}: `
      + `${pct(verdict.share_in_tolerance)} in it (needed ${pct(verdict.min_share)}); worst `
      + `${num(verdict.worst_deviation)}${units && ` ${units}`}` }));
}

function viewer(job, summary, names, units) {
  const mv = h("model-viewer", { "camera-controls": true, "interaction-prompt": "none", "shadow-intensity": "0",
    exposure: "1", "environment-image": "neutral", "camera-orbit": ORBIT, alt: "The coloured part in 3D: drag to orbit, scroll to zoom",
    "data-state": "loading" });
  const readout = h("p.readout", { role: "status", "aria-live": "off", text: "Point at the part to read its distance." });
  const reset = h("button", { type: "button", text: "Reset view" });
  reset.addEventListener("click", () => { mv.cameraOrbit = ORBIT; mv.cameraTarget = "auto auto auto";
    mv.fieldOfView = "auto"; mv.jumpCameraToGoal(); });
  const legend = h("figure.legend", {}, h("figcaption", { text: "Legend" }));
  const bins = h("div.histograms");
  let distances = { surfaces: {} };

  artifactBytes(job.id, "scene.glb").then((bytes) => {
    try { distances = surfaceDistances(bytes); } catch (error) { readout.textContent = error.message; }
    mv.src = URL.createObjectURL(new Blob([bytes], { type: "model/gltf-binary" }));
  }).catch((error) => mv.replaceWith(errorBox(error)));
  mv.addEventListener("load", () => mv.setAttribute("data-state", "loaded"));
  mv.addEventListener("error", () => mv.setAttribute("data-state", "error"));
  if (names.has("legend.png")) {
    objectUrl(job.id, "legend.png").then((url) => legend.append(h("img", { src: url,
      alt: `Colour legend: ${((summary.preset || {}).legend || {}).title || "distance"}` })));
  }

  let pending = false;
  mv.addEventListener("pointermove", (event) => {
    if (pending) return;
    pending = true;
    requestAnimationFrame(() => {
      pending = false;
      readout.textContent = readAt(mv, event, distances, summary, units);
    });
  });

  for (const [direction, result] of Object.entries(summary.directions || {})) {
    if (!result.histogram) continue;
    bins.append(histogram(direction, result.histogram, units, (bin, shown) => showGlyphs(mv, direction, bin, shown)));
  }
  return h("div.viewer", {}, h("div.stage", {}, mv, h("div.tools", {}, reset, readout)), legend, bins);
}

// What the cursor is on: the nearest vertex's distance on a colour-coded surface, or a glyph's bin.
function readAt(mv, event, distances, summary, units) {
  const material = mv.materialFromPoint(event.clientX, event.clientY);
  if (!material) return "Point at the part to read its distance.";
  const surface = distances.surfaces[material.name];
  if (surface) {
    const hit = mv.positionAndNormalFromPoint(event.clientX, event.clientY);
    const found = hit && nearest(surface, hit.position);
    if (!found) return "";
    return found.value === null ? `${material.name}: excluded (no distance)`
      : `${material.name}: ${found.value >= 0 ? "+" : ""}${num(found.value)} ${units}`.trim();
  }
  const glyph = /^glyphs_(.+)_bin(\d+)$/.exec(material.name);
  if (glyph) {
    const edges = summary.directions[glyph[1]].histogram.edges;
    const k = Number(glyph[2]);
    return `glyph, ${glyph[1]}: [${num(edges[k])}, ${num(edges[k + 1])}) ${units}`.trim();
  }
  return ["reference", "actual"].includes(material.name) ? `${material.name}: context, not colour-coded` : "";
}

// A histogram bin's glyphs shown or hidden: their material masked out (model-viewer has no node visibility).
function showGlyphs(mv, direction, bin, shown) {
  if (!mv.model) return false;
  const material = mv.model.materials.find((m) => new RegExp(`^glyphs_${direction}_bin0*${bin}$`).test(m.name));
  if (!material) return false;
  material.pbrMetallicRoughness.setBaseColorFactor([1, 1, 1, shown ? 1 : 0]);
  if (shown) {
    material.setAlphaMode("OPAQUE");
  } else {  // the cutoff after the mode: model-viewer reads a cutoff above 0 as MASK
    material.setAlphaMode("MASK");
    material.setAlphaCutoff(0.5);
  }
  return true;
}

const STAT_ROWS = [["d1 min", "min"], ["d2 median", "p50"], ["d3 75th percentile", "p75"], ["d4 90th percentile", "p90"],
  ["d5 max (Hausdorff, directed)", "max"], ["d6 mean", "mean"]];

function statisticsSection(summary) {
  const directions = Object.entries(summary.directions || {});
  const symmetric = summary.symmetric;
  const head = ["", ...directions.map(([d]) => d), ...(symmetric ? ["D (both)"] : [])];
  const rows = STAT_ROWS.map(([label, key], i) => [symmetric ? `${label} · D${i + 1}` : label,
    ...directions.map(([, r]) => num(r[key])), ...(symmetric ? [num(symmetric[key])] : [])]);
  const pad = symmetric ? [""] : [];
  const more = [
    ["RMS", (r) => num(r.rms)], ["standard deviation", (r) => num(r.std)],
    ["signed min", (r) => num((r.signed || {}).min)], ["signed max", (r) => num((r.signed || {}).max)],
    ["signed mean", (r) => num((r.signed || {}).mean)], ["signed RMS", (r) => num((r.signed || {}).rms)],
    ["share inside", (r) => pct((r.signed || {}).inside)], ["share outside", (r) => pct((r.signed || {}).outside)],
    ["share on the surface", (r) => pct((r.signed || {}).on_surface)],
    ["samples measured", (r) => `${r.count} of ${r.total}`],
    ["excluded by the cone", (r) => String((r.excluded || {}).cone ?? 0)],
    ["excluded below the lower bound", (r) => String((r.excluded || {}).lower_bound ?? 0)],
    ["excluded above the upper bound", (r) => String((r.excluded || {}).upper_bound ?? 0)]];
  for (const [label, get] of more) rows.push([label, ...directions.map(([, r]) => get(r)), ...pad]);
  return h("section", { "aria-label": "Statistics" }, table("Statistics", head, rows));
}

function alignmentSection(alignment) {
  if (!alignment || alignment.mode === "none") return null;
  const rows = [["mode", alignment.mode], ["translation", (alignment.translation || []).map((v) => num(v)).join(", ")],
    ["rotation (deg, x y z)", (alignment.rotation_deg || []).map((v) => num(v)).join(", ")],
    ["angle (deg)", num(alignment.angle_deg)], ["RMS", num(alignment.rms)], ["iterations", String(alignment.iterations)],
    ["converged", String(alignment.converged)], ["inliers", num(alignment.inliers)]];
  const matrix = (alignment.transform || []).map((row, i) => [`row ${i + 1}`, ...row.map((v) => num(v, 6))]);
  return h("section", { "aria-label": "Alignment" }, table("Alignment pose (actual → reference)", ["", "value"], rows),
    matrix.length ? table("Transform (4×4, row-major)", ["", "1", "2", "3", "4"], matrix) : null);
}

// summary.regions: one record per region of the reference (services.stats.region_statistics): name, area,
// count, min, mean, max, rms, share_in_tolerance, verdict {pass, outcome}, reference_to_actual {...}.
function regionsSection(regions) {
  if (!regions) return null;
  const list = Array.isArray(regions) ? regions : Object.entries(regions).map(([name, r]) => ({ name, ...r }));
  if (!list.length) return null;
  const scalar = [...new Set(list.flatMap((r) => Object.keys(r).filter((k) => k !== "name"
    && (typeof r[k] !== "object" || r[k] === null))))];
  const back = list.some((r) => r.reference_to_actual);
  const verdicts = list.some((r) => r.verdict);
  const head = ["region", ...scalar.map((k) => k.replaceAll("_", " ")), ...(back ? ["ref → act max", "ref → act rms"] : []),
    ...(verdicts ? ["verdict"] : [])];
  const cell = (v) => (typeof v === "number" ? num(v) : String(v ?? "–"));
  const rows = list.map((r) => h("tr", { "data-region": String(r.name) }, h("th", { scope: "row", text: String(r.name ?? "–") }),
    scalar.map((k) => h("td", { text: k === "share_in_tolerance" ? pct(r[k]) : cell(r[k]) })),
    back ? [h("td", { text: cell((r.reference_to_actual || {}).max) }), h("td", { text: cell((r.reference_to_actual || {}).rms) })] : [],
    verdicts ? h("td", {}, verdictBadge(r.verdict)) : null));
  return h("section", { "aria-label": "Regions" }, h("table", {}, h("caption", { text: "Regions" }),
    h("thead", {}, h("tr", {}, head.map((c) => h("th", { scope: "col", text: c })))), h("tbody", {}, rows)));
}

function downloads(job) {
  const items = job.artifacts.map((a) => {
    const button = h("button.link", { type: "button", "data-artifact": a.name, text: a.name });
    button.addEventListener("click", () => download(job.id, a.name).catch((error) => button.after(errorBox(error))));
    return h("li", {}, button, h("span.size", { text: a.size ? ` ${num(a.size / 1024, 3)} KiB` : "" }));
  });
  return h("section", { "aria-labelledby": "downloads" }, h("h2", { id: "downloads", text: "Downloads" }),
    h("ul.downloads", {}, items));
}
