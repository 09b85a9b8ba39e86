// A direction's histogram as a row of bars, each a toggle button: pressed = its glyph group shown.

import { h, num } from "./dom.js";

export function histogram(direction, hist, units, toggle) {
  const peak = Math.max(1, ...hist.counts);
  const bars = h("div.bars", { role: "group", "aria-label": `Histogram of ${direction}: a bin shows or hides its glyphs` });
  hist.counts.forEach((count, k) => {
    const range = `[${num(hist.edges[k])}, ${num(hist.edges[k + 1])}) ${units}`.trim();
    const bar = h("button.bar", { type: "button", "aria-pressed": "true", "data-bin": String(k),
      title: `${range}: ${count} samples`, "aria-label": `bin ${k} ${range}, ${count} samples, glyphs` },
    h("span.fill", { style: `height:${(100 * count) / peak}%` }));
    bar.addEventListener("click", () => {
      const shown = bar.getAttribute("aria-pressed") !== "true";
      if (toggle(k, shown)) bar.setAttribute("aria-pressed", String(shown));
      else bar.title = `${range}: ${count} samples (no glyphs in this bin)`;
    });
    bars.append(bar);
  });
  const first = hist.edges[0];
  const last = hist.edges[hist.edges.length - 1];
  return h("figure.histogram", {},
    h("figcaption", { text: `${direction}: ${hist.counts.reduce((a, b) => a + b, 0)} samples; click a bin to show or hide its glyphs` }),
    bars, h("div.axis", {}, h("span", { text: num(first) }), h("span", { text: `${num(last)} ${units}`.trim() })));
}
