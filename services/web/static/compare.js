// The checklist of a new comparison: 1 inputs, 2 scenario, 3 settings, 4 submit (then #/job/<id> watches it).

import { call } from "./api.js";
import { errorBox, h } from "./dom.js";
import { settingsForm } from "./settings.js";

const SIDES = { reference: "Reference (nominal, CAD)", actual: "Actual (scan, copy)" };

export function renderCompare(view) {
  const state = { inputs: {}, preset: null, form: null };
  const submit = h("button.primary", { type: "button", disabled: true, text: "Submit comparison" });
  const submitNote = h("p.note", { role: "status", "aria-live": "polite" });
  const refresh = () => {
    const ready = state.inputs.reference && state.inputs.actual && state.preset && state.form && state.form.valid();
    submit.disabled = !ready;
    submitNote.textContent = ready ? "Ready." : "Choose both inputs and a scenario; fix the settings marked in red.";
  };

  const inputs = h("section.step", { "aria-labelledby": "step-inputs" },
    h("h2", { id: "step-inputs", text: "1 · Inputs" }),
    h("div.drops", {}, Object.entries(SIDES).map(([side, title]) => dropZone(side, title, state, refresh))));
  const scenarios = h("ul.cards", { "aria-label": "Built-in presets" });
  const settings = h("div");
  view.append(
    h("h1", { text: "New comparison" }),
    inputs,
    h("section.step", { "aria-labelledby": "step-scenario" }, h("h2", { id: "step-scenario", text: "2 · Scenario" }),
      scenarios),
    h("section.step", { "aria-labelledby": "step-settings" }, h("h2", { id: "step-settings", text: "3 · Settings" }),
      settings),
    h("section.step", { "aria-labelledby": "step-submit" }, h("h2", { id: "step-submit", text: "4 · Submit" }),
      labelsField(state), submit, submitNote));
  refresh();

  call("/v1/presets").then(({ presets }) => {
    for (const preset of presets) {
      const card = h("button.card", { type: "button", "aria-pressed": "false", "data-preset": preset.name },
        h("strong", { text: preset.name }), h("span", { text: preset.description }));
      card.addEventListener("click", async () => {
        for (const c of scenarios.querySelectorAll(".card")) c.setAttribute("aria-pressed", String(c === card));
        state.preset = preset.name;
        settings.replaceChildren(h("p.note", { text: "Loading the settings…" }));
        try {
          const [resolved, schema] = await Promise.all([call(`/v1/presets/${preset.name}`), call("/v1/schemas/preset")]);
          state.form = settingsForm(schema, resolved, preset.name, refresh);
          settings.replaceChildren(state.form.element);
        } catch (error) {
          settings.replaceChildren(errorBox(error));
        }
        refresh();
      });
      scenarios.append(h("li", {}, card));
    }
  }).catch((error) => scenarios.append(errorBox(error)));

  submit.addEventListener("click", async () => {
    submit.disabled = true;
    submitNote.textContent = "Submitting…";
    try {
      const job = await call("/v1/jobs", { method: "POST", json: {
        reference: state.inputs.reference, actual: state.inputs.actual, preset: state.preset,
        overrides: state.form.overrides(), labels: state.labels || {} } });
      location.hash = `#/job/${job.id}`;
    } catch (error) {
      submitNote.replaceChildren(errorBox(error));
      submit.disabled = false;
    }
  });
}

// One input: drop a file (or choose one) to upload it, or pick an earlier upload of this tenant.
function dropZone(side, title, state, refresh) {
  const status = h("p.file", { role: "status", "aria-live": "polite", text: "No file yet." });
  const picker = h("input", { type: "file", id: `file-${side}`, class: "visually-hidden" });
  const earlier = h("select", { id: `earlier-${side}` }, h("option", { value: "", text: "— an earlier upload —" }));
  const zone = h("div.drop", { "data-side": side },
    h("h3", { text: title }),
    h("p", {}, "Drop a mesh or point cloud here, or ",
      h("label.link", { for: `file-${side}`, text: "choose a file" }), "."),
    picker, status,
    h("label", { for: `earlier-${side}`, text: "Or use " }), earlier);
  const use = (ref, name) => {
    state.inputs[side] = ref;
    status.textContent = `✓ ${name}`;
    zone.classList.add("chosen");
    refresh();
  };
  const upload = async (file) => {
    status.textContent = `Uploading ${file.name}…`;
    zone.classList.remove("chosen");
    state.inputs[side] = null;
    refresh();
    const form = new FormData();
    form.append("file", file, file.name);
    try {
      const done = await call("/v1/uploads", { method: "POST", form });
      use(done.ref, `${done.name} (${done.size} bytes)`);
    } catch (error) {
      status.replaceChildren(errorBox(error));
    }
  };
  picker.addEventListener("change", () => picker.files[0] && upload(picker.files[0]));
  zone.addEventListener("dragover", (event) => { event.preventDefault(); zone.classList.add("over"); });
  zone.addEventListener("dragleave", () => zone.classList.remove("over"));
  zone.addEventListener("drop", (event) => {
    event.preventDefault();
    zone.classList.remove("over");
    const file = event.dataTransfer.files[0];
    if (file) upload(file);
  });
  earlier.addEventListener("change", () => earlier.value && use(earlier.value,
    earlier.selectedOptions[0].textContent));
  call("/v1/uploads").then(({ uploads }) => {
    for (const u of uploads) earlier.append(h("option", { value: u.ref, text: u.name }));
  }).catch(() => { /* no key yet: the list stays empty */ });
  return zone;
}

// Free labels of the job, "part=4711, line=2": the jobs page filters and charts by them.
function labelsField(state) {
  const input = h("input", { id: "labels", type: "text", placeholder: "part=4711, line=2" });
  const error = h("span.field-error", { id: "labels-error", role: "alert" });
  input.addEventListener("input", () => {
    const labels = {};
    let bad = "";
    for (const pair of input.value.split(",").map((p) => p.trim()).filter(Boolean)) {
      const [k, ...v] = pair.split("=");
      if (!k.trim() || !v.length) bad = `"${pair}" is not key=value`;
      else labels[k.trim()] = v.join("=").trim();
    }
    error.textContent = bad;
    state.labels = labels;
  });
  return h("p.field", {}, h("label", { for: "labels", text: "Labels" }), input, error);
}
