"""Layout of one telemetry row: every EMG-rate sample the tick produces.

One row is a float64 vector; :func:`layout` gives its fields for a robot's joint count and the
number of objective extra-output slots; :data:`FIELDS` / :data:`ROW_WIDTH` are the WAM's
(``layout(4, 0)``), the layout of every stored chunk of version 1. The tick fills a preallocated row in place; the RT process copies it into the
shared-memory ring; the server slices the columns it needs (recorder, websocket, viser).
Units: seconds, volts, radians, metres, N·m.
"""

from __future__ import annotations

import enum
import functools
from dataclasses import dataclass

import numpy as np

#: (name, width, unit) in column order for the 4-joint WAM. Keep appending at the end only: stored
#: chunks use this layout. Widths "joints" follow the robot (:func:`layout`).
_JOINTS = -1
_BASE: tuple[tuple[str, int, str], ...] = (
    ("t_s", 1, "s"),  # trial time (s) on the loop clock; 0 at trial start, negative/idle between trials
    ("emg_v", 4, "V"),  # raw EMG, volts, one per measured muscle
    ("act_v", 4, "V"),  # activation envelopes (volts, or fraction of MVC when normalised)
    ("J", 1, "V"),  # weighted mean over one revolution
    ("J_f", 1, "V"),  # J after the output filter (what the ESC sees)
    ("theta_rad", 1, "rad"),  # applied orientation (estimate + dither), rad
    ("theta_hat_rad", 1, "rad"),  # ESC estimate, rad
    ("p_m", 2, "m"),  # end-effector P in the display plane (u right, v up), m
    ("p_des_m", 2, "m"),  # cursor P_des in the display plane, m
    ("q_rad", _JOINTS, "rad"),  # joint angles
    ("dq_rad_s", _JOINTS, "rad/s"),  # joint velocities
    ("tau_nm", _JOINTS, "N·m"),  # commanded (saturated) joint torques
    ("flags", 1, ""),  # SafetyFlag bit field (stored as float, exact up to 2**53)
    ("trial_id", 1, ""),  # id of the running trial, 0 when idle
    ("converged", 1, ""),  # 1.0 once the convergence criterion has been met in this trial
    ("weights", 4, ""),  # W_m in force at this sample
)
#: the objective's extra outputs (beyond J, J_f), appended when the layout has slots for them;
#: which output each slot holds is the trial's (see :func:`extra_columns`)
EXTRA_FIELD = "obj_extra"
#: the joint-vector fields (their width is the robot's joint count)
JOINT_FIELDS: tuple[str, ...] = tuple(n for n, w, _ in _BASE if w == _JOINTS)
#: objective extra-output slots the live ring carries (a trial's objective may fill up to this many)
OBJ_EXTRA_SLOTS = 2


@dataclass(frozen=True)
class Column:
    """One telemetry field: name, width (values), unit."""

    name: str
    width: int
    unit: str


@dataclass(frozen=True)
class TelemetryLayout:
    """The ordered fields of a telemetry row for a robot with ``n_joints`` joints and
    ``extra_slots`` objective extra-output slots (:func:`layout`)."""

    n_joints: int
    extra_slots: int
    columns: tuple[Column, ...]
    fields: dict[str, slice]
    width: int
    column_names: tuple[str, ...]

    def to_dict(self) -> dict[str, object]:
        """JSON form (stored with a trial; :func:`layout_from_dict` reads it back)."""
        return {"n_joints": self.n_joints, "extra_slots": self.extra_slots,
                "columns": [[c.name, c.width, c.unit] for c in self.columns]}


@functools.lru_cache(maxsize=32)
def layout(n_joints: int = 4, extra_slots: int = 0) -> TelemetryLayout:
    """The row layout for ``n_joints`` joints (q, dq, τ one value each per joint) plus
    ``extra_slots`` objective extra-output columns at the end. ``layout(4, 0)`` is the WAM's (and
    :data:`FIELDS`)."""
    if isinstance(n_joints, bool) or not isinstance(n_joints, int) or n_joints < 1:
        raise ValueError(f"n_joints must be an integer >= 1, got {n_joints!r}")
    if isinstance(extra_slots, bool) or not isinstance(extra_slots, int) or extra_slots < 0:
        raise ValueError(f"extra_slots must be an integer >= 0, got {extra_slots!r}")
    cols = [Column(n, n_joints if w == _JOINTS else w, u) for n, w, u in _BASE]
    if extra_slots:
        cols.append(Column(EXTRA_FIELD, extra_slots, ""))
    fields: dict[str, slice] = {}
    col = 0
    for c in cols:
        fields[c.name] = slice(col, col + c.width)
        col += c.width
    names = tuple(c.name if c.width == 1 else f"{c.name}[{i}]" for c in cols for i in range(c.width))
    return TelemetryLayout(n_joints, extra_slots, tuple(cols), fields, col, names)


def layout_from_dict(d: dict[str, object]) -> TelemetryLayout:
    """Inverse of :meth:`TelemetryLayout.to_dict`."""
    return layout(int(d["n_joints"]), int(d.get("extra_slots", 0)))  # type: ignore[call-overload]


DEFAULT_LAYOUT: TelemetryLayout = layout(4, 0)
FIELDS: dict[str, slice] = DEFAULT_LAYOUT.fields
ROW_WIDTH: int = DEFAULT_LAYOUT.width
COLUMN_NAMES: tuple[str, ...] = DEFAULT_LAYOUT.column_names


class SafetyFlag(enum.IntFlag):
    """Bits of the ``flags`` column."""

    NONE = 0
    ESTOP = 1 << 0  # latched e-stop (software, REST, pendant)
    TORQUE_SATURATED = 1 << 1  # a joint torque was clipped this sample
    VELOCITY_FAULT = 1 << 2
    WORKSPACE_FAULT = 1 << 3
    EMG_TIMEOUT = 1 << 4  # no EMG samples for > 50 ms
    EMG_INVALID = 1 << 5  # non-finite or saturated EMG
    ESC_HOLD = 1 << 6  # ESC adaptation frozen
    OVERRUN_FAULT = 1 << 7  # too many consecutive deadline misses
    ROBOT_FAULT = 1 << 8  # the robot reported a fault (heartbeat, pendant e-stop)
    EMG_FAULT = 1 << 9  # the EMG source reported a fault (disconnect)
    THETA_RATE_LIMITED = 1 << 10  # θ change limited for the subject this sample


def new_row(lay: TelemetryLayout = DEFAULT_LAYOUT) -> np.ndarray:
    return np.zeros(lay.width, dtype=np.float64)
