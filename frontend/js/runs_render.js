// The Studies page's render functions: elements from the view model's values (runs_model.js).
// Nothing here fetches or keeps state; runs.js calls these when the model changes.

import { clear, fmt, fmtDate, h, statusPill, weightsText } from "./dom.js";
import {
  countdown,
  extraLabel,
  kindLabel,
  listSteps,
  planSummary,
  planText,
  span,
  STEP_DONE,
  wallSeconds,
} from "./runs_model.js";

function clock(iso) {
  if (!iso) return "—";
  const d = new Date(iso);
  if (Number.isNaN(d.getTime())) return String(iso);
  return d.toLocaleTimeString(undefined, { hour: "2-digit", minute: "2-digit", second: "2-digit" });
}

export function kindTag(kind) {
  return h("span", { class: `kind-tag ${kind}` }, kindLabel(kind));
}

export function meta(k, v) {
  return h("div", { class: "cell" }, h("div", { class: "k" }, k), h("div", { class: "v" }, v));
}

/** The plan of a protocol (GET /api/protocols/{name} or a validated upload) into ``box``. */
export function renderPlan(box, p, scale) {
  const s = planSummary(p, scale);
  box.append(
    p.description ? h("p", { class: "plan-desc" }, p.description) : null,
    h("div", { class: "plan-head" },
      h("span", { class: "k" }, `Plan · ${s.steps.length} steps · ${s.trials} trials`),
      h("span", { class: "muted", title: "Rig time; trials counted at their maximum duration" }, s.timeText)),
    h("ol", { class: "plan" }, s.steps.map((st) => h("li", {},
      kindTag(st.kind),
      h("span", { class: "plan-label" }, extraLabel(st) || planText(st.kind, st.spec)),
      extraLabel(st) ? h("span", { class: "plan-spec" }, planText(st.kind, st.spec)) : null))),
    p.yaml ? h("details", { class: "adv" }, h("summary", {}, "Protocol file"), h("pre", { class: "yaml" }, p.yaml)) : null);
}

/** The header cells of a run: subject, session, source, units, start and end. */
export function runMeta(r, subjects) {
  const code = r.subject_id ? (subjects.get(r.subject_id) || `#${r.subject_id}`) : "—";
  return [
    meta("Subject", code), meta("Session", r.session_id ? `#${r.session_id}` : "—"),
    meta("Source", r.source === "builtin" ? "built-in file" : r.source === "upload" ? "uploaded file" : r.source),
    meta("Objective J", r.objective_units === "mvc" ? "%MVC" : "volts"),
    meta("Started", fmtDate(r.created_at)), meta("Ended", r.ended_at ? fmtDate(r.ended_at) : "—"),
  ];
}

export function stepRow(st) {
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

/** The progress bar over the run's steps. */
export function renderBar(barEl, r) {
  const n = r.steps.length;
  const done = r.steps.filter((s) => STEP_DONE.has(s.status)).length;
  barEl.setAttribute("aria-valuemax", String(n));
  barEl.setAttribute("aria-valuenow", String(done));
  barEl.setAttribute("aria-valuetext", `${done} of ${n} steps done`);
  barEl.replaceChildren(...r.steps.map((s) => h("span", {
    class: `seg ${s.status}`, "data-step": String(s.index),
    title: `${s.index + 1}. ${kindLabel(s.kind)}${extraLabel(s) ? ` “${extraLabel(s)}”` : ""}: ${s.status}`,
  }, h("i"))));
}

/** The moving parts of the run view from the model's ``progress()``. */
export function renderProgress(els, prog) {
  const { progressText, countdownEl, stepsBody, barEl } = els;
  if (progressText.textContent !== prog.text) progressText.textContent = prog.text;
  countdownEl.hidden = !prog.resting;
  if (prog.resting) countdownEl.querySelector("[data-testid=run-countdown]").textContent = countdown(prog.remaining);
  const cur = prog.cur;
  const row = cur ? stepsBody.querySelector(`tr[data-step="${cur.index}"]`) : null;
  if (!row) return;
  for (const el of row.querySelectorAll("[data-live=remaining]")) el.textContent = prog.remaining !== null ? countdown(prog.remaining) : "—";
  for (const el of row.querySelectorAll("[data-live=elapsed]")) el.textContent = span(wallSeconds(el.dataset.since));
  for (const el of row.querySelectorAll("[data-live=phase]")) el.textContent = prog.phase;
  const seg = barEl.querySelector(`.seg[data-step="${cur.index}"] i`);
  if (seg && prog.fillPct !== null) seg.style.width = `${prog.fillPct.toFixed(1)}%`;
}

/** The list of past runs into ``body``; ``open(id)`` when a row (not its link) is clicked. */
export function renderList(body, list, runId, subjects, open) {
  clear(body);
  if (!list.length) body.append(h("tr", {}, h("td", { colspan: "8", class: "empty" }, "No runs yet.")));
  for (const x of list) {
    const link = h("a", { href: `#/runs/${x.id}`, "data-testid": `run-link-${x.id}` }, `#${x.id}`);
    const tr = h("tr", { class: `clickable${x.id === runId ? " selected" : ""}`, "data-run-id": String(x.id) },
      h("td", {}, h("b", {}, link)), h("td", {}, x.protocol, x.source === "upload" ? h("span", { class: "muted" }, " (uploaded)") : null),
      h("td", {}, x.subject_id ? (subjects.get(x.subject_id) || `#${x.subject_id}`) : "—"),
      h("td", {}, x.session_id ? `#${x.session_id}` : "—"), h("td", {}, statusPill(x.status)),
      h("td", { class: "num" }, listSteps(x)), h("td", {}, fmtDate(x.created_at)), h("td", {}, x.ended_at ? fmtDate(x.ended_at) : "—"));
    tr.addEventListener("click", (ev) => {
      if (ev.target.tagName !== "A") open(x.id);
    });
    body.append(tr);
  }
}
