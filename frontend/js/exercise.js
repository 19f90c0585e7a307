// The exercise on the console: a preset picker with its values shown and an "edit" expander for
// the ellipse and the robot's interaction with the hand (backend.control.exercise; bounds from
// GET /api/exercises). value() is what the trial body's "exercise" field takes: the preset's name,
// or {preset, field: value, ...} when edited.

import { api } from "./api.js";
import { h } from "./dom.js";

const EDIT_FIELDS = [
  { key: "semi_major_m", label: "Semi-major axis", step: "0.01" },
  { key: "semi_minor_m", label: "Semi-minor axis", step: "0.01" },
  { key: "period_s", label: "Revolution period", step: "0.1" },
  { key: "damping_n_s_m", label: "Resistance (damping)", step: "1", only: "resist" },
  { key: "stiffness_n_m", label: "Assistance (stiffness)", step: "10", only: "assist" },
  { key: "force_cap_n", label: "Assistance force cap", step: "1", only: "assist" },
];

/** One line describing an exercise (SI units as a therapist reads them). */
export function exerciseLabel(ex) {
  if (!ex) return "—";
  const cm = (m) => `${(100 * m).toFixed(0)}`;
  let s = `${cm(ex.semi_major_m)} × ${cm(ex.semi_minor_m)} cm, ${ex.period_s} s per revolution`;
  if (ex.direction === -1) s += ", clockwise";
  if (ex.interaction === "resist") s += `, resists ${ex.damping_n_s_m} N·s/m`;
  else if (ex.interaction === "assist") s += `, assists ${ex.stiffness_n_m} N/m (≤ ${ex.force_cap_n} N)`;
  else s += ", no resistance";
  return s;
}

export class ExercisePicker {
  /** saved: {preset, edits} from the persisted form; onChange(state) when the user changes it. */
  constructor(saved, onChange) {
    this.state = { preset: saved?.preset || null, edits: { ...(saved?.edits || {}) } };
    this.onChange = onChange;
    this.presets = [];
    this.bounds = {};
    this.select = h("select", { id: "trial-exercise", "data-testid": "trial-exercise", "data-field": "exercise" });
    this.select.addEventListener("change", () => {
      this.state = { preset: this.select.value, edits: {} };
      this.renderValues();
      this.changed();
    });
    this.values = h("div", { class: "muted", style: "font-size:.85rem", "data-testid": "trial-exercise-values" });
    this.editBody = h("div", { class: "fields" });
    this.edit = h("details", { class: "adv", "data-testid": "trial-exercise-edit" },
      h("summary", {}, "Edit the exercise"), this.editBody);
    this.el = h("div", { class: "field full", "data-field": "exercise", "data-label": "Exercise" },
      h("label", { for: "trial-exercise" }, "Exercise"), this.select, this.values, this.edit, h("span", { class: "err" }));
    this.load();
  }

  async load() {
    try {
      const d = await api("GET", "/api/exercises");
      this.presets = d.presets;
      this.bounds = d.bounds;
      if (!this.presets.some((p) => p.name === this.state.preset)) this.state.preset = d.default;
      this.select.replaceChildren(...this.presets.map((p) => h("option", { value: p.name },
        p.name === d.default ? `${p.name} (default)` : p.name)));
      this.select.value = this.state.preset;
      this.renderValues();
    } catch {
      this.values.textContent = "Exercise presets unavailable (the server's default preset is used).";
    }
  }

  preset() {
    return this.presets.find((p) => p.name === this.state.preset) || null;
  }

  /** The exercise as it will run: the preset with the edits applied. */
  effective() {
    const p = this.preset();
    return p ? { ...p, ...this.state.edits } : null;
  }

  value() {
    if (!this.state.preset) return undefined;
    const edits = Object.fromEntries(Object.entries(this.state.edits).filter(([, v]) => v !== "" && v !== null));
    return Object.keys(edits).length ? { preset: this.state.preset, ...edits } : this.state.preset;
  }

  changed() {
    if (this.onChange) this.onChange({ ...this.state, edits: { ...this.state.edits } });
  }

  renderValues() {
    const ex = this.effective();
    const p = this.preset();
    this.values.textContent = ex ? exerciseLabel(ex) + (p?.description ? ` — ${p.description}` : "") : "—";
    const rows = [];
    const interaction = h("select", { id: "trial-exercise-interaction", "data-testid": "trial-exercise-interaction" },
      ["none", "resist", "assist"].map((k) => h("option", { value: k }, k)));
    interaction.value = ex ? ex.interaction : "none";
    interaction.addEventListener("change", () => this.setEdit("interaction", interaction.value));
    rows.push(h("div", { class: "field" }, h("label", { for: "trial-exercise-interaction" }, "Robot interaction"), interaction));
    const dir = h("select", { id: "trial-exercise-direction" },
      h("option", { value: "1" }, "counter-clockwise"), h("option", { value: "-1" }, "clockwise"));
    dir.value = String(ex ? ex.direction : 1);
    dir.addEventListener("change", () => this.setEdit("direction", Number(dir.value)));
    rows.push(h("div", { class: "field" }, h("label", { for: "trial-exercise-direction" }, "Direction"), dir));
    for (const f of EDIT_FIELDS) {
      if (f.only && ex && ex.interaction !== f.only) continue;
      const b = this.bounds[f.key] || {};
      const id = `trial-exercise-${f.key}`;
      const input = h("input", { id, type: "number", step: f.step, min: b.min, max: b.max, inputmode: "decimal",
        value: ex ? ex[f.key] : "", "data-testid": id });
      input.addEventListener("change", () => this.setEdit(f.key, input.value === "" ? "" : Number(input.value)));
      rows.push(h("div", { class: "field", "data-field": `exercise.${f.key}`, "data-label": f.label },
        h("label", { for: id }, f.label, " ", h("span", { class: "unit" }, `(${b.unit || ""}${b.min !== undefined ? `, ${b.min}–${b.max}` : ""})`)),
        input, h("span", { class: "err" })));
    }
    this.editBody.replaceChildren(...rows);
  }

  setEdit(key, value) {
    const p = this.preset();
    if (p && p[key] === value) delete this.state.edits[key];
    else this.state.edits[key] = value;
    this.renderValues();
    this.changed();
  }
}
