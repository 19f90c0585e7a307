// Subjects page: create a subject (pseudonymous code, anthropometrics, notes), search by code,
// and the selected subject's sessions and trials.

import { api, items } from "./api.js";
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
} from "./dom.js";

const SUBJECT_LABELS = {
  code: "Code",
  sex: "Sex",
  birth_year: "Birth year",
  height_cm: "Height",
  mass_kg: "Body mass",
  handedness: "Handedness",
  notes: "Notes",
};

const EMPTY = { code: "", sex: "", birth_year: "", height_cm: "", mass_kg: "", handedness: "", notes: "" };

export function mountSubjects(app, root) {
  const state = { selected: loadState("subjectSelected"), q: loadState("subjectQuery") || "" };
  const form = { ...EMPTY, ...(loadState("subjectForm") || {}) };
  let searchTimer = null;

  const input = (key, attrs = {}) => {
    const el = h(attrs.tag || "input", { id: `subj-${key}`, name: key, "data-testid": `subject-${key}`, ...attrs, tag: null });
    el.value = form[key] || "";
    el.addEventListener("input", () => {
      form[key] = el.value;
      saveState("subjectForm", form);
    });
    el.addEventListener("change", () => {
      form[key] = el.value;
      saveState("subjectForm", form);
    });
    return el;
  };
  const field = (key, label, el, extra = "") => h("div", { class: `field ${extra}`, "data-field": key, "data-label": SUBJECT_LABELS[key] },
    h("label", { for: `subj-${key}` }, ...label), el, h("span", { class: "err" }));
  const options = (vals) => [h("option", { value: "" }, "—"), ...vals.map(([v, l]) => h("option", { value: v }, l))];

  const createForm = h("form", { class: "card", novalidate: true, "aria-labelledby": "h-new-subject" },
    h("div", { class: "card-h" }, h("h2", { id: "h-new-subject" }, "New subject")),
    h("div", { class: "card-b" },
      h("div", { class: "form-err", role: "alert" }),
      h("div", { class: "fields" },
        field("code", ["Pseudonymous code ", h("span", { class: "unit" }, "(e.g. S001 — never a name)")],
          input("code", { type: "text", autocomplete: "off", required: true, placeholder: "S001" }), "full"),
        field("sex", ["Sex"], input("sex", { tag: "select" })),
        field("birth_year", ["Birth year"], input("birth_year", { type: "number", min: "1900", max: "2100", inputmode: "numeric" })),
        field("height_cm", ["Height ", h("span", { class: "unit" }, "(cm)")], input("height_cm", { type: "number", step: "0.1", inputmode: "decimal" })),
        field("mass_kg", ["Body mass ", h("span", { class: "unit" }, "(kg)")], input("mass_kg", { type: "number", step: "0.1", inputmode: "decimal" })),
        field("handedness", ["Handedness"], input("handedness", { tag: "select" }), "full"),
        field("notes", ["Notes ", h("span", { class: "unit" }, "(no identifying information)")], input("notes", { tag: "textarea", rows: "3" }), "full"))),
    h("div", { class: "card-f row end" },
      h("button", { type: "reset", class: "btn" }, "Clear"),
      h("button", { type: "submit", class: "btn-primary", "data-testid": "subject-create" }, "Create subject")));
  const sexSel = createForm.querySelector("#subj-sex");
  sexSel.append(...options([["female", "Female"], ["male", "Male"], ["other", "Other"], ["unknown", "Not stated"]]));
  sexSel.value = form.sex;
  const handSel = createForm.querySelector("#subj-handedness");
  handSel.append(...options([["right", "Right"], ["left", "Left"], ["ambidextrous", "Ambidextrous"], ["unknown", "Not stated"]]));
  handSel.value = form.handedness;

  createForm.addEventListener("reset", () => {
    Object.assign(form, EMPTY);
    saveState("subjectForm", form);
    clearFieldErrors(createForm);
  });
  createForm.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    clearFieldErrors(createForm);
    // Everything goes to the server, which checks every field at once: a bad entry is sent as
    // typed so its error comes back in the same answer as the others (one round, not two).
    const body = { code: form.code.trim() };
    for (const [k, type] of [["sex", "s"], ["handedness", "s"], ["birth_year", "i"], ["height_cm", "f"], ["mass_kg", "f"]]) {
      const el = createForm.querySelector(`#subj-${k}`);
      const v = String(form[k] ?? "").trim();
      if (el && el.validity && el.validity.badInput) body[k] = "not a number"; // typed text, value ""
      else if (v === "") continue;
      else if (type === "s") body[k] = v;
      else {
        const n = Number(v);
        body[k] = !Number.isFinite(n) ? v : type === "i" && Number.isInteger(n) ? n : n;
      }
    }
    if (form.notes.trim()) body.notes = form.notes.trim();
    try {
      const s = await api("POST", "/api/subjects", { body });
      toast(`Subject ${s.code} created.`);
      createForm.reset();
      state.selected = s.id;
      saveState("subjectSelected", s.id);
      search.value = "";
      state.q = "";
      await refresh();
    } catch (e) {
      // a taken code comes back as 409 without a field: it is the code's problem
      if (e.status === 409 && !Object.keys(e.fields || {}).length) e.fields = { code: e.message };
      showFieldErrors(createForm, e, SUBJECT_LABELS);
    }
  });

  // search + list
  const search = h("input", { type: "search", id: "subject-search", placeholder: "Search by code…", "data-testid": "subject-search", "aria-label": "Search subjects by code", value: state.q });
  search.addEventListener("input", () => {
    clearTimeout(searchTimer);
    searchTimer = setTimeout(() => {
      state.q = search.value.trim();
      saveState("subjectQuery", state.q);
      refresh();
    }, 200);
  });
  const tbody = h("tbody");
  const listCard = h("section", { class: "card", "aria-labelledby": "h-subjects" },
    h("div", { class: "card-h" }, h("h2", { id: "h-subjects" }, "Subjects"), h("span", { class: "spacer" }), h("div", { style: "width:260px" }, search)),
    h("div", { class: "table-wrap" }, h("table", { class: "data", "data-testid": "subject-list" },
      h("thead", {}, h("tr", {}, ...["Code", "Sex", "Birth year", "Handedness", "Height", "Mass", "Created"].map((t, i) => h("th", { class: i >= 4 && i <= 5 ? "num" : "" }, t)))),
      tbody)));
  const detail = h("section", { class: "card", "aria-live": "polite" });

  root.append(
    h("div", { class: "page-title" }, h("h1", {}, "Subjects")),
    h("div", { class: "grid subjects-grid" }, createForm, h("div", { class: "stack" }, listCard, detail)));

  async function refresh() {
    let list = [];
    try {
      list = items(await api("GET", "/api/subjects", { query: { q: state.q || undefined, limit: 200 } }));
    } catch (e) {
      toast(`Could not load subjects: ${e.message}`, "error");
    }
    clear(tbody);
    if (!list.length) {
      tbody.append(h("tr", {}, h("td", { colspan: "7", class: "empty" }, state.q ? `No subject matches “${state.q}”.` : "No subjects yet. Create the first one on the left.")));
    }
    for (const s of list) {
      const link = h("a", { href: "#/subjects", onclick: (ev) => { ev.preventDefault(); select(s.id); } }, s.code);
      const tr = h("tr", { class: `clickable${s.id === state.selected ? " selected" : ""}`, "data-subject-id": String(s.id) },
        h("td", {}, h("b", {}, link)), h("td", {}, s.sex || "—"), h("td", {}, s.birth_year || "—"), h("td", {}, s.handedness || "—"),
        h("td", { class: "num" }, fmt(s.height_cm, 1, "cm")), h("td", { class: "num" }, fmt(s.mass_kg, 1, "kg")), h("td", {}, fmtDate(s.created_at)));
      tr.addEventListener("click", (ev) => {
        if (ev.target.tagName !== "A") select(s.id);
      });
      tbody.append(tr);
    }
    if (state.selected) renderDetail(list.find((s) => s.id === state.selected));
    else renderDetail(null);
  }

  function select(id) {
    state.selected = id;
    saveState("subjectSelected", id);
    for (const tr of tbody.querySelectorAll("tr")) tr.classList.toggle("selected", Number(tr.dataset.subjectId) === id);
    api("GET", `/api/subjects/${id}`).then(renderDetail).catch((e) => toast(e.message, "error"));
  }

  async function renderDetail(s) {
    clear(detail);
    if (!s) {
      detail.append(h("div", { class: "empty" }, "Select a subject to see their sessions and trials."));
      return;
    }
    const sessBody = h("tbody");
    const trialBody = h("tbody");
    const notes = h("input", { type: "text", id: "session-notes", placeholder: "Notes for a new session (optional)", "aria-label": "Notes for a new session" });
    detail.append(
      h("div", { class: "card-h" }, h("h2", {}, `Subject ${s.code}`), h("span", { class: "spacer" }),
        h("button", { type: "button", class: "btn-primary", "data-testid": "subject-use", onclick: () => useFor(s.id, null) }, "Use for next trial")),
      h("div", { class: "card-b" },
        h("div", { class: "grid cols-2" },
          h("table", { class: "kv" }, h("tbody", {},
            h("tr", {}, h("th", {}, "Sex"), h("td", {}, s.sex || "—")),
            h("tr", {}, h("th", {}, "Birth year"), h("td", {}, s.birth_year || "—")),
            h("tr", {}, h("th", {}, "Handedness"), h("td", {}, s.handedness || "—")))),
          h("table", { class: "kv" }, h("tbody", {},
            h("tr", {}, h("th", {}, "Height"), h("td", {}, fmt(s.height_cm, 1, "cm"))),
            h("tr", {}, h("th", {}, "Body mass"), h("td", {}, fmt(s.mass_kg, 1, "kg"))),
            h("tr", {}, h("th", {}, "Created"), h("td", {}, fmtDate(s.created_at)))))),
        s.notes ? h("p", { style: "margin-top:10px" }, h("span", { class: "k" }, "Notes "), s.notes) : null,
        h("h3", { style: "margin:16px 0 8px" }, "Sessions"),
        h("div", { class: "row", style: "margin-bottom:8px" }, h("div", { style: "flex:1; min-width:200px" }, notes),
          h("button", { type: "button", "data-testid": "session-create", onclick: () => newSession(s.id, notes.value) }, "New session")),
        h("div", { class: "table-wrap" }, h("table", { class: "data" },
          h("thead", {}, h("tr", {}, h("th", {}, "Session"), h("th", {}, "Created"), h("th", {}, "Trials"), h("th", {}, "Notes"), h("th", {}, ""))),
          sessBody)),
        h("h3", { style: "margin:16px 0 8px" }, "Trials"),
        h("div", { class: "table-wrap" }, h("table", { class: "data" },
          h("thead", {}, h("tr", {}, ...["Trial", "Started", "W_m", "Status", "Solution", "Conv. time"].map((t) => h("th", {}, t)))),
          trialBody))));
    try {
      const sessions = items(await api("GET", "/api/sessions", { query: { subject_id: s.id, limit: 100 } }));
      sessions.sort((a, b) => b.id - a.id);
      if (!sessions.length) sessBody.append(h("tr", {}, h("td", { colspan: "5", class: "empty" }, "No sessions yet.")));
      for (const x of sessions) {
        sessBody.append(h("tr", {},
          h("td", {}, `#${x.id}`), h("td", {}, fmtDate(x.created_at)), h("td", {}, x.trial_ids ? String(x.trial_ids.length) : "—"),
          h("td", {}, x.notes || ""), h("td", {}, h("button", { type: "button", class: "btn-sm", onclick: () => useFor(s.id, x.id) }, "Use"))));
      }
    } catch (e) {
      sessBody.append(h("tr", {}, h("td", { colspan: "5", class: "empty" }, `Sessions unavailable: ${e.message}`)));
    }
    try {
      const trials = items(await api("GET", "/api/trials", { query: { subject_id: s.id, limit: 50 } }));
      if (!trials.length) trialBody.append(h("tr", {}, h("td", { colspan: "6", class: "empty" }, "No trials yet.")));
      for (const t of trials) {
        trialBody.append(h("tr", {},
          h("td", {}, h("a", { href: `#/trials/${t.id}` }, `#${t.id}`)), h("td", {}, fmtDate(t.started_at)), h("td", { class: "mono" }, weightsText(t.weights)),
          h("td", {}, statusPill(t.status)), h("td", {}, fmt(t.solution_deg, 1, "°")), h("td", {}, fmt(t.convergence_time_s, 1, "s"))));
      }
    } catch (e) {
      trialBody.append(h("tr", {}, h("td", { colspan: "6", class: "empty" }, `Trials unavailable: ${e.message}`)));
    }
  }

  async function newSession(subjectId, notes) {
    try {
      const x = await api("POST", "/api/sessions", { body: { subject_id: subjectId, notes: notes || "" } });
      toast(`Session ${x.id} created.`);
      select(subjectId);
    } catch (e) {
      toast(`Session not created: ${e.message}`, "error");
    }
  }

  function useFor(subjectId, sessionId) {
    app.live.useSubject(subjectId, sessionId);
    window.location.hash = "#/live";
  }

  refresh();
  return () => clearTimeout(searchTimer);
}
