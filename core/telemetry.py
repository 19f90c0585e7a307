"""Layout of one telemetry row: every EMG-rate sample the tick produces.

One row is a float64 vector of :data:`ROW_WIDTH` values; :data:`FIELDS` maps each named signal to
its column slice. The tick fills a preallocated row in place; the RT process copies it into the
shared-memory ring; the server slices the columns it needs (recorder, websocket, viser).
Units: seconds, volts, radians, metres, N·m.
"""

from __future__ import annotations

import enum

import numpy as np

#: (name, width) in column order. Keep appending at the end only: stored chunks use this layout.
_LAYOUT: tuple[tuple[str, int], ...] = (
    ("t_s", 1),  # trial time (s) on the loop clock; 0 at trial start, negative/idle between trials
    ("emg_v", 4),  # raw EMG, volts, one per measured muscle
    ("act_v", 4),  # activation envelopes (volts, or fraction of MVC when normalised)
    ("J", 1),  # weighted mean over one revolution
    ("J_f", 1),  # J after the output filter (what the ESC sees)
    ("theta_rad", 1),  # applied orientation (estimate + dither), rad
    ("theta_hat_rad", 1),  # ESC estimate, rad
    ("p_m", 2),  # end-effector P in the display plane (u right, v up), m
    ("p_des_m", 2),  # cursor P_des in the display plane, m
    ("q_rad", 4),  # joint angles
    ("dq_rad_s", 4),  # joint velocities
    ("tau_nm", 4),  # commanded (saturated) joint torques
    ("flags", 1),  # SafetyFlag bit field (stored as float, exact up to 2**53)
    ("trial_id", 1),  # id of the running trial, 0 when idle
    ("converged", 1),  # 1.0 once the convergence criterion has been met in this trial
    ("weights", 4),  # W_m in force at this sample
)

FIELDS: dict[str, slice] = {}
_col = 0
for _name, _w in _LAYOUT:
    FIELDS[_name] = slice(_col, _col + _w)
    _col += _w
ROW_WIDTH: int = _col
COLUMN_NAMES: tuple[str, ...] = tuple(
    n if w == 1 else f"{n}[{i}]" for n, w in _LAYOUT for i in range(w)
)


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


def new_row() -> np.ndarray:
    return np.zeros(ROW_WIDTH, dtype=np.float64)
