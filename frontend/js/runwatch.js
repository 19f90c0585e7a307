// Which protocol run (study) is active on the server, for every page: the Live page shows it
// and refuses to start a trial beside it, the Studies page refuses a second run. Polled every
// few seconds while the console is open; app.activeRun holds the run's detail or null, and
// app.emit("run", run) tells the pages when it changes.

import { api, items } from "./api.js";

export const ACTIVE_RUN = new Set(["running", "paused"]);
const POLL_MS = 3000;
const KIND_LABEL = { warmup: "Warm-up", calibration: "Calibration", rest: "Rest", trial: "Trial" };

/** "step 3 of 12: Trial “set 1, trial 2”" of a run detail (ProtocolRunPublic). */
export function runStepText(run) {
  if (!run) return "";
  const idx = Number.isInteger(run.current_step) ? run.current_step : null;
  const st = idx !== null && Array.isArray(run.steps) ? run.steps.find((s) => s.index === idx) : null;
  if (!st) return `${run.n_steps} steps`;
  const kind = KIND_LABEL[st.kind] || st.kind;
  const label = String(st.label || "").trim();
  const extra = label && label.toLowerCase() !== String(kind).toLowerCase() ? ` “${label}”` : "";
  return `step ${idx + 1} of ${run.n_steps}: ${kind}${extra}`;
}

export class RunWatch {
  constructor(app) {
    this.app = app;
    this.timer = null;
    this.key = null;
  }

  start() {
    this.poll();
  }

  async poll() {
    clearTimeout(this.timer);
    let run = null;
    try {
      const list = items(await api("GET", "/api/protocol-runs", { query: { limit: 5 } }));
      const active = list.find((r) => ACTIVE_RUN.has(r.status));
      if (active) run = await api("GET", `/api/protocol-runs/${active.id}`);
    } catch {
      run = this.app.activeRun; // keep what we knew until the server answers again
    }
    this.set(run && ACTIVE_RUN.has(run.status) ? run : null);
    this.timer = setTimeout(() => this.poll(), POLL_MS);
  }

  set(run) {
    const key = run ? JSON.stringify([run.id, run.status, run.current_step, run.pause_reason, run.progress]) : null;
    this.app.activeRun = run;
    if (key !== this.key) {
      this.key = key;
      this.app.emit("run", run);
    }
  }
}
