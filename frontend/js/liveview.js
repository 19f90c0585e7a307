// The live page: trial set-up (subject, session, priorities, θ0, ESC parameters), the running
// trial's state, live plots of θ, J, activations and tracking error, and the subject's view.
// Activations are plotted in volts, or as %MVC when the trial's session (else the selected one)
// has a calibration: %MVC = 100·(envelope − rest_v)/(mvc_v − rest_v), not clipped, so an effort
// beyond the calibrated maximum shows as such.

import { api, ApiError, items } from "./api.js";
import {
  clearFieldErrors,
  ESC_FIELDS,
  fmt,
  h,
  loadState,
  MUSCLES,
  PRIORITY_GAINS,
  saveState,
  showFieldErrors,
  toast,
  weightsText,
  sessionLabel,
  fmtVolts,
} from "./dom.js";
import { openDisplayDialog } from "./displaylink.js";
import { runStepText } from "./runwatch.js";
import { Chart, siTick } from "./plot.js";
import { ExercisePicker } from "./exercise.js";
import { ProbePanel } from "./probe.js";
import { convergenceCell, estimateOverlays, seekerField } from "./seeker.js";
import { extraOutputs, extraOutputsText, objectiveLabel, objectiveSpec, ObjectivePicker } from "./objective.js";
import { applyBounds, byName, defaultsLine, settingsSchema } from "./settings.js";
import { SubjectView } from "./subjectview.js";

const WINDOW_S = 60;
const CAPACITY = 8192; // > 60 s at 60 Hz frames
const BAND_DEG = 10; // convergence criterion: θ̂ within ±10° for 10 s
const HOLD_S = 10;
const FINAL = new Set(["converged", "completed", "stopped", "aborted", "interrupted"]);
const STRIP_PERIOD_MS = 100;
const RMS_FRAMES = 60; // ≈ 2 s of frames at 30 Hz: one cursor revolution
const NO_ACTIVATIONS = [NaN, NaN, NaN, NaN];

const DEFAULT_FORM = {
  subject_id: "",
  session_id: "new",
  prio: Object.fromEntries(MUSCLES.map((m) => [m.key, { level: "medium", custom: "" }])),
  // the defaults of θ0, the duration and the ESC block come from GET /api/settings/schema
  // (loadSettings); "" = not set yet
  theta0_deg: "",
  max_duration_s: "",
  stop_on_convergence: true,
  esc: Object.fromEntries(ESC_FIELDS.map((f) => [f.key, ""])),
  advOpen: false,
  act_mvc: false,
};

const FIELD_LABELS = {
  theta0_deg: "Initial orientation θ0",
  max_duration_s: "Maximum duration",
  t_rev_s: "Revolution period",
  subject_id: "Subject",
  session_id: "Session",
  weights: "Priorities",
  priorities: "Priorities",
  esc: "ESC parameters",
  objective: "Objective",
  objective_params: "Objective settings",
  ...Object.fromEntries(ESC_FIELDS.map((f) => [`esc.${f.key}`, f.label])),
  ...Object.fromEntries(MUSCLES.map((m) => [`priorities.${m.key}`, `Priority of ${m.label.toLowerCase()}`])),
};

export class LiveView {
  constructor(app, root) {
    this.app = app;
    this.root = root;
    const saved = loadState("trialForm") || {};
    this.form = { ...structuredClone(DEFAULT_FORM), ...saved };
    this.form.prio = { ...structuredClone(DEFAULT_FORM.prio), ...(saved.prio || {}) };
    this.form.esc = { ...structuredClone(DEFAULT_FORM.esc), ...(saved.esc || {}) };
    this.trial = null; // {id, status, weights, converged, solution_deg, declared_at_s, t_s, theta_hat, session_id}
    this.calib = null; // {sessionId, id, rest: [V], span: [V]} of the session in view, if calibrated
    this.calibFor = undefined; // session id whose calibration was last looked up
    this.actMvcCal = null; // the calibration the activation chart's data is scaled with (null: volts)
    this.actScratch = new Float64Array(MUSCLES.length);
    this.lastFrame = null;
    this.trackErr = new Float32Array(RMS_FRAMES);
    this.trackN = 0;
    this.trackHead = 0;
    this.stripDirty = true;
    this.stripAt = 0;
    this.weightMarks = [];
    this.subjects = [];
    this.build();
    this.loadSettings();
    app.loop.add(this);
    app.on((kind, data) => this.onAppEvent(kind, data));
    if (!app.bench) this.loadSubjects();
  }

  // ------------------------------------------------------------------ building
  build() {
    const f = this.form;
    this.subjectSel = h("select", { id: "trial-subject", "data-field": "subject_id", "data-label": "Subject", "data-testid": "trial-subject" });
    this.sessionSel = h("select", { id: "trial-session", "data-field": "session_id", "data-label": "Session", "data-testid": "trial-session" });
    this.subjectSel.addEventListener("change", () => {
      this.form.subject_id = this.subjectSel.value;
      this.form.session_id = "new";
      this.persist();
      this.loadSessions();
    });
    this.sessionSel.addEventListener("change", () => {
      this.form.session_id = this.sessionSel.value;
      this.persist();
      this.loadCalibration();
    });

    const setupCard = h("section", { class: "card", "aria-labelledby": "h-subject" },
      h("div", { class: "card-h" }, h("h2", { id: "h-subject" }, "Subject and session"), h("span", { class: "spacer" }),
        h("a", { href: "#/subjects", class: "hint" }, "Manage subjects")),
      h("div", { class: "card-b" },
        h("div", { class: "field" }, h("label", { for: "trial-subject" }, "Subject (pseudonymous code)"), this.subjectSel, h("span", { class: "err" })),
        h("div", { class: "field" }, h("label", { for: "trial-session" }, "Session"), this.sessionSel, h("span", { class: "err" }))));

    // priorities
    this.prioControls = {};
    const rows = MUSCLES.map((m) => {
      const sel = h("select", {
        id: `prio-${m.key}`, "data-testid": `priority-${m.key}`, "aria-label": `Priority of ${m.label}`,
      }, h("option", { value: "low" }, "Low"), h("option", { value: "medium" }, "Medium"),
      h("option", { value: "high" }, "High"), h("option", { value: "custom" }, "Custom"));
      const num = h("input", {
        type: "number", min: "0", step: "0.5", inputmode: "decimal",
        "data-testid": `priority-${m.key}-custom`, "aria-label": `Custom weight of ${m.label}`,
      });
      const p = f.prio[m.key] || { level: "medium", custom: "" };
      sel.value = p.level;
      num.value = p.level === "custom" ? p.custom : String(PRIORITY_GAINS[p.level]);
      num.disabled = p.level !== "custom";
      sel.addEventListener("change", () => {
        const lvl = sel.value;
        num.disabled = lvl !== "custom";
        if (lvl !== "custom") num.value = String(PRIORITY_GAINS[lvl]);
        else {
          num.value = this.form.prio[m.key].custom || num.value;
          num.focus();
          num.select();
        }
        this.form.prio[m.key] = { level: lvl, custom: lvl === "custom" ? num.value : this.form.prio[m.key].custom };
        this.prioChanged();
      });
      num.addEventListener("input", () => {
        this.form.prio[m.key] = { level: "custom", custom: num.value };
        this.prioChanged();
      });
      this.prioControls[m.key] = { sel, num };
      return h("div", { class: "prio-row err-host", "data-field": `priorities.${m.key}`, "data-label": `Priority of ${m.label.toLowerCase()}` },
        h("label", { class: "mname", for: `prio-${m.key}` }, h("i", { class: "swatch", style: `background:${m.color}` }), m.label),
        sel, num, h("span", { class: "err", style: "grid-column:1/-1" }));
    });
    this.wmPreview = h("span", { class: "wm-preview", "data-testid": "weights-preview" });
    this.wmInForce = h("span", { class: "wm-preview" });
    this.applyBtn = h("button", {
      type: "button", class: "btn-primary", "data-testid": "priority-apply", hidden: true,
      onclick: () => this.applyPriorities(),
    }, "Apply to running trial");
    const prioCard = h("section", { class: "card err-host", "data-field": "priorities", "aria-labelledby": "h-prio" },
      h("div", { class: "card-h" }, h("h2", { id: "h-prio" }, "Muscle priorities"), h("span", { class: "spacer" }),
        h("span", { class: "hint" }, "low 1 · medium 3 · high 5")),
      h("div", { class: "card-b", "data-field": "weights", "data-label": "Priorities" },
        rows,
        h("span", { class: "err" }),
        h("div", { class: "row", style: "margin-top:10px; justify-content:space-between" },
          h("span", {}, h("span", { class: "k" }, "W_m "), this.wmPreview),
          h("span", { id: "wm-force-wrap", hidden: true }, h("span", { class: "k" }, "in force "), this.wmInForce))),
      h("div", { class: "card-f row end", id: "apply-row", hidden: true }, this.applyBtn));

    // trial parameters
    const numField = (key, label, unit, value, attrs = {}) => {
      const id = `trial-${key.replace(/\./g, "-")}`;
      const input = h("input", { id, type: "number", value, inputmode: "decimal", "data-testid": id, ...attrs });
      input.addEventListener("input", () => {
        if (key.startsWith("esc.")) this.form.esc[key.slice(4)] = input.value;
        else this.form[key] = input.value;
        this.persist();
      });
      return h("div", { class: "field", "data-field": key, "data-label": label },
        h("label", { for: id }, label, " ", h("span", { class: "unit", "data-testid": `${id}-unit` }, unit ? `(${unit})` : "")),
        input, h("span", { class: "err" }));
    };
    this.stopOnConv = h("input", { type: "checkbox", id: "trial-stop-on-convergence", "data-testid": "trial-stop-on-convergence" });
    this.stopOnConv.checked = !!f.stop_on_convergence;
    this.stopOnConv.addEventListener("change", () => {
      this.form.stop_on_convergence = this.stopOnConv.checked;
      this.persist();
    });
    this.escInputs = h("div", { class: "fields" },
      ESC_FIELDS.map((e) => numField(`esc.${e.key}`, e.label, "", f.esc[e.key], { step: e.step })));
    this.escHint = h("p", { class: "muted", style: "font-size:.85rem", "data-testid": "trial-esc-defaults" }, "Loading the paper defaults…");
    // the exercise (ellipse, period, robot interaction): its period is the revolution period
    this.exercisePicker = new ExercisePicker(f.exercise, (st) => { this.form.exercise = st; this.persist(); });
    // what the seeker maximises: the paper's weighted J by default (GET /api/objectives)
    this.objectivePicker = new ObjectivePicker({ objective: f.objective, objective_params: f.objective_params }, (v) => {
      this.form.objective = v.objective;
      this.form.objective_params = v.objective_params;
      this.persist();
    });
    const adv = h("details", { class: "adv", "data-testid": "trial-advanced" },
      h("summary", {}, "Advanced: objective and extremum seeking parameters"),
      h("div", { class: "adv-body" },
        this.objectivePicker.el,
        seekerField(f.seeker, (v) => { this.form.seeker = v; this.persist(); }),
        this.escHint,
        this.escInputs,
        h("div", { class: "row", style: "margin-top:10px" },
          h("button", { type: "button", class: "btn-sm", onclick: () => this.restoreEscDefaults() }, "Restore paper defaults"))));
    adv.open = !!f.advOpen;
    adv.addEventListener("toggle", () => {
      this.form.advOpen = adv.open;
      this.persist();
    });
    this.startBtn = h("button", { type: "submit", class: "btn-primary btn-lg btn-block", "data-testid": "trial-start" }, "Start trial");
    this.startHint = h("div", { class: "muted", style: "font-size:.85rem; margin-top:8px; text-align:center" });
    this.trialForm = h("form", { class: "card", novalidate: true, "aria-labelledby": "h-trial" },
      h("div", { class: "card-h" }, h("h2", { id: "h-trial" }, "Trial")),
      h("div", { class: "card-b" },
        h("div", { class: "form-err", role: "alert", "data-testid": "trial-form-error" }),
        h("div", { class: "fields" },
          numField("theta0_deg", "Initial orientation θ0", "", f.theta0_deg, { step: "1" }),
          numField("max_duration_s", "Maximum duration", "", f.max_duration_s, { step: "10" }),
          this.exercisePicker.el,
          h("div", { class: "field full" }, h("label", { class: "check" }, this.stopOnConv, "Stop when converged (θ̂ within ±10° for 10 s)"))),
        adv),
      h("div", { class: "card-f" }, this.startBtn, this.startHint));
    this.trialForm.addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.startTrial();
    });

    // status strip
    const cell = (k, v) => h("div", { class: "cell" }, h("div", { class: "k" }, k), v);
    this.elStatus = h("span", { class: "pill lg idle", "data-testid": "trial-status", "aria-live": "polite" }, "idle");
    this.elTrialId = h("span", { class: "muted", style: "margin-left:8px", "data-testid": "trial-id" });
    this.elTime = h("div", { class: "big", "data-testid": "trial-time" }, "—");
    this.elTheta = h("div", { class: "big", "data-testid": "trial-theta" }, "—");
    this.elConv = h("div", { class: "conv", "data-testid": "trial-convergence" }, "—");
    this.elSolution = h("div", { class: "big", "data-testid": "trial-solution", "aria-live": "polite" }, "—");
    this.elTrack = h("div", { class: "big", "data-testid": "trial-tracking" }, "—");
    this.stopBtn = h("button", {
      type: "button", class: "btn-danger-solid btn-lg", "data-testid": "trial-stop", disabled: true,
      onclick: () => this.stopTrial(),
    }, "■ Stop trial");
    this.reportLink = h("a", { class: "btn", hidden: true, "data-testid": "trial-report-link" }, "Open report");
    // the protocol run in progress, if any: its trials are started by the run, not from here
    this.runNote = h("div", { class: "run-note live-run", hidden: true, "data-testid": "live-run", role: "status" });
    const strip = h("section", { class: "card", "aria-labelledby": "h-current" },
      h("div", { class: "card-h" }, h("h2", { id: "h-current" }, "Current trial"), this.elTrialId, h("span", { class: "spacer" }), this.reportLink, this.stopBtn),
      h("div", { class: "trial-strip" },
        cell("Status", h("div", { style: "padding-top:6px" }, this.elStatus)),
        cell("Trial time", this.elTime),
        cell("Orientation θ̂", this.elTheta),
        cell("Convergence", this.elConv),
        cell("Solution", this.elSolution),
        cell("Tracking RMS (2 s)", this.elTrack)));

    // plots
    const thetaCanvas = h("canvas", { class: "plot tall", "data-testid": "theta-plot", role: "img", "aria-label": "Orientation θ over time" });
    const jCanvas = h("canvas", { class: "plot short", "data-testid": "j-plot", role: "img", "aria-label": "Muscle performance J over time" });
    const actCanvas = h("canvas", { class: "plot short", "data-testid": "activation-plot", role: "img", "aria-label": "Muscle activations over time" });
    // the trial's objective, and its outputs beyond J and J_f by declared name (frames' obj_extra)
    this.elObjective = h("div", { class: "muted", style: "font-size:.8rem; margin-top:6px", "data-testid": "trial-objective-live" });
    const trkCanvas = h("canvas", { class: "plot short", "data-testid": "tracking-plot", role: "img", "aria-label": "Tracking error over time" });
    const svCanvas = h("canvas", { class: "subject-view", "data-testid": "subject-view", role: "img", "aria-label": "Subject's view: ellipse, target and hand" });
    this.thetaChart = new Chart(thetaCanvas, {
      series: [{ label: "θ̂", color: "#16365f", width: 2.2 }, { label: "θ", color: "#8fb3e3", width: 1.2 }],
      capacity: CAPACITY, windowS: WINDOW_S, y: { min: -90, max: 90 }, yTicks: 30, yFormat: (v) => `${v}°`,
    });
    this.jChart = new Chart(jCanvas, {
      series: [{ label: "J_f", color: "#0b5cad", width: 2 }, { label: "J", color: "#9aa6b4", width: 1 }],
      capacity: CAPACITY, windowS: WINDOW_S, y: { auto: true, minSpan: 1e-6, emptySpan: 1e-3 }, yFormat: siTick("V"),
    });
    this.actChart = new Chart(actCanvas, {
      series: MUSCLES.map((m) => ({ label: m.label, color: m.color, width: 1.6 })),
      decimate: "mean", capacity: CAPACITY, windowS: WINDOW_S, y: { auto: true, includeZero: true, minSpan: 1e-6, emptySpan: 1e-3 },
      yFormat: siTick("V"),
    });
    this.trkChart = new Chart(trkCanvas, {
      series: [{ label: "|P − P_des|", color: "#b4232a", width: 1.6 }],
      capacity: CAPACITY, windowS: WINDOW_S, y: { auto: true, includeZero: true, minSpan: 1 },
    });
    this.subjectView = new SubjectView(svCanvas, { trail: true });
    for (const c of [this.thetaChart, this.jChart, this.actChart, this.trkChart, this.subjectView]) this.app.loop.add(c);

    const legend = (entries) => h("div", { class: "legend" }, entries.map(([color, label, band]) =>
      h("span", {}, h("i", { class: band ? "band" : "", style: `background:${color}` }), label)));
    const plotCard = (title, canvas, leg, extra, cls = "") => h("section", { class: `card plot-card ${cls}` },
      h("div", { class: "card-h" }, h("h3", {}, title), h("span", { class: "spacer" }), leg, extra || null),
      h("div", { class: "card-b" }, cls === "fill" ? h("div", { class: "plot-fill" }, canvas) : canvas));

    this.viewToggle = h("select", { "aria-label": "Subject view source", style: "width:auto; min-height:32px; padding:2px 6px", disabled: true },
      h("option", { value: "2d" }, "2-D view"), h("option", { value: "viser" }, "3-D scene (viser)"));
    this.viserFrame = h("iframe", { class: "subject-view", title: "Subject display (viser scene)", hidden: true, style: "border:0" });
    this.viewToggle.addEventListener("change", () => this.setViewMode(this.viewToggle.value));
    this.displayMsg = h("span", { class: "muted", "data-testid": "display-message-state" }, "");
    const msgBtn = (label, value) => h("button", { type: "button", class: "btn-sm", onclick: () => this.setDisplayMessage(value) }, label);
    const subjectCard = h("section", { class: "card plot-card", "aria-labelledby": "h-sv" },
      h("div", { class: "card-h" }, h("h3", { id: "h-sv" }, "Subject's view"), h("span", { class: "spacer" }),
        h("button", {
          type: "button", class: "btn-sm", "data-testid": "subject-display",
          title: "Open the full-screen subject display here, or on a tablet with a QR code",
          onclick: () => openDisplayDialog(),
        }, "Subject display…")),
      h("div", { class: "card-b" }, svCanvas, this.viserFrame,
        h("div", { class: "legend", style: "margin-top:8px; justify-content:center" },
          h("span", {}, h("i", { style: "background:#2f7bff; height:10px; width:10px; border-radius:50%" }), "P_des (target)"),
          h("span", {}, h("i", { style: "background:#ff3b30; height:10px; width:10px; border-radius:50%" }), "P (hand)"),
          h("span", {}, h("i", { style: "background:#3d86ff" }), "ellipse at θ"))),
      h("div", { class: "card-f" },
        h("div", { class: "row" }, h("span", { class: "k", style: "min-width:64px" }, "Message"), msgBtn("Rest", "Rest"), msgBtn("Get ready", "Get ready"), msgBtn("Clear", null), this.displayMsg),
        h("div", { class: "row", style: "margin-top:6px" }, h("span", { class: "k", style: "min-width:64px" }, "View"), this.viewToggle)));

    this.actCanvas = actCanvas;
    // under the plot: each muscle's latest plotted value, and the %MVC switch when calibrated
    this.actValues = MUSCLES.map((m) => h("b", { class: "lv", "data-testid": `act-value-${m.key}` }, "—"));
    this.actToggle = h("input", { type: "checkbox", id: "act-mvc", "data-testid": "activation-mvc" });
    this.actToggle.checked = !!this.form.act_mvc;
    this.actToggle.addEventListener("change", () => this.setActivationUnits(this.actToggle.checked));
    this.actToggleWrap = h("label", { class: "check act-toggle", for: "act-mvc", hidden: true }, this.actToggle, "%MVC");
    const actFoot = h("div", { class: "act-foot", title: "Latest plotted value of each muscle" },
      MUSCLES.map((m, i) => h("span", { class: "lv-item", title: m.label },
        h("i", { style: `background:${m.color}` }), h("span", { class: "sr-only" }, `${m.label} `), this.actValues[i])),
      this.actToggleWrap);

    const plots = h("div", { class: "grid live-plots" },
      plotCard("Orientation θ (deg)", thetaCanvas, legend([["#16365f", "θ̂ estimate"], ["#8fb3e3", "θ applied"], ["rgba(11,92,173,.25)", "±10° band (last 10 s)", true], ["#1b7f3b", "solution"]]), null, "fill"),
      subjectCard);
    const jCard = plotCard("Muscle performance J", jCanvas, legend([["#0b5cad", "J filtered"], ["#9aa6b4", "J"]]));
    jCard.querySelector(".card-b").append(this.elObjective);
    const actCard = plotCard("Activations", actCanvas, legend(MUSCLES.map((m) => [m.color, m.label])));
    actCard.querySelector(".card-b").append(actFoot);
    const plots2 = h("div", { class: "grid cols-3" },
      jCard,
      actCard,
      plotCard("Tracking error (cm)", trkCanvas, legend([["#b4232a", "|P − P_des|"]])));

    this.root.append(
      h("div", { class: "grid live-grid" },
        h("div", { class: "stack" }, setupCard, prioCard, this.trialForm, (this.probePanel = new ProbePanel(this)).el),
        h("div", { class: "stack" }, this.runNote, strip, plots, plots2)));
    this.prioChanged(false);
    this.renderControls();
  }

  persist() {
    saveState("trialForm", this.form);
  }

  /** Defaults, bounds and units of the trial form from the server's settings schema; a field
   *  the user has not set takes its default. */
  async loadSettings() {
    let schema;
    try {
      schema = await settingsSchema();
    } catch (e) {
      this.escHint.textContent = `The server's settings are unavailable (${e.message}); empty fields are refused.`;
      return;
    }
    const esc = byName(schema, "esc");
    const trial = byName(schema, "trial");
    this.escDefaults = Object.fromEntries(Object.values(esc).map((s) => [s.name, String(s.default)]));
    for (const e of ESC_FIELDS) this.applySetting(`esc.${e.key}`, esc[e.key]);
    for (const key of ["theta0_deg", "max_duration_s"]) this.applySetting(key, trial[key]);
    const sym = Object.fromEntries(ESC_FIELDS.map((e) => [e.key, e.sym]));
    this.escHint.textContent = `Paper defaults: ${defaultsLine(schema.esc, sym)}.`;
    this.persist();
  }

  applySetting(key, s) {
    if (!s) return;
    const id = `trial-${key.replace(/\./g, "-")}`;
    const input = this.root.querySelector(`#${id}`);
    if (!input) return;
    applyBounds(input, s);
    const unit = this.root.querySelector(`[data-testid="${id}-unit"]`);
    if (unit) unit.textContent = s.unit ? `(${s.unit})` : "";
    const esc = key.startsWith("esc.");
    const cur = esc ? this.form.esc[key.slice(4)] : this.form[key];
    if (cur === "" || cur === undefined || cur === null) {
      if (esc) this.form.esc[key.slice(4)] = String(s.default);
      else this.form[key] = String(s.default);
      input.value = String(s.default);
    }
  }

  restoreEscDefaults() {
    if (!this.escDefaults) return;
    for (const e of ESC_FIELDS) {
      this.form.esc[e.key] = this.escDefaults[e.key];
      this.root.querySelector(`#trial-esc-${e.key}`).value = this.escDefaults[e.key];
    }
    this.persist();
  }

  /** From the landscape probe: the next trial starts at θ* (deg). */
  setTheta0(deg) {
    if (!Number.isFinite(deg)) return;
    const v = String(Math.round(deg * 10) / 10);
    this.form.theta0_deg = v;
    this.root.querySelector("#trial-theta0_deg").value = v;
    this.persist();
    toast(`θ0 set to ${v}°.`);
  }

  /** From the landscape probe: the classic seeker's gain k for the measured curvature. */
  setEscK(k) {
    if (!Number.isFinite(k)) return;
    const v = String(Number(k.toPrecision(3)));
    this.form.esc.k = v;
    this.form.seeker = "classic";
    this.root.querySelector("#trial-esc-k").value = v;
    const sel = this.root.querySelector("#trial-seeker");
    if (sel) sel.value = "classic";
    this.persist();
    toast(`Classic ESC with k = ${v} (Advanced).`);
  }

  shown() {
    for (const c of [this.thetaChart, this.jChart, this.actChart, this.trkChart, this.subjectView]) c.measure();
    if (!this.app.bench) this.loadSubjects();
    this.loadCalibration(true);
  }

  // ------------------------------------------------------------------ %MVC
  /** The session whose calibration applies: the shown trial's, else the one selected. */
  calibrationSession() {
    if (this.trial && Number.isInteger(this.trial.session_id)) return this.trial.session_id;
    const s = Number(this.form.session_id);
    return Number.isInteger(s) && s > 0 ? s : null;
  }

  /** Look up the session's calibration (again if force) and offer %MVC when it has one. */
  async loadCalibration(force = false) {
    if (this.app.bench) return;
    const sid = this.calibrationSession();
    if (!force && sid === this.calibFor) return;
    this.calibFor = sid;
    let cal = null;
    if (sid !== null) {
      try {
        const c = await api("GET", `/api/sessions/${sid}/calibration`);
        if (c && c.rest_v && c.mvc_v) {
          const rest = MUSCLES.map((m) => Number(c.rest_v[m.key]));
          const span = MUSCLES.map((m, i) => Number(c.mvc_v[m.key]) - rest[i]);
          if (rest.every(Number.isFinite) && span.every((x) => Number.isFinite(x) && x > 0)) {
            cal = { sessionId: sid, id: c.calibration_id, rest, span };
          }
        }
      } catch {
        /* no calibration to be had: volts only */
      }
    }
    if (this.calibrationSession() !== sid) return; // the session changed while we asked
    this.setCalibration(cal);
  }

  setCalibration(cal) {
    const same = (a, b) => a && b && a.id === b.id && a.sessionId === b.sessionId
      && a.rest.every((x, i) => x === b.rest[i]) && a.span.every((x, i) => x === b.span[i]);
    const want = this.form.act_mvc && cal ? cal : null;
    if (!same(this.actMvcCal, want)) {
      if (this.actMvcCal) this.rescaleActivations(this.actMvcCal, false);
      if (want) this.rescaleActivations(want, true);
      this.actMvcCal = want;
    }
    this.calib = cal;
    this.actToggleWrap.hidden = !cal;
    this.actToggleWrap.title = cal ? `Calibration #${cal.id} of session ${cal.sessionId}` : "";
    this.renderActivationUnits();
  }

  /** Plot activations as %MVC (true) or volts; the preference is kept with the form. */
  setActivationUnits(mvc) {
    this.form.act_mvc = !!mvc;
    this.persist();
    this.setCalibration(this.calib);
  }

  /** Convert the chart's stored samples in place between volts and %MVC of calibration cal. */
  rescaleActivations(cal, toMvc) {
    const ring = this.actChart.ring;
    for (let s = 0; s < ring.y.length; s++) {
      const ys = ring.y[s];
      const r = cal.rest[s];
      const k = cal.span[s];
      for (let i = 0; i < ring.len; i++) {
        const j = ring.at(i);
        ys[j] = toMvc ? (100 * (ys[j] - r)) / k : r + (ys[j] * k) / 100;
      }
    }
    this.actChart.dirty = true;
  }

  renderActivationUnits() {
    const mvc = !!this.actMvcCal;
    this.actToggle.checked = mvc;
    this.actChart.yFormat = mvc ? (v) => `${Math.round(v)} %` : siTick("V");
    this.actChart.dirty = true;
    this.actCanvas.dataset.units = mvc ? "mvc" : "v";
    this.actCanvas.setAttribute("aria-label", `Muscle activations over time, ${mvc ? "%MVC" : "volts"}`);
    this.renderActivationValues();
  }

  /** The latest plotted activation of each muscle, next to its legend entry. */
  renderActivationValues() {
    const ring = this.actChart.ring;
    const j = ring.len ? ring.at(ring.len - 1) : -1;
    const mvc = !!this.actMvcCal;
    for (let s = 0; s < this.actValues.length; s++) {
      const v = j >= 0 ? ring.y[s][j] : NaN;
      const text = !Number.isFinite(v) ? "—" : mvc ? `${v.toFixed(1)} %` : fmtVolts(v);
      if (this.actValues[s].textContent !== text) this.actValues[s].textContent = text;
    }
  }

  benchWindow() {
    this.trial = { id: 1, status: "running", weights: [1, 5, 3, 5] };
  }

  // ------------------------------------------------------------------ subjects and sessions
  async loadSubjects() {
    try {
      this.subjects = items(await api("GET", "/api/subjects", { query: { limit: 500 } }));
    } catch (e) {
      if (e.status !== 401) toast(`Could not load subjects: ${e.message}`, "error");
      return;
    }
    const sel = this.subjectSel;
    const keep = this.form.subject_id;
    sel.replaceChildren(h("option", { value: "" }, "— no subject (test run) —"),
      ...this.subjects.map((s) => h("option", { value: String(s.id) }, s.code)));
    sel.value = this.subjects.some((s) => String(s.id) === String(keep)) ? String(keep) : "";
    this.form.subject_id = sel.value;
    await this.loadSessions();
  }

  async loadSessions() {
    const sel = this.sessionSel;
    const sid = this.form.subject_id;
    if (!sid) {
      sel.replaceChildren(h("option", { value: "" }, "— none —"));
      sel.disabled = true;
      return;
    }
    sel.disabled = false;
    let sessions = [];
    try {
      sessions = items(await api("GET", "/api/sessions", { query: { subject_id: sid, limit: 100 } }));
    } catch (e) {
      if (e.status !== 401) toast(`Could not load sessions: ${e.message}`, "error");
    }
    sessions.sort((a, b) => b.id - a.id);
    sel.replaceChildren(h("option", { value: "new" }, "New session (created at start)"),
      ...sessions.map((s) => h("option", { value: String(s.id) },
        sessionLabel(s))));
    const keep = this.form.session_id;
    sel.value = sessions.some((s) => String(s.id) === String(keep)) ? String(keep) : "new";
    this.form.session_id = sel.value;
    this.loadCalibration();
  }

  /** Select a subject (and session) from another page. */
  useSubject(subjectId, sessionId) {
    this.form.subject_id = String(subjectId);
    this.form.session_id = sessionId ? String(sessionId) : "new";
    this.persist();
  }

  // ------------------------------------------------------------------ priorities
  priorities() {
    const out = {};
    for (const m of MUSCLES) {
      const p = this.form.prio[m.key];
      out[m.key] = p.level === "custom" ? (p.custom === "" ? NaN : Number(p.custom)) : p.level;
    }
    return out;
  }

  weights() {
    const p = this.priorities();
    return MUSCLES.map((m) => (typeof p[m.key] === "string" ? PRIORITY_GAINS[p[m.key]] : p[m.key]));
  }

  prioChanged(save = true) {
    const w = this.weights();
    this.wmPreview.textContent = w.every(Number.isFinite) ? weightsText(w) : "incomplete";
    if (save) this.persist();
    this.renderControls();
  }

  clientPriorityErrors() {
    const fields = {};
    const p = this.priorities();
    for (const m of MUSCLES) {
      const v = p[m.key];
      if (typeof v === "number" && !(Number.isFinite(v) && v >= 0)) fields[`priorities.${m.key}`] = "custom weight must be a number ≥ 0";
    }
    if (!Object.keys(fields).length && this.weights().every((x) => x === 0)) fields.priorities = "at least one weight must be above 0";
    return fields;
  }

  async applyPriorities() {
    if (!this.trial || this.trial.status !== "running") return;
    const host = this.root.querySelector("[data-field=priorities]");
    clearFieldErrors(host);
    const bad = this.clientPriorityErrors();
    if (Object.keys(bad).length) {
      showFieldErrors(host, new ApiError(422, "invalid priorities", bad), FIELD_LABELS);
      return;
    }
    this.applyBtn.disabled = true;
    try {
      const out = await api("PUT", `/api/trials/${this.trial.id}/weights`, { body: { priorities: this.priorities() } });
      const w = out && out.weights ? out.weights : this.weights();
      this.trial.weights = w;
      const t = this.lastFrame && Number.isFinite(this.lastFrame.t_s) ? this.lastFrame.t_s : null;
      if (t !== null) this.weightMarks.push(t);
      toast(`Priorities applied: W_m = ${weightsText(w)}${t !== null ? ` at t = ${t.toFixed(1)} s` : ""}.`);
      this.stripDirty = true;
    } catch (e) {
      showFieldErrors(host, e, FIELD_LABELS);
    } finally {
      this.applyBtn.disabled = false;
      this.renderControls();
    }
  }

  // ------------------------------------------------------------------ start / stop
  collectBody(errors) {
    const num = (key, raw) => {
      if (raw === "" || raw === null || raw === undefined) {
        errors[key] = "required";
        return undefined;
      }
      const v = Number(raw);
      if (!Number.isFinite(v)) {
        errors[key] = "must be a number";
        return undefined;
      }
      return v;
    };
    Object.assign(errors, this.clientPriorityErrors());
    const body = {
      priorities: this.priorities(),
      theta0_deg: num("theta0_deg", this.form.theta0_deg),
      max_duration_s: num("max_duration_s", this.form.max_duration_s),
      stop_on_convergence: !!this.form.stop_on_convergence,
      exercise: this.exercisePicker.value(),
      esc: Object.fromEntries(ESC_FIELDS.map((e) => [e.key, num(`esc.${e.key}`, this.form.esc[e.key])])),
      seeker: this.form.seeker || "model",
    };
    const obj = this.objectivePicker.value();
    if (obj.objective) {
      body.objective = obj.objective;
      body.objective_params = Object.fromEntries(Object.entries(obj.objective_params)
        .map(([k, v]) => [k, num(`objective_params.${k}`, v)]));
    }
    if (this.form.subject_id) body.subject_id = Number(this.form.subject_id);
    return body;
  }

  async startTrial() {
    const root = this.root;
    clearFieldErrors(root);
    const errors = {};
    const body = this.collectBody(errors);
    if (Object.keys(errors).length) {
      showFieldErrors(root, new ApiError(422, "invalid input", errors), FIELD_LABELS);
      return;
    }
    this.startBtn.disabled = true;
    this.startBtn.textContent = "Starting…";
    try {
      if (body.subject_id && this.form.session_id === "new") {
        const sess = await api("POST", "/api/sessions", { body: { subject_id: body.subject_id } });
        this.form.session_id = String(sess.id);
        this.persist();
        await this.loadSessions();
      }
      if (body.subject_id && this.form.session_id) body.session_id = Number(this.form.session_id);
      const out = await api("POST", "/api/trials", { body });
      this.beginTrial(out.id, out);
      toast(`Trial ${out.id} started.`);
      if (body.subject_id) this.loadSessions(); // the session's trial count changed
    } catch (e) {
      showFieldErrors(root, e, FIELD_LABELS);
      if (e.status === 409) root.querySelector(".form-err").textContent = `Cannot start: ${e.message}`;
    } finally {
      this.startBtn.textContent = "Start trial";
      this.renderControls();
    }
  }

  async stopTrial() {
    if (!this.trial) return;
    this.stopBtn.disabled = true;
    try {
      const out = await api("POST", `/api/trials/${this.trial.id}/stop`);
      this.applyDetail(out);
    } catch (e) {
      toast(`Stop failed: ${e.message}`, "error");
      this.refreshDetail();
    } finally {
      this.renderControls();
    }
  }

  async setDisplayMessage(message) {
    try {
      const out = await api("POST", "/api/display", { body: { message } });
      const shown = out ? out.message ?? out.display_message : null;
      this.displayMsg.textContent = shown ? `showing “${shown}”` : "none";
    } catch (e) {
      toast(`Display message not set: ${e.message}`, "error");
    }
  }

  // ------------------------------------------------------------------ trial state
  beginTrial(id, detail) {
    this.trial = { id, status: "running", weights: null, converged: false, solution_deg: null, declared_at_s: null };
    for (const c of [this.thetaChart, this.jChart, this.actChart, this.trkChart]) c.clear();
    this.subjectView.clearTrail();
    this.weightMarks = [];
    this.trackN = 0;
    this.trackHead = 0;
    if (detail) this.applyDetail(detail);
    else this.refreshDetail(); // its session decides the %MVC calibration
    this.stripDirty = true;
    this.renderControls();
  }

  applyDetail(d) {
    if (!d || !this.trial || d.id !== this.trial.id) return;
    const t = this.trial;
    t.status = d.status || t.status;
    if (Array.isArray(d.weights)) t.weights = d.weights;
    if (FINAL.has(t.status)) {
      // the stored result decides once the trial has ended (frames may have said otherwise)
      t.converged = !!d.converged;
      t.solution_deg = Number.isFinite(d.solution_deg) ? d.solution_deg : null;
      t.declared_at_s = Number.isFinite(d.convergence_time_s) ? d.convergence_time_s : null;
    } else if (d.converged) t.converged = true;
    if (Number.isFinite(d.solution_deg)) t.solution_deg = d.solution_deg;
    if (Number.isFinite(d.convergence_time_s)) t.declared_at_s = d.convergence_time_s;
    if (Number.isFinite(d.rms_tracking_error_cm)) t.rms_cm = d.rms_tracking_error_cm;
    if (Number.isFinite(d.duration_s)) t.duration_s = d.duration_s;
    if (d.objective_units && d.objective_units !== t.objective_units) {
      t.objective_units = d.objective_units; // J in volts (paper) or in fractions of MVC
      this.jChart.yFormat = d.objective_units === "mvc" ? null : siTick("V");
      this.jChart.dirty = true;
    }
    if (d.evidence) t.evidence = d.evidence;
    if (d.objective && d.objective !== t.objective) {
      t.objective = d.objective;
      t.objective_params = d.objective_params || {};
      t.extra_names = [];
      objectiveSpec(d.objective).then((spec) => {
        if (this.trial === t) {
          t.extra_names = extraOutputs(spec).map((o) => o.name);
          this.stripDirty = true;
        }
      }).catch(() => { /* named once the listing loads */ });
    }
    if (d.objective_outputs) t.objective_outputs = d.objective_outputs;
    if (d.probe && this.probePanel) this.probePanel.show(d.probe);
    if (Number.isInteger(d.session_id) && d.session_id !== t.session_id) {
      t.session_id = d.session_id;
      this.loadCalibration();
    }
    if (Array.isArray(d.weight_changes)) {
      this.weightMarks = d.weight_changes.map((c) => c.t_s).filter(Number.isFinite);
    }
    this.stripDirty = true;
    this.renderControls();
  }

  async refreshDetail() {
    if (!this.trial || this.app.bench) return;
    try {
      this.applyDetail(await api("GET", `/api/trials/${this.trial.id}`));
    } catch {
      /* the next status poll retries */
    }
  }

  onAppEvent(kind, data) {
    if (kind === "estop" || kind === "me") this.renderControls();
    if (kind === "run") this.renderRun(data);
    if (kind === "status") {
      const st = data;
      const tr = st.trial;
      if (tr && (!this.trial || tr.id !== this.trial.id) && tr.status === "running") this.beginTrial(tr.id);
      if (this.trial && tr && tr.id === this.trial.id) {
        if (tr.status && tr.status !== this.trial.status) {
          this.trial.status = tr.status;
          if (FINAL.has(tr.status)) this.refreshDetail();
        }
        if (!FINAL.has(this.trial.status)) { // once ended, the stored result (applyDetail) decides
          if (tr.converged) this.trial.converged = true;
          if (Number.isFinite(tr.solution_deg)) this.trial.solution_deg = tr.solution_deg;
        }
        this.stripDirty = true;
      } else if (this.trial && this.trial.status === "running" && !tr) {
        this.refreshDetail();
      }
      this.displayMsg.textContent = st.display_message ? `showing “${st.display_message}”` : "none";
      this.updateViser(st);
      this.renderControls();
    }
  }

  onFrame(f) {
    this.lastFrame = f;
    this.subjectView.update(f);
    const tr = f.trial;
    if (tr && tr.status === "running" && (!this.trial || tr.id !== this.trial.id)) this.beginTrial(tr.id);
    const t = this.trial;
    if (!t) return;
    if (tr && tr.id === t.id) {
      if (Array.isArray(tr.weights)) t.weights = tr.weights;
      if (tr.status && tr.status !== t.status) {
        t.status = tr.status;
        if (FINAL.has(tr.status)) this.refreshDetail();
        this.renderControls();
      }
      const c = f.convergence || {};
      if (!FINAL.has(t.status)) {
        if (c.converged || f.converged) t.converged = true;
        if (Number.isFinite(c.solution_deg)) t.solution_deg = c.solution_deg;
        if (Number.isFinite(c.declared_at_s)) t.declared_at_s = c.declared_at_s;
      }
      // between trials t_s is the loop clock: a row far past the trial's own time is not ours
      const idleRow = Number.isFinite(tr.t_s) && f.t_s > tr.t_s + 5;
      if (t.status === "running" && Number.isFinite(f.t_s) && !idleRow) this.pushSample(f);
      if (Array.isArray(f.obj_extra)) t.obj_extra = f.obj_extra;
    } else if (t.status === "running" && !tr) {
      // the trial ended between two frames: its final status comes from the REST detail
      t.status = "ending";
      this.refreshDetail();
    }
    this.stripDirty = true;
  }

  pushSample(f) {
    const t = f.t_s;
    if (this.thetaChart.ring.len && t < this.thetaChart.ring.lastT()) return; // out of order
    this.trial.t_s = t;
    this.trial.theta_hat = f.theta_hat_deg;
    this.thetaChart.push(t, [f.theta_hat_deg, f.theta_deg]);
    this.jChart.push(t, [f.J_f, f.J]);
    const act = Array.isArray(f.activations) ? f.activations : NO_ACTIVATIONS;
    const cal = this.actMvcCal;
    if (cal) {
      const out = this.actScratch;
      for (let i = 0; i < out.length; i++) {
        const v = act[i];
        out[i] = v === null || v === undefined ? NaN : (100 * (v - cal.rest[i])) / cal.span[i];
      }
      this.actChart.push(t, out);
    } else {
      this.actChart.push(t, act);
    }
    let e = NaN;
    if (Array.isArray(f.p_m) && Array.isArray(f.p_des_m)) {
      e = Math.hypot(f.p_m[0] - f.p_des_m[0], f.p_m[1] - f.p_des_m[1]) * 100;
    }
    this.trkChart.push(t, [e]);
    if (Number.isFinite(e)) {
      this.trackErr[this.trackHead] = e;
      this.trackHead = (this.trackHead + 1) % RMS_FRAMES;
      this.trackN = Math.min(this.trackN + 1, RMS_FRAMES);
    }
  }

  // ------------------------------------------------------------------ rendering
  /** Called by the frame loop: throttled text updates and plot overlays. */
  draw() {
    if (!this.stripDirty) return;
    const now = performance.now();
    if (now - this.stripAt < STRIP_PERIOD_MS) return;
    this.stripAt = now;
    this.stripDirty = false;
    const t = this.trial;
    if (!t) return;
    const status = t.status === "ending" ? "running" : t.status;
    if (this.elStatus.textContent !== status) {
      this.elStatus.textContent = status;
      this.elStatus.className = `pill lg ${status}`;
    }
    this.elTrialId.textContent = `#${t.id}${t.weights ? ` · W_m ${weightsText(t.weights)}` : ""}`;
    this.elTime.replaceChildren(fmt(t.t_s ?? t.duration_s, 1), h("small", {}, " s"));
    this.elTheta.replaceChildren(fmt(t.theta_hat, 1), h("small", {}, "°"));
    const [convKids, convCls] = convergenceCell(t, status);
    this.elConv.replaceChildren(...convKids);
    this.elConv.className = convCls;
    this.elSolution.replaceChildren(...(Number.isFinite(t.solution_deg)
      ? [t.solution_deg.toFixed(1), h("small", {}, "°")] : ["—"]));
    let rms = NaN;
    if (this.trackN) {
      let s = 0;
      for (let i = 0; i < this.trackN; i++) s += this.trackErr[i] * this.trackErr[i];
      rms = Math.sqrt(s / this.trackN);
    }
    if (status !== "running" && Number.isFinite(t.rms_cm)) rms = t.rms_cm;
    this.elTrack.replaceChildren(fmt(rms, 2), h("small", {}, " cm"));
    this.renderActivationValues();
    if (t.objective) {
      const names = t.extra_names || [];
      const values = status === "running" ? t.obj_extra : (t.objective_outputs || t.obj_extra);
      const extra = names.length ? ` · ${extraOutputsText(names, values, t.objective_units)}` : "";
      this.elObjective.textContent = `${objectiveLabel(t.objective, t.objective_params)}${extra}`;
    }
    if (t.weights) {
      this.wmInForce.textContent = weightsText(t.weights);
      this.root.querySelector("#wm-force-wrap").hidden = status !== "running";
    }

    const vlines = this.weightMarks.map((x) => ({ t: x, color: "#9a5b00", label: "W_m changed", dash: [3, 3] }));
    const o = { bands: [], hlines: [], vlines: [...vlines] };
    if (Number.isFinite(t.solution_deg) && t.converged) {
      o.bands.push({ y0: t.solution_deg - BAND_DEG, y1: t.solution_deg + BAND_DEG, fill: "rgba(27,127,59,.12)", stroke: "rgba(27,127,59,.55)" });
      o.hlines.push({ y: t.solution_deg, color: "#1b7f3b", width: 2, label: `solution ${t.solution_deg.toFixed(1)}°` });
      if (Number.isFinite(t.declared_at_s)) o.vlines.push({ t: t.declared_at_s, color: "#1b7f3b", label: "converged" });
    } else if (Number.isFinite(t.theta_hat) && Number.isFinite(t.t_s)) {
      o.bands.push({ t0: t.t_s - HOLD_S, t1: t.t_s, y0: t.theta_hat - BAND_DEG, y1: t.theta_hat + BAND_DEG, fill: "rgba(11,92,173,.12)", stroke: "rgba(11,92,173,.45)" });
    }
    const est = estimateOverlays(t);
    o.bands.push(...est.bands);
    o.hlines.push(...est.hlines);
    this.thetaChart.setOverlays(o);
    this.jChart.setOverlays({ vlines });
  }

  /** The active protocol run: which run, its step, and a link to it (hidden when none). */
  renderRun(run) {
    this.runNote.hidden = !run;
    if (run) {
      const paused = run.status === "paused";
      this.runNote.className = `run-note live-run${paused ? " warn" : ""}`;
      this.runNote.replaceChildren(
        h("b", {}, `Study run #${run.id} (${run.protocol}) ${paused ? "paused" : "in progress"}`),
        ` · ${runStepText(run)}`,
        paused && run.pause_reason ? ` · ${run.pause_reason}` : "",
        " · ", h("a", { href: `#/runs/${run.id}` }, "open the run"));
    }
    this.renderControls();
  }

  renderControls() {
    const running = !!this.trial && (this.trial.status === "running" || this.trial.status === "ending");
    const latched = this.app.estop.latched;
    const can = this.app.canControl;
    const run = this.app.activeRun;
    this.startBtn.disabled = running || latched || !can || !!run;
    this.stopBtn.disabled = !running || !can;
    this.startHint.textContent = !can ? "Observers cannot start trials."
      : latched ? "E-stop latched: reset it before starting a trial."
        : run ? `Study run #${run.id} is ${run.status}: it starts its own trials. Pause or abort it on the Studies page to run one here.`
          : running ? "A trial is running. Stop it before starting another."
            : !this.form.subject_id ? "No subject selected: this is a test run, stored without a subject. Esc triggers the e-stop."
              : "Esc at any time triggers the e-stop.";
    this.startHint.dataset.reason = run ? "run" : running ? "trial" : latched ? "estop" : "";
    const w = this.weights();
    const differs = running && this.trial.weights && w.every(Number.isFinite)
      && w.some((x, i) => Math.abs(x - this.trial.weights[i]) > 1e-9);
    this.applyBtn.hidden = !running;
    this.root.querySelector("#apply-row").hidden = !running;
    this.applyBtn.disabled = !differs || !can;
    this.applyBtn.textContent = differs ? "Apply to running trial" : "Priorities in force";
    const ended = this.trial && !running;
    this.reportLink.hidden = !ended;
    if (ended) this.reportLink.href = `#/trials/${this.trial.id}`;
  }

  updateViser(st) {
    const v = st.viser || {};
    const port = v.port || null;
    let url = v.url || st.viser_url || null;
    if (port && v.enabled !== false) url = `${window.location.protocol}//${window.location.hostname}:${port}/`;
    this.viserUrl = v.enabled === false ? null : url;
    this.viewToggle.disabled = !this.viserUrl;
    if (!this.viserUrl && this.viewToggle.value !== "2d") this.setViewMode("2d");
  }

  setViewMode(mode) {
    const viser = mode === "viser" && this.viserUrl;
    this.viewToggle.value = viser ? "viser" : "2d";
    this.viserFrame.hidden = !viser;
    this.subjectView.canvas.hidden = !!viser;
    if (viser && this.viserFrame.src !== this.viserUrl) this.viserFrame.src = this.viserUrl;
    if (!viser) {
      this.viserFrame.removeAttribute("src");
      this.subjectView.measure();
    }
  }
}

