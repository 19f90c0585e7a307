// The landscape probe on the console: "Measure landscape" starts a probe trial with the form's
// priorities and exercise (POST /api/trials, mode "probe"); when it ends the panel draws the
// revolution means per orientation with their standard errors, the fitted 2θ/4θ curve with its
// 95 % band, θ* and its interval, and the summary ("orientation changes J by ..."), and offers
// "Use θ* as θ0" and "Use suggested k" for the next trial. J is shown in µV.

import { api } from "./api.js";
import { h, toast } from "./dom.js";

const UV = 1e6;

/** A J value (volts) for text: µV with three significant digits. */
export function fmtMicroVolts(v) {
  return Number.isFinite(v) ? `${(v * UV).toPrecision(3)} µV` : "—";
}

/** Per-orientation mean and standard error of the revolution means. */
export function groupMeans(thetaDeg, J) {
  const by = new Map();
  thetaDeg.forEach((th, i) => {
    const k = Math.round(th * 1000) / 1000;
    if (!by.has(k)) by.set(k, []);
    by.get(k).push(J[i]);
  });
  return [...by.entries()].sort((a, b) => a[0] - b[0]).map(([th, v]) => {
    const m = v.reduce((s, x) => s + x, 0) / v.length;
    const sd = v.length > 1 ? Math.sqrt(v.reduce((s, x) => s + (x - m) ** 2, 0) / (v.length - 1)) : NaN;
    return { theta: th, mean: m, se: sd / Math.sqrt(v.length), n: v.length };
  });
}

export class ProbePanel {
  /** live: the LiveView (collectBody, beginTrial, setTheta0, setEscK). */
  constructor(live) {
    this.live = live;
    this.result = null;
    this.trialId = null;
    this.btn = h("button", { type: "button", class: "btn", "data-testid": "probe-start", onclick: () => this.start() },
      "Measure landscape");
    this.useTheta = h("button", { type: "button", class: "btn-sm", disabled: true, "data-testid": "probe-use-theta",
      onclick: () => this.result && this.live.setTheta0(this.result.optimum_deg) }, "Use θ* as θ0");
    this.useK = h("button", { type: "button", class: "btn-sm", disabled: true, "data-testid": "probe-use-k",
      onclick: () => this.result && this.live.setEscK(this.result.suggested_k) }, "Use suggested k");
    this.summary = h("p", { class: "muted", "data-testid": "probe-summary", style: "font-size:.9rem" },
      "Holds θ at 6 orientations (about a minute) and fits how J depends on the orientation.");
    this.canvas = h("canvas", { class: "plot short", "data-testid": "probe-plot", role: "img",
      "aria-label": "Measured landscape: J against orientation" });
    this.el = h("section", { class: "card", "aria-labelledby": "h-probe", "data-testid": "probe-card" },
      h("div", { class: "card-h" }, h("h2", { id: "h-probe" }, "Orientation landscape"), h("span", { class: "spacer" }), this.btn),
      h("div", { class: "card-b" }, this.canvas, this.summary,
        h("div", { class: "row", style: "gap:8px" }, this.useTheta, this.useK)));
    new ResizeObserver(() => this.draw()).observe(this.canvas);
  }

  async start() {
    const errors = {};
    const body = this.live.collectBody(errors);
    if (Object.keys(errors).length) {
      toast("Fix the trial form first.", "error");
      return;
    }
    delete body.theta0_deg;
    body.mode = "probe";
    body.stop_on_convergence = false;
    this.btn.disabled = true;
    try {
      const out = await api("POST", "/api/trials", { body });
      this.trialId = out.id;
      this.result = null;
      this.summary.textContent = `Measuring (trial ${out.id})…`;
      this.live.beginTrial(out.id, out);
    } catch (e) {
      toast(`Cannot start the probe: ${e.message}`, "error");
    } finally {
      this.btn.disabled = false;
      this.draw();
    }
  }

  /** The probe report from a trial detail (TrialPublic.probe). */
  show(probe) {
    this.result = probe;
    if (probe.error) {
      this.summary.textContent = `The probe could not fit a landscape: ${probe.error}`;
    } else {
      const [lo, hi] = probe.ci_deg;
      const k = Number.isFinite(probe.suggested_k) ? `; suggested k = ${probe.suggested_k.toPrecision(3)}` : "";
      this.summary.textContent = `${probe.summary}. θ* = ${probe.optimum_deg.toFixed(1)}° (95 %: ` +
        `${probe.ci_full ? "anywhere" : `${lo.toFixed(0)}° to ${hi.toFixed(0)}°`}), curvature ` +
        `${(probe.curvature_per_rad2 * UV).toPrecision(3)} µV/rad²${k}. Rig time ${probe.duration_s.toFixed(0)} s.`;
    }
    this.useTheta.disabled = !(probe.significant && Number.isFinite(probe.optimum_deg));
    this.useK.disabled = !Number.isFinite(probe.suggested_k);
    this.draw();
  }

  draw() {
    const c = this.canvas;
    const w = c.clientWidth || 300;
    const hgt = c.clientHeight || 160;
    const dpr = window.devicePixelRatio || 1;
    if (c.width !== Math.round(w * dpr)) c.width = Math.round(w * dpr);
    if (c.height !== Math.round(hgt * dpr)) c.height = Math.round(hgt * dpr);
    const ctx = c.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, w, hgt);
    const p = this.result;
    if (!p || !Array.isArray(p.J) || !p.J.length) return;
    const pts = groupMeans(p.theta_deg, p.J);
    const curve = p.curve || { theta_deg: [], J: [], J_se: [] };
    const ys = [...pts.flatMap((q) => [q.mean - (q.se || 0), q.mean + (q.se || 0)]),
      ...curve.J.map((v, i) => v + 1.96 * curve.J_se[i]), ...curve.J.map((v, i) => v - 1.96 * curve.J_se[i])]
      .filter(Number.isFinite);
    let y0 = Math.min(...ys);
    let y1 = Math.max(...ys);
    if (!(y1 > y0)) { y0 -= 1e-6; y1 += 1e-6; }
    const pad = 0.08 * (y1 - y0);
    y0 -= pad; y1 += pad;
    const L = 58, R = 8, T = 8, B = 22;
    const X = (deg) => L + ((deg + 90) / 180) * (w - L - R);
    const Y = (v) => T + (1 - (v - y0) / (y1 - y0)) * (hgt - T - B);
    ctx.font = "11px system-ui, sans-serif";
    ctx.fillStyle = "#5b6675";
    ctx.strokeStyle = "#e3e7ec";
    ctx.textAlign = "right";
    ctx.textBaseline = "middle";
    for (let i = 0; i <= 4; i++) {
      const v = y0 + ((y1 - y0) * i) / 4;
      ctx.beginPath(); ctx.moveTo(L, Y(v)); ctx.lineTo(w - R, Y(v)); ctx.stroke();
      ctx.fillText(`${(v * UV).toFixed(v * UV >= 100 ? 0 : 1)} µV`, L - 4, Y(v));
    }
    ctx.textAlign = "center";
    ctx.textBaseline = "top";
    for (const d of [-90, -45, 0, 45, 90]) ctx.fillText(`${d}°`, X(d), hgt - B + 4);
    // θ* interval (may wrap across ±90°)
    if (Number.isFinite(p.optimum_deg) && Array.isArray(p.ci_deg)) {
      ctx.fillStyle = "rgba(27,127,59,.12)";
      const [lo, hi] = p.ci_deg;
      const span = (a, b) => ctx.fillRect(X(a), T, X(b) - X(a), hgt - T - B);
      if (p.ci_full) span(-90, 90);
      else if (lo <= hi) span(lo, hi);
      else { span(lo, 90); span(-90, hi); }
      ctx.strokeStyle = "#1b7f3b";
      ctx.setLineDash([5, 4]);
      ctx.beginPath(); ctx.moveTo(X(p.optimum_deg), T); ctx.lineTo(X(p.optimum_deg), hgt - B); ctx.stroke();
      ctx.setLineDash([]);
    }
    // fitted curve and its 95 % band
    if (curve.J.length) {
      ctx.fillStyle = "rgba(11,92,173,.12)";
      ctx.beginPath();
      curve.theta_deg.forEach((d, i) => ctx.lineTo(X(d), Y(curve.J[i] + 1.96 * curve.J_se[i])));
      for (let i = curve.theta_deg.length - 1; i >= 0; i--) ctx.lineTo(X(curve.theta_deg[i]), Y(curve.J[i] - 1.96 * curve.J_se[i]));
      ctx.closePath(); ctx.fill();
      ctx.strokeStyle = "#0b5cad";
      ctx.lineWidth = 2;
      ctx.beginPath();
      curve.theta_deg.forEach((d, i) => (i ? ctx.lineTo(X(d), Y(curve.J[i])) : ctx.moveTo(X(d), Y(curve.J[i]))));
      ctx.stroke();
      ctx.lineWidth = 1;
    }
    // measured means ± SE
    ctx.strokeStyle = "#16365f";
    ctx.fillStyle = "#16365f";
    for (const q of pts) {
      if (Number.isFinite(q.se)) {
        ctx.beginPath(); ctx.moveTo(X(q.theta), Y(q.mean - q.se)); ctx.lineTo(X(q.theta), Y(q.mean + q.se)); ctx.stroke();
      }
      ctx.beginPath(); ctx.arc(X(q.theta), Y(q.mean), 3, 0, 2 * Math.PI); ctx.fill();
    }
  }
}
