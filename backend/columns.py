"""One vocabulary of sample columns for every machine format (docs/units-and-columns.md).

The REST export of a trial (CSV, JSON, MATLAB), ``myoseek simulate --out`` (CSV, npz) and the
console's downloads all name their columns with :func:`field_columns`: SI units, the unit in the
name, one column per muscle or per plane axis or joint named after it, so the same signal has
the same name wherever it is written:

========================  ===========================================  =========================
telemetry field           columns                                      unit
========================  ===========================================  =========================
``t_s``                   ``t_s``                                      s
``theta_rad``             ``theta_rad`` (applied: estimate + dither)   rad
``theta_hat_rad``         ``theta_hat_rad`` (ESC estimate)             rad
``J``, ``J_f``            ``J``, ``J_f``                               V, or fraction of MVC
``act_v``                 ``act_<muscle>``                             V, or fraction of MVC
``emg_v``                 ``emg_<muscle>_v``                           V
``p_m``, ``p_des_m``      ``p_u_m``, ``p_v_m``, ``p_des_u_m``, ...     m (display plane u, v)
``q_rad`` ...             ``q1_rad`` … ``q4_rad`` (joints J1–J4)       rad, rad/s, N·m
``weights``               ``w_<muscle>``                               1 (W_m gains)
========================  ===========================================  =========================

``J`` and ``act_*`` are volts for trials whose objective is in volts (the paper) and fractions
of MVC for ``objective_units = "mvc"`` (the trial says which); their names carry no unit for
that reason. People-facing views (console, session report) show degrees and µV/mV instead.
"""

from __future__ import annotations

from collections.abc import Iterable

from core.constants import MUSCLES
from core.telemetry import DEFAULT_LAYOUT, EXTRA_FIELD, FIELDS, TelemetryLayout

#: per-muscle vector fields: (prefix, unit suffix)
_PER_MUSCLE = {"emg_v": ("emg", "_v"), "act_v": ("act", ""), "weights": ("w", "")}
#: display-plane vectors (u right, v up)
_PLANE = {"p_m": "p", "p_des_m": "p_des"}
#: per-joint vectors (J1..J4): (prefix, unit suffix)
_JOINT = {"q_rad": ("q", "_rad"), "dq_rad_s": ("dq", "_rad_s"), "tau_nm": ("tau", "_nm")}

#: the fields of a trial's sample export, in column order
EXPORT_FIELDS: tuple[str, ...] = ("t_s", "theta_rad", "theta_hat_rad", "J", "J_f", "act_v", "p_m",
                                  "p_des_m", "emg_v", "flags", "converged", "weights")


def field_columns(name: str, layout: TelemetryLayout = DEFAULT_LAYOUT,
                  obj_extra: Iterable[str] = ()) -> list[str]:
    """The column names of telemetry field ``name`` (one per element of the field) in ``layout``
    (default the WAM's); the ``obj_extra`` slots are named by the objective outputs they hold
    (``obj_extra``, in slot order; an empty slot is ``obj_extraN``)."""
    fields = layout.fields
    if name not in fields:
        raise KeyError(f"no telemetry field {name!r}; fields: {', '.join(fields)}")
    width = fields[name].stop - fields[name].start
    if name == EXTRA_FIELD:
        held = list(obj_extra)
        return [held[i] if i < len(held) else f"obj_extra{i + 1}" for i in range(width)]
    if name in _PER_MUSCLE:
        prefix, unit = _PER_MUSCLE[name]
        assert width == len(MUSCLES)
        return [f"{prefix}_{m}{unit}" for m in MUSCLES]
    if name in _PLANE:
        assert width == 2
        return [f"{_PLANE[name]}_{axis}_m" for axis in ("u", "v")]
    if name in _JOINT:
        prefix, unit = _JOINT[name]
        return [f"{prefix}{j + 1}{unit}" for j in range(width)]
    if width != 1:
        raise KeyError(f"telemetry field {name!r} ({width} wide) has no column names")
    return [name]


def columns(fields: Iterable[str], layout: TelemetryLayout = DEFAULT_LAYOUT,
            obj_extra: Iterable[str] = ()) -> list[str]:
    """The column names of ``fields``, in order."""
    held = tuple(obj_extra)
    return [c for f in fields for c in field_columns(f, layout, held)]


def row_columns(layout: TelemetryLayout = DEFAULT_LAYOUT, obj_extra: Iterable[str] = ()) -> list[str]:
    """Every column of a full telemetry row of ``layout``, in row order."""
    return columns(layout.fields, layout, obj_extra)


#: every column of a full telemetry row, in row order (``myoseek simulate --out``)
ROW_COLUMNS: tuple[str, ...] = tuple(columns(FIELDS))
#: the columns of a trial's sample export (REST CSV / JSON / .mat)
EXPORT_COLUMNS: tuple[str, ...] = tuple(columns(EXPORT_FIELDS))
