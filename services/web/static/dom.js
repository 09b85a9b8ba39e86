// A few DOM helpers, so the pages read as what they show.

// h("tag.class", {attr: value, onclick: fn}, ...children): an element.
export function h(spec, props = {}, ...children) {
  const [tag, ...classes] = spec.split(".");
  const el = document.createElement(tag);
  if (classes.length) el.className = classes.join(" ");
  for (const [name, value] of Object.entries(props || {})) {
    if (value === undefined || value === null || value === false) continue;
    if (name.startsWith("on")) el.addEventListener(name.slice(2), value);
    else if (name === "text") el.textContent = value;
    else el.setAttribute(name, value === true ? "" : value);
  }
  el.append(...children.flat().filter((c) => c !== null && c !== undefined && c !== false));
  return el;
}

// A number as people read it: 4 significant digits, no trailing noise.
export function num(value, digits = 4) {
  if (value === null || value === undefined) return "–";
  if (typeof value !== "number") return String(value);
  if (value === 0) return "0";
  const a = Math.abs(value);
  return a >= 1e5 || a < 1e-4 ? value.toExponential(digits - 1) : String(Number(value.toPrecision(digits)));
}

export const pct = (share) => (share === null || share === undefined ? "–" : `${num(100 * share, 4)} %`);

export function table(caption, head, rows) {
  return h("table", {},
    h("caption", { text: caption }),
    h("thead", {}, h("tr", {}, head.map((c) => h("th", { scope: "col", text: c })))),
    h("tbody", {}, rows.map((r) => h("tr", {}, r.map((c, i) => (i === 0 ? h("th", { scope: "row", text: c })
      : h("td", { text: c })))))));
}

export function errorBox(error) {
  return h("p.error", { role: "alert", text: error.message || String(error) });
}

export function verdictBadge(verdict) {
  if (!verdict) return h("span.badge", { text: "no verdict" });
  const pass = verdict.pass === true;
  return h(`span.badge.${pass ? "pass" : "fail"}`, { text: pass ? "PASS" : "FAIL" });
}
