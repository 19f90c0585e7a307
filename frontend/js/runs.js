// Studies page: start a protocol run (a built-in protocol or an uploaded YAML file) for a
// subject, follow it (status, progress over its steps, each step's timing and result, the rest
// countdown), pause / resume / abort it, open its trials' reports and the session report, and
// the list of past runs.
//
// What the run view shows comes from the server (GET /api/protocol-runs/{id}, polled while the
// run is active), so a reload, a closed tab or a second console shows the same run; only the
// start form is kept per user (localStorage, dom.js saveState).
//
// Three modules: runs_model.js (the view model: state and derived values, no DOM),
// runs_render.js (elements from the model's values) and this one (the page: elements that live
// as long as it, events, API calls and timers).

import { api, download, items } from "./api.js";
import {
  clear,
  clearFieldErrors,
  h,
  loadState,
  saveState,
  showFieldErrors,
  toast,
  sessionLabel,
} from "./dom.js";
import {
  abortText,
  ACTIVE,
  controlsState,
  FIELD_LABELS,
  LIST_LIMIT,
  MAX_YAML_CHARS,
  POLL_ACTIVE_MS,
  POLL_LIST_MS,
  RunViewModel,
  runNotes,
  startBody,
  stepSignature,
  TICK_MS,
  UPLOAD,
} from "./runs_model.js";
import { renderBar, renderList, renderPlan, renderProgress, runMeta, stepRow } from "./runs_render.js";

export function mountRuns(app, root, runId) {
  const form = {
    protocol: "", upload: null, subject_id: "", session_id: "new", objective_units: "volts",
    ...(loadState("runForm") || {}),
  };
  const persist = () => saveState("runForm", form);
  let disposed = false;
  let subjects = new Map(); // id -> pseudonymous code
  const vm = new RunViewModel(runId); // the run shown (vm.run) and its countdown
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
          showPlan({ ...uploadCheck.plan, yaml: up.text });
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
    showPlan(p);
    renderControls();
  }

  function showPlan(p) {
    renderPlan(planBox, p, (app.status && app.status.time_scale) || 1);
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
    const run = vm.run;
    const c = controlsState(run, { canControl: app.canControl, latched: app.estop.latched, activeRun: app.activeRun });
    statusEl.hidden = !run;
    for (const el of [pauseBtn, resumeBtn, abortBtn]) el.hidden = c.controlsHidden;
    startBtn.disabled = c.startDisabled;
    startHint.textContent = c.hint;
    if (!run) return;
    pauseBtn.disabled = c.pauseDisabled;
    resumeBtn.disabled = c.resumeDisabled;
    abortBtn.disabled = c.abortDisabled;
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
    const { body, errors } = startBody(form);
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
  const abortTextEl = h("p", {});
  const abortDlg = h("dialog", { id: "abort-dialog", "aria-labelledby": "abort-title" },
    h("div", { class: "card-h" }, h("h2", { id: "abort-title" }, "Abort this run?")),
    h("div", { class: "card-b" }, abortErr, abortTextEl,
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
      const out = await api("POST", `/api/protocol-runs/${vm.run.id}/abort`);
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
    if (!vm.run) return;
    abortTextEl.textContent = abortText(vm.run);
    abortErr.textContent = "";
    abortDlg.showModal();
    abortCancel.focus();
  }

  async function control(action) {
    const run = vm.run;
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
    if (!vm.run || !vm.run.session_id) return;
    const sid = vm.run.session_id;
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
    const run = vm.run;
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
        vm.run = null;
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
    if (disposed) return;
    const out = vm.apply(r, performance.now());
    if (!out) return;
    renderRun();
    if (out.statusChanged) loadList();
    if (vm.active) schedule(POLL_ACTIVE_MS);
    else clearTimeout(pollTimer);
  }

  function renderRun() {
    const r = vm.run;
    runEmpty.hidden = true;
    runBody.hidden = false;
    runTitle.textContent = `Run #${r.id} · ${r.protocol}`;
    if (statusEl.textContent !== r.status) {
      statusEl.textContent = r.status;
      statusEl.className = `pill lg ${r.status}`;
    }
    metaEl.replaceChildren(...runMeta(r, subjects));
    const notes = runNotes(r);
    noteEl.textContent = notes.text;
    noteEl.hidden = notes.hidden;
    noteEl.className = notes.cls;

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
    renderBar(barEl, r);
    const pre = yamlBox.querySelector("pre");
    if (pre.textContent !== r.protocol_yaml) pre.textContent = r.protocol_yaml || "";
    reportLink.href = r.session_id ? `/api/sessions/${r.session_id}/report?format=html` : "#";
    if (r.session_id) reportLink.removeAttribute("aria-disabled");
    else reportLink.setAttribute("aria-disabled", "true");
    pdfBtn.disabled = !r.session_id;
    renderControls();
    tick();
  }

  /** Text that moves between polls: the running step's elapsed and remaining time. */
  function tick() {
    if (!vm.run) return;
    renderProgress({ progressText, countdownEl, stepsBody, barEl }, vm.progress(performance.now()));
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
    renderList(listBody, list, runId, subjects, (id) => {
      window.location.hash = `#/runs/${id}`;
    });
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
    if (vm.run) renderRun();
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
