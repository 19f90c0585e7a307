"""Session report: one self-contained HTML file (or a PDF) per session.

Contents, from the database only: the subject (pseudonymous code) and session; the protocol
run(s) with every step's status and result; the EMG calibration (rest and MVC per muscle, or why
the capture is incomplete); a results table like the paper's (weight factor, trial, solution,
convergence time, plus RMS tracking error and mean J); the convergence figure across trials
(θ̂(t) of every trial, and solution against convergence time, like the paper's last figure); and
each trial's three-panel figure (θ with the ±10° band, J, activations:
:func:`backend.reports.plot_trial`) drawn from its stored signal chunks.

HTML: CSS inline, figures embedded as base64 PNG, no external asset. PDF: matplotlib
``PdfPages`` (summary pages drawn as text and tables, the figures as images).

``render_session_report(db_session, session_id, out_path, fmt)`` is the entry point; the REST
route ``GET /api/sessions/{id}/report`` calls it.
"""

from __future__ import annotations

import base64
import contextlib
import html
import io
import math
import tempfile
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.db.models import Calibration, Subject, TrainingSession, Trial
from backend.db.recorder import CHUNK_FIELDS, CHUNK_SLICES, CHUNK_WIDTH, iter_trial_samples
from backend.db.study_models import CalibrationCapture, ProtocolRun, ProtocolStep
from core.constants import MUSCLE_LABELS, MUSCLES
from core.errors import InputError
from core.telemetry import DEFAULT_LAYOUT, EXTRA_FIELD, FIELDS, ROW_WIDTH, layout

#: Samples kept per trial for the figures (the signals are decimated evenly to about this many).
PLOT_SAMPLES = 6000
SET_COLORS = ("#1f4e9a", "#c0392b", "#2e8b57", "#8e44ad", "#d68910", "#17a589", "#7f8c8d")

# pyplot keeps global state: one report renders at a time in a process.
_PLOT_LOCK = threading.Lock()


class ReportError(InputError, ValueError):
    """The report cannot be made (unknown session, unknown format)."""


# ------------------------------------------------------------------------------------ data
@dataclass
class TrialData:
    trial: Trial
    set_name: str | None
    set_trial: int | None
    rows: np.ndarray | None  # full telemetry layout, decimated


@dataclass
class RunData:
    run: ProtocolRun
    steps: list[ProtocolStep]


@dataclass
class ReportData:
    session: TrainingSession
    subject: Subject | None
    runs: list[RunData]
    calibration: Calibration | None
    captures: list[CalibrationCapture]
    trials: list[TrialData] = field(default_factory=list)


def chunk_to_rows(chunk: np.ndarray) -> np.ndarray:
    """A decoded chunk (recorder layout) as telemetry rows (``FIELDS`` layout, missing columns 0;
    a layout-2 chunk's objective extra-output slots at the end: ``layout(4, slots)``)."""
    slots = chunk.shape[1] - CHUNK_WIDTH
    lay = layout(4, slots) if slots > 0 else DEFAULT_LAYOUT
    rows = np.zeros((chunk.shape[0], lay.width))
    for name in CHUNK_FIELDS:
        rows[:, lay.fields[name]] = chunk[:, CHUNK_SLICES[name]]
    if slots > 0:
        rows[:, lay.fields[EXTRA_FIELD]] = chunk[:, CHUNK_WIDTH:]
    return rows


def trial_rows(s: Session, trial: Trial, max_rows: int = PLOT_SAMPLES) -> np.ndarray | None:
    """The trial's stored samples, every k-th so that about ``max_rows`` remain; None if none."""
    n = max(int(trial.n_samples or 0), 1)
    stride = max(1, math.ceil(n / max_rows))
    parts: list[np.ndarray] = []
    offset = 0
    for chunk in iter_trial_samples(s, trial.id):
        start = (-offset) % stride
        offset += chunk.shape[0]
        sel = chunk[start::stride]
        if len(sel):
            parts.append(chunk_to_rows(sel))
    if not parts:
        return None
    return np.concatenate(parts)


def collect(s: Session, session_id: int, with_rows: bool = True) -> ReportData:
    sess = s.get(TrainingSession, session_id)
    if sess is None:
        raise ReportError(f"no session with id {session_id}")
    runs = [RunData(r, list(s.scalars(select(ProtocolStep).where(ProtocolStep.run_id == r.id)
                                       .order_by(ProtocolStep.step_index))))
            for r in s.scalars(select(ProtocolRun).where(ProtocolRun.session_id == session_id)
                               .order_by(ProtocolRun.id))]
    cal = s.scalar(select(Calibration).where(Calibration.session_id == session_id)
                   .order_by(Calibration.id.desc()))
    caps = list(s.scalars(select(CalibrationCapture).where(CalibrationCapture.session_id == session_id)
                          .order_by(CalibrationCapture.id)))
    data = ReportData(sess, s.get(Subject, sess.subject_id), runs, cal, caps)
    for t in s.scalars(select(Trial).where(Trial.session_id == session_id).order_by(Trial.id)):
        cfg = t.config or {}
        data.trials.append(TrialData(t, cfg.get("set"), cfg.get("set_trial"),
                                     trial_rows(s, t) if with_rows else None))
    return data


# ------------------------------------------------------------------------------------ formatting
def _f(x: float | None, fmt: str = "{:.2f}", none: str = "—") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return none
    return fmt.format(x)


def _w(weights: Any) -> str:
    return "[" + ", ".join(f"{float(w):g}" for w in (weights or [])) + "]"


def _when(d: datetime | None) -> str:
    return "—" if d is None else d.strftime("%Y-%m-%d %H:%M:%S UTC")


def _dur(a: datetime | None, b: datetime | None) -> str:
    if a is None or b is None:
        return "—"
    s = (b - a).total_seconds()
    return f"{s:.0f} s" if s < 120 else f"{s / 60:.1f} min"


def _step_duration(step: ProtocolStep) -> str:
    """Rig time the step took (its result's ``duration_s``); wall time, marked, otherwise."""
    d = (step.result or {}).get("duration_s")
    if isinstance(d, int | float) and math.isfinite(d):
        return f"{d:.0f} s" if d < 120 else f"{d / 60:.1f} min"
    wall = _dur(step.started_at, step.ended_at)
    return wall if wall == "—" else f"{wall} (wall)"


def _mean_j(t: Trial) -> str:
    """Mean J for people, with its unit: mV for a trial whose objective is in volts (the
    paper), a fraction of MVC for an ``objective_units = "mvc"`` trial."""
    if t.mean_J is None:
        return "—"
    if (t.config or {}).get("objective_units") == "mvc":
        return f"{t.mean_J:.3g} × MVC"
    return f"{1e3 * t.mean_J:.3f} mV"


def _exercise_text(config: dict[str, Any]) -> str:
    """The trial's exercise for the report ('resist: 0.2 × 0.06 m, 2 s, resist 30 N·s/m'), a
    probe's result appended; '' for trials stored before exercises existed."""
    ex = config.get("exercise")
    if not isinstance(ex, dict):
        return ""
    from backend.control.exercise import ExerciseError, resolve_exercise

    try:
        e = resolve_exercise(ex)
    except ExerciseError:
        return str(ex.get("name", ""))
    text = f"{e.name}: {e.label()}"
    pr = config.get("probe_result")
    if isinstance(pr, dict) and pr.get("summary"):
        text += f"; probe: {pr['summary']}"
    return text


def results_table(data: ReportData) -> list[dict[str, str]]:
    """Rows of the paper-like table, one per trial of the session (strings, for both formats)."""
    out: list[dict[str, str]] = []
    for k, td in enumerate(data.trials, start=1):
        t = td.trial
        out.append({
            "n": str(k),
            "set": td.set_name or "—",
            "weights": _w((t.config or {}).get("weights", t.weights)),
            "trial": str(td.set_trial) if td.set_trial is not None else str(k),
            "solution": _f(t.solution_deg),
            "convergence": _f(t.convergence_time_s, "{:.1f}"),
            "rms": _f(t.rms_tracking_error_cm),
            "mean_j": _mean_j(t),
            "status": t.status,
            "verdict": str(((t.config or {}).get("evidence") or {}).get("label", "")),
            "duration": _f(t.duration_s, "{:.1f}"),
            "exercise": _exercise_text(t.config or {}),
        })
    return out


def _step_summary(step: ProtocolStep) -> str:
    r = step.result or {}
    if step.kind == "trial":
        if r.get("converged"):
            return (f"trial {step.trial_id}: converged to {_f(r.get('solution_deg'))}° "
                    f"at {_f(r.get('convergence_time_s'), '{:.1f}')} s")
        if step.trial_id is not None:
            return f"trial {step.trial_id}: {r.get('status', step.status)}, not converged"
        return ""
    if step.kind == "warmup":
        if r.get("rms_tracking_error_cm") is not None:
            return f"fixed orientation {_f(r.get('theta_deg'), '{:g}')}°, RMS tracking {_f(r.get('rms_tracking_error_cm'))} cm"
        return str(r.get("error", ""))
    if step.kind == "rest":
        return "full recovery" if r.get("full_recovery") else ""
    if step.kind == "calibration":
        if r.get("error"):
            return str(r["error"])
        if r.get("calibration_id"):
            return f"stored as calibration {r['calibration_id']}"
    return str(r.get("error", "")) if r else ""


# ------------------------------------------------------------------------------------ figures
def _png(fig: Any, dpi: int = 110) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def trial_figure_png(td: TrialData, index: int) -> bytes | None:
    """The trial's three-panel figure (:func:`backend.reports.plot_trial`) as PNG bytes."""
    from backend.reports import plot_trial

    if td.rows is None or len(td.rows) < 2:
        return None
    t = td.trial
    title = (f"Trial {index} (id {t.id})"
             + (f" — {td.set_name}, trial {td.set_trial}" if td.set_name else "")
             + f" — W_m = {_w(t.weights)}")
    slots = td.rows.shape[1] - ROW_WIDTH  # the objective extra-output slots the chunks carried
    extra: tuple[str, ...] = ()
    if slots > 0:
        from backend.control.objectives import get_spec

        with contextlib.suppress(Exception):
            extra = tuple(o.name for o in get_spec(str((t.config or {}).get("objective", "weighted"))).outputs[2:])
    with tempfile.TemporaryDirectory(prefix="myoseek-fig-") as tmp:
        path = plot_trial(td.rows, Path(tmp) / "trial.png", title=title,
                          solution_deg=t.solution_deg if t.converged else None,
                          layout=layout(4, max(slots, 0)), obj_extra=extra[: max(slots, 0)])
        return path.read_bytes()


def _set_colors(data: ReportData) -> dict[str, str]:
    keys: list[str] = []
    for td in data.trials:
        k = _w(td.trial.weights)
        if k not in keys:
            keys.append(k)
    return {k: SET_COLORS[i % len(SET_COLORS)] for i, k in enumerate(keys)}


def convergence_figure_png(data: ReportData) -> bytes | None:
    """θ̂(t) of every trial (left) and solution against convergence time (right), coloured by W_m."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not data.trials:
        return None
    colors = _set_colors(data)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True,
                                   gridspec_kw={"width_ratios": [1.6, 1.0]})
    th = FIELDS["theta_hat_rad"].start
    ts = FIELDS["t_s"].start
    seen: set[str] = set()
    for k, td in enumerate(data.trials, start=1):
        key = _w(td.trial.weights)
        c = colors[key]
        if td.rows is not None and len(td.rows):
            ls = "-" if (td.set_trial or 1) % 2 == 1 else "--"
            ax1.plot(td.rows[:, ts], np.degrees(td.rows[:, th]), color=c, lw=1.3, ls=ls,
                     label=f"#{k} W_m={key}")
        t = td.trial
        if t.converged and t.solution_deg is not None and t.convergence_time_s is not None:
            ax1.plot([t.convergence_time_s], [t.solution_deg], "o", color=c, ms=6, mec="black", mew=0.6)
            ax2.scatter([t.convergence_time_s], [t.solution_deg], s=70, color=c, edgecolor="black",
                        linewidth=0.6, zorder=3, label=None if key in seen else f"W_m = {key}")
            ax2.annotate(f"#{k}", (t.convergence_time_s, t.solution_deg), textcoords="offset points",
                         xytext=(6, 4), fontsize=8)
            seen.add(key)
    ax1.set_xlabel("time in trial (s)")
    ax1.set_ylabel("θ̂ (deg)")
    ax1.set_ylim(-90, 90)
    ax1.set_title("Orientation estimate of every trial (dot: convergence)")
    ax1.grid(alpha=0.3)
    ax1.legend(fontsize=7, ncol=2, loc="best")
    ax2.axhline(0, color="grey", lw=0.6)
    ax2.set_xlabel("convergence time (s)")
    ax2.set_ylabel("solution (deg)")
    ax2.set_ylim(-90, 90)
    ax2.set_title("Converged solutions")
    ax2.grid(alpha=0.3)
    if seen:
        ax2.legend(fontsize=8, loc="best")
    else:
        ax2.text(0.5, 0.5, "no trial converged", ha="center", va="center", transform=ax2.transAxes)
    png = _png(fig)
    plt.close(fig)
    return png


# ------------------------------------------------------------------------------------ HTML
_CSS = """
body{font-family:-apple-system,"Segoe UI",Helvetica,Arial,sans-serif;color:#1d2330;margin:0;background:#f4f6f9}
main{max-width:1120px;margin:0 auto;padding:28px 36px 48px;background:#fff}
h1{font-size:26px;margin:0 0 4px}h2{font-size:19px;margin:34px 0 10px;padding-bottom:4px;border-bottom:2px solid #dde3ec}
h3{font-size:15px;margin:22px 0 6px}.sub{color:#5a6475;margin:0 0 16px}
table{border-collapse:collapse;margin:8px 0 14px;font-size:13.5px}
th,td{padding:5px 10px;border-bottom:1px solid #e3e8ef;text-align:left;vertical-align:top}
th{background:#eef2f7;font-weight:600}td.num,th.num{text-align:right;font-variant-numeric:tabular-nums}
.kv td:first-child{color:#5a6475;padding-right:18px}
.badge{display:inline-block;padding:1px 8px;border-radius:10px;font-size:12px;font-weight:600;background:#e3e8ef}
.s-completed,.s-converged{background:#d6f0df;color:#17633a}.s-running,.s-paused{background:#fdf1d0;color:#7a5a00}
.s-aborted,.s-failed,.s-interrupted,.s-incomplete{background:#f8d9d6;color:#8c2a1f}.s-skipped,.s-pending{background:#eceff3;color:#5a6475}
.note{background:#fff6e0;border-left:4px solid #e0a800;padding:8px 12px;margin:8px 0;font-size:13.5px}
figure{margin:14px 0 24px;text-align:center}figure img{max-width:100%;border:1px solid #e3e8ef}figcaption{font-size:13px;color:#5a6475;margin-top:4px}
pre{background:#f6f8fa;padding:10px;font-size:12px;overflow:auto;border:1px solid #e3e8ef}
.muted{color:#8a93a3}footer{margin-top:36px;font-size:12px;color:#8a93a3}
"""


def _esc(x: Any) -> str:
    return html.escape(str(x))


def _badge(status: str) -> str:
    return f'<span class="badge s-{_esc(status)}">{_esc(status)}</span>'


def _img(png: bytes, alt: str) -> str:
    return f'<img alt="{_esc(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode()}">'


def _html_calibration(data: ReportData) -> Iterator[str]:
    yield "<h2>EMG calibration</h2>"
    cal = data.calibration
    if cal is not None:
        yield (f'<p class="sub">Calibration {cal.id}, {_esc(_when(cal.created_at))}. '
               "%MVC = 100·(envelope − rest)/(MVC − rest).</p>")
        yield '<table><tr><th>Muscle</th><th class="num">Rest (µV)</th><th class="num">MVC (µV)</th></tr>'
        for m in MUSCLES:
            r, v = cal.rest_v.get(m), cal.mvc_v.get(m)
            yield (f"<tr><td>{_esc(MUSCLE_LABELS[m])}</td><td class='num'>{_f(None if r is None else 1e6 * r, '{:.1f}')}</td>"
                   f"<td class='num'>{_f(None if v is None else 1e6 * v, '{:.1f}')}</td></tr>")
        yield "</table>"
    for cap in data.captures:
        res = cap.result or {}
        p = cap.params or {}
        yield (f"<h3>Capture {cap.id} {_badge(cap.status)}</h3><p class='sub'>"
               f"rest {_f(p.get('rest_s'), '{:g}')} s; {p.get('repetitions', '—')} × "
               f"{_f(p.get('contraction_s'), '{:g}')} s maximal efforts per muscle, "
               f"{_f(p.get('rest_between_s'), '{:g}')} s rest between; MVC = max "
               f"{_f(p.get('window_s'), '{:g}')} s moving average.</p>")
        if cap.error:
            yield f'<div class="note">{_esc(cap.error)}</div>'
        rest = res.get("rest_v") or {}
        mvc = res.get("mvc_v") or {}
        reps = res.get("repetitions_mvc_v") or {}
        if rest or mvc:
            yield ('<table><tr><th>Muscle</th><th class="num">Rest (µV)</th><th class="num">MVC (µV)</th>'
                   '<th>Repetitions (µV)</th></tr>')
            for m in MUSCLES:
                rv = rest.get(m)
                mv = mvc.get(m)
                rp = ", ".join(_f(None if x is None else 1e6 * x, "{:.1f}") for x in reps.get(m, []))
                yield (f"<tr><td>{_esc(MUSCLE_LABELS[m])}</td><td class='num'>{_f(None if rv is None else 1e6 * rv, '{:.1f}')}</td>"
                       f"<td class='num'>{_f(None if mv is None else 1e6 * mv, '{:.1f}')}</td><td>{rp or '—'}</td></tr>")
            yield "</table>"
    if cal is None and not data.captures:
        yield '<p class="muted">No calibration in this session: the ESC used raw envelopes in volts (as the paper).</p>'


def render_html(data: ReportData) -> str:
    sess, subj = data.session, data.subject
    code = subj.code if subj is not None else "—"
    parts: list[str] = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>MyoSeek session {sess.id} — {_esc(code)}</title><style>{_CSS}</style></head><body><main>",
        f"<h1>Session {sess.id} — subject {_esc(code)}</h1>",
        f"<p class='sub'>Started {_esc(_when(sess.created_at))} · {len(data.trials)} trial(s)"
        + (f" · {_esc(sess.notes)}" if sess.notes else "") + "</p>",
    ]
    if subj is not None:
        kv = [("Code", subj.code), ("Sex", subj.sex), ("Birth year", subj.birth_year),
              ("Height (cm)", subj.height_cm), ("Mass (kg)", subj.mass_kg), ("Handedness", subj.handedness)]
        parts.append("<table class='kv'>" + "".join(
            f"<tr><td>{_esc(k)}</td><td>{_esc(v)}</td></tr>" for k, v in kv if v not in (None, "")) + "</table>")

    # protocol
    parts.append("<h2>Protocol</h2>")
    if not data.runs:
        parts.append('<p class="muted">No protocol run in this session (trials were started one by one).</p>')
    for rd in data.runs:
        run = rd.run
        parts.append(f"<h3>Run {run.id}: {_esc(run.protocol_name)} {_badge(run.status)}</h3>"
                     f"<p class='sub'>{_esc(run.source)} · objective in {_esc(run.objective_units)} · "
                     f"{_esc(_when(run.created_at))} → {_esc(_when(run.ended_at))}</p>")
        if run.error:
            parts.append(f'<div class="note">{_esc(run.error)}</div>')
        parts.append("<table><tr><th>#</th><th>Step</th><th>Status</th><th>Duration (rig time)</th><th>Result</th></tr>")
        for st in rd.steps:
            parts.append(f"<tr><td>{st.step_index}</td><td>{_esc(st.label)}</td><td>{_badge(st.status)}</td>"
                         f"<td>{_esc(_step_duration(st))}</td><td>{_esc(_step_summary(st))}</td></tr>")
        parts.append("</table>")
        parts.append(f"<details><summary>Protocol file</summary><pre>{_esc(run.protocol_yaml)}</pre></details>")

    parts.extend(_html_calibration(data))

    # results table
    parts.append("<h2>Results</h2>")
    rows = results_table(data)
    if rows:
        parts.append('<table><tr><th>#</th><th>Set</th><th>Weight factor (W<sub>m</sub>)</th><th class="num">Trial (N°)</th>'
                     '<th class="num">Solution (°)</th><th class="num">Convergence time (s)</th>'
                     '<th class="num">RMS tracking (cm)</th><th class="num">Mean J</th>'
                     '<th class="num">Duration (s)</th><th>Status</th></tr>')
        for r in rows:
            ex_html = f"<br><small>{_esc(r['exercise'])}</small>" if r.get("exercise") else ""
            parts.append(f"<tr><td>{r['n']}</td><td>{_esc(r['set'])}</td><td>{_esc(r['weights'])}{ex_html}</td>"
                         f"<td class='num'>{r['trial']}</td><td class='num'>{r['solution']}</td>"
                         f"<td class='num'>{r['convergence']}</td><td class='num'>{r['rms']}</td>"
                         f"<td class='num'>{r['mean_j']}</td><td class='num'>{r['duration']}</td>"
                         f"<td>{_badge(r['status'])} {_esc(r['verdict'])}</td></tr>")
        parts.append("</table>")
        rms = [td.trial.rms_tracking_error_cm for td in data.trials if td.trial.rms_tracking_error_cm is not None]
        conv = [td for td in data.trials if td.trial.converged]
        parts.append(f"<p class='sub'>{len(conv)} of {len(rows)} trials converged (θ̂ within ±10° for 10 s)"
                     + (f"; mean RMS tracking error {np.mean(rms):.2f} cm" if rms else "") + ".</p>")
        png = convergence_figure_png(data)
        if png is not None:
            parts.append(f"<figure>{_img(png, 'convergence across trials')}<figcaption>Convergence across "
                         "trials: θ̂(t) of every trial (solid: first trial of a set, dashed: second) and the "
                         "converged solutions against their convergence time.</figcaption></figure>")
    else:
        parts.append('<p class="muted">No trials in this session.</p>')

    # per-trial figures
    if data.trials:
        parts.append("<h2>Trials</h2>")
    for k, td in enumerate(data.trials, start=1):
        t = td.trial
        parts.append(f"<h3>Trial {k} (id {t.id}) {_badge(t.status)}</h3><p class='sub'>W<sub>m</sub> = "
                     f"{_esc(_w(t.weights))} · θ0 = {t.theta0_deg:g}° · {_f(t.duration_s, '{:.1f}')} s · "
                     f"solution {_f(t.solution_deg)}° · RMS tracking {_f(t.rms_tracking_error_cm)} cm"
                     + (f" · {_esc(t.fault)}" if t.fault else "") + "</p>")
        png = trial_figure_png(td, k)
        if png is None:
            parts.append('<p class="muted">No stored samples.</p>')
        else:
            parts.append(f"<figure>{_img(png, f'trial {k}')}<figcaption>θ applied and θ̂ with the ±10° band "
                         "around the solution; J and filtered J; activation envelopes.</figcaption></figure>")
    parts.append("<footer>MyoSeek session report · generated from the session database</footer></main></body></html>")
    return "".join(parts)


# ------------------------------------------------------------------------------------ PDF
_A4 = (8.27, 11.69)


def _clip(text: str, n: int) -> str:
    """At most ``n`` characters (a PDF table cell does not wrap)."""
    return text if len(text) <= n else text[: n - 1] + "…"


def _pdf_text_page(pdf: Any, title: str, blocks: list[tuple[str, Any]]) -> None:
    """A page of headings, paragraphs and tables (``("h"|"p"|"table", content)``), overflowing
    onto further pages."""
    import matplotlib.pyplot as plt

    def new_page() -> tuple[Any, float]:
        fig = plt.figure(figsize=_A4)
        fig.text(0.07, 0.955, title, fontsize=15, weight="bold", va="top")
        return fig, 0.91

    fig, y = new_page()
    for kind, content in blocks:
        need = 0.035 if kind != "table" else 0.022 * (len(content[1]) + 1) + 0.02
        if y - need < 0.05:
            pdf.savefig(fig)
            plt.close(fig)
            fig, y = new_page()
        if kind == "h":
            fig.text(0.07, y, content, fontsize=12, weight="bold", va="top", color="#1f3a66")
            y -= 0.032
        elif kind == "p":
            fig.text(0.07, y, content, fontsize=9, va="top", wrap=True, color="#333")
            y -= 0.026 * (1 + len(content) // 110)
        else:
            header, rows = content
            h = 0.022 * (len(rows) + 1)
            ax = fig.add_axes((0.07, y - h, 0.86, h))
            ax.axis("off")
            cells = rows or [[""] * len(header)]
            # column widths follow the longest text of each column (header included)
            lens = [max(len(str(r[c])) for r in [header, *cells]) + 2 for c in range(len(header))]
            tab = ax.table(cellText=cells, colLabels=header, loc="upper left", cellLoc="left",
                           colLoc="left", colWidths=[n / sum(lens) for n in lens])
            tab.auto_set_font_size(False)
            tab.set_fontsize(8)
            tab.scale(1, 1.15)
            for (r, _c), cell in tab.get_celld().items():
                cell.set_edgecolor("#d5dbe4")
                if r == 0:
                    cell.set_facecolor("#eef2f7")
                    cell.set_text_props(weight="bold")
            y -= h + 0.025
    pdf.savefig(fig)
    plt.close(fig)


def _pdf_image_page(pdf: Any, png: bytes, caption: str, landscape: bool = False) -> None:
    import matplotlib.image as mpimg
    import matplotlib.pyplot as plt

    img = mpimg.imread(io.BytesIO(png), format="png")
    fig = plt.figure(figsize=(_A4[1], _A4[0]) if landscape else _A4)
    ax = fig.add_axes((0.04, 0.08, 0.92, 0.86))
    ax.imshow(img)
    ax.axis("off")
    fig.text(0.5, 0.04, caption, ha="center", fontsize=9, color="#444")
    pdf.savefig(fig)
    plt.close(fig)


def render_pdf(data: ReportData, out_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.backends.backend_pdf import PdfPages

    sess, subj = data.session, data.subject
    code = subj.code if subj is not None else "—"
    blocks: list[tuple[str, Any]] = [
        ("p", f"Subject {code} · session started {_when(sess.created_at)} · {len(data.trials)} trial(s)"),
        ("h", "Protocol")]
    if not data.runs:
        blocks.append(("p", "No protocol run in this session."))
    for rd in data.runs:
        run = rd.run
        blocks.append(("p", f"Run {run.id}: {run.protocol_name} — {run.status} ({run.source}, objective in "
                            f"{run.objective_units}); {_when(run.created_at)} → {_when(run.ended_at)}"
                            + (f". {run.error}" if run.error else "")))
        blocks.append(("table", (["#", "Step", "Status", "Duration", "Result"],
                                 [[str(st.step_index), _clip(st.label, 26), st.status, _step_duration(st),
                                   _clip(_step_summary(st), 52)] for st in rd.steps])))
    blocks.append(("h", "EMG calibration"))
    if data.calibration is not None:
        cal = data.calibration
        blocks.append(("table", (["Muscle", "Rest (µV)", "MVC (µV)"],
                                 [[MUSCLE_LABELS[m], _f(1e6 * cal.rest_v[m], "{:.1f}") if m in cal.rest_v else "—",
                                   _f(1e6 * cal.mvc_v[m], "{:.1f}") if m in cal.mvc_v else "—"] for m in MUSCLES])))
    for cap in data.captures:
        blocks.append(("p", f"Capture {cap.id}: {cap.status}" + (f" — {cap.error}" if cap.error else "")))
    if data.calibration is None and not data.captures:
        blocks.append(("p", "No calibration: the ESC used raw envelopes in volts (as the paper)."))
    blocks.append(("h", "Results"))
    rows = results_table(data)
    blocks.append(("table", (["#", "W_m", "Trial", "Solution (°)", "Conv. time (s)", "RMS (cm)",
                              "Mean J", "Status"],
                             [[r["n"], r["weights"], r["trial"], r["solution"], r["convergence"], r["rms"],
                               r["mean_j"], f"{r['status']} {r['verdict']}".strip()] for r in rows])))
    exercises = sorted({r["exercise"].split(";")[0] for r in rows if r.get("exercise")})
    if exercises:
        blocks.append(("p", "Exercise: " + " | ".join(exercises)))
    with PdfPages(out_path) as pdf:
        _pdf_text_page(pdf, f"MyoSeek session {sess.id} — subject {code}", blocks)
        png = convergence_figure_png(data)
        if png is not None:
            _pdf_image_page(pdf, png, "Convergence across trials: θ̂(t) of every trial and the converged "
                                      "solutions against their convergence time.", landscape=True)
        for k, td in enumerate(data.trials, start=1):
            png = trial_figure_png(td, k)
            if png is not None:
                _pdf_image_page(pdf, png, f"Trial {k} (id {td.trial.id}): θ with the ±10° band, J, activations.")
        info = pdf.infodict()
        info["Title"] = f"MyoSeek session {sess.id}"
        info["Subject"] = f"subject {code}"


# ------------------------------------------------------------------------------------ entry point
def render_session_report(db_session: Session, session_id: int, out_path: str | Path,
                          fmt: str = "html") -> Path:
    """Write the report of session ``session_id`` to ``out_path`` as ``fmt`` ("html": one
    self-contained file; "pdf"). Returns the path. :class:`ReportError` for an unknown session
    or format."""
    if fmt not in ("html", "pdf"):
        raise ReportError(f"fmt must be 'html' or 'pdf', got {fmt!r}")
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    data = collect(db_session, session_id)
    with _PLOT_LOCK:
        if fmt == "html":
            out.write_text(render_html(data), encoding="utf-8")
        else:
            render_pdf(data, out)
    return out
