// The objective on the console: the trial form's choice of what the seeker maximises (the paper's
// weighted J, or another registered objective with its own settings), and the names of the
// objective's outputs beyond J and J_f (live, from the frames' obj_extra, and in the report).
// Everything comes from GET /api/objectives (backend.control.objectives): names, descriptions,
// formulas, settings with their bounds and the declared outputs; the console keeps no copy.

import { getOnce } from "./api.js";
import { fmtJ, h } from "./dom.js";
import { applyBounds, rangeText } from "./settings.js";

/** The objectives as the server declares them (fetched once per page; a failed fetch is retried). */
export function objectivesList() {
  return getOnce("/api/objectives");
}

/** The declared spec of objective ``name`` (or null). */
export async function objectiveSpec(name) {
  const list = await objectivesList();
  return (list.objectives || []).find((o) => o.name === name) || null;
}

/** The outputs beyond J and J_f an objective declares: [{name, unit, description}]. */
export function extraOutputs(spec) {
  return spec && Array.isArray(spec.outputs) ? spec.outputs.slice(2) : [];
}

/** "cocontraction 0.12 mV · …": the extra outputs by name, values in J's units (null: "—"). */
export function extraOutputsText(names, values, objectiveUnits = "volts") {
  return names.map((n, i) => {
    const v = Array.isArray(values) ? values[i] : values ? values[n] : null;
    return `${n} ${v === null || v === undefined || !Number.isFinite(v) ? "—" : fmtJ(v, objectiveUnits)}`;
  }).join(" · ");
}

/** "cocontraction (lambda = 1)": an objective and its settings in one line. */
export function objectiveLabel(name, params) {
  const p = Object.entries(params || {}).map(([k, v]) => `${k} = ${v}`).join(", ");
  return p ? `${name} (${p})` : name;
}

/** The objective picker for the trial form's "Advanced" section: a select of the registered
 *  objectives (the server's default marked) and, under it, the chosen one's settings as number
 *  inputs with the declared bounds (``data-field="objective_params.<name>"``, where the server's
 *  422 for a setting lands). ``onChange({objective, objective_params})`` on every edit; values
 *  left empty are not sent (the server fills in the default). */
export class ObjectivePicker {
  constructor(state, onChange) {
    const st = state || {};
    this.objective = st.objective || "";
    this.params = { ...(st.objective_params || {}) };
    this.onChange = onChange;
    this.sel = h("select", { id: "trial-objective", "data-testid": "trial-objective" },
      this.objective ? [h("option", { value: this.objective }, this.objective)] : []);
    this.formula = h("p", { class: "muted", style: "font-size:.85rem; margin:4px 0 0", "data-testid": "trial-objective-formula" });
    this.paramBox = h("div", { class: "fields", "data-testid": "trial-objective-params" });
    this.el = h("div", { class: "field full", "data-field": "objective", "data-label": "Objective" },
      h("label", { for: "trial-objective" }, "Objective"), this.sel, this.formula, this.paramBox, h("span", { class: "err" }));
    this.specs = [];
    objectivesList().then((list) => {
      this.specs = list.objectives || [];
      this.sel.replaceChildren(...this.specs.map((o) => h("option", { value: o.name },
        `${o.name}${o.name === list.default ? " (default)" : ""}: ${o.description}`)));
      if (!this.specs.some((o) => o.name === this.objective)) this.objective = list.default;
      this.sel.value = this.objective;
      this.render();
    }).catch(() => { /* the form keeps the current choice; the server still applies its default */ });
    this.sel.addEventListener("change", () => {
      this.objective = this.sel.value;
      this.params = {}; // another objective's settings do not carry over
      this.render();
      this.emit();
    });
  }

  spec() {
    return this.specs.find((o) => o.name === this.objective) || null;
  }

  render() {
    const spec = this.spec();
    this.formula.textContent = spec ? spec.formula : "";
    this.paramBox.replaceChildren(...(spec ? spec.params : []).map((p) => {
      const id = `trial-objective-${p.name}`;
      const input = h("input", {
        id, type: "number", inputmode: "decimal", step: "any", "data-testid": id,
        value: this.params[p.name] ?? String(p.default), title: `accepted: ${rangeText(p)} ${p.unit || ""}`.trim(),
      });
      applyBounds(input, p);
      input.addEventListener("input", () => {
        if (input.value.trim() === "") delete this.params[p.name];
        else this.params[p.name] = input.value;
        this.emit();
      });
      return h("div", { class: "field", "data-field": `objective_params.${p.name}`, "data-label": `Objective setting ${p.name}` },
        h("label", { for: id, title: p.description }, p.name, " ", h("span", { class: "unit" }, p.unit ? `(${p.unit})` : "")),
        input, h("span", { class: "err" }));
    }));
  }

  emit() {
    if (this.onChange) this.onChange(this.value());
  }

  /** {objective, objective_params} as the form keeps and sends them (settings as typed). */
  value() {
    return { objective: this.objective || undefined, objective_params: { ...this.params } };
  }
}
