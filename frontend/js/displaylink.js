// The "Subject display" dialog: asks the server for a display link (a read-only observer token,
// valid 12 h) and shows it three ways: open it on this computer (second screen), a QR code for a
// tablet's camera (drawn by the server), and the link itself to copy.

import { api } from "./api.js";
import { h, fmtDate, toast } from "./dom.js";

let dialog = null;

function build() {
  const dlg = h("dialog", { id: "display-dialog", "aria-labelledby": "display-title", "data-testid": "display-dialog" });
  dlg.addEventListener("click", (ev) => {
    if (ev.target === dlg) dlg.close(); // a click on the backdrop
  });
  document.body.appendChild(dlg);
  return dlg;
}

/** Open the dialog with a fresh display link (a new token each time it is opened). */
export async function openDisplayDialog() {
  dialog = dialog || build();
  const body = h("div", { class: "card-b" }, h("p", { class: "muted" }, "Making a display link…"));
  const close = h("button", { type: "button", onclick: () => dialog.close() }, "Close");
  dialog.replaceChildren(
    h("div", { class: "card-h" }, h("h2", { id: "display-title" }, "Subject display")),
    body,
    h("div", { class: "card-f row end" }, close));
  dialog.showModal();
  let link;
  try {
    link = await api("POST", "/api/display/link", { body: { expires_in_s: 12 * 3600 } });
  } catch (e) {
    body.replaceChildren(h("div", { class: "form-err", role: "alert" }, `No display link: ${e.message}`));
    return;
  }
  const urlBox = h("input", { type: "text", readonly: true, value: link.url, "data-testid": "display-link-url", "aria-label": "Subject display link" });
  const copy = h("button", {
    type: "button", class: "btn-sm",
    onclick: async () => {
      try {
        await navigator.clipboard.writeText(link.url);
        toast("Display link copied.");
      } catch {
        urlBox.select(); // no clipboard permission: leave it selected for Ctrl+C
      }
    },
  }, "Copy");
  const open = h("button", {
    type: "button", class: "btn-primary", "data-testid": "display-open",
    onclick: () => window.open(link.url, "myoseek-display"),
  }, "Open on this computer ↗");
  body.replaceChildren(
    h("div", { class: "display-link" },
      h("img", { src: link.qr_svg, alt: "QR code of the subject display link", class: "qr", "data-testid": "display-qr", width: 200, height: 200 }),
      h("div", { class: "stack", style: "gap:10px; min-width:0" },
        h("p", {}, "Full-screen view for the subject: the ellipse, the target and the hand. It can watch but not control anything."),
        h("div", {}, open),
        h("p", { class: "muted", style: "margin:0" }, "On a tablet or another computer: scan the code, or open the link."),
        link.local_only
          ? h("p", { class: "run-note warn", "data-testid": "display-local-only" },
            "This address works on this computer only. For a tablet, start the server with --host 0.0.0.0 and open the console by this computer's network address.")
          : null)),
    h("div", { class: "row", style: "margin-top:12px; flex-wrap:nowrap" }, urlBox, copy),
    h("p", { class: "muted", style: "font-size:.82rem; margin-top:6px" },
      `The link carries a read-only display token, valid until ${fmtDate(link.expires_at)}. Anyone with the link can watch the display until then.`));
  open.focus();
}
