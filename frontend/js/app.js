// MyoSeek therapist console: login, the always-visible header (rig, RT health, link, e-stop),
// routing between the live view, subjects, studies (protocol runs), trial history and trial
// reports.
//
// Keyboard: Esc presses the e-stop from anywhere on the page except inside a text field (where
// Esc belongs to the field) and the reset confirmation dialog (where Esc cancels, and the
// e-stop is already latched).

import {
  api,
  ApiError,
  clearToken,
  getToken,
  getUsername,
  login,
  setUnauthorizedHandler,
} from "./api.js";
import { clear, h, toast } from "./dom.js";
import { LiveSocket, SyntheticFeed } from "./live.js";
import { FrameLoop } from "./plot.js";
import { LiveView } from "./liveview.js";
import { mountSubjects } from "./subjects.js";
import { mountTrials } from "./trials.js";
import { mountReport } from "./report.js";
import { mountRuns } from "./runs.js";
import { RunWatch } from "./runwatch.js";

const STATUS_POLL_MS = 2000;

function fmtUs(us) {
  if (!Number.isFinite(us)) return "—";
  if (us >= 1e6) return `${(us / 1e6).toFixed(1)} s`;
  if (us >= 1e4) return `${(us / 1e3).toFixed(0)} ms`;
  if (us >= 1e3) return `${(us / 1e3).toFixed(1)} ms`;
  return `${us.toFixed(0)} µs`;
}

function fmtCount(n) {
  if (!Number.isFinite(n)) return "—";
  if (n >= 1e6) return `${(n / 1e6).toFixed(1)}M`;
  if (n >= 1e4) return `${(n / 1e3).toFixed(0)}k`;
  return String(n);
}

function fmtRate(r) {
  return r >= 0.01 ? `${(r * 100).toFixed(0)} %` : `${(r * 100).toFixed(2)} %`;
}

/**
 * The recovery hint of a status or frame while a fault blocks the reset, e.g. {message: "guide
 * the arm back to the plane, 0.48 m to go", distance_m: 0.48}; null when it says there is none,
 * undefined when it does not say (older servers, frames without the field).
 */
function recoveryOf(st) {
  if (!st || typeof st !== "object") return undefined;
  for (const src of [st, st.safety, st.rt]) {
    if (src && typeof src === "object" && "recovery" in src) {
      const r = src.recovery;
      return r && typeof r === "object" && typeof r.message === "string" && r.message ? r : null;
    }
  }
  return undefined;
}

function recoveryText(r) {
  if (!r) return "";
  const d = Number(r.distance_m);
  const said = /\d/.test(r.message); // the message already gives the distance
  return Number.isFinite(d) && !said ? `${r.message} (${d.toFixed(2)} m to go)` : r.message;
}

const NON_TEXT_INPUTS = new Set(["button", "checkbox", "radio", "range", "color", "file", "submit", "reset", "image"]);

/** A field one types into: Esc there must not latch the e-stop. */
function isTextField(el) {
  if (!(el instanceof Element)) return false;
  if (el.isContentEditable || el.tagName === "TEXTAREA") return true;
  return el.tagName === "INPUT" && !NON_TEXT_INPUTS.has((el.getAttribute("type") || "text").toLowerCase());
}

class App {
  constructor() {
    this.params = new URLSearchParams(window.location.search);
    this.bench = this.params.has("bench");
    this.loop = new FrameLoop();
    this.status = null;
    this.me = null;
    this.estop = { latched: false, reason: null, fault: null, pending: false, recovery: null };
    this.rtInfo = { p99: null, windowMisses: null, windowRate: null, trialMisses: null };
    this.rtTrialBase = null; // {id, misses}: cumulative misses when the running trial was first seen
    this.socket = null;
    this.listeners = new Set();
    this.live = null;
    this.page = null;
    this.pageCleanup = null;
    this.activeRun = null; // the protocol run active on the server (RunWatch), or null
  }

  // ------------------------------------------------------------------ boot and login
  async boot() {
    setUnauthorizedHandler(() => this.loginOverlay());
    document.addEventListener("keydown", (ev) => this.onKey(ev), true);
    if (this.bench) {
      this.buildShell();
      this.startBench();
      return;
    }
    if (!getToken()) await this.loginPage();
    this.buildShell();
    this.fetchMe();
    this.pollStatus();
    this.connectSocket();
    this.runWatch = new RunWatch(this);
    this.runWatch.start();
  }

  loginForm(onDone, { overlay = false } = {}) {
    const user = h("input", {
      id: "login-username", type: "text", name: "username", autocomplete: "username",
      "data-testid": "login-username", required: true, value: getUsername(),
    });
    const pass = h("input", {
      id: "login-password", type: "password", name: "password", autocomplete: "current-password",
      "data-testid": "login-password", required: true,
    });
    const err = h("div", { class: "form-err", role: "alert" });
    const submit = h("button", { type: "submit", class: "btn-primary btn-lg btn-block", "data-testid": "login-submit" }, "Sign in");
    const form = h("form", { class: "card login-card", novalidate: true },
      h("div", { class: "card-h" },
        h("h1", {}, "MyoSeek"),
        h("div", { class: "muted" }, overlay
          ? "Your session has expired. Sign in again to continue where you left off."
          : "Therapist console — sign in")),
      h("div", { class: "card-b" },
        err,
        h("div", { class: "field" }, h("label", { for: "login-username" }, "User name"), user),
        h("div", { class: "field" }, h("label", { for: "login-password" }, "Password"), pass),
        submit),
    );
    form.addEventListener("submit", async (ev) => {
      ev.preventDefault();
      err.textContent = "";
      if (!user.value.trim()) {
        err.textContent = "User name: required";
        user.focus();
        return;
      }
      if (!pass.value) {
        err.textContent = "Password: required";
        pass.focus();
        return;
      }
      submit.disabled = true;
      try {
        await login(user.value.trim(), pass.value);
        onDone();
      } catch (e) {
        err.textContent = e.status === 401 || e.status === 400
          ? "Wrong user name or password."
          : e.status === 429 ? `Too many attempts: ${e.message}` : e.message;
        pass.select();
      } finally {
        submit.disabled = false;
      }
    });
    setTimeout(() => (user.value ? pass : user).focus(), 0);
    return form;
  }

  loginPage() {
    return new Promise((resolve) => {
      const root = document.getElementById("root");
      clear(root);
      const page = h("div", { class: "login-page" });
      page.appendChild(this.loginForm(() => {
        page.remove();
        resolve();
      }));
      root.appendChild(page);
    });
  }

  /** Login over the current page: nothing underneath is lost. */
  loginOverlay() {
    return new Promise((resolve) => {
      const ov = h("div", { class: "login-overlay", role: "dialog", "aria-modal": "true", "aria-label": "Sign in again" });
      ov.appendChild(this.loginForm(() => {
        ov.remove();
        if (this.socket) this.socket.reconnectNow();
        this.fetchMe();
        resolve();
      }, { overlay: true }));
      document.body.appendChild(ov);
    });
  }

  async fetchMe() {
    try {
      this.me = await api("GET", "/api/auth/me");
    } catch {
      this.me = null;
    }
    const who = document.getElementById("hdr-who");
    if (who) who.textContent = this.me ? `${this.me.username} · ${this.me.role}` : getUsername();
    this.emit("me");
  }

  get canControl() {
    return !this.me || this.me.role !== "observer";
  }

  logout() {
    clearToken();
    if (this.socket) this.socket.close();
    window.location.hash = "#/live";
    window.location.reload();
  }

  // ------------------------------------------------------------------ shell
  buildShell() {
    const root = document.getElementById("root");
    clear(root);
    const nav = h("nav", { class: "app-nav", "aria-label": "Main" },
      h("a", { href: "#/live", "data-route": "live" }, "Live"),
      h("a", { href: "#/subjects", "data-route": "subjects" }, "Subjects"),
      h("a", { href: "#/runs", "data-route": "runs", "data-testid": "runs-nav" }, "Studies"),
      h("a", { href: "#/trials", "data-route": "trials" }, "Trials"),
    );
    this.estopBtn = h("button", {
      class: "estop-btn", type: "button", "data-testid": "estop",
      "aria-keyshortcuts": "Escape", title: "Emergency stop (Esc)",
      onclick: () => this.pressEstop("button"),
    }, h("span", { class: "estop-label" }, "E-STOP"), h("small", {}, "press Esc"));
    // the e-stop has its own column at the right of the header; everything else wraps beside it
    const header = h("header", { class: "app-header" }, h("div", { class: "hdr-main" },
      h("div", { class: "brand" }, h("b", {}, "MyoSeek"), h("span", {}, "Therapist console")),
      nav,
      h("div", { class: "hdr-status", "aria-live": "off" },
        h("div", { class: "hstat", title: "Rig and real-time process" },
          h("span", { class: "k" }, "Rig"),
          h("span", { class: "v" }, h("i", { class: "dot", id: "hdr-rig-dot" }), h("span", { id: "hdr-rig" }, "—"))),
        h("div", { class: "hstat", title: "Real-time loop: 99th percentile lateness and deadline misses" },
          h("span", { class: "k" }, "RT health"),
          h("span", { class: "v" }, h("i", { class: "dot", id: "hdr-rt-dot" }), h("span", { id: "hdr-rt" }, "—"))),
        h("div", { class: "hstat", title: "Live telemetry connection" },
          h("span", { class: "k" }, "Link"),
          h("span", { class: "v" }, h("i", { class: "dot", id: "hdr-link-dot" }), h("span", { id: "hdr-link", "data-testid": "connection-state" }, "—"))),
      ),
      h("div", { class: "hdr-user" },
        h("span", { class: "who", id: "hdr-who" }, getUsername()),
        h("button", { type: "button", class: "btn-sm", onclick: () => this.logout() }, "Sign out"))),
      h("div", { class: "estop-wrap" }, this.estopBtn),
    );
    this.banners = h("div", { class: "banners" });
    this.estopBanner = h("div", { class: "banner estop", role: "alert", hidden: true, "data-testid": "estop-banner" },
      h("span", {}, "⚠ E-STOP LATCHED"),
      h("span", { class: "reason", id: "estop-reason" }),
      this.recoveryEl = h("span", { class: "recovery", "data-testid": "estop-recovery", hidden: true, "aria-live": "polite" }),
      h("span", { style: "flex:1" }),
      h("button", {
        type: "button", class: "btn-reset", "data-testid": "estop-reset",
        onclick: () => this.openResetDialog(),
      }, "Reset e-stop…"));
    this.faultBanner = h("div", { class: "banner fault", role: "alert", hidden: true });
    this.connBanner = h("div", { class: "banner conn", role: "status", hidden: true, "data-testid": "connection-banner" },
      h("span", { id: "conn-text" }, "Live connection lost"),
      h("span", { style: "flex:1" }),
      h("button", { type: "button", class: "btn-sm", onclick: () => this.socket && this.socket.reconnectNow() }, "Reconnect now"));
    this.banners.append(this.estopBanner, this.faultBanner, this.connBanner);
    if (this.bench) {
      this.banners.appendChild(h("div", { class: "banner bench" }, "Benchmark mode: synthetic 30 Hz telemetry, no server."));
    }
    this.main = h("main", { id: "main" });
    this.livePage = h("section", { id: "page-live", "aria-label": "Live trial" });
    this.otherPage = h("section", { id: "page-other" });
    this.main.append(this.livePage, this.otherPage);
    // header and banners stick together: whatever the header's height, the e-stop stays in view
    root.append(h("div", { class: "app-top" }, header, this.banners), this.main, this.resetDialog());
    this.live = new LiveView(this, this.livePage);
    window.addEventListener("hashchange", () => this.route());
    this.route();
  }

  resetDialog() {
    const err = h("div", { class: "form-err", role: "alert" });
    const confirm = h("button", { type: "button", class: "btn-danger-solid", "data-testid": "estop-reset-confirm" }, "Reset e-stop");
    const cancel = h("button", { type: "button" }, "Cancel");
    const dlg = h("dialog", { id: "reset-dialog", "aria-labelledby": "reset-title" },
      h("div", { class: "card-h" }, h("h2", { id: "reset-title" }, "Reset the e-stop?")),
      h("div", { class: "card-b" },
        err,
        h("p", {}, "Check that the subject is safe and the cause of the stop is gone."),
        h("p", { class: "muted" }, "After the reset the robot waits: nothing resumes by itself, a new trial must be started."),
        h("p", { class: "muted", id: "reset-reason" }),
        this.resetRecoveryEl = h("p", { class: "run-note warn", "data-testid": "reset-recovery", hidden: true, "aria-live": "polite" })),
      h("div", { class: "card-f row end" }, cancel, confirm));
    cancel.addEventListener("click", () => dlg.close());
    confirm.addEventListener("click", async () => {
      err.textContent = "";
      confirm.disabled = true;
      try {
        const out = await api("POST", "/api/estop/reset");
        this.applyEstop(out || { estop: false });
        dlg.close();
        toast("E-stop reset. The robot brings the arm back to its posture gently, then waits for a new trial.");
        this.pollStatus();
      } catch (e) {
        err.textContent = `Reset refused: ${e.message}`;
      } finally {
        confirm.disabled = false;
      }
    });
    this.resetDlg = dlg;
    this.resetErr = err;
    return dlg;
  }

  openResetDialog() {
    this.resetErr.textContent = "";
    document.getElementById("reset-reason").textContent = this.estop.reason ? `Reason: ${this.estop.reason}` : "";
    this.resetDlg.showModal();
    this.resetDlg.querySelector("[data-testid=estop-reset-confirm]").focus();
  }

  route() {
    const hash = window.location.hash || "#/live";
    if (this.pageCleanup) {
      this.pageCleanup();
      this.pageCleanup = null;
    }
    let m;
    let name;
    clear(this.otherPage);
    if (hash === "#/live" || hash === "#/" || hash === "") {
      name = "live";
    } else if (hash === "#/subjects") {
      name = "subjects";
      this.pageCleanup = mountSubjects(this, this.otherPage);
    } else if (hash === "#/trials") {
      name = "trials";
      this.pageCleanup = mountTrials(this, this.otherPage);
    } else if (hash === "#/runs" || (m = hash.match(/^#\/runs\/(\d+)$/))) {
      name = "runs";
      this.pageCleanup = mountRuns(this, this.otherPage, m ? Number(m[1]) : null);
    } else if ((m = hash.match(/^#\/trials\/(\d+)$/))) {
      name = "trials";
      this.pageCleanup = mountReport(this, this.otherPage, Number(m[1]));
    } else {
      window.location.hash = "#/live";
      return;
    }
    this.livePage.hidden = name !== "live" || hash.startsWith("#/trials/");
    this.otherPage.hidden = !this.livePage.hidden;
    for (const a of document.querySelectorAll(".app-nav a")) {
      if (a.dataset.route === name) a.setAttribute("aria-current", "page");
      else a.removeAttribute("aria-current");
    }
    if (!this.livePage.hidden) this.live.shown();
    window.scrollTo(0, 0);
  }

  // ------------------------------------------------------------------ events between views
  on(fn) {
    this.listeners.add(fn);
    return () => this.listeners.delete(fn);
  }

  emit(kind, data) {
    for (const fn of this.listeners) fn(kind, data);
  }

  // ------------------------------------------------------------------ status and socket
  /** Refresh /api/status now; the next poll follows STATUS_POLL_MS after the last answer. */
  async pollStatus() {
    try {
      const st = await api("GET", "/api/status");
      this.status = st;
      this.applyStatus(st);
    } catch (e) {
      if (e instanceof ApiError && e.status === 0) this.setRig(null);
    } finally {
      clearTimeout(this.statusTimer);
      this.statusTimer = setTimeout(() => this.pollStatus(), STATUS_POLL_MS);
    }
  }

  applyStatus(st) {
    this.setRig(st);
    const timing = (st.rt && st.rt.timing) || {};
    this.timeScale = st.time_scale || 1;
    if (this.timeScale !== 1) this.setSpeed(timing.speed_factor, this.timeScale);
    else this.setRt(timing, st.trial);
    this.applyEstop({ estop: st.estop, estop_reason: st.estop_reason, fault: st.fault, recovery: recoveryOf(st) });
    this.emit("status", st);
  }

  setRig(st) {
    const el = document.getElementById("hdr-rig");
    const dot = document.getElementById("hdr-rig-dot");
    if (!el) return;
    if (!st) {
      el.textContent = "unreachable";
      dot.className = "dot bad";
      return;
    }
    const alive = !st.rt || st.rt.alive !== false;
    const scale = st.time_scale && st.time_scale !== 1 ? ` ×${st.time_scale}` : "";
    el.textContent = `${st.rig || "?"}${scale}${alive ? "" : " · RT down"}`;
    el.title = `${st.rig || "?"}${st.simulated ? " (simulated)" : ""}${scale ? `, time scale ${st.time_scale}` : ""}`;
    dot.className = `dot ${alive ? (st.fault ? "warn" : "ok") : "bad"}`;
  }

  /** Accelerated simulation: deadlines do not apply; show the achieved speed instead. */
  setSpeed(speed, target) {
    const el = document.getElementById("hdr-rt");
    const dot = document.getElementById("hdr-rt-dot");
    if (!el) return;
    if (speed === undefined || speed === null) {
      el.textContent = `sim ×${target}`;
      dot.className = "dot";
      return;
    }
    el.textContent = `sim ×${speed.toFixed(1)} of ×${target}`;
    el.title = `accelerated simulation: the loop runs ${speed.toFixed(2)}× real time (asked ×${target}); deadline statistics apply only at ×1`;
    dot.className = `dot ${speed >= 0.8 * target ? "ok" : "warn"}`;
  }

  /**
   * RT health from /api/status timing: green when the loop meets its deadlines now. Misses and
   * the lateness p99 are those of the last window (60 s, server-side), not since start-up, so
   * the few misses of the first seconds do not read as a fault for hours; the running trial's
   * misses are counted from its start.
   */
  setRt(timing, trial) {
    if (this.timeScale && this.timeScale !== 1) return;
    const el = document.getElementById("hdr-rt");
    const dot = document.getElementById("hdr-rt-dot");
    if (!el) return;
    const num = (v) => (typeof v === "number" && Number.isFinite(v) ? v : null);
    const p99 = num(timing.window_lateness_p99_us) ?? num(timing.recent_lateness_p99_us) ?? num(timing.lateness_p99_us);
    const wMiss = num(timing.window_misses);
    const wRate = num(timing.window_miss_rate);
    const wS = num(timing.window_s);
    const total = num(timing.misses);
    let trialMiss = null;
    if (trial && trial.status === "running" && total !== null) {
      if (!this.rtTrialBase || this.rtTrialBase.id !== trial.id) this.rtTrialBase = { id: trial.id, misses: total };
      trialMiss = total - this.rtTrialBase.misses;
    }
    this.rtInfo = { p99, windowMisses: wMiss, windowRate: wRate, trialMisses: trialMiss };
    if (p99 === null) {
      el.textContent = "—";
      el.title = "no timing from the real-time process yet";
      dot.className = "dot";
      return;
    }
    const span = wS ? `${Math.round(wS)} s` : "window";
    el.textContent = trialMiss !== null
      ? `p99 ${fmtUs(p99)} · ${fmtCount(trialMiss)} miss this trial`
      : `p99 ${fmtUs(p99)} · ${wMiss === null ? "—" : fmtCount(wMiss)} miss/${wS ? Math.round(wS) : "—"} s`;
    el.title = `last ${span}: lateness p99 ${Math.round(p99)} µs, ${wMiss ?? "—"} deadline misses`
      + `${wRate !== null ? ` (${fmtRate(wRate)})` : ""}`
      + `${trialMiss !== null ? `; this trial: ${trialMiss}` : ""}; since start-up: ${total ?? "—"}`;
    // red above 0.1 % of deadlines missed in the window, yellow above 0.01 % (12 a minute at 2 kHz)
    const bad = (wRate !== null && wRate > 0.001) || p99 > 1000;
    const warn = (wRate !== null && wRate > 0.0001) || p99 > 250;
    dot.className = `dot ${bad ? "bad" : warn ? "warn" : "ok"}`;
    dot.dataset.health = bad ? "bad" : warn ? "warn" : "ok";
  }

  setLink(state, info = {}) {
    const el = document.getElementById("hdr-link");
    const dot = document.getElementById("hdr-link-dot");
    if (!el) return;
    const text = {
      connecting: "connecting…", open: "live", stalled: "no data", reconnecting: "reconnecting", closed: "offline",
    }[state] || state;
    el.textContent = text;
    dot.className = `dot ${state === "open" ? "ok" : state === "closed" ? "bad" : "warn"}`;
    const lost = state === "reconnecting" || state === "stalled";
    this.connBanner.hidden = !lost;
    if (state === "reconnecting") {
      const d = info.delayS ? ` in ${info.delayS.toFixed(1)} s` : "";
      document.getElementById("conn-text").textContent =
        `Live connection lost — reconnecting${d} (attempt ${info.attempt || 1}). Plots pause until it is back.`;
    } else if (state === "stalled") {
      document.getElementById("conn-text").textContent = "No telemetry received for more than 3 s — the server may be busy or the link degraded.";
    }
  }

  connectSocket() {
    this.socket = new LiveSocket({
      getToken,
      onFrame: (f) => this.onFrame(f),
      onMessage: (m) => this.onSocketMessage(m),
      onState: (s, info) => this.setLink(s, info),
      probe: () => api("GET", "/api/health", { auth: false }).then(() => api("GET", "/api/status")),
    });
    this.socket.connect();
  }

  startBench() {
    this.me = { username: "bench", role: "therapist" };
    this.setLink("open");
    this.setRig({ rig: "synthetic", time_scale: 1, rt: { alive: true } });
    const feed = new SyntheticFeed({ rateHz: 30, onFrame: (f) => this.onFrame(f) });
    this.live.benchWindow();
    feed.prefill(Number(this.params.get("prefill_s") || 60));
    feed.start();
    this.loop.always = true;
    window.__myoseekBench = { loop: this.loop, feed };
  }

  onFrame(frame) {
    if (frame.safety) {
      this.applyEstop({
        estop: frame.safety.estop, fault: frame.safety.fault, recovery: recoveryOf(frame),
      });
    }
    this.live.onFrame(frame);
  }

  onSocketMessage(msg) {
    if (msg.type === "error") {
      toast(`Server refused ${msg.request || "the request"}: ${msg.field ? `${msg.field}: ` : ""}${msg.error}`, "error");
    }
    this.emit("ws", msg);
  }

  // ------------------------------------------------------------------ e-stop
  async pressEstop(source) {
    if (this.bench) return;
    this.estop.pending = true;
    this.renderEstop();
    try {
      const out = await api("POST", "/api/estop", { body: { reason: `console ${source}` } });
      this.applyEstop(out || { estop: true });
    } catch (e) {
      // the REST path failed: try the live connection, which carries the same command
      const sent = this.socket && this.socket.send({ type: "estop" });
      toast(sent
        ? `E-stop sent over the live connection (REST failed: ${e.message}).`
        : `E-STOP NOT DELIVERED: ${e.message}. Use the hardware stop.`, "error");
    } finally {
      this.estop.pending = false;
      this.renderEstop();
      this.pollStatus();
    }
  }

  applyEstop(st) {
    const latched = !!st.estop;
    const changed = latched !== this.estop.latched;
    this.estop.latched = latched;
    // frames carry no reason: keep the one from the last status or e-stop answer
    if (!latched) this.estop.reason = null;
    else if (st.estop_reason) this.estop.reason = st.estop_reason;
    this.estop.fault = st.fault || null;
    // what the person must do before a reset can succeed; absent (undefined) in a frame or
    // status that does not carry it: keep the last one while the fault lasts
    if (st.recovery !== undefined) this.estop.recovery = st.recovery;
    if (!latched && !st.fault) this.estop.recovery = null;
    this.renderEstop();
    if (changed) this.emit("estop", this.estop);
  }

  renderEstop() {
    if (!this.estopBtn) return;
    const { latched, reason, pending, fault } = this.estop;
    this.estopBtn.classList.toggle("latched", latched);
    this.estopBtn.querySelector(".estop-label").textContent = pending ? "SENDING…" : latched ? "LATCHED" : "E-STOP";
    this.estopBtn.dataset.state = latched ? "latched" : "armed";
    this.estopBanner.hidden = !latched;
    document.getElementById("estop-reason").textContent = latched
      ? `${reason ? `${reason}. ` : ""}The robot is in its safe state; new trials are refused until reset.`
      : "";
    const rec = latched || fault ? recoveryText(this.estop.recovery) : "";
    this.faultBanner.hidden = !fault || latched;
    this.faultBanner.textContent = fault ? `Fault: ${fault}${rec ? ` — to reset: ${rec}` : ""}` : "";
    for (const el of [this.recoveryEl, this.resetRecoveryEl]) {
      if (!el) continue;
      el.textContent = rec ? `To reset: ${rec}` : "";
      el.hidden = !rec;
    }
  }

  onKey(ev) {
    if (ev.key !== "Escape" || ev.repeat) return;
    if (this.resetDlg && this.resetDlg.open) return; // Esc cancels the reset dialog
    if (isTextField(ev.target)) return; // Esc in a text field is for the field (undo, close pickers)
    if (document.querySelector(".login-overlay, .login-page")) return;
    ev.preventDefault();
    this.pressEstop("keyboard (Esc)");
  }
}

const app = new App();
window.myoseek = app;
app.boot().catch((e) => {
  toast(`The console failed to start: ${e.message}`, "error");
  throw e;
});
