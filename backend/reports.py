"""Trial figures like the paper's: θ(t) with the ±10° convergence band, J(t), the activations."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from core.constants import MUSCLE_LABELS, MUSCLES
from core.telemetry import DEFAULT_LAYOUT, TelemetryLayout


def plot_trial(rows: np.ndarray | None, path: Path, title: str = "", band_deg: float = 10.0,
               solution_deg: float | None = None, max_points: int = 4000,
               layout: TelemetryLayout = DEFAULT_LAYOUT, obj_extra: tuple[str, ...] = ()) -> Path:
    """Draw a three-panel figure of one trial's telemetry rows (of ``layout``) to ``path`` (PNG or
    PDF). ``obj_extra``: the objective outputs the rows' ``obj_extra`` slots hold, drawn with J."""
    FIELDS = layout.fields
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if rows is None or rows.shape[0] == 0:
        raise ValueError("no samples to plot")
    step = max(1, rows.shape[0] // max_points)
    r = rows[::step]
    t = r[:, FIELDS["t_s"].start]
    theta = np.degrees(r[:, FIELDS["theta_rad"].start])
    theta_hat = np.degrees(r[:, FIELDS["theta_hat_rad"].start])
    conv = r[:, FIELDS["converged"].start]
    fig, axes = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True, constrained_layout=True)
    ax = axes[0]
    ax.plot(t, theta, color="#9db4d6", lw=0.8, label="θ applied (with dither)")
    ax.plot(t, theta_hat, color="#1f4e9a", lw=1.6, label="θ̂ estimate")
    if solution_deg is None and conv.any():
        idx = int(np.argmax(conv > 0))
        i0 = max(0, idx - int(10.0 / max(t[1] - t[0], 1e-9)))
        solution_deg = float(np.mean(theta_hat[i0 : idx + 1]))
    if solution_deg is not None:
        ax.axhspan(solution_deg - band_deg, solution_deg + band_deg, color="#2e8b57", alpha=0.12,
                   label=f"±{band_deg:g}° band")
        ax.axhline(solution_deg, color="#2e8b57", lw=1, ls="--",
                   label=f"solution {solution_deg:.1f}°")
    if conv.any():
        ax.axvline(t[int(np.argmax(conv > 0))], color="#2e8b57", lw=1)
    ax.set_ylabel("orientation θ (deg)")
    ax.set_ylim(-90, 90)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    ax = axes[1]
    ax.plot(t, 1e3 * r[:, FIELDS["J"].start], color="#7a4fa3", lw=1.0, label="J")
    ax.plot(t, 1e3 * r[:, FIELDS["J_f"].start], color="#3a1f5c", lw=1.4, label="J filtered")
    if obj_extra and "obj_extra" in FIELDS:
        x0 = FIELDS["obj_extra"].start
        for i, name in enumerate(obj_extra[: layout.extra_slots]):
            ax.plot(t, 1e3 * r[:, x0 + i], lw=1.0, ls="--", label=name)
    ax.set_ylabel("J (mV)")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    ax = axes[2]
    act = r[:, FIELDS["act_v"]]
    for i, m in enumerate(MUSCLES):
        ax.plot(t, 1e3 * act[:, i], lw=0.9, label=MUSCLE_LABELS[m])
    ax.set_ylabel("activation (mV)")
    ax.set_xlabel("time (s)")
    ax.legend(loc="best", fontsize=8, ncol=2)
    ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def deg(x: float | None) -> float | None:
    return None if x is None else math.degrees(x)
