// The Studies page's view model: what the run view shows, derived from the server's answers
// (GET /api/protocol-runs/{id}) and the clock, without touching the DOM. runs_render.js turns it
// into elements; runs.js wires both to the page, the API and the timers.

import { fmt, weightsText } from "./dom.js";

export const UPLOAD = "__upload__";
export const POLL_ACTIVE_MS = 1000;
export const POLL_LIST_MS = 5000;
export const TICK_MS = 250;
export const LIST_LIMIT = 25;
export const ACTIVE = new Set(["running", "paused"]);
export const STEP_DONE = new Set(["completed", "incomplete", "failed", "aborted", "skipped", "interrupted"]);
export const MAX_YAML_CHARS = 200000; // the server's limit on protocol_yaml
export const KIND_LABEL = { warmup: "Warm-up", calibration: "Calibration", rest: "Rest", trial: "Trial" };
const N_MUSCLES = 4;
export const FIELD_LABELS = {
  protocol: "Protocol",
  protocol_yaml: "Protocol file",
  subject_id: "Subject",
  session_id: "Session",
  objective_units: "Objective units",
};

/** "m:ss", rounded up like the subject display's countdown. */
export function countdown(s) {
  const n = Math.max(0, Math.ceil(s - 1e-9));
  return `${Math.floor(n / 60)}:${String(n % 60).padStart(2, "0")}`;
}

/** Duration for people: "42 s", "3 min 05 s", "1 h 02 min". */
export function span(s) {
  if (!Number.isFinite(s)) return "—";
  if (s < 60) return `${s < 10 ? s.toFixed(1) : s.toFixed(0)} s`;
  const m = Math.floor(s / 60);
  if (m < 60) return `${m} min ${String(Math.round(s - m * 60)).padStart(2, "0")} s`;
  return `${Math.floor(m / 60)} h ${String(m % 60).padStart(2, "0")} min`;
}

/** Wall seconds from ISO time ``a`` to ``b`` (default: now). */
export function wallSeconds(a, b, nowMs = Date.now()) {
  const t0 = a ? new Date(a).getTime() : NaN;
  const t1 = b ? new Date(b).getTime() : nowMs;
  return (t1 - t0) / 1000;
}

/** Planned rig time of a step (s); a trial counts its maximum duration. */
export function plannedSeconds(kind, spec) {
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
export function planText(kind, sp) {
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

export function kindLabel(kind) {
  return KIND_LABEL[kind] || kind;
}

/** The step's own label when it says more than its kind ("Rest" next to "Rest" does not). */
export function extraLabel(st) {
  const k = kindLabel(st.kind).toLowerCase();
  const l = String(st.label || "").trim();
  return l && l.toLowerCase() !== k ? l : "";
}

/** "Rest “Between sets”": a step's kind with its own label, if any. */
function stepName(st) {
  return `${kindLabel(st.kind)}${extraLabel(st) ? ` “${extraLabel(st)}”` : ""}`;
}

/** The plan's headline numbers: steps, trials, rig time (s) and the wall time at ``scale``. */
export function planSummary(p, scale = 1) {
  const steps = p.steps || [];
  const rigS = steps.reduce((a, st) => a + plannedSeconds(st.kind, st.spec), 0);
  return {
    steps,
    trials: steps.filter((st) => st.kind === "trial").length,
    rigS,
    timeText: `≤ ${span(rigS)}${scale !== 1 ? ` (≈ ${span(rigS / scale)} at ×${scale})` : ""}`,
  };
}

/** The POST /api/protocol-runs body of the start form, or the fields that are missing. */
export function startBody(form) {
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
  return { body, errors };
}

/** What the start button and the run controls may do, and the hint under the button. */
export function controlsState(run, { canControl, latched, activeRun }) {
  // the run active on the server (any run, not only the one shown) blocks a second one
  const active = activeRun || (run && ACTIVE.has(run.status) ? run : null);
  return {
    startDisabled: !canControl || latched || !!active,
    hint: !canControl ? "Observers cannot start runs."
      : latched ? "E-stop latched: reset it before starting a run."
        : active ? `Run #${active.id} is ${active.status}: a new run can start once it has ended.`
          : "The run goes on in the server if this page is closed.",
    // a run that is over has nothing to control
    controlsHidden: !run || !ACTIVE.has(run.status),
    pauseDisabled: !run || !canControl || run.status !== "running",
    resumeDisabled: !run || !canControl || run.status !== "paused",
    abortDisabled: !run || !canControl || !ACTIVE.has(run.status),
  };
}

/** The text of the abort confirmation for ``run``. */
export function abortText(run) {
  const cur = run.steps.find((s) => s.status === "running");
  return cur
    ? `Run #${run.id} (${run.protocol}) is at step ${cur.index + 1} of ${run.n_steps}: ${kindLabel(cur.kind)}${extraLabel(cur) ? ` “${extraLabel(cur)}”` : ""}. ${cur.kind === "trial" ? "The running trial is stopped (stored as stopped). " : ""}The steps not started are skipped.`
    : `Run #${run.id} (${run.protocol}) is ${run.status}. The steps not started are skipped.`;
}

/** The notes under the run's header (paused, waiting, ended with an error) and their class. */
export function runNotes(r) {
  const notes = [];
  if (r.status === "paused") notes.push(r.pause_reason ? `Paused: ${r.pause_reason}.` : "Paused.");
  if (r.progress && r.progress.waiting && r.progress.waiting !== "paused") notes.push(`Waiting: ${r.progress.waiting}.`);
  if (r.error) notes.push(r.status === "interrupted" ? `Interrupted: ${r.error}.` : `Ended: ${r.error}.`);
  return { text: notes.join(" "), hidden: !notes.length, cls: `run-note ${r.status === "paused" ? "warn" : r.error ? "bad" : ""}` };
}

/** A rendered step row is redrawn only when this changes. */
export function stepSignature(st) {
  return JSON.stringify([st.status, st.started_at, st.ended_at, st.result, st.trial_id, st.label]);
}

/** "3 / 7" for an active run's current step, the step count otherwise. */
export function listSteps(x) {
  return x.current_step !== null && x.current_step !== undefined && ACTIVE.has(x.status)
    ? `${x.current_step + 1} / ${x.n_steps}` : String(x.n_steps);
}

/** The run shown and the countdown of its running step between the server's answers. */
export class RunViewModel {
  constructor(runId) {
    this.runId = runId;
    this.run = null; // ProtocolRunPublic of the run shown
    this.fetchedAtMs = 0; // clock of the answer in `run`
    // the running step's countdown between answers: rig seconds per wall second, measured from
    // the last two answers (rig time passes at the server's time scale, or slower on a busy machine)
    this.lastProgress = null; // {step, remaining_s, atMs}
    this.rigRate = 0;
    this.shown = null; // {step, remaining_s} last displayed: a countdown never goes up
  }

  /** Take an answer received at ``nowMs``; returns false when it is not this run's, otherwise
   *  {statusChanged} (a run that changed status refreshes the list). */
  apply(r, nowMs) {
    if (!r || r.id !== this.runId) return false;
    const before = this.run ? this.run.status : null;
    this.run = r;
    this.fetchedAtMs = nowMs;
    const pr = r.progress;
    if (pr && Number.isInteger(pr.step) && Number.isFinite(pr.remaining_s)) {
      const last = this.lastProgress;
      if (last && last.step === pr.step && nowMs - last.atMs > 200) {
        this.rigRate = Math.max(0, (last.remaining_s - pr.remaining_s) / ((nowMs - last.atMs) / 1000));
      } else if (!last || last.step !== pr.step) {
        this.rigRate = 0;
      }
      this.lastProgress = { step: pr.step, remaining_s: pr.remaining_s, atMs: nowMs };
    } else {
      this.lastProgress = null;
      this.rigRate = 0;
    }
    return { statusChanged: before !== null && before !== r.status };
  }

  get active() {
    return !!this.run && ACTIVE.has(this.run.status);
  }

  /** The running step (or null). */
  current() {
    return this.run ? this.run.steps.find((s) => s.status === "running") || null : null;
  }

  /** Rig seconds left in the running step at ``nowMs`` (null if unknown); never goes up. */
  remaining(nowMs) {
    const cur = this.current();
    const pr = (this.run && this.run.progress) || {};
    if (!cur || !Number.isFinite(pr.remaining_s) || pr.step !== cur.index) return null;
    let rem = Math.max(0, pr.remaining_s - ((nowMs - this.fetchedAtMs) / 1000) * this.rigRate);
    if (this.shown && this.shown.step === cur.index) rem = Math.min(rem, this.shown.remaining_s);
    this.shown = { step: cur.index, remaining_s: rem };
    return rem;
  }

  /** Everything of the run view that moves between polls, at ``nowMs`` (wall clock ``wallMs``). */
  progress(nowMs, wallMs = Date.now()) {
    const r = this.run;
    const n = r.steps.length;
    const done = r.steps.filter((s) => STEP_DONE.has(s.status)).length;
    const cur = this.current();
    const pr = r.progress || {};
    const remaining = this.remaining(nowMs);
    let text;
    if (r.status === "completed") text = `Completed: ${n} of ${n} steps in ${span(wallSeconds(r.created_at, r.ended_at, wallMs))}.`;
    else if (!ACTIVE.has(r.status)) {
      const ran = r.steps.filter((s) => ["completed", "incomplete", "failed"].includes(s.status)).length;
      const at = r.steps.find((s) => s.status === "aborted" || s.status === "interrupted");
      text = `${r.status[0].toUpperCase()}${r.status.slice(1)}${at ? ` during step ${at.index + 1} of ${n} (${kindLabel(at.kind)})` : ""}; ${ran} of ${n} steps finished.`;
    } else if (cur) {
      text = `Step ${cur.index + 1} of ${n}: ${stepName(cur)}`
        + `${pr.phase && pr.phase !== cur.kind && pr.phase !== "warm-up" ? ` · ${pr.phase}` : ""}`
        + `${remaining !== null ? ` · ${cur.kind === "trial" ? "at most " : ""}${countdown(remaining)} left` : ""}`
        + `${r.status === "paused" ? " · the run holds after this step" : ""}`;
    } else {
      const next = r.steps.find((s) => s.status === "pending");
      text = r.status === "paused"
        ? `Paused after ${done} of ${n} steps${next ? `; next: ${stepName(next)}` : ""}.`
        : `${done} of ${n} steps done${pr.waiting ? "; waiting" : "; starting the next step"}.`;
    }
    const total = cur ? plannedSeconds(cur.kind, cur.spec) : 0;
    return {
      text, done, n, cur, remaining, phase: pr.phase || "—",
      resting: !!(cur && cur.kind === "rest" && remaining !== null),
      // the running step's share of the bar (%), or null
      fillPct: cur && remaining !== null && total > 0 ? Math.min(100, Math.max(0, 100 * (1 - remaining / total))) : null,
    };
  }
}
