// The seeker on the console: the "Advanced" choice of method, the verdict with its evidence
// (never a plain green "Converged": green only when the trial's own data show a significant
// orientation effect), and the seeker's θ* with its band on the θ plot.

import { h } from "./dom.js";
import { settingsSchema } from "./settings.js";

/** The seeker picker for the trial form's "Advanced" section: the registered seekers and the
 *  default as the server declares them (GET /api/settings/schema), not a copy of the list. */
export function seekerField(value, onChange) {
  const sel = h("select", { id: "trial-seeker", "data-field": "seeker", "data-testid": "trial-seeker" },
    value ? [h("option", { value }, value)] : []);
  settingsSchema().then((schema) => {
    const seekers = schema.seekers || { items: [] };
    sel.replaceChildren(...seekers.items.map((s) => h("option", { value: s.name },
      `${s.name}${s.name === seekers.default ? " (default)" : ""}: ${s.description}`)));
    sel.value = value || seekers.default;
  }).catch(() => { /* the form keeps the current choice; the server still applies its default */ });
  sel.addEventListener("change", () => onChange(sel.value));
  return h("div", { class: "field full" }, h("label", { for: "trial-seeker" }, "Seeker"), sel);
}

/** Children and class of the "Convergence" cell from the trial's state and evidence. */
export function convergenceCell(t, status) {
  const running = status === "running" || status === "ending";
  const byHand = status === "stopped" ? ", then stopped by hand" : "";
  const ev = t.evidence;
  if (ev) {
    const sig = !!ev.significant;
    const gain = Number.isFinite(ev.gain_pct)
      ? `J ${ev.gain_pct >= 0 ? "+" : ""}${ev.gain_pct.toFixed(1)} % vs θ0` + (Array.isArray(ev.gain_ci_pct)
        ? ` [${ev.gain_ci_pct[0].toFixed(1)}, ${ev.gain_ci_pct[1].toFixed(1)}]` : "") : "";
    const p = Number.isFinite(ev.p_value) ? `p = ${ev.p_value.toPrecision(2)}` : "";
    const detail = [gain, p, `moved ${Number(ev.travel_deg).toFixed(0)}°`].filter(Boolean).join(" · ") + byHand;
    const head = t.converged
      ? (sig ? "Converged (significant)" : "Criterion met — not significant")
      : (sig ? "Not converged (effect significant)" : "Not converged");
    const cls = t.converged && sig ? "conv ok" : t.converged ? "conv warn" : "conv";
    return [[h("b", { "data-testid": "trial-verdict" }, head), h("span", { title: ev.reason || "" }, detail)], cls];
  }
  if (t.converged) {
    const when = Number.isFinite(t.declared_at_s) ? ` at ${t.declared_at_s.toFixed(1)} s` : "";
    return [[h("b", {}, "Criterion met"), h("span", {}, running ? `${when}; evidence when the trial ends` : `${when}${byHand}`)], "conv"];
  }
  const why = { running: "±10° for 10 s", ending: "±10° for 10 s", stopped: "stopped by hand", aborted: "aborted", interrupted: "interrupted" }[status] || "";
  return [[h("b", {}, running ? "Searching…" : "Not converged"), h("span", {}, why)], "conv"];
}

/** θ plot overlays: the seeker's estimate of θ* with its 95 % band (dashed), when it has one. */
export function estimateOverlays(t) {
  const ev = t.evidence || {};
  const est = t.seeker_estimate || ev.seeker_estimate || null;
  const opt = est && Number.isFinite(est.optimum_deg) ? est.optimum_deg : ev.optimum_deg;
  const ci = est && Array.isArray(est.ci_deg) ? est.ci_deg : ev.ci_deg;
  const out = { bands: [], hlines: [] };
  if (!Number.isFinite(opt)) return out;
  if (Array.isArray(ci) && ci[0] <= ci[1]) {
    out.bands.push({ y0: ci[0], y1: ci[1], fill: "rgba(154,91,0,.10)", stroke: "rgba(154,91,0,.45)" });
  }
  out.hlines.push({ y: opt, color: "#9a5b00", width: 1.5, dash: [5, 4], label: `θ* ${opt.toFixed(1)}° (seeker)` });
  return out;
}
