// Small DOM helpers, formatting, and the shared names of the console (muscles, priorities).

/** Muscle order everywhere (core.constants.MUSCLES), labels and plot colours. */
export const MUSCLES = [
  { key: "lateral_deltoid", label: "Lateral deltoid", color: "#0072b2" },
  { key: "anterior_deltoid", label: "Anterior deltoid", color: "#d55e00" },
  { key: "biceps_brachii", label: "Biceps brachii", color: "#009e73" },
  { key: "pectoralis_major", label: "Pectoralis major", color: "#cc79a7" },
];

/** Therapist priorities and their gains in W_m (paper: 1 / 3 / 5). */
export const PRIORITY_GAINS = { low: 1, medium: 3, high: 5 };

/** The ESC block's fields as the console labels them. Their defaults (the paper's), bounds and
 *  units come from the server (GET /api/settings/schema, settings.js), not from here. */
export const ESC_FIELDS = [
  { key: "a", label: "Dither amplitude a", sym: "a", step: "0.01" },
  { key: "omega", label: "Dither frequency ω", sym: "ω", step: "0.1" },
  { key: "omega_l", label: "Low-pass corner ω_l", sym: "ω_l", step: "0.01" },
  { key: "omega_h", label: "High-pass corner ω_h", sym: "ω_h", step: "0.01" },
  { key: "k", label: "Integrator gain k", sym: "k", step: "10" },
  { key: "phase", label: "Demodulation phase", sym: "phase", step: "0.01" },
];

/** Create an element: attrs may hold class, text, html-free children, on<Event> handlers,
 *  dataset entries as "data-*", boolean attributes as true/false. */
export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k === "class") el.className = v;
    else if (k === "text") el.textContent = v;
    else if (k.startsWith("on") && typeof v === "function") el.addEventListener(k.slice(2), v);
    else if (k === "value") el.value = v;
    else if (v === true) el.setAttribute(k, "");
    else el.setAttribute(k, String(v));
  }
  append(el, children);
  return el;
}

function append(el, children) {
  for (const c of children) {
    if (c === null || c === undefined || c === false) continue;
    if (Array.isArray(c)) append(el, c);
    else if (c instanceof Node) el.appendChild(c);
    else el.appendChild(document.createTextNode(String(c)));
  }
}

export function clear(el) {
  while (el.firstChild) el.removeChild(el.firstChild);
  return el;
}

/** Number formatting for display: "—" for missing values. */
export function fmt(v, digits = 1, unit = "") {
  if (v === null || v === undefined || !Number.isFinite(Number(v))) return "—";
  const s = Number(v).toFixed(digits);
  return unit ? `${s} ${unit}` : s;
}

export function fmtDate(iso) {
  if (!iso) return "—";
  const d = new Date(iso);
  if (Number.isNaN(d.getTime())) return String(iso);
  return d.toLocaleString(undefined, {
    year: "numeric", month: "short", day: "2-digit", hour: "2-digit", minute: "2-digit",
  });
}

/** A voltage for people: µV below 1 mV, else mV, three significant digits ("—" if missing). */
export function fmtVolts(v) {
  if (v === null || v === undefined || !Number.isFinite(Number(v))) return "—";
  const x = Number(v);
  return Math.abs(x) < 1e-3 ? `${(x * 1e6).toPrecision(3)} µV` : `${(x * 1e3).toPrecision(3)} mV`;
}

/** J (or mean J) for people: volts as µV/mV, or a fraction of MVC for "mvc" objectives. */
export function fmtJ(j, objectiveUnits = "volts") {
  if (j === null || j === undefined || !Number.isFinite(Number(j))) return "—";
  return objectiveUnits === "mvc" ? `${Number(j).toPrecision(3)} × MVC` : fmtVolts(j);
}

/** "n trial" / "n trials". */
export function plural(n, word) {
  return `${n} ${word}${n === 1 ? "" : "s"}`;
}

/** A session as an option of a narrow select: "Session 12 · 18 Dec · 3 trials". */
export function sessionLabel(s) {
  const d = new Date(s.created_at);
  const day = Number.isNaN(d.getTime()) ? "" : ` · ${d.toLocaleDateString(undefined, { day: "numeric", month: "short" })}`;
  const n = Array.isArray(s.trial_ids) ? ` · ${plural(s.trial_ids.length, "trial")}` : "";
  return `Session ${s.id}${day}${n}`;
}

export function weightsText(w) {
  if (!Array.isArray(w)) return "—";
  return `[${w.map((x) => (Number.isInteger(x) ? String(x) : Number(x).toFixed(2))).join(", ")}]`;
}

/** Level name of a gain if it is one of 1 / 3 / 5. */
export function levelOf(gain) {
  for (const [name, g] of Object.entries(PRIORITY_GAINS)) if (g === Number(gain)) return name;
  return null;
}

export function statusPill(status, attrs = {}) {
  const s = status || "idle";
  return h("span", { class: `pill ${s}`, ...attrs }, s);
}

let toastTimer = null;
/** A short message at the bottom right (announced to screen readers). */
export function toast(message, kind = "info") {
  let el = document.getElementById("toast");
  if (!el) {
    el = h("div", { id: "toast", class: "toast", role: "status", "aria-live": "polite" });
    document.body.appendChild(el);
  }
  el.className = `toast ${kind}`;
  el.textContent = message;
  el.hidden = false;
  clearTimeout(toastTimer);
  toastTimer = setTimeout(() => {
    el.hidden = true;
  }, kind === "error" ? 8000 : 4000);
}

/**
 * Show an ApiError's field messages next to the inputs carrying data-field="<path>" inside
 * root (the longest matching prefix wins); the rest, and a summary naming every field, go
 * into root's .form-err box. labels maps a path to the name shown to the user.
 */
export function showFieldErrors(root, err, labels = {}) {
  clearFieldErrors(root);
  const summary = root.querySelector(".form-err");
  const lines = [];
  const fields = err && err.fields ? err.fields : {};
  const paths = Object.keys(fields);
  for (const path of paths) {
    const msg = fields[path];
    const target = findField(root, path);
    const name = labelFor(path, labels, target);
    if (target) {
      const input = target.matches("input,select,textarea") ? target : target.querySelector("input,select,textarea");
      if (input) input.setAttribute("aria-invalid", "true");
    }
    const text = humanMessage(msg);
    if (target) {
      const slot = target.closest(".field, .prio-row, .err-host")?.querySelector(".err");
      if (slot) slot.textContent = `${slot.textContent ? `${slot.textContent} · ` : ""}${name}: ${text}`;
    }
    lines.push(`${name}: ${text}`);
  }
  if (!paths.length && err) lines.push(err.message || String(err));
  if (summary) summary.textContent = lines.join(" · ");
  for (const el of root.querySelectorAll("[aria-invalid=true]")) {
    const details = el.closest("details");
    if (details) details.open = true; // an error inside "advanced" must not stay hidden
  }
  const firstBad = root.querySelector("[aria-invalid=true]");
  if (firstBad) firstBad.focus({ preventScroll: false });
}

export function clearFieldErrors(root) {
  for (const el of root.querySelectorAll("[aria-invalid=true]")) el.removeAttribute("aria-invalid");
  for (const el of root.querySelectorAll(".err")) el.textContent = "";
  const summary = root.querySelector(".form-err");
  if (summary) summary.textContent = "";
}

function findField(root, path) {
  const parts = path ? path.split(".") : [];
  for (let n = parts.length; n > 0; n--) {
    const p = parts.slice(0, n).join(".");
    const el = root.querySelector(`[data-field="${CSS.escape(p)}"]`);
    if (el) return el;
  }
  return null;
}

/** The name a person reads for a field path: the form's label, else the path in words
 *  ("esc.omega_l" -> "Esc omega l", "steps.2.set.weights" -> "Steps, item 3, set, weights"). */
function labelFor(path, labels, target) {
  if (labels[path]) return labels[path];
  if (target && target.dataset.label && target.dataset.field === path) return target.dataset.label;
  for (let parts = path.split("."), n = parts.length - 1; n > 0; n--) {
    const p = parts.slice(0, n).join(".");
    if (labels[p]) return `${labels[p]}, ${humanPath(parts.slice(n))}`;
  }
  if (target && target.dataset.label) return `${target.dataset.label}, ${humanPath(path.split(".").slice(-1))}`;
  return path ? humanPath(path.split(".")) : "Request";
}

function humanPath(parts) {
  const words = parts.map((p) => (/^\d+$/.test(p) ? `item ${Number(p) + 1}` : p.replace(/_/g, " ")));
  const s = words.join(", ");
  return s.charAt(0).toUpperCase() + s.slice(1);
}

/** pydantic's "Input should be …" reads as "must be …" next to a field name. */
function humanMessage(msg) {
  return String(msg).replace(/^Input should be /, "must be ").replace(/^Value error, /, "");
}

/**
 * Persist small form state (subject, session, priorities, page filters) per user name in
 * localStorage, so signing in again, a reload or a new tab keeps the therapist's choices and
 * another user starts from their own. Nothing secret is stored here.
 */
function stateKey(key) {
  let user = "";
  try {
    user = sessionStorage.getItem("myoseek.user") || "";
  } catch {
    /* storage disabled */
  }
  return `myoseek.state.${encodeURIComponent(user || "-")}.${key}`;
}

export function saveState(key, obj) {
  try {
    localStorage.setItem(stateKey(key), JSON.stringify(obj));
  } catch {
    /* storage full or disabled: state is simply not kept */
  }
}

export function loadState(key) {
  try {
    const s = localStorage.getItem(stateKey(key));
    return s ? JSON.parse(s) : null;
  } catch {
    return null;
  }
}
