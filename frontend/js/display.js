// Subject display (second screen): the blue ellipse, the blue target P_des and the red hand P,
// full screen, from /ws/live; a calm message overlay between trials ("Rest", "Get ready").
//
// URL: display.html?token=<display token>          2-D canvas (default; needs no WebGL)
//      (the console's "Subject display…" button makes the link, a QR code of it, and the token)
//      display.html?token=...&view=viser            the viser 3-D scene in a full-screen iframe
// The token is kept in this tab's sessionStorage and removed from the address bar. Without a
// token in the URL, the console's token of this tab (window opened from the console) is used.
// Double-click or F toggles full screen.

import { LiveSocket } from "./live.js";
import { SubjectView } from "./subjectview.js";

const TOKEN_KEY = "myoseek.display.token";
const STATUS_POLL_MS = 2000;

const params = new URLSearchParams(window.location.search);
const urlToken = params.get("token");
if (urlToken) {
  sessionStorage.setItem(TOKEN_KEY, urlToken);
  params.delete("token");
  const rest = params.toString();
  window.history.replaceState(null, "", `${window.location.pathname}${rest ? `?${rest}` : ""}`);
}
const token = () => sessionStorage.getItem(TOKEN_KEY) || sessionStorage.getItem("myoseek.token") || "";
const wantViser = params.get("view") === "viser";

const canvas = document.getElementById("scene");
const iframe = document.getElementById("viser");
const overlay = document.getElementById("overlay");
const overlayText = document.getElementById("overlay-text");
const notice = document.getElementById("notice");
const view = new SubjectView(canvas, { trail: false });

let frameMessage; // undefined: frames carry no message field, rely on status
let statusMessage = null;
let frames = 0;
let linkState = "connecting";

function setNotice(text) {
  notice.textContent = text || "";
  notice.hidden = !text;
}

function renderOverlay() {
  const msg = frameMessage !== undefined ? frameMessage : statusMessage;
  overlay.hidden = !msg;
  overlayText.textContent = msg || "";
}

function loop() {
  view.draw();
  requestAnimationFrame(loop);
}

async function pollStatus() {
  try {
    const res = await fetch("/api/status", { headers: { Authorization: `Bearer ${token()}`, Accept: "application/json" } });
    if (res.status === 401 || res.status === 403) {
      setNotice("This display's token was refused. Open it again with a valid observer token.");
    } else if (res.ok) {
      const st = await res.json();
      statusMessage = st.display_message || null;
      renderOverlay();
      if (wantViser) useViser(st);
      if (linkState === "open" && frames) setNotice("");
    }
  } catch {
    /* server unreachable: the socket's state says so */
  }
  setTimeout(pollStatus, STATUS_POLL_MS);
}

function useViser(st) {
  const v = st.viser || {};
  let url = v.enabled === false ? null : v.url || st.viser_url || null;
  if (v.port && v.enabled !== false) url = `${window.location.protocol}//${window.location.hostname}:${v.port}/`;
  if (!url) return;
  if (iframe.getAttribute("src") !== url) iframe.src = url;
  iframe.hidden = false;
  canvas.hidden = true;
}

function toggleFullscreen() {
  if (document.fullscreenElement) document.exitFullscreen();
  else document.documentElement.requestFullscreen().catch(() => {});
}

if (!token()) {
  setNotice("This display needs a display token. In the therapist console, on the Live page, press "
    + "“Subject display…”: it opens this page with a token, or shows a QR code and a link for this screen.");
} else {
  const socket = new LiveSocket({
    getToken: token,
    onFrame: (f) => {
      frames++;
      view.update(f);
      if ("display_message" in f) {
        frameMessage = f.display_message || null;
        renderOverlay();
      }
      if (frames === 1) setNotice("");
    },
    onState: (state) => {
      linkState = state;
      if (state === "reconnecting") setNotice("Reconnecting…");
      else if (state === "open" && frames) setNotice("");
    },
  });
  socket.connect();
  pollStatus();
}
document.addEventListener("dblclick", toggleFullscreen);
document.addEventListener("keydown", (ev) => {
  if (ev.key === "f" || ev.key === "F") toggleFullscreen();
});
window.myoseekDisplay = { view };
requestAnimationFrame(loop);
