"""Compiled block kernels of the control core (numba, ``cache=True``), beside their references.

One call runs a whole block of samples (a Trigno frame of 27, say) of one control block, with the
operations of its per-sample ``step`` in the same order, so each is bit-identical to calling that
``step`` once per sample:

- :func:`objective_block` is :meth:`backend.control.objective.Objective.step` (the revolution
  window's running sums, the weighted mean J and the output filter's biquads, at most
  ``O_MAX_SECTIONS`` sections);
- :func:`esc_block` is :meth:`backend.control.esc.ExtremumSeeker.step` for one parameter;
- :func:`model_block` is :meth:`backend.control.seekers.model.ModelSeeker.step`'s per-sample part;
- :func:`trajectory_block` is :meth:`backend.control.trajectory.EllipseTrajectory.step`.

A kernel that meets a sample whose work is not per-sample arithmetic (the objective's exact
refresh of its sums once per window, the model's least-squares update at the end of a revolution
and its decision at the end of the opening sweep) stops before it, having changed nothing for it,
and returns its index: the Python wrapper runs that one sample with ``step`` and calls again.

State travels in small float64 vectors whose slots are named below; the wrappers pack them from
the objects' attributes and write them back after each call, so the objects never lag.

Import this module only when a kernel is about to run (it imports numba).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_PI = math.pi
_HALF_PI = 0.5 * math.pi
_TWO_PI = 2.0 * math.pi

# -- the objective's slots, relative to a base index ``b`` (the trial state's from K_SUMS):
# sums (4), count, position, window N, weights (4), has a filter, sections, the filter's state
# (2 per section) and coefficients (b0 b1 b2 a1 a2 per section), up to O_MAX_SECTIONS sections
O_SUMS, O_COUNT, O_POS, O_NWIN, O_W, O_HAS_FILTER, O_NSEC, O_Z = 0, 4, 5, 6, 7, 11, 12, 13
O_MAX_SECTIONS = 4
O_COEF = O_Z + 2 * O_MAX_SECTIONS
O_SIZE = O_COEF + 5 * O_MAX_SECTIONS

# -- the seekers' and the trajectory's slots, relative to a base index ``b`` of one state vector
# (the same relative layout as ``backend.rt._kernels``' trial state, whose blocks start at C_N,
# M_T and K_PHASE, so the per-sample functions below serve both)
# classic ESC (ExtremumSeeker, one parameter): state, then constants
E_N, E_FRESH, E_HOLDING, E_HP, E_YPREV, E_TH, E_XI, E_DPREV, E_THETA = range(9)
E_HPC, E_HPG, E_LPC, E_LPG, E_NWARM, E_WRAP, E_A, E_W, E_PHI, E_KDT, E_MAXSTEP, E_LO, E_HI, E_DT = range(9, 23)
E_SIZE = 23
# model seeker (ModelSeeker): state, then constants; M_LAST (the last output) only here
M_T, M_HOLDING, M_BN, M_BC2, M_BS2, M_BC4, M_BS4, M_THETA_HAT, M_SWEEP, M_AMP, M_PHASE = range(11)
M_TARGET, M_AMP_TARGET, M_REVS, M_SWEEP_TOTAL, M_SWEEP_STEP, M_ASTEP, M_DPHASE, M_MAXSTEP, M_NREV, M_DT = range(11, 21)
M_LAST = 21
M_SIZE = 22
# trajectory (EllipseTrajectory)
T_PHASE, T_HAS_LAST, T_LAST, T_A, T_B, T_MORPH_LEFT, T_MORPH_TOTAL, T_A0, T_B0 = range(9)
T_ELL_A, T_ELL_B, T_OMEGA = range(9, 12)
T_SIZE = 12


@njit(cache=True, nogil=True)
def _wrap_half_pi(x: float) -> float:
    # backend.control.esc.wrap_half_pi (= seekers.model._wrap)
    if -_HALF_PI < x <= _HALF_PI:
        return x
    w = _HALF_PI - (_HALF_PI - x) % _PI
    return _HALF_PI if w <= -_HALF_PI else w


@njit(cache=True, nogil=True, inline="always")
def _clamp(x: float, m: float) -> float:
    # x limited to [-m, m] (the comparisons of the references' if/elif)
    if x > m:
        return m
    if x < -m:
        return -m
    return x


@njit(cache=True, nogil=True, inline="always")
def objective_sample(st: np.ndarray, b: int, buf: np.ndarray, pos: int, x0: float, x1: float, x2: float,
                     x3: float, count_after: float) -> tuple[float, float]:
    """One ``Objective.step`` of finite activations ``x0..x3`` on the slots ``b + O_*`` of ``st``
    and the window ``buf``, at a position ``pos`` that does not close the window (the caller stops
    before that sample, whose refresh is not per-sample arithmetic); ``count_after`` the window's
    count after this sample. Returns (J, J_f)."""
    s0 = st[b + O_SUMS] + (x0 - buf[pos, 0])
    s1 = st[b + O_SUMS + 1] + (x1 - buf[pos, 1])
    s2 = st[b + O_SUMS + 2] + (x2 - buf[pos, 2])
    s3 = st[b + O_SUMS + 3] + (x3 - buf[pos, 3])
    buf[pos, 0] = x0
    buf[pos, 1] = x1
    buf[pos, 2] = x2
    buf[pos, 3] = x3
    st[b + O_SUMS] = s0
    st[b + O_SUMS + 1] = s1
    st[b + O_SUMS + 2] = s2
    st[b + O_SUMS + 3] = s3
    st[b + O_COUNT] = count_after
    st[b + O_POS] = pos + 1
    w = b + O_W
    jv = (st[w] * s0 + st[w + 1] * s1 + st[w + 2] * s2 + st[w + 3] * s3) / count_after
    if st[b + O_HAS_FILTER] == 0.0:
        return jv, jv
    xf = jv
    for sec in range(int(st[b + O_NSEC])):
        ci = b + O_COEF + 5 * sec
        zi = b + O_Z + 2 * sec
        y = st[ci] * xf + st[zi]
        st[zi] = st[ci + 1] * xf - st[ci + 3] * y + st[zi + 1]
        st[zi + 1] = st[ci + 2] * xf - st[ci + 4] * y
        xf = y
    return jv, xf


@njit(cache=True, nogil=True)
def objective_block(st: np.ndarray, buf: np.ndarray, m: np.ndarray, j_out: np.ndarray, jf_out: np.ndarray,
                    i0: int) -> int:
    """:func:`objective_sample` for rows ``i0..`` of ``m`` (n, 4), the slots from 0 of ``st``. A
    non-finite row gives NaN, NaN and changes nothing (as ``step``). Returns the index of the first
    row not run: ``n``, or a row that would close the window (its exact refresh)."""
    n = m.shape[0]
    nwin = st[O_NWIN]
    for i in range(i0, n):
        x0 = m[i, 0]
        x1 = m[i, 1]
        x2 = m[i, 2]
        x3 = m[i, 3]
        if not math.isfinite(x0 + x1 + x2 + x3):
            j_out[i] = math.nan
            jf_out[i] = math.nan
            continue
        pos = int(st[O_POS])
        if pos + 1 == nwin:
            return i
        count = st[O_COUNT]
        jv, jf = objective_sample(st, 0, buf, pos, x0, x1, x2, x3, count + 1.0 if count < nwin else count)
        j_out[i] = jv
        jf_out[i] = jf
    return n


@njit(cache=True, nogil=True, inline="always")
def esc_sample(st: np.ndarray, b: int, jv: float) -> float:
    """One ``ExtremumSeeker.step(jv)`` (one parameter) on the slots ``b + E_*`` of ``st``;
    returns the orientation it returns."""
    k = st[b + E_N]
    if math.isfinite(jv):
        if st[b + E_FRESH] != 0.0:
            st[b + E_YPREV] = jv
            st[b + E_HP] = 0.0
            st[b + E_FRESH] = 0.0
            st[b + E_HOLDING] = 0.0
        hp = st[b + E_HPC] * st[b + E_HP] + st[b + E_HPG] * (jv - st[b + E_YPREV])
        st[b + E_HP] = hp
        st[b + E_YPREV] = jv
        d = hp * math.sin(st[b + E_W] * (k * st[b + E_DT]) - st[b + E_PHI])
        xi = st[b + E_LPC] * st[b + E_XI] + st[b + E_LPG] * (d + st[b + E_DPREV])
        st[b + E_DPREV] = d
        st[b + E_XI] = xi
        if k >= st[b + E_NWARM]:
            th = st[b + E_TH] + _clamp(st[b + E_KDT] * xi, st[b + E_MAXSTEP])
            if st[b + E_WRAP] != 0.0:
                if th > _HALF_PI or th <= -_HALF_PI:
                    th = _wrap_half_pi(th)
            elif th > st[b + E_HI]:
                th = st[b + E_HI]
            elif th < st[b + E_LO]:
                th = st[b + E_LO]
            st[b + E_TH] = th
    else:
        st[b + E_HOLDING] = 1.0
        st[b + E_FRESH] = 1.0
    k += 1.0
    st[b + E_N] = k
    theta = st[b + E_TH] + st[b + E_A] * math.sin(st[b + E_W] * (k * st[b + E_DT]))
    st[b + E_THETA] = theta
    return theta


@njit(cache=True, nogil=True)
def esc_block(s: np.ndarray, j: np.ndarray, out: np.ndarray) -> None:
    """:func:`esc_sample` for every value of ``j``; ``out`` the returned θ."""
    for i in range(j.shape[0]):
        out[i] = esc_sample(s, 0, j[i])


@njit(cache=True, nogil=True, inline="always")
def model_stops(st: np.ndarray, b: int, jv: float) -> bool:
    """True when ``ModelSeeker.step(jv, ·)`` would do more than :func:`model_sample` does: close
    a revolution (the least-squares update) or end the opening sweep with a decision."""
    if jv == jv and jv - jv == 0.0:
        if st[b + M_BN] + 1.0 >= st[b + M_NREV]:
            return True
        return (st[b + M_SWEEP] < st[b + M_SWEEP_TOTAL] and st[b + M_REVS] != 0.0
                and st[b + M_SWEEP] + st[b + M_SWEEP_STEP] >= st[b + M_SWEEP_TOTAL])
    return False


@njit(cache=True, nogil=True, inline="always")
def model_sample(st: np.ndarray, b: int, jv: float, th_app: float) -> float:
    """One ``ModelSeeker.step(jv, th_app)`` on the slots ``b + M_*`` of ``st`` where
    :func:`model_stops` is False; returns the orientation it returns."""
    st[b + M_T] += st[b + M_DT]
    th = st[b + M_THETA_HAT]
    if jv == jv and jv - jv == 0.0:  # finite (NaN and ±inf fail)
        st[b + M_HOLDING] = 0.0
        c = math.cos(2.0 * th_app)
        sn = math.sin(2.0 * th_app)
        st[b + M_BC2] += c
        st[b + M_BS2] += sn
        st[b + M_BC4] += 2.0 * c * c - 1.0
        st[b + M_BS4] += 2.0 * sn * c
        st[b + M_BN] += 1.0
        d = st[b + M_TARGET] - th
        if d > _HALF_PI or d <= -_HALF_PI:
            d = _wrap_half_pi(d)
        th = th + _clamp(d, st[b + M_MAXSTEP])
        if th > _HALF_PI or th <= -_HALF_PI:
            th = _wrap_half_pi(th)
        st[b + M_THETA_HAT] = th
    else:
        # the revolution in progress is incomplete: dropped
        st[b + M_HOLDING] = 1.0
        st[b + M_BN] = 0.0
        st[b + M_BC2] = 0.0
        st[b + M_BS2] = 0.0
        st[b + M_BC4] = 0.0
        st[b + M_BS4] = 0.0
    if st[b + M_SWEEP] < st[b + M_SWEEP_TOTAL]:
        if st[b + M_HOLDING] == 0.0:
            sw = st[b + M_SWEEP] + st[b + M_SWEEP_STEP]
            if sw >= st[b + M_SWEEP_TOTAL]:
                sw = st[b + M_SWEEP_TOTAL]  # no fit yet, so no decision (model_stops otherwise)
            st[b + M_SWEEP] = sw
        o = th + st[b + M_SWEEP]
    else:
        amp = st[b + M_AMP] + _clamp(st[b + M_AMP_TARGET] - st[b + M_AMP], st[b + M_ASTEP])
        st[b + M_AMP] = amp
        ph = st[b + M_PHASE] + st[b + M_DPHASE]
        if ph > 2.0 * _PI:
            ph -= 2.0 * _PI
        st[b + M_PHASE] = ph
        o = th + amp * math.sin(ph)
    if o > _HALF_PI or o <= -_HALF_PI:
        o = _wrap_half_pi(o)
    return o


@njit(cache=True, nogil=True)
def model_block(s: np.ndarray, j: np.ndarray, applied: np.ndarray, closed: bool, out: np.ndarray,
                i0: int) -> int:
    """:func:`model_sample` for values ``i0..`` of ``j``; the applied orientation of value ``i``
    is ``applied[i]``, or with ``closed`` the previous output (``s[M_LAST]``; ``applied`` unused).
    Stops before a value where :func:`model_stops`; returns its index (``len(j)``: all ran)."""
    n = j.shape[0]
    for i in range(i0, n):
        jv = j[i]
        if model_stops(s, 0, jv):
            return i
        o = model_sample(s, 0, jv, s[M_LAST] if closed else applied[i])
        s[M_LAST] = o
        out[i] = o
    return n


@njit(cache=True, nogil=True, inline="always")
def trajectory_sample(st: np.ndarray, b: int, dt: float, th: float) -> tuple[float, float]:
    """One ``EllipseTrajectory.step(dt, th)`` on the slots ``b + T_*`` of ``st``; returns P_des."""
    phase = st[b + T_PHASE] + st[b + T_OMEGA] * dt
    if phase >= _TWO_PI or phase < 0.0:
        phase %= _TWO_PI
    ml = st[b + T_MORPH_LEFT]
    if ml > 0.0:
        left = ml - abs(dt)
        if left <= 0.0:
            st[b + T_MORPH_LEFT] = 0.0
            st[b + T_A] = st[b + T_ELL_A]
            st[b + T_B] = st[b + T_ELL_B]
        else:
            st[b + T_MORPH_LEFT] = left
            x = 1.0 - left / st[b + T_MORPH_TOTAL]
            wm = x * x * (3.0 - 2.0 * x)
            a0 = st[b + T_A0]
            b0 = st[b + T_B0]
            st[b + T_A] = a0 + wm * (st[b + T_ELL_A] - a0)
            st[b + T_B] = b0 + wm * (st[b + T_ELL_B] - b0)
    # EllipseTrajectory._follow: a turn of θ by more than π/2 shifts the phase by π
    if st[b + T_HAS_LAST] != 0.0:
        d = th - st[b + T_LAST]
        if d > _PI or d < -_PI:
            d -= _TWO_PI * round(d / _TWO_PI)
        if d > 0.5 * _PI or d < -0.5 * _PI:
            ph = phase + _PI
            phase = ph - _TWO_PI if ph >= _TWO_PI else ph
    st[b + T_HAS_LAST] = 1.0
    st[b + T_LAST] = th
    st[b + T_PHASE] = phase
    ca = math.cos(phase) * st[b + T_A]
    sb = math.sin(phase) * st[b + T_B]
    ct = math.cos(th)
    sn = math.sin(th)
    return ct * ca - sn * sb, sn * ca + ct * sb


@njit(cache=True, nogil=True)
def trajectory_block(s: np.ndarray, dt: float, theta: np.ndarray, out: np.ndarray) -> None:
    """:func:`trajectory_sample` for every orientation of ``theta``; ``out`` (n, 2) the P_des."""
    for i in range(theta.shape[0]):
        x, y = trajectory_sample(s, 0, dt, theta[i])
        out[i, 0] = x
        out[i, 1] = y


def warm() -> None:
    """Load (or compile, the first time on a machine) every kernel of this module."""
    st = np.zeros(O_SIZE)
    st[O_NWIN] = 4.0
    objective_block(st, np.zeros((4, 4)), np.zeros((1, 4)), np.empty(1), np.empty(1), 0)
    esc_block(np.zeros(E_SIZE), np.zeros(1), np.empty(1))
    ms = np.zeros(M_SIZE)
    ms[M_NREV] = 4.0
    model_block(ms, np.zeros(1), np.zeros(1), True, np.empty(1), 0)
    trajectory_block(np.zeros(T_SIZE), 0.0005, np.zeros(1), np.empty((1, 2)))
