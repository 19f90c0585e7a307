// Studies page: start a protocol run (a built-in protocol or an uploaded YAML file) for a
// subject, follow it (status, progress over its steps, each step's timing and result, the rest
// countdown), pause / resume / abort it, open its trials' reports and the session report, and
// the list of past runs.
//
// What the run view shows comes from the server (GET /api/protocol-runs/{id}, polled while the
// run is active), so a reload, a closed tab or a second console shows the same run; only the
// start form is kept per user (localStorage, dom.js saveState).

import { api, download, items } from "./api.js";
import {
  clear,
  clearFieldErrors,
  fmt,
  fmtDate,
  h,
  loadState,
  saveState,
  showFieldErrors,
  statusPill,
  toast,
  weightsText,
  sessionLabel,
} from "./dom.js";

const UPLOAD = "__upload__";
const POLL_ACTIVE_MS = 1000;
const POLL_LIST_MS = 5000;
const TICK_MS = 250;
const LIST_LIMIT = 25;
const ACTIVE = new Set(["running", "paused"]);
const STEP_DONE = new Set(["completed", "incomplete", "failed", "aborted", "skipped", "interrupted"]);
const MAX_YAML_CHARS = 200000; // the server's limit on protocol_yaml
const KIND_LABEL = { warmup: "Warm-up", calibration: "Calibration", rest: "Rest", trial: "Trial" };
const N_MUSCLES = 4;
const FIELD_LABELS = {
  protocol: "Protocol",
  protocol_yaml: "Protocol file",
  subject_id: "Subject",
  session_id: "Session",
  objective_units: "Objective units",
};

/** "m:ss", rounded up like the subject display's countdown. */
function countdown(s) {
  const n = Math.max(0, Math.ceil(s - 1e-9));
  return `${Math.floor(n / 60)}:${String(n % 60).padStart(2, "0")}`;
}

function clock(iso) {
  if (!iso) return "—";
  const d = new Date(iso);
  if (Number.isNaN(d.getTime())) return String(iso);
  return d.toLocaleTimeString(undefined, { hour: "2-digit", minute: "2-digit", second: "2-digit" });
}

/** Duration for people: "42 s", "3 min 05 s", "1 h 02 min". */
function span(s) {
  if (!Number.isFinite(s)) return "—";
  if (s < 60) return `${s < 10 ? s.toFixed(1) : s.toFixed(0)} s`;
  const m = Math.floor(s / 60);
  if (m < 60) return `${m} min ${String(Math.round(s - m * 60)).padStart(2, "0")} s`;
  return `${Math.floor(m / 60)} h ${String(m % 60).padStart(2, "0")} min`;
}

function wallSeconds(a, b) {
  const t0 = a ? new Date(a).getTime() : NaN;
  const t1 = b ? new Date(b).getTime() : Date.now();
  return (t1 - t0) / 1000;
}

/** Planned rig time of a step (s); a trial counts its maximum duration. */
function plannedSeconds(kind, spec) {
  const sp = spec || {};
  if (kind === "warmup" || kind === "rest") return Number(sp.duration_s) || 0;
  if (kind === "trial") return Number(sp.max_duration_s) || 0;
  if (kind === "calibration") {
    const n = (sp.muscles ? sp.muscles.length : N_MUSCLES) * (Number(sp.repetitions) || 0);
    return (Number(sp.rest_s) || 0) + n * (Number(sp.contraction_s) || 0) + Math.max(0, n - 1) * (Number(sp.rest_between_s) || 0);
  }
  return 0;
}

function deg(v) {
  return Number.isFinite(Number(v)) && v !== null ? `${Number(v).toFixed(0)}°` : "—";
}

/** What a step is planned to do, in one line. */
function planText(kind, sp) {
  const s = sp || {};
  if (kind === "warmup") return `${fmt(s.duration_s, 0, "s")} at θ = ${deg(s.theta_deg)}`;
  if (kind === "rest") return `${fmt(s.duration_s, 0, "s")}${s.full_recovery ? " · full recovery" : ""}`;
  if (kind === "calibration") {
    return `rest ${fmt(s.rest_s, 0, "s")}, then ${s.repetitions} × ${fmt(s.contraction_s, 0, "s")} per muscle, ${fmt(s.rest_between_s, 0, "s")} rests`;
  }
  if (kind === "trial") {
    return `W_m ${weightsText(s.weights)} · θ₀ = ${deg(s.theta0_deg)} · max ${fmt(s.max_duration_s, 0, "s")}`;
  }
  return "";
}

function kindTag(kind) {
  return h("span", { class: `kind-tag ${kind}` }, KIND_LABEL[kind] || kind);
}

/** The step's own label when it says more than its kind ("Rest" next to "Rest" does not). */
function extraLabel(st) {
  const k = (KIND_LABEL[st.kind] || st.kind).toLowerCase();
  const l = String(st.label || "").trim();
  return l && l.toLowerCase() !== k ? l : "";
}

export function mountRuns(app, root, runId) {
  const form = {
    protocol: "", upload: null, subject_id: "", session_id: "new", objective_units: "volts",
    ...(loadState("runForm") || {}),
  };
  const persist = () => saveState("runForm", form);
  let disposed = false;
  let subjects = new Map(); // id -> pseudonymous code
  let run = null; // ProtocolRunPublic of the run shown
  let fetchedAtMs = 0; // performance.now() of the answer in `run`
  // the running step's countdown between answers: rig seconds per wall second, measured from the
  // last two answers (rig time passes at the server's time scale, or slower on a busy machine)
  let lastProgress = null; // {step, remaining_s, atMs}
  let rigRate = 0;
  let shown = null; // {step, remaining_s} last displayed: a countdown never goes up
  let pollTimer = null;
  let listTimer = null;
  let lastListKey = "";
  const rowKeys = new Map(); // step index -> signature of the rendered row

  // ------------------------------------------------------------------ start form
  const protoSel = h("select", { id: "run-protocol", "data-testid": "run-protocol" },
    h("option", { value: "" }, "Loading…"));
  const fileInput = h("input", {
    type: "file", id: "run-file", accept: ".yaml,.yml,application/yaml,application/x-yaml,text/yaml,text/plain",
    "data-testid": "run-protocol-file",
  });
  const fileInfo = h("div", { class: "hint-line", "data-testid": "run-file-info" });
  const fileField = h("div", { class: "field", "data-field": "protocol_yaml", "data-label": "Protocol file", hidden: true },
    h("label", { for: "run-file" }, "Protocol file ", h("span", { class: "unit" }, "(YAML, validated like myoseek protocol)")),
    fileInput, fileInfo, h("span", { class: "err pre", "data-testid": "run-protocol-error" }));
  const planBox = h("div", { class: "plan-box", "aria-live": "polite", "data-testid": "run-plan" });
  const subjectSel = h("select", { id: "run-subject", "data-testid": "run-subject" });
  const sessionSel = h("select", { id: "run-session", "data-testid": "run-session" });
  const unitsSel = h("select", { id: "run-units", "data-testid": "run-units" },
    h("option", { value: "volts" }, "Volts (as the paper)"),
    h("option", { value: "mvc" }, "%MVC (needs a calibration)"));
  const startBtn = h("button", { type: "submit", class: "btn-primary btn-lg btn-block", "data-testid": "run-start" }, "Start run");
  const startHint = h("div", { class: "muted", style: "font-size:.85rem; margin-top:8px; text-align:center" });
  const formErr = h("div", { class: "form-err", role: "alert", "data-testid": "run-form-error" });
  const formEl = h("form", { class: "card", novalidate: true, "aria-labelledby": "h-run-new" },
    h("div", { class: "card-h" }, h("h2", { id: "h-run-new" }, "Start a protocol run")),
    h("div", { class: "card-b" },
      formErr,
      h("div", { class: "field", "data-field": "protocol", "data-label": "Protocol" },
        h("label", { for: "run-protocol" }, "Protocol"), protoSel, h("span", { class: "err" })),
      fileField,
      planBox,
      h("div", { class: "field", "data-field": "subject_id", "data-label": "Subject" },
        h("label", { for: "run-subject" }, "Subject (pseudonymous code)"), subjectSel, h("span", { class: "err" })),
      h("div", { class: "field", "data-field": "session_id", "data-label": "Session" },
        h("label", { for: "run-session" }, "Session"), sessionSel, h("span", { class: "err" })),
      h("div", { class: "field", "data-field": "objective_units", "data-label": "Objective units" },
        h("label", { for: "run-units" }, "Objective J from"), unitsSel, h("span", { class: "err" }))),
    h("div", { class: "card-f" }, startBtn, startHint));

  protoSel.addEventListener("change", () => {
    form.protocol = protoSel.value;
    persist();
    clearFieldErrors(formEl);
    showSource();
  });
  fileInput.addEventListener("change", async () => {
    const file = fileInput.files && fileInput.files[0];
    clearFieldErrors(formEl);
    if (!file) return;
    let text;
    try {
      text = await file.text();
    } catch (e) {
      showFieldErrors(formEl, { fields: { protocol_yaml: `cannot read ${file.name}: ${e.message}` } }, FIELD_LABELS);
      return;
    }
    if (text.length > MAX_YAML_CHARS) {
      form.upload = null;
      persist();
      showFieldErrors(formEl, { fields: { protocol_yaml: `${file.name} has ${text.length} characters; at most ${MAX_YAML_CHARS} are accepted` } }, FIELD_LABELS);
      showSource();
      return;
    }
    form.upload = { name: file.name, text };
    persist();
    showSource();
  });
  subjectSel.addEventListener("change", () => {
    form.subject_id = subjectSel.value;
    form.session_id = "new";
    persist();
    loadSessions();
  });
  sessionSel.addEventListener("change", () => {
    form.session_id = sessionSel.value;
    persist();
    loadUnits();
  });
  unitsSel.addEventListener("change", () => {
    form.objective_units = unitsSel.value;
    persist();
  });
  formEl.addEventListener("submit", (ev) => {
    ev.preventDefault();
    start();
  });

  let protocols = [];
  const planCache = new Map();

  async function loadProtocols() {
    try {
      protocols = await api("GET", "/api/protocols");
    } catch (e) {
      protocols = [];
      toast(`Could not load the built-in protocols: ${e.message}`, "error");
    }
    protoSel.replaceChildren(
      ...protocols.map((p) => h("option", { value: p.name, disabled: !!p.error },
        p.error ? `${p.name} (invalid file)` : `${p.name} — ${p.steps} steps, ${p.trials} trials`)),
      h("option", { value: UPLOAD }, "Upload a protocol file (YAML)…"));
    const names = protocols.filter((p) => !p.error).map((p) => p.name);
    if (form.protocol !== UPLOAD && !names.includes(form.protocol)) form.protocol = names[0] || UPLOAD;
    protoSel.value = form.protocol;
    showSource();
  }

  async function showSource() {
    const upload = form.protocol === UPLOAD;
    fileField.hidden = !upload;
    clear(planBox);
    if (upload) {
      if (form.upload) {
        const up = form.upload;
        const lines = up.text.split("\n").length;
        fileInfo.textContent = `${up.name} · ${lines} lines${fileInput.files && fileInput.files.length ? "" : " (kept from your last upload)"}`;
        planBox.append(h("div", { class: "muted" }, "Checking the file…"));
        await checkUpload();
        if (disposed || form.protocol !== UPLOAD || form.upload !== up) return;
        clear(planBox);
        if (uploadCheck && uploadCheck.plan) {
          clearFieldErrors(formEl);
          renderPlan({ ...uploadCheck.plan, yaml: up.text });
        } else {
          if (uploadCheck && uploadCheck.error) showProtocolErrors(uploadCheck.error);
          else planBox.append(h("div", { class: "muted" }, "The file could not be checked just now; the server checks it again at Start."));
          planBox.append(h("details", { class: "adv" }, h("summary", {}, "Show the file"), h("pre", { class: "yaml" }, up.text)));
        }
      } else {
        fileInfo.textContent = "No file chosen yet. The server checks it as soon as it is chosen.";
      }
      renderControls();
      return;
    }
    const name = form.protocol;
    if (!name) return;
    let p = planCache.get(name);
    if (!p) {
      planBox.append(h("div", { class: "muted" }, "Loading the plan…"));
      try {
        p = await api("GET", `/api/protocols/${encodeURIComponent(name)}`);
        planCache.set(name, p);
      } catch (e) {
        clear(planBox);
        planBox.append(h("div", { class: "form-err" }, `Plan unavailable: ${e.message}`));
        return;
      }
      if (disposed || form.protocol !== name) return;
      clear(planBox);
    }
    renderPlan(p);
    renderControls();
  }

  function renderPlan(p) {
    const steps = p.steps || [];
    const rigS = steps.reduce((a, st) => a + plannedSeconds(st.kind, st.spec), 0);
    const scale = (app.status && app.status.time_scale) || 1;
    const trials = steps.filter((st) => st.kind === "trial").length;
    planBox.append(
      p.description ? h("p", { class: "plan-desc" }, p.description) : null,
      h("div", { class: "plan-head" },
        h("span", { class: "k" }, `Plan · ${steps.length} steps · ${trials} trials`),
        h("span", { class: "muted", title: "Rig time; trials counted at their maximum duration" },
          `≤ ${span(rigS)}${scale !== 1 ? ` (≈ ${span(rigS / scale)} at ×${scale})` : ""}`)),
      h("ol", { class: "plan" }, steps.map((st) => h("li", {},
        kindTag(st.kind),
        h("span", { class: "plan-label" }, extraLabel(st) || planText(st.kind, st.spec)),
        extraLabel(st) ? h("span", { class: "plan-spec" }, planText(st.kind, st.spec)) : null))),
      p.yaml ? h("details", { class: "adv" }, h("summary", {}, "Protocol file"), h("pre", { class: "yaml" }, p.yaml)) : null);
  }

  async function loadSubjects() {
    let list = [];
    try {
      list = items(await api("GET", "/api/subjects", { query: { limit: 500 } }));
    } catch (e) {
      if (e.status !== 401) toast(`Could not load subjects: ${e.message}`, "error");
    }
    subjects = new Map(list.map((s) => [s.id, s.code]));
    subjectSel.replaceChildren(h("option", { value: "" }, list.length ? "— choose a subject —" : "— no subjects yet —"),
      ...list.map((s) => h("option", { value: String(s.id) }, s.code)));
    subjectSel.value = list.some((s) => String(s.id) === String(form.subject_id)) ? String(form.subject_id) : "";
    form.subject_id = subjectSel.value;
    await loadSessions();
  }

  async function loadSessions() {
    if (!form.subject_id) {
      sessionSel.replaceChildren(h("option", { value: "new" }, "New session (created at start)"));
      sessionSel.disabled = true;
      form.session_id = "new";
      loadUnits();
      return;
    }
    sessionSel.disabled = false;
    let sessions = [];
    try {
      sessions = items(await api("GET", "/api/sessions", { query: { subject_id: form.subject_id, limit: 100 } }));
    } catch (e) {
      if (e.status !== 401) toast(`Could not load sessions: ${e.message}`, "error");
    }
    sessions.sort((a, b) => b.id - a.id);
    sessionSel.replaceChildren(h("option", { value: "new" }, "New session (created at start)"),
      ...sessions.map((s) => h("option", { value: String(s.id) },
        sessionLabel(s))));
    sessionSel.value = sessions.some((s) => String(s.id) === String(form.session_id)) ? String(form.session_id) : "new";
    form.session_id = sessionSel.value;
    loadUnits();
  }

  /** %MVC is offered only when the session's calibration says the server accepts it. */
  async function loadUnits() {
    let accepted = ["volts"];
    if (form.session_id && form.session_id !== "new") {
      try {
        const cal = await api("GET", `/api/sessions/${form.session_id}/calibration`);
        if (cal && cal.rest_v && cal.mvc_v && Array.isArray(cal.objective_units)) accepted = cal.objective_units;
      } catch {
        /* no calibration: volts only */
      }
    }
    for (const o of unitsSel.options) o.disabled = !accepted.includes(o.value);
    if (!accepted.includes(form.objective_units)) form.objective_units = "volts";
    unitsSel.value = form.objective_units;
  }

  function renderControls() {
    statusEl.hidden = !run;
    // a run that is over has nothing to control
    for (const el of [pauseBtn, resumeBtn, abortBtn]) el.hidden = !run || !ACTIVE.has(run.status);
    const can = app.canControl;
    const latched = app.estop.latched;
    // the run active on the server (any run, not only the one shown) blocks a second one
    const active = app.activeRun || (run && ACTIVE.has(run.status) ? run : null);
    startBtn.disabled = !can || latched || !!active;
    startHint.textContent = !can ? "Observers cannot start runs."
      : latched ? "E-stop latched: reset it before starting a run."
        : active ? `Run #${active.id} is ${active.status}: a new run can start once it has ended.`
          : "The run goes on in the server if this page is closed.";
    if (!run) return;
    pauseBtn.disabled = !can || run.status !== "running";
    resumeBtn.disabled = !can || run.status !== "paused";
    abortBtn.disabled = !can || !ACTIVE.has(run.status);
  }

  function showProtocolErrors(e) {
    const labels = { ...FIELD_LABELS };
    for (const p of Object.keys(e.fields || {})) {
      if (p.startsWith("protocol_yaml.")) labels[p] = `Protocol file, field ${p.slice("protocol_yaml.".length)}`;
      else if (p.startsWith("protocol.")) labels[p] = `Protocol ${form.protocol}, field ${p.slice("protocol.".length)}`;
    }
    showFieldErrors(formEl, e, labels);
  }

  // An uploaded file is checked by the server as soon as it is chosen (nothing starts): its plan,
  // or the field that is wrong, shows before the therapist presses Start.
  let uploadCheck = null; // {text, plan} or {text, error}
  async function checkUpload() {
    const up = form.upload;
    if (!up) return;
    if (uploadCheck && uploadCheck.text === up.text) return;
    try {
      const plan = await api("POST", "/api/protocols/validate", { body: { protocol_yaml: up.text } });
      uploadCheck = { text: up.text, plan };
    } catch (e) {
      // only a verdict on the file is kept; a lost token or connection is asked again next time
      uploadCheck = e.status === 422 ? { text: up.text, error: e } : null;
    }
  }

  async function start() {
    clearFieldErrors(formEl);
    const errors = {};
    const body = { objective_units: form.objective_units || "volts" };
    if (form.protocol === UPLOAD) {
      if (!form.upload) errors.protocol_yaml = "choose a protocol file (YAML)";
      else body.protocol_yaml = form.upload.text;
    } else if (!form.protocol) {
      errors.protocol = "choose a protocol";
    } else {
      body.protocol = form.protocol;
    }
    if (form.session_id && form.session_id !== "new") body.session_id = Number(form.session_id);
    else if (form.subject_id) body.subject_id = Number(form.subject_id);
    else errors.subject_id = "choose a subject: a run's trials and calibration belong to one of their sessions";
    if (Object.keys(errors).length) {
      showFieldErrors(formEl, { fields: errors, message: "invalid input" }, FIELD_LABELS);
      return;
    }
    startBtn.disabled = true;
    startBtn.textContent = "Starting…";
    try {
      const out = await api("POST", "/api/protocol-runs", { body });
      toast(`Run ${out.id} started (${out.protocol}).`);
      if (app.runWatch) app.runWatch.poll();
      window.location.hash = `#/runs/${out.id}`;
    } catch (e) {
      showProtocolErrors(e);
      if (e.status === 409 || e.status === 503) {
        formErr.replaceChildren(`Cannot start: ${e.message}`);
        const m = /protocol run (\d+)/.exec(e.message);
        if (m) formErr.append(" ", h("a", { href: `#/runs/${m[1]}` }, `Open run #${m[1]}`));
      }
    } finally {
      startBtn.textContent = "Start run";
      renderControls();
    }
  }

  // ------------------------------------------------------------------ the run view
  const runTitle = h("h2", { id: "h-run", tabindex: "-1" }, "Run");
  const statusEl = h("span", { class: "pill lg idle", "data-testid": "run-status", "aria-live": "polite" }, "—");
  const pauseBtn = h("button", { type: "button", "data-testid": "run-pause", onclick: () => control("pause") }, "❚❚ Pause");
  const resumeBtn = h("button", { type: "button", class: "btn-primary", "data-testid": "run-resume", onclick: () => control("resume") }, "▶ Resume");
  const abortBtn = h("button", { type: "button", class: "btn-danger", "data-testid": "run-abort", onclick: () => openAbort() }, "■ Abort…");
  const metaEl = h("div", { class: "run-meta" });
  const noteEl = h("div", { class: "run-note", role: "status", hidden: true, "data-testid": "run-note" });
  const barEl = h("div", {
    class: "steps-bar", role: "progressbar", "aria-label": "Run progress over its steps",
    "aria-valuemin": "0", "data-testid": "run-progress",
  });
  const progressText = h("div", { class: "progress-text" });
  const countdownEl = h("div", { class: "countdown-box", hidden: true, "aria-live": "off" },
    h("span", { class: "k" }, "Rest"), h("b", { class: "big", "data-testid": "run-countdown" }, "—"),
    h("span", { class: "muted" }, "left (rig time)"));
  const reportLink = h("a", {
    class: "btn", target: "_blank", rel: "noopener", "data-testid": "run-report",
    title: "The session report (self-contained HTML) in a new tab",
  }, "Session report ↗");
  const pdfBtn = h("button", { type: "button", class: "btn-sm", "data-testid": "run-report-pdf", onclick: () => downloadPdf() }, "PDF");
  const stepsBody = h("tbody");
  const yamlBox = h("details", { class: "adv", style: "margin-top:12px" }, h("summary", {}, "Protocol file of this run"), h("pre", { class: "yaml" }));
  const runBody = h("div", { hidden: true },
    h("div", { class: "card-b" },
      metaEl, noteEl,
      h("div", { class: "run-progress" }, h("div", { style: "flex:1; min-width:0" }, barEl, progressText), countdownEl),
      h("div", { class: "row", style: "margin-top:12px" }, reportLink, pdfBtn,
        h("span", { class: "muted", style: "font-size:.85rem" }, "The session report collects the protocol, the calibration and every trial of the session."))),
    h("div", { class: "table-wrap" }, h("table", { class: "data steps", "data-testid": "run-steps" },
      h("thead", {}, h("tr", {},
        h("th", { class: "num" }, "#"), h("th", {}, "Step"), h("th", {}, "Status"), h("th", {}, "Timing"),
        h("th", {}, "Result"), h("th", {}, "Trial"))),
      stepsBody)),
    h("div", { class: "card-b" }, yamlBox));
  const runEmpty = h("div", { class: "empty" }, "No run selected. Start one, or open a past run below.");
  const runCard = h("section", { class: "card", "aria-labelledby": "h-run", "data-testid": "run-view" },
    h("div", { class: "card-h" }, runTitle, statusEl, h("span", { class: "spacer" }), pauseBtn, resumeBtn, abortBtn),
    runEmpty, runBody);

  reportLink.addEventListener("click", (ev) => {
    ev.preventDefault();
    openReport();
  });
  reportLink.addEventListener("auxclick", (ev) => {
    if (ev.button !== 1) return;
    ev.preventDefault();
    openReport();
  });

  // abort, behind a confirmation
  const abortErr = h("div", { class: "form-err", role: "alert" });
  const abortConfirm = h("button", { type: "button", class: "btn-danger-solid", "data-testid": "run-abort-confirm" }, "Abort run");
  const abortCancel = h("button", { type: "button", "data-testid": "run-abort-cancel" }, "Keep running");
  const abortText = h("p", {});
  const abortDlg = h("dialog", { id: "abort-dialog", "aria-labelledby": "abort-title" },
    h("div", { class: "card-h" }, h("h2", { id: "abort-title" }, "Abort this run?")),
    h("div", { class: "card-b" }, abortErr, abortText,
      h("p", { class: "muted" }, "Finished steps and their results are kept. An aborted run cannot be resumed; a new run starts from its first step."),
      h("p", { class: "muted" }, h("kbd", {}, "Esc"), " still triggers the e-stop.")),
    h("div", { class: "card-f row end" }, abortCancel, abortConfirm));
  abortCancel.addEventListener("click", () => abortDlg.close());
  abortDlg.addEventListener("close", () => {
    if (!abortBtn.disabled) abortBtn.focus();
  });
  abortConfirm.addEventListener("click", async () => {
    abortErr.textContent = "";
    abortConfirm.disabled = true;
    try {
      const out = await api("POST", `/api/protocol-runs/${run.id}/abort`);
      abortDlg.close();
      applyRun(out);
      if (app.runWatch) app.runWatch.poll();
      toast(`Run ${out.id} aborted.`);
      runTitle.focus();
    } catch (e) {
      abortErr.textContent = `Abort refused: ${e.message}`;
    } finally {
      abortConfirm.disabled = false;
    }
  });

  function openAbort() {
    if (!run) return;
    const cur = run.steps.find((s) => s.status === "running");
    abortText.textContent = cur
      ? `Run #${run.id} (${run.protocol}) is at step ${cur.index + 1} of ${run.n_steps}: ${KIND_LABEL[cur.kind] || cur.kind}${extraLabel(cur) ? ` “${extraLabel(cur)}”` : ""}. ${cur.kind === "trial" ? "The running trial is stopped (stored as stopped). " : ""}The steps not started are skipped.`
      : `Run #${run.id} (${run.protocol}) is ${run.status}. The steps not started are skipped.`;
    abortErr.textContent = "";
    abortDlg.showModal();
    abortCancel.focus();
  }

  async function control(action) {
    if (!run) return;
    const btn = action === "pause" ? pauseBtn : resumeBtn;
    btn.disabled = true;
    try {
      applyRun(await api("POST", `/api/protocol-runs/${run.id}/${action}`));
      if (app.runWatch) app.runWatch.poll();
      toast(action === "pause"
        ? `Run ${run.id} paused: the running step goes on to its end, then the run holds.`
        : `Run ${run.id} resumed.`);
      (action === "pause" ? resumeBtn : pauseBtn).focus();
    } catch (e) {
      toast(`${action === "pause" ? "Pause" : "Resume"} refused: ${e.message}`, "error");
      loadRun();
    } finally {
      renderControls();
    }
  }

  async function openReport() {
    if (!run || !run.session_id) return;
    const sid = run.session_id;
    // open the tab inside the click (popup blockers), fill it once the report is fetched: the
    // report needs the bearer token, which a plain link cannot send
    const w = window.open("", "_blank");
    if (w) {
      w.opener = null;
      w.document.title = `Session ${sid} report`;
      w.document.body.textContent = `Preparing the report of session ${sid}…`;
    }
    try {
      const res = await api("GET", `/api/sessions/${sid}/report`, { query: { format: "html" }, raw: true });
      const blob = new Blob([await res.arrayBuffer()], { type: "text/html" });
      const url = URL.createObjectURL(blob);
      if (w && !w.closed) w.location.href = url;
      else window.open(url, "_blank", "noopener");
      setTimeout(() => URL.revokeObjectURL(url), 60000);
    } catch (e) {
      if (w) w.close();
      toast(`Session report unavailable: ${e.message}`, "error");
    }
  }

  async function downloadPdf() {
    if (!run || !run.session_id) return;
    pdfBtn.disabled = true;
    try {
      await download(`/api/sessions/${run.session_id}/report`, { format: "pdf" }, `session-${run.session_id}-report.pdf`);
    } catch (e) {
      toast(`PDF not available: ${e.message}`, "error");
    } finally {
      pdfBtn.disabled = false;
    }
  }

  function schedule(ms) {
    clearTimeout(pollTimer);
    if (!disposed) pollTimer = setTimeout(loadRun, ms);
  }

  async function loadRun() {
    if (!runId || disposed) return;
    try {
      applyRun(await api("GET", `/api/protocol-runs/${runId}`));
    } catch (e) {
      if (e.status === 404) {
        run = null;
        runTitle.textContent = `Run #${runId}`;
        runEmpty.textContent = `There is no run #${runId}.`;
        runEmpty.hidden = false;
        runBody.hidden = true;
        return;
      }
      if (e.status !== 401) toast(`Could not load run ${runId}: ${e.message}`, "error");
      schedule(POLL_ACTIVE_MS * 3);
    }
  }

  function applyRun(r) {
    if (disposed || !r || r.id !== runId) return;
    const before = run ? run.status : null;
    run = r;
    fetchedAtMs = performance.now();
    const pr = r.progress;
    if (pr && Number.isInteger(pr.step) && Number.isFinite(pr.remaining_s)) {
      if (lastProgress && lastProgress.step === pr.step && fetchedAtMs - lastProgress.atMs > 200) {
        rigRate = Math.max(0, (lastProgress.remaining_s - pr.remaining_s) / ((fetchedAtMs - lastProgress.atMs) / 1000));
      } else if (!lastProgress || lastProgress.step !== pr.step) {
        rigRate = 0;
      }
      lastProgress = { step: pr.step, remaining_s: pr.remaining_s, atMs: fetchedAtMs };
    } else {
      lastProgress = null;
      rigRate = 0;
    }
    renderRun();
    if (before !== null && before !== r.status) loadList();
    if (ACTIVE.has(r.status)) schedule(POLL_ACTIVE_MS);
    else clearTimeout(pollTimer);
  }

  function stepSignature(st) {
    return JSON.stringify([st.status, st.started_at, st.ended_at, st.result, st.trial_id, st.label]);
  }

  function renderRun() {
    const r = run;
    runEmpty.hidden = true;
    runBody.hidden = false;
    runTitle.textContent = `Run #${r.id} · ${r.protocol}`;
    if (statusEl.textContent !== r.status) {
      statusEl.textContent = r.status;
      statusEl.className = `pill lg ${r.status}`;
    }
    const code = r.subject_id ? (subjects.get(r.subject_id) || `#${r.subject_id}`) : "—";
    metaEl.replaceChildren(
      meta("Subject", code), meta("Session", r.session_id ? `#${r.session_id}` : "—"),
      meta("Source", r.source === "builtin" ? "built-in file" : r.source === "upload" ? "uploaded file" : r.source),
      meta("Objective J", r.objective_units === "mvc" ? "%MVC" : "volts"),
      meta("Started", fmtDate(r.created_at)), meta("Ended", r.ended_at ? fmtDate(r.ended_at) : "—"));
    const notes = [];
    if (r.status === "paused") notes.push(r.pause_reason ? `Paused: ${r.pause_reason}.` : "Paused.");
    if (r.progress && r.progress.waiting && r.progress.waiting !== "paused") notes.push(`Waiting: ${r.progress.waiting}.`);
    if (r.error) notes.push(r.status === "interrupted" ? `Interrupted: ${r.error}.` : `Ended: ${r.error}.`);
    noteEl.textContent = notes.join(" ");
    noteEl.hidden = !notes.length;
    noteEl.className = `run-note ${r.status === "paused" ? "warn" : r.error ? "bad" : ""}`;

    // steps
    const shown = new Set();
    for (const st of r.steps) {
      shown.add(st.index);
      const sig = stepSignature(st);
      const old = stepsBody.querySelector(`tr[data-step="${st.index}"]`);
      if (old && rowKeys.get(st.index) === sig) continue;
      const row = stepRow(st);
      if (old) old.replaceWith(row);
      else stepsBody.append(row);
      rowKeys.set(st.index, sig);
    }
    for (const tr of [...stepsBody.querySelectorAll("tr[data-step]")]) {
      if (!shown.has(Number(tr.dataset.step))) tr.remove();
    }
    renderBar();
    const pre = yamlBox.querySelector("pre");
    if (pre.textContent !== r.protocol_yaml) pre.textContent = r.protocol_yaml || "";
    reportLink.href = r.session_id ? `/api/sessions/${r.session_id}/report?format=html` : "#";
    if (r.session_id) reportLink.removeAttribute("aria-disabled");
    else reportLink.setAttribute("aria-disabled", "true");
    pdfBtn.disabled = !r.session_id;
    renderControls();
    tick();
  }

  function meta(k, v) {
    return h("div", { class: "cell" }, h("div", { class: "k" }, k), h("div", { class: "v" }, v));
  }

  function stepRow(st) {
    const running = st.status === "running";
    return h("tr", { "data-step": String(st.index), "data-kind": st.kind, "data-status": st.status, class: running ? "current" : "" },
      h("td", { class: "num" }, String(st.index + 1)),
      h("td", {}, h("div", { class: "step-name" }, kindTag(st.kind), extraLabel(st) ? h("span", {}, extraLabel(st)) : null)),
      h("td", {}, statusPill(st.status, { "data-testid": `run-step-status-${st.index}` })),
      h("td", { class: "timing" }, timing(st)),
      h("td", { class: "result" }, result(st)),
      h("td", { class: "nowrap" }, st.trial_id
        ? h("a", { href: `#/trials/${st.trial_id}`, "data-testid": `run-trial-link-${st.trial_id}`, title: `Report of trial ${st.trial_id}` }, `#${st.trial_id} report`)
        : h("span", { class: "muted" }, "—")));
  }

  function timing(st) {
    if (!st.started_at) return h("span", { class: "muted" }, st.status === "skipped" ? "not run" : "—");
    if (st.status === "running") {
      return [h("span", { class: "mono" }, clock(st.started_at)), " · ",
        h("span", { class: "mono", "data-live": "elapsed", "data-since": st.started_at }, span(wallSeconds(st.started_at)))];
    }
    return [h("span", { class: "mono" }, clock(st.started_at)), " · ",
      h("span", { class: "mono", title: "wall-clock time" }, span(wallSeconds(st.started_at, st.ended_at)))];
  }

  function result(st) {
    const r = st.result || {};
    const sp = st.spec || {};
    const parts = [];
    const extra = [];
    const running = st.status === "running";
    if (st.kind === "trial") {
      parts.push(h("span", { class: "mono" }, `W_m ${weightsText(r.weights || sp.weights)}`));
      if (r.status) {
        parts.push(h("span", {}, "solution ", h("b", { class: "mono" }, fmt(r.solution_deg, 1, "°"))));
        parts.push(r.converged
          ? h("span", { class: "ok" }, "converged at ", h("b", { class: "mono" }, fmt(r.convergence_time_s, 1, "s")))
          : h("span", { class: "warn" }, `not converged (${r.status})`));
        if (Number.isFinite(r.rms_tracking_error_cm)) parts.push(h("span", { class: "muted" }, `RMS ${fmt(r.rms_tracking_error_cm, 2, "cm")}`));
      } else if (running) {
        parts.push(h("span", {}, "≤ ", h("b", { class: "mono", "data-live": "remaining" }, "—"), " left"));
      } else {
        parts.push(h("span", { class: "muted" }, `max ${fmt(sp.max_duration_s, 0, "s")}`));
      }
    } else if (st.kind === "rest") {
      if (running) {
        parts.push(h("span", {}, h("b", { class: "mono countdown", "data-live": "remaining" }, "—"), " left of ", fmt(sp.duration_s, 0, "s")));
      } else if (Number.isFinite(r.duration_s)) {
        parts.push(h("span", {}, `rested ${fmt(r.duration_s, 1, "s")}`));
        if (r.full_recovery) parts.push(h("span", {}, r.fatigue_cleared ? "full recovery" : "full recovery asked"));
      } else {
        parts.push(h("span", { class: "muted" }, planText("rest", sp)));
      }
      if (r.note) extra.push(r.note);
    } else if (st.kind === "warmup") {
      if (running) parts.push(h("span", {}, h("b", { class: "mono", "data-live": "remaining" }, "—"), " left"));
      else if (Number.isFinite(r.rms_tracking_error_cm) || Number.isFinite(r.samples)) {
        parts.push(h("span", {}, `${fmt(r.duration_s, 1, "s")}`));
        parts.push(h("span", {}, "tracking RMS ", h("b", { class: "mono" }, fmt(r.rms_tracking_error_cm, 2, "cm"))));
      } else parts.push(h("span", { class: "muted" }, planText("warmup", sp)));
    } else if (st.kind === "calibration") {
      if (running) {
        parts.push(h("span", {}, h("span", { "data-live": "phase" }, "—"), " · ", h("b", { class: "mono", "data-live": "remaining" }, "—"), " left"));
      } else if (st.result) {
        parts.push(h("span", {}, r.rest_v ? "rest baseline captured" : "no rest baseline"));
        parts.push(r.calibration_id
          ? h("span", { class: "ok" }, `MVC captured · calibration #${r.calibration_id}`)
          : h("span", { class: "warn" }, "no MVC"));
      } else parts.push(h("span", { class: "muted" }, planText("calibration", sp)));
    }
    if (r.error) extra.push(r.error);
    const out = [h("div", { class: "res" }, parts.flatMap((p, i) => (i ? [h("span", { class: "sep" }, "·"), p] : [p])))];
    for (const e of extra) out.push(h("div", { class: "res-note", title: e }, e));
    return out;
  }

  function renderBar() {
    const r = run;
    const n = r.steps.length;
    const done = r.steps.filter((s) => STEP_DONE.has(s.status)).length;
    barEl.setAttribute("aria-valuemax", String(n));
    barEl.setAttribute("aria-valuenow", String(done));
    barEl.setAttribute("aria-valuetext", `${done} of ${n} steps done`);
    barEl.replaceChildren(...r.steps.map((s) => h("span", {
      class: `seg ${s.status}`, "data-step": String(s.index),
      title: `${s.index + 1}. ${KIND_LABEL[s.kind] || s.kind}${extraLabel(s) ? ` “${extraLabel(s)}”` : ""}: ${s.status}`,
    }, h("i"))));
  }

  /** Text that moves between polls: the running step's elapsed and remaining time. */
  function tick() {
    if (!run) return;
    const r = run;
    const n = r.steps.length;
    const done = r.steps.filter((s) => STEP_DONE.has(s.status)).length;
    const cur = r.steps.find((s) => s.status === "running");
    const pr = r.progress || {};
    let remaining = null;
    if (cur && Number.isFinite(pr.remaining_s) && pr.step === cur.index) {
      remaining = Math.max(0, pr.remaining_s - ((performance.now() - fetchedAtMs) / 1000) * rigRate);
      if (shown && shown.step === cur.index) remaining = Math.min(remaining, shown.remaining_s);
      shown = { step: cur.index, remaining_s: remaining };
    }
    let text;
    if (r.status === "completed") text = `Completed: ${n} of ${n} steps in ${span(wallSeconds(r.created_at, r.ended_at))}.`;
    else if (!ACTIVE.has(r.status)) {
      const ran = r.steps.filter((s) => ["completed", "incomplete", "failed"].includes(s.status)).length;
      const at = r.steps.find((s) => s.status === "aborted" || s.status === "interrupted");
      text = `${r.status[0].toUpperCase()}${r.status.slice(1)}${at ? ` during step ${at.index + 1} of ${n} (${KIND_LABEL[at.kind] || at.kind})` : ""}; ${ran} of ${n} steps finished.`;
    }
    else if (cur) {
      text = `Step ${cur.index + 1} of ${n}: ${KIND_LABEL[cur.kind] || cur.kind}${extraLabel(cur) ? ` “${extraLabel(cur)}”` : ""}`
        + `${pr.phase && pr.phase !== cur.kind && pr.phase !== "warm-up" ? ` · ${pr.phase}` : ""}`
        + `${remaining !== null ? ` · ${cur.kind === "trial" ? "at most " : ""}${countdown(remaining)} left` : ""}`
        + `${r.status === "paused" ? " · the run holds after this step" : ""}`;
    } else {
      const next = r.steps.find((s) => s.status === "pending");
      text = r.status === "paused"
        ? `Paused after ${done} of ${n} steps${next ? `; next: ${KIND_LABEL[next.kind] || next.kind}${extraLabel(next) ? ` “${extraLabel(next)}”` : ""}` : ""}.`
        : `${done} of ${n} steps done${pr.waiting ? "; waiting" : "; starting the next step"}.`;
    }
    if (progressText.textContent !== text) progressText.textContent = text;
    const resting = cur && cur.kind === "rest" && remaining !== null;
    countdownEl.hidden = !resting;
    if (resting) countdownEl.querySelector("[data-testid=run-countdown]").textContent = countdown(remaining);
    const row = cur ? stepsBody.querySelector(`tr[data-step="${cur.index}"]`) : null;
    if (row) {
      for (const el of row.querySelectorAll("[data-live=remaining]")) el.textContent = remaining !== null ? countdown(remaining) : "—";
      for (const el of row.querySelectorAll("[data-live=elapsed]")) el.textContent = span(wallSeconds(el.dataset.since));
      for (const el of row.querySelectorAll("[data-live=phase]")) el.textContent = pr.phase || "—";
      const seg = barEl.querySelector(`.seg[data-step="${cur.index}"] i`);
      const total = plannedSeconds(cur.kind, cur.spec);
      if (seg && remaining !== null && total > 0) seg.style.width = `${Math.min(100, Math.max(0, 100 * (1 - remaining / total))).toFixed(1)}%`;
    }
  }

  // ------------------------------------------------------------------ past runs
  const listBody = h("tbody");
  const listCount = h("span", { class: "hint" });
  const listCard = h("section", { class: "card", "aria-labelledby": "h-runs" },
    h("div", { class: "card-h" }, h("h2", { id: "h-runs" }, "Runs"), h("span", { class: "spacer" }), listCount),
    h("div", { class: "table-wrap" }, h("table", { class: "data", "data-testid": "run-list" },
      h("thead", {}, h("tr", {},
        h("th", {}, "Run"), h("th", {}, "Protocol"), h("th", {}, "Subject"), h("th", {}, "Session"), h("th", {}, "Status"),
        h("th", { class: "num" }, "Steps"), h("th", {}, "Started"), h("th", {}, "Ended"))),
      listBody)));

  async function loadList() {
    let answer;
    try {
      answer = await api("GET", "/api/protocol-runs", { query: { limit: LIST_LIMIT } });
    } catch (e) {
      if (e.status !== 401) toast(`Could not load runs: ${e.message}`, "error");
      return;
    } finally {
      clearTimeout(listTimer);
      if (!disposed) listTimer = setTimeout(loadList, POLL_LIST_MS);
    }
    if (disposed) return;
    const list = items(answer);
    const key = JSON.stringify([list, runId, [...subjects.keys()].length]);
    if (key === lastListKey) return;
    lastListKey = key;
    clear(listBody);
    if (!list.length) listBody.append(h("tr", {}, h("td", { colspan: "8", class: "empty" }, "No runs yet.")));
    for (const x of list) {
      const link = h("a", { href: `#/runs/${x.id}`, "data-testid": `run-link-${x.id}` }, `#${x.id}`);
      const steps = x.current_step !== null && x.current_step !== undefined && ACTIVE.has(x.status)
        ? `${x.current_step + 1} / ${x.n_steps}` : String(x.n_steps);
      const tr = h("tr", { class: `clickable${x.id === runId ? " selected" : ""}`, "data-run-id": String(x.id) },
        h("td", {}, h("b", {}, link)), h("td", {}, x.protocol, x.source === "upload" ? h("span", { class: "muted" }, " (uploaded)") : null),
        h("td", {}, x.subject_id ? (subjects.get(x.subject_id) || `#${x.subject_id}`) : "—"),
        h("td", {}, x.session_id ? `#${x.session_id}` : "—"), h("td", {}, statusPill(x.status)),
        h("td", { class: "num" }, steps), h("td", {}, fmtDate(x.created_at)), h("td", {}, x.ended_at ? fmtDate(x.ended_at) : "—"));
      tr.addEventListener("click", (ev) => {
        if (ev.target.tagName !== "A") window.location.hash = `#/runs/${x.id}`;
      });
      listBody.append(tr);
    }
    const total = answer && Number.isFinite(answer.total) ? answer.total : list.length;
    listCount.textContent = total > list.length ? `latest ${list.length} of ${total}` : `${total} run${total === 1 ? "" : "s"}`;
    if (!runId) followActive(list);
  }

  /** Without a run in the address, follow the active run if there is one. */
  function followActive(list) {
    const active = list.find((x) => ACTIVE.has(x.status));
    if (active && !disposed) window.location.replace(`#/runs/${active.id}`);
  }

  // ------------------------------------------------------------------ mount
  root.append(
    h("div", { class: "page-title" }, h("h1", {}, "Studies"), h("span", { class: "spacer" }),
      h("span", { class: "muted" }, "Protocol runs: warm-up, calibration, sets of trials and rests, run by the server")),
    h("div", { class: "grid runs-grid" }, formEl, h("div", { class: "stack" }, runCard, listCard)),
    abortDlg);
  runTitle.textContent = runId ? `Run #${runId}` : "Run";
  pauseBtn.disabled = true;
  resumeBtn.disabled = true;
  abortBtn.disabled = true;
  renderControls();
  const offApp = app.on((kind) => {
    if (kind === "estop" || kind === "me" || kind === "run") renderControls();
  });
  const ticker = setInterval(tick, TICK_MS);
  loadProtocols();
  loadSubjects().then(() => {
    if (run) renderRun();
    loadList();
  });
  loadRun();

  return () => {
    disposed = true;
    clearTimeout(pollTimer);
    clearTimeout(listTimer);
    clearInterval(ticker);
    offApp();
    if (abortDlg.open) abortDlg.close();
  };
}
