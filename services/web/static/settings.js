// The settings form, generated from the preset JSON Schema and filled with the chosen preset's values.
// What the user changes is sent as overrides; POST /v1/presets:validate answers with errors per key,
// shown beside their fields.

import { call } from "./api.js";
import { h } from "./dom.js";

const SKIP = new Set(["version", "name", "description", "extends", "scenario"]);

function deref(schema, node) {
  if (node && node.$ref) return schema.$defs[node.$ref.split("/").pop()];
  if (node && node.anyOf) {
    const object = node.anyOf.find((n) => n.$ref);
    if (object) return deref(schema, object);
  }
  return node;
}

// The kind of input a property gets: enum, boolean, number, integer, string or json (anything else).
function kindOf(node) {
  const options = node.anyOf ? node.anyOf.filter((n) => n.type !== "null") : [node];
  const nullable = Boolean(node.anyOf && node.anyOf.some((n) => n.type === "null"));
  const one = options.length === 1 ? options[0] : {};
  if (one.enum) return { kind: "enum", options: one.enum, nullable };
  // a checkbox has no third state: a boolean that may be null ("automatic") is a choice of three
  if (one.type === "boolean" && nullable) return { kind: "enum", options: [true, false], nullable };
  if (["boolean", "number", "integer", "string"].includes(one.type)) return { kind: one.type, nullable };
  return { kind: "json", nullable };
}

const show = (value) => (value === null || value === undefined ? "" : typeof value === "object"
  ? JSON.stringify(value) : String(value));

// The typed value of a field's text; text that does not parse is sent as it is (the server names the error).
function read(kind, nullable, text) {
  const t = text.trim();
  if (t === "" && nullable) return null;
  if (kind.kind === "enum" && typeof kind.options[0] === "boolean") return t === "true";
  if (kind.kind === "number" || kind.kind === "integer") return t !== "" && !Number.isNaN(Number(t)) ? Number(t) : t;
  if (kind.kind === "json") { try { return JSON.parse(t); } catch { return t; } }
  return text;
}

export function settingsForm(schema, preset, name, changed) {
  const fields = [];  // {path, value(), edited(), input}
  const errorsAt = new Map();
  const general = h("div.form-errors", { role: "alert" });
  const form = h("form.settings", { novalidate: true }, general);
  let valid = true;
  let pending = 0;

  for (const [section, node] of Object.entries(schema.properties)) {
    if (SKIP.has(section)) continue;
    const target = deref(schema, node);
    const group = target.type === "object" && target.properties
      ? Object.entries(target.properties).map(([key, sub]) => [[section, key], sub, (preset[section] || {})[key]])
      : [[[section], node, preset[section]]];
    const fieldset = h("fieldset", {}, h("legend", { text: section }));
    for (const [path, sub, initial] of group) {
      const kind = kindOf(sub);
      const id = `set-${path.join("-")}`;
      const help = h("span.help", { id: `${id}-help`, text: sub.description || "" });
      const error = h("span.field-error", { id: `${id}-error` });
      let input;
      if (kind.kind === "enum") {
        input = h("select", { id }, (kind.nullable ? [""] : []).concat(kind.options)
          .map((o) => h("option", { value: String(o), text: o === "" ? "(none)" : String(o),
            selected: show(initial) === String(o) })));
      } else if (kind.kind === "boolean") {
        input = h("input", { id, type: "checkbox", checked: initial === true });
      } else {
        input = h("input", { id, type: "text", value: show(initial), spellcheck: "false",
          inputmode: kind.kind === "number" || kind.kind === "integer" ? "decimal" : undefined });
      }
      input.setAttribute("aria-describedby", `${id}-help ${id}-error`);
      const value = () => (kind.kind === "boolean" ? input.checked : read(kind, kind.nullable, input.value));
      // changed from what the preset gives: only those are sent (a section the preset leaves null stays so)
      const start = kind.kind === "boolean" ? initial === true : show(initial);
      const edited = () => (kind.kind === "boolean" ? input.checked : input.value) !== start;
      fields.push({ path, value, edited, input });
      errorsAt.set(path.join("."), error);
      if (input.tagName === "SELECT" || input.type === "checkbox") input.addEventListener("change", () => validate());
      else input.addEventListener("input", () => schedule());
      fieldset.append(h("div.field", {}, h("label", { for: id, text: path[path.length - 1] }), input, error, help));
    }
    form.append(fieldset);
  }

  function overrides() {
    const out = {};
    for (const f of fields) {
      if (!f.edited()) continue;
      let node = out;
      for (const p of f.path.slice(0, -1)) node = node[p] = node[p] || {};
      node[f.path[f.path.length - 1]] = f.value();
    }
    return out;
  }

  let timer;
  function schedule() {
    clearTimeout(timer);
    timer = setTimeout(validate, 400);
  }

  async function validate() {
    clearTimeout(timer);
    const mine = ++pending;
    let answer;
    try {
      answer = await call("/v1/presets:validate", { method: "POST", json: { extends: name, ...overrides() } });
    } catch (error) {
      answer = { valid: false, errors: [{ loc: "(root)", msg: error.message }] };
    }
    if (mine !== pending) return;  // a later edit has been sent since
    valid = answer.valid;
    for (const [, el] of errorsAt) el.textContent = "";
    for (const f of fields) f.input.removeAttribute("aria-invalid");
    general.replaceChildren();
    for (const e of answer.errors) {
      const at = errorsAt.get(e.loc);
      if (at) {
        at.textContent = e.msg;
        fields.find((f) => f.path.join(".") === e.loc).input.setAttribute("aria-invalid", "true");
      } else {
        general.append(h("p.error", { text: `${e.loc}: ${e.msg}` }));
      }
    }
    form.dataset.validated = String(mine);
    changed();
  }

  validate();  // the preset as it is, within this service's limits
  return { element: form, overrides, valid: () => valid };
}
