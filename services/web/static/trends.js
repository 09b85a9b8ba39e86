// A control chart of one trend series (GET /v1/trends): points over time, the centre line, the
// 3-sigma limits, rule violations marked, Cpk in the caption.

import { h, num } from "./dom.js";

const NS = "http://www.w3.org/2000/svg";
const W = 640;
const H = 220;
const M = { left: 56, right: 12, top: 12, bottom: 28 };

function svg(tag, attrs = {}, ...children) {
  const el = document.createElementNS(NS, tag);
  for (const [k, v] of Object.entries(attrs)) el.setAttribute(k, v);
  el.append(...children);
  return el;
}

export function trendChart(trend) {
  const points = trend.points || [];
  if (!points.length) return h("p.note", { text: "no trend data" });
  const limits = trend.limits || {};
  const ys = points.map((p) => p.value).concat([trend.centre, limits.lower, limits.upper].filter((v) => typeof v === "number"));
  let lo = Math.min(...ys);
  let hi = Math.max(...ys);
  if (hi === lo) { hi += 1; lo -= 1; }
  const x = (i) => M.left + (points.length === 1 ? 0.5 : i / (points.length - 1)) * (W - M.left - M.right);
  const y = (v) => M.top + (1 - (v - lo) / (hi - lo)) * (H - M.top - M.bottom);
  const line = (v, cls, label) => (typeof v === "number" ? [svg("line", { x1: M.left, x2: W - M.right, y1: y(v), y2: y(v), class: cls }),
    svg("text", { x: 4, y: y(v) + 4, class: "tick" }, `${label} ${num(v, 3)}`)] : []);
  const chart = svg("svg", { viewBox: `0 0 ${W} ${H}`, role: "img", class: "chart",
    "aria-label": `${points.length} points, centre ${num(trend.centre)}, limits ${num(limits.lower)} to ${num(limits.upper)}` },
  ...line(trend.centre, "centre", "CL"), ...line(limits.upper, "limit", "UCL"), ...line(limits.lower, "limit", "LCL"),
  svg("polyline", { class: "series", points: points.map((p, i) => `${x(i)},${y(p.value)}`).join(" ") }),
  ...points.map((p, i) => svg("circle", { cx: x(i), cy: y(p.value), r: 4,
    class: (p.violations || []).length ? "violation" : "point" },
  svg("title", {}, `${p.time}: ${num(p.value)}${(p.violations || []).length ? ` (${p.violations.join(", ")})` : ""}`))));
  const flagged = points.filter((p) => (p.violations || []).length).length;
  return h("div", {}, chart, h("p.note", { text: `Cpk ${num(trend.cpk)} · ${flagged} point(s) break a rule` }));
}
