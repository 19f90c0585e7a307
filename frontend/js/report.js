// Trial report: summary numbers, plots of θ, J and activations from the stored samples
// (GET /api/trials/{id}/samples?format=json, decimated client-side by the charts),
// configuration, exports (CSV, JSON, MATLAB .mat) and a print layout.

import { api, download } from "./api.js";
import { ESC_FIELDS, fmt, fmtDate, fmtJ, h, levelOf, MUSCLES, statusPill, toast, weightsText } from "./dom.js";
import { byName, settingsSchema } from "./settings.js";
import { extraOutputsText, objectiveLabel } from "./objective.js";
import { Chart, siTick } from "./plot.js";

const BAND_DEG = 10;
const MAX_REPORT_POINTS = 40000;

/**
 * Columns of a samples answer as {names, col(name) -> Float64Array | null, n}. Accepts a list of
 * row objects, {columns, rows|data: [[...]]}, or columnar {name: [...]} (optionally under
 * "samples" / "data").
 */
export function parseSamples(answer) {
  let obj = answer;
  if (obj && !Array.isArray(obj) && typeof obj === "object" && !obj.columns) {
    if (obj.samples && typeof obj.samples === "object") obj = obj.samples;
    else if (obj.data && typeof obj.data === "object" && !Array.isArray(obj.data)) obj = obj.data;
  }
  const cols = new Map();
  if (Array.isArray(obj)) {
    if (obj.length && typeof obj[0] === "object" && !Array.isArray(obj[0])) {
      for (const k of Object.keys(obj[0])) {
        const a = new Float64Array(obj.length);
        for (let i = 0; i < obj.length; i++) a[i] = num(obj[i][k]);
        cols.set(k, a);
      }
    }
  } else if (obj && Array.isArray(obj.columns)) {
    const rows = Array.isArray(obj.rows) ? obj.rows : Array.isArray(obj.data) ? obj.data : null;
    if (rows) {
      obj.columns.forEach((k, j) => {
        const a = new Float64Array(rows.length);
        for (let i = 0; i < rows.length; i++) a[i] = num(rows[i][j]);
        cols.set(String(k), a);
      });
    } else if (obj.data && typeof obj.data === "object") {
      for (const k of obj.columns) if (Array.isArray(obj.data[k])) cols.set(String(k), Float64Array.from(obj.data[k], num));
    }
  } else if (obj && typeof obj === "object") {
    for (const [k, v] of Object.entries(obj)) if (Array.isArray(v) && (!v.length || typeof v[0] !== "object")) cols.set(k, Float64Array.from(v, num));
  }
  let n = 0;
  for (const a of cols.values()) n = Math.max(n, a.length);
  return { names: [...cols.keys()], col: (k) => cols.get(k) || null, n };
}

function num(v) {
  return v === null || v === undefined || v === "" ? NaN : Number(v);
}

/** The activation column of muscle i: by name, or act_v[i] / activations[i] style. */
export function activationColumn(names, muscleKey, i) {
  const exact = [`act_${muscleKey}`, muscleKey, `activation_${muscleKey}`].find((n) => names.includes(n));
  if (exact) return exact;
  const byName = names.find((n) => n.includes(muscleKey) && !/^(emg|w)_/.test(n));
  if (byName) return byName;
  const patterns = [`act_v[${i}]`, `activations[${i}]`, `act[${i}]`, `act_${i}`, `activation_${i}`];
  return names.find((n) => patterns.includes(n)) || null;
}

function pick(names, candidates) {
  return candidates.find((c) => names.includes(c)) || null;
}

export function mountReport(app, root, trialId) {
  let alive = true;
  const charts = [];
  const body = h("div", { class: "stack" }, h("div", { class: "empty" }, `Loading trial ${trialId}…`));
  root.append(body);

  const exportBtn = (label, format, ext) => h("button", {
    type: "button", class: "btn", "data-testid": `export-${format}`,
    onclick: async (ev) => {
      const b = ev.currentTarget;
      b.disabled = true;
      try {
        await download(`/api/trials/${trialId}/samples`, { format }, `myoseek-trial-${trialId}.${ext}`);
      } catch (e) {
        toast(`${label} export failed: ${e.message}`, "error");
      } finally {
        b.disabled = false;
      }
    },
  }, label);

  (async () => {
    let trial;
    try {
      trial = await api("GET", `/api/trials/${trialId}`);
    } catch (e) {
      body.replaceChildren(h("div", { class: "card" }, h("div", { class: "empty" }, `Trial ${trialId} could not be loaded: ${e.message}`)));
      return;
    }
    if (!alive) return;
    let subject = null;
    if (trial.subject_id) {
      try {
        subject = await api("GET", `/api/subjects/${trial.subject_id}`);
      } catch {
        subject = null;
      }
    }
    let escUnits = {};
    try {
      escUnits = Object.fromEntries(Object.values(byName(await settingsSchema(), "esc")).map((st) => [st.name, st.unit]));
    } catch {
      escUnits = {}; // the report still shows the values, without their units
    }
    if (!alive) return;
    render(trial, subject, escUnits);
    loadSamples(trial);
  })();

  function render(t, subject, escUnits) {
    const title = `Trial #${t.id}${subject ? ` — subject ${subject.code}` : ""}`;
    const tile = (k, v, unit, testid) => h("div", { class: "tile" }, h("div", { class: "k" }, k),
      h("div", { class: "big", "data-testid": testid }, v, unit ? h("small", {}, ` ${unit}`) : null));
    const thetaCanvas = h("canvas", { class: "plot tall", "data-testid": "report-theta-plot", role: "img", "aria-label": "Orientation over the trial" });
    const jCanvas = h("canvas", { class: "plot", "data-testid": "report-j-plot", role: "img", "aria-label": "Muscle performance over the trial" });
    const actCanvas = h("canvas", { class: "plot", "data-testid": "report-activation-plot", role: "img", "aria-label": "Activations over the trial" });
    const legend = (entries) => h("div", { class: "legend" }, entries.map(([c, l, band]) => h("span", {}, h("i", { class: band ? "band" : "", style: `background:${c}` }), l)));
    const plotCard = (ttl, canvas, leg) => h("section", { class: "card plot-card" },
      h("div", { class: "card-h" }, h("h3", {}, ttl), h("span", { class: "spacer" }), leg), h("div", { class: "card-b" }, canvas));
    const status = h("div", { class: "muted", id: "samples-state" }, "Loading samples…");

    const cfg = t.esc || {};
    const escRows = ESC_FIELDS.map((e) => h("tr", {}, h("th", {}, e.label, " ",
      escUnits[e.key] ? h("span", { class: "unit" }, `(${escUnits[e.key]})`) : null), h("td", {}, cfg[e.key] ?? "—")));
    const initial = t.initial_weights || t.weights;
    const prioRows = MUSCLES.map((m, i) => {
      const w = Array.isArray(initial) ? initial[i] : null;
      const lvl = levelOf(w);
      return h("tr", {}, h("th", {}, h("i", { class: "swatch", style: `display:inline-block;width:10px;height:10px;border-radius:2px;margin-right:6px;background:${m.color}` }), m.label),
        h("td", {}, w === null ? "—" : `${w}${lvl ? ` (${lvl})` : ""}`));
    });
    const changes = (t.weight_changes || []).map((c) => h("tr", {}, h("th", {}, `t = ${fmt(c.t_s, 1)} s${c.by ? ` · ${c.by}` : ""}`), h("td", {}, weightsText(c.weights))));

    body.replaceChildren(
      h("div", { class: "print-only" }, h("div", { class: "muted" }, `MyoSeek trial report · printed ${new Date().toLocaleString()}`)),
      h("div", { class: "page-title" },
        h("a", { href: "#/trials", class: "no-print" }, "← Trials"),
        h("h1", { "data-testid": "report-title" }, title), statusPill(t.status, { "data-testid": "report-status" }),
        h("span", { class: "spacer" }),
        h("div", { class: "row no-print" },
          h("span", { class: "k" }, "Export samples"),
          exportBtn("CSV", "csv", "csv"), exportBtn("JSON", "json", "json"), exportBtn("MATLAB .mat", "mat", "mat"),
          h("button", { type: "button", class: "btn-primary", onclick: () => window.print() }, "Print report"))),
      h("div", { class: "tiles" },
        tile("Solution", fmt(t.solution_deg, 1), Number.isFinite(t.solution_deg) ? "°" : "", "report-solution"),
        tile("Convergence time", fmt(t.convergence_time_s, 1), Number.isFinite(t.convergence_time_s) ? "s" : "", "report-convergence-time"),
        tile("RMS tracking error", fmt(t.rms_tracking_error_cm, 2), Number.isFinite(t.rms_tracking_error_cm) ? "cm" : "", "report-rms"),
        tile("Mean J", fmtJ(t.mean_J, t.objective_units), "", "report-mean-j"),
        tile("Duration", fmt(t.duration_s, 1), Number.isFinite(t.duration_s) ? "s" : "", "report-duration"),
        tile("Final θ̂", fmt(t.theta_deg, 1), Number.isFinite(t.theta_deg) ? "°" : "", "report-final-theta")),
      plotCard("Orientation θ (deg)", thetaCanvas, legend([["#16365f", "θ̂ estimate"], ["#8fb3e3", "θ applied"], ["rgba(27,127,59,.3)", "solution ±10°", true]])),
      h("div", { class: "grid cols-2" },
        plotCard("Muscle performance J", jCanvas, legend([["#0b5cad", "J filtered"], ["#9aa6b4", "J"]])),
        plotCard("Activations", actCanvas, legend(MUSCLES.map((m) => [m.color, m.label])))),
      status,
      h("div", { class: "grid cols-3" },
        h("section", { class: "card" }, h("div", { class: "card-h" }, h("h2", {}, "Trial")),
          h("div", { class: "card-b" }, h("table", { class: "kv" }, h("tbody", {},
            h("tr", {}, h("th", {}, "Subject"), h("td", {}, subject ? subject.code : "—")),
            h("tr", {}, h("th", {}, "Session"), h("td", {}, t.session_id ? `#${t.session_id}` : "—")),
            h("tr", {}, h("th", {}, "Started"), h("td", {}, fmtDate(t.started_at))),
            h("tr", {}, h("th", {}, "Ended"), h("td", {}, fmtDate(t.ended_at))),
            h("tr", {}, h("th", {}, "Status"), h("td", {}, t.status)),
            h("tr", {}, h("th", {}, "Converged"), h("td", {}, t.converged ? "criterion met" : "no")),
            h("tr", {}, h("th", {}, "Verdict"), h("td", { "data-testid": "report-verdict", title: (t.evidence && t.evidence.reason) || "" },
              t.evidence ? `${t.evidence.label}${Number.isFinite(t.evidence.gain_pct) ? ` · J ${t.evidence.gain_pct.toFixed(1)} % vs θ0` : ""}${Number.isFinite(t.evidence.p_value) ? ` · p = ${t.evidence.p_value.toPrecision(2)}` : ""}` : "—")),
            h("tr", {}, h("th", {}, "Samples (lost)"), h("td", {}, `${t.n_samples ?? "—"} (${t.lost_samples ?? 0})`)),
            h("tr", {}, h("th", {}, "Safety flags seen"), h("td", {}, (t.flags_seen || []).join(", ") || "none")),
            t.fault ? h("tr", {}, h("th", {}, "Fault"), h("td", {}, t.fault)) : null)))),
        h("section", { class: "card" }, h("div", { class: "card-h" }, h("h2", {}, "Priorities W_m")),
          h("div", { class: "card-b" }, h("table", { class: "kv" }, h("tbody", {}, prioRows,
            h("tr", {}, h("th", {}, "Final W_m"), h("td", {}, weightsText(t.weights))), changes)))),
        h("section", { class: "card" }, h("div", { class: "card-h" }, h("h2", {}, "Configuration")),
          h("div", { class: "card-b" }, h("table", { class: "kv" }, h("tbody", {},
            h("tr", {}, h("th", {}, "Initial orientation θ0 ", h("span", { class: "unit" }, "(deg)")), h("td", {}, fmt(t.theta0_deg, 1))),
            h("tr", {}, h("th", {}, "Maximum duration ", h("span", { class: "unit" }, "(s)")), h("td", {}, fmt(t.max_duration_s, 0))),
            h("tr", {}, h("th", {}, "Stop on convergence"), h("td", {}, t.stop_on_convergence ? "yes" : "no")),
            h("tr", {}, h("th", {}, "Objective"), h("td", { "data-testid": "report-objective" },
              objectiveLabel(t.objective || "weighted", t.objective_params))),
            t.objective_outputs && Object.keys(t.objective_outputs).length
              ? h("tr", {}, h("th", {}, "Objective outputs (last)"), h("td", { "data-testid": "report-objective-outputs" },
                extraOutputsText(Object.keys(t.objective_outputs), t.objective_outputs, t.objective_units)))
              : null,
            escRows))))));

    const thetaChart = new Chart(thetaCanvas, {
      series: [{ label: "θ̂", color: "#16365f", width: 2 }, { label: "θ", color: "#8fb3e3", width: 1 }],
      windowS: null, y: { min: -90, max: 90 }, yTicks: 30, yFormat: (v) => `${v}°`,
    });
    const jChart = new Chart(jCanvas, {
      series: [{ label: "J_f", color: "#0b5cad", width: 2 }, { label: "J", color: "#9aa6b4", width: 1 }],
      windowS: null, y: { auto: true, minSpan: 1e-6 }, yFormat: t.objective_units === "mvc" ? null : siTick("V"),
    });
    const actChart = new Chart(actCanvas, {
      series: MUSCLES.map((m) => ({ label: m.label, color: m.color, width: 1.4 })),
      decimate: "mean", windowS: null, y: { auto: true, includeZero: true, minSpan: 1e-6 },
      yFormat: t.objective_units === "mvc" ? null : siTick("V"),
    });
    charts.push(thetaChart, jChart, actChart);
    for (const c of charts) app.loop.add(c);
    const vlines = (t.weight_changes || []).filter((c) => Number.isFinite(c.t_s)).map((c) => ({ t: c.t_s, color: "#9a5b00", label: "W_m changed", dash: [3, 3] }));
    const o = { vlines: [...vlines], bands: [], hlines: [] };
    if (Number.isFinite(t.solution_deg)) {
      o.bands.push({ y0: t.solution_deg - BAND_DEG, y1: t.solution_deg + BAND_DEG, fill: "rgba(27,127,59,.12)", stroke: "rgba(27,127,59,.55)" });
      o.hlines.push({ y: t.solution_deg, color: "#1b7f3b", width: 2, label: `solution ${t.solution_deg.toFixed(1)}°` });
    }
    if (Number.isFinite(t.convergence_time_s)) o.vlines.push({ t: t.convergence_time_s, color: "#1b7f3b", label: `converged ${t.convergence_time_s.toFixed(1)} s` });
    thetaChart.setOverlays(o);
    jChart.setOverlays({ vlines });
    window.addEventListener("beforeprint", remeasure);
    window.addEventListener("afterprint", remeasure);
  }

  function remeasure() {
    for (const c of charts) c.measure();
  }

  async function loadSamples(trial) {
    const state = () => root.querySelector("#samples-state");
    // the server keeps every step-th sample: ~40 000 points are plenty for a page-wide plot
    const n = Number(trial && trial.n_samples) || 0;
    const step = Math.max(1, Math.floor(n / MAX_REPORT_POINTS));
    let answer;
    try {
      answer = await api("GET", `/api/trials/${trialId}/samples`, { query: { format: "json", step: step > 1 ? step : undefined } });
    } catch (e) {
      if (state()) state().textContent = `Samples unavailable: ${e.message}`;
      return;
    }
    if (!alive || charts.length < 3) return;
    const s = parseSamples(answer);
    const t = s.col(pick(s.names, ["t_s", "t", "time_s"]));
    if (!t || !s.n) {
      state().textContent = "This trial has no recorded samples.";
      return;
    }
    const col = (cands) => {
      const name = pick(s.names, cands);
      return name ? Float32Array.from(s.col(name)) : new Float32Array(t.length).fill(NaN);
    };
    const [thetaChart, jChart, actChart] = charts;
    // the export is in SI units (theta_*_rad); the page shows degrees
    const deg = (cands) => col(cands).map((x) => (x * 180) / Math.PI);
    thetaChart.setData(t, [deg(["theta_hat_rad"]), deg(["theta_rad"])]);
    jChart.setData(t, [col(["J_f", "j_f"]), col(["J", "j"])]);
    actChart.setData(t, MUSCLES.map((m, i) => {
      const name = activationColumn(s.names, m.key, i);
      return name ? Float32Array.from(s.col(name)) : new Float32Array(t.length).fill(NaN);
    }));
    const rate = t.length > 1 ? (t.length - 1) / (t[t.length - 1] - t[0]) : NaN;
    state().textContent = `${s.n.toLocaleString()} samples${Number.isFinite(rate) ? ` at ${rate.toFixed(0)} Hz` : ""}, drawn decimated to the plot width.`;
  }

  return () => {
    alive = false;
    for (const c of charts) app.loop.remove(c);
    window.removeEventListener("beforeprint", remeasure);
    window.removeEventListener("afterprint", remeasure);
  };
}
