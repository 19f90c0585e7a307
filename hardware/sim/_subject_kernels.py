"""Compiled kernels for the simulated subject (numba, ``cache=True``), beside their references in
:mod:`hardware.sim.subject`.

- :func:`track_force`: one robot period of :meth:`hardware.sim.subject.SimSubject.step` outside
  an effort override: the intended trajectory (:meth:`~hardware.sim.subject.SimSubject._intended`:
  the cubic fit over the view ring, the seen-peak caps), the impedance law, force-field
  adaptation (``_adapt``), the feedforward damping, motor noise (``_motor_noise``, from the same
  pre-drawn buffer of the same Generator) and the depth-return term: the same operations in the
  same order. ``math.exp``/``math.hypot`` are the C library's here and CPython's own in the
  reference, so results agree to rounding, not always bit for bit
  (tests/hardware/test_sim_kernels.py).
- :func:`ramp_chunk`: the EMG chunk ``SimSubject.emg`` computes at the first call after a muscle
  update (the ramp fractions of the next calls and ``EmgSynth.peek_ramp``, amplitude exponent 1,
  the default): bit-identical.

The subject's per-period state lives in one float64 array (layout below, filled by
``SimSubject._track_pack``) while the kernel runs; the reference reads it back into attributes
when it needs them (``SimSubject._track_unpack``).

Import this module only when a kernel is about to run (it imports numba).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Layout of the state array: constants first, then what a period changes.
C = 0  # ellipse centre (3), then the display u, v and normal axes (3 each)
EU = 3
EV = 6
EN = 9
DELAY = 12
FIT = 13  # 3 rows of 5: position, velocity, acceleration at the prediction horizon
FIT_C = 28  # 2 rows of 5: velocity, acceleration at the fit window's centre
K = 38
B = 39
M_INT = 40
NOISE_FLOOR = 41
NOISE_FRAC = 42
NOISE_BW = 43
HOLD_U = 44
HOLD_V = 45
SEEN_V = 46
SEEN_A = 47
SEEN_T = 48
AD_B = 49
AD_S = 50  # 5
AD_PREV_U = 55
AD_PREV_V = 56
AD_PREV_SET = 57
FU = 58
FV = 59
NU = 60
NV = 61
NOISE_DT = 62
NOISE_RHO = 63
NOISE_IN = 64
INTENT_CAPPED = 65
SIZE = 66

# The reference's constants (hardware.sim.subject), repeated for the compiled code
# (tests/hardware/test_sim_kernels.py checks that they agree).
FIT_SPACING_S = 0.02
FIT_N = 5
SEEN_HOLD_S = 2.0
SEEN_VEL_GAIN = 1.25
SEEN_VEL_MARGIN_M_S = 0.10
SEEN_ACC_GAIN = 1.5
SEEN_ACC_MARGIN_M_S2 = 0.5
MAX_TARGET_OFFSET_M = 0.35
MAX_TARGET_ACC_M_S2 = 15.0
MAX_TARGET_VEL_M_S = 2.0
DEPTH_COMFORT_M = 0.08
DEPTH_RETURN_SPEED_M_S = 0.15
DEPTH_RETURN_TAU_S = 0.7
DEPTH_RETURN_GAIN_NS_M = 60.0
ADAPT_TAU_S = 2.0
ADAPT_B_DEAD_NS_M = 6.5
ADAPT_B_MAX_NS_M = 40.0


@njit(cache=True, nogil=True, inline="always")
def _bisect_right(a: np.ndarray, x: float, lo: int, hi: int) -> int:
    while lo < hi:
        mid = (lo + hi) // 2
        if x < a[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


@njit(cache=True, nogil=True)
def _intended(st: np.ndarray, hist: np.ndarray, h_start: int, h_n: int, t: float,
              out: np.ndarray) -> None:
    """``SimSubject._intended``: (x_u, x_v, v_u, v_v, a_u, a_v) into ``out``."""
    if h_n == 0:
        out[0] = st[HOLD_U]
        out[1] = st[HOLD_V]
        for k in range(2, 6):
            out[k] = 0.0
        return
    ht = hist[0]
    hu = hist[1]
    hv = hist[2]
    lo = h_start
    hi = lo + h_n
    td = t - st[DELAY]
    if td < ht[lo]:
        out[0] = st[HOLD_U]
        out[1] = st[HOLD_V]
        for k in range(2, 6):
            out[k] = 0.0
        return
    us = np.empty(FIT_N)
    vs = np.empty(FIT_N)
    for k in range(FIT_N):
        x = td - k * FIT_SPACING_S
        i = _bisect_right(ht, x, lo, hi)
        if i <= lo:
            us[k] = hu[lo]
            vs[k] = hv[lo]
        elif i >= hi:
            us[k] = hu[hi - 1]
            vs[k] = hv[hi - 1]
        else:
            t0, t1 = ht[i - 1], ht[i]
            w = (x - t0) / (t1 - t0) if t1 > t0 else 1.0
            u0, v0 = hu[i - 1], hv[i - 1]
            us[k] = u0 + w * (hu[i] - u0)
            vs[k] = v0 + w * (hv[i] - v0)
    u0, u1, u2, u3, u4 = us[0], us[1], us[2], us[3], us[4]
    v0, v1, v2, v3, v4 = vs[0], vs[1], vs[2], vs[3], vs[4]
    f0 = FIT
    f1 = FIT + 5
    f2 = FIT + 10
    xu = st[f0] * u0 + st[f0 + 1] * u1 + st[f0 + 2] * u2 + st[f0 + 3] * u3 + st[f0 + 4] * u4
    xv = st[f0] * v0 + st[f0 + 1] * v1 + st[f0 + 2] * v2 + st[f0 + 3] * v3 + st[f0 + 4] * v4
    su = st[f1] * u0 + st[f1 + 1] * u1 + st[f1 + 2] * u2 + st[f1 + 3] * u3 + st[f1 + 4] * u4
    sv = st[f1] * v0 + st[f1 + 1] * v1 + st[f1 + 2] * v2 + st[f1 + 3] * v3 + st[f1 + 4] * v4
    au = st[f2] * u0 + st[f2 + 1] * u1 + st[f2 + 2] * u2 + st[f2 + 3] * u3 + st[f2 + 4] * u4
    av = st[f2] * v0 + st[f2 + 1] * v1 + st[f2 + 2] * v2 + st[f2 + 3] * v3 + st[f2 + 4] * v4
    g = FIT_C
    kk = FIT_C + 5
    cu = st[g] * u0 + st[g + 1] * u1 + st[g + 2] * u2 + st[g + 3] * u3 + st[g + 4] * u4
    cv = st[g] * v0 + st[g + 1] * v1 + st[g + 2] * v2 + st[g + 3] * v3 + st[g + 4] * v4
    du = st[kk] * u0 + st[kk + 1] * u1 + st[kk + 2] * u2 + st[kk + 3] * u3 + st[kk + 4] * u4
    dv = st[kk] * v0 + st[kk + 1] * v1 + st[kk + 2] * v2 + st[kk + 3] * v3 + st[kk + 4] * v4
    el = t - st[SEEN_T]
    if el > 0.0:
        decay = math.exp(-el / SEEN_HOLD_S)
        st[SEEN_V] *= decay
        st[SEEN_A] *= decay
        st[SEEN_T] = t
    c_speed = math.hypot(cu, cv)
    if c_speed > st[SEEN_V]:
        st[SEEN_V] = c_speed
    c_acc = math.hypot(du, dv)
    if c_acc > st[SEEN_A]:
        st[SEEN_A] = c_acc
    v_max = SEEN_VEL_GAIN * st[SEEN_V] + SEEN_VEL_MARGIN_M_S
    if v_max > MAX_TARGET_VEL_M_S:
        v_max = MAX_TARGET_VEL_M_S
    a_max = SEEN_ACC_GAIN * st[SEEN_A] + SEEN_ACC_MARGIN_M_S2
    if a_max > MAX_TARGET_ACC_M_S2:
        a_max = MAX_TARGET_ACC_M_S2
    r = math.hypot(xu, xv)
    if r > MAX_TARGET_OFFSET_M:
        xu, xv = xu * MAX_TARGET_OFFSET_M / r, xv * MAX_TARGET_OFFSET_M / r
    s = math.hypot(su, sv)
    if s > v_max:
        st[INTENT_CAPPED] += 1.0
        su, sv = su * v_max / s, sv * v_max / s
    a = math.hypot(au, av)
    if a > a_max:
        st[INTENT_CAPPED] += 1.0
        au, av = au * a_max / a, av * a_max / a
    out[0] = xu
    out[1] = xv
    out[2] = su
    out[3] = sv
    out[4] = au
    out[5] = av


@njit(cache=True, nogil=True)
def _adapt(st: np.ndarray, dt: float, vu: float, vv: float) -> None:
    """``SimSubject._adapt``."""
    had = st[AD_PREV_SET] != 0.0
    x1u, x1v = st[AD_PREV_U], st[AD_PREV_V]
    st[AD_PREV_U] = vu
    st[AD_PREV_V] = vv
    st[AD_PREV_SET] = 1.0
    if not had:
        return
    x2u = (vu - x1u) / dt
    x2v = (vv - x1v) / dt
    m = st[M_INT]
    ru = m * x2u - st[FU]
    rv = m * x2v - st[FV]
    a = dt / ADAPT_TAU_S
    s = AD_S
    st[s] += a * (x1u * x1u + x1v * x1v - st[s])
    st[s + 1] += a * (x1u * x2u + x1v * x2v - st[s + 1])
    st[s + 2] += a * (x2u * x2u + x2v * x2v - st[s + 2])
    st[s + 3] += a * (ru * x1u + rv * x1v - st[s + 3])
    st[s + 4] += a * (ru * x2u + rv * x2v - st[s + 4])
    det = st[s] * st[s + 2] - st[s + 1] * st[s + 1]
    if not det > 1e-30:
        return
    b_hat = -(st[s + 3] * st[s + 2] - st[s + 4] * st[s + 1]) / det - ADAPT_B_DEAD_NS_M
    b_hat = 0.0 if b_hat < 0.0 else (ADAPT_B_MAX_NS_M if b_hat > ADAPT_B_MAX_NS_M else b_hat)
    b = st[AD_B] + a * (b_hat - st[AD_B])
    st[AD_B] = 0.0 if b < 1e-9 else b


@njit(cache=True, nogil=True)
def track_force(st: np.ndarray, hist: np.ndarray, buf: np.ndarray, noise_i: int, h_start: int,
                h_n: int, t: float, dt: float, hx: float, hy: float, hz: float, vx: float,
                vy: float, vz: float, f: np.ndarray) -> None:
    """The hand force (3,) N, world, of one period into ``f`` (see the module docstring); motor
    noise from ``buf[noise_i]``, ``buf[noise_i + 1]`` (the caller refills the buffer and counts)."""
    px, py, pz = hx - st[C], hy - st[C + 1], hz - st[C + 2]
    pu = px * st[EU] + py * st[EU + 1] + pz * st[EU + 2]
    pv = px * st[EV] + py * st[EV + 1] + pz * st[EV + 2]
    vu = vx * st[EU] + vy * st[EU + 1] + vz * st[EU + 2]
    vv = vx * st[EV] + vy * st[EV + 1] + vz * st[EV + 2]
    it = np.empty(6)
    _intended(st, hist, h_start, h_n, t, it)
    xu, xv, su, sv, au, av = it[0], it[1], it[2], it[3], it[4], it[5]
    m, k, b = st[M_INT], st[K], st[B]
    fu = m * au + k * (xu - pu) + b * (su - vu)
    fv = m * av + k * (xv - pv) + b * (sv - vv)
    if dt > 0.0:
        _adapt(st, dt, vu, vv)
    ad_b = st[AD_B]
    if ad_b > 0.0:
        fu += ad_b * su
        fv += ad_b * sv
    if dt != st[NOISE_DT]:
        st[NOISE_DT] = dt
        rho = math.exp(-2.0 * math.pi * st[NOISE_BW] * max(dt, 1e-6))
        st[NOISE_RHO] = rho
        st[NOISE_IN] = math.sqrt(max(1.0 - rho * rho, 0.0))
    rho, g = st[NOISE_RHO], st[NOISE_IN]
    nu = rho * st[NU] + g * buf[noise_i]
    nv = rho * st[NV] + g * buf[noise_i + 1]
    st[NU] = nu
    st[NV] = nv
    fu += (st[NOISE_FLOOR] + st[NOISE_FRAC] * abs(fu)) * nu
    fv += (st[NOISE_FLOOR] + st[NOISE_FRAC] * abs(fv)) * nv
    st[FU] = fu
    st[FV] = fv
    for j in range(3):
        f[j] = fu * st[EU + j] + fv * st[EV + j]
    pn = px * st[EN] + py * st[EN + 1] + pz * st[EN + 2]
    if pn > DEPTH_COMFORT_M or pn < -DEPTH_COMFORT_M:
        vn = vx * st[EN] + vy * st[EN + 1] + vz * st[EN + 2]
        excess = pn - math.copysign(DEPTH_COMFORT_M, pn)
        v_ret = -excess / DEPTH_RETURN_TAU_S
        if v_ret > DEPTH_RETURN_SPEED_M_S or v_ret < -DEPTH_RETURN_SPEED_M_S:
            v_ret = math.copysign(DEPTH_RETURN_SPEED_M_S, v_ret)
        gain = DEPTH_RETURN_GAIN_NS_M * (v_ret - vn)
        for j in range(3):
            f[j] = f[j] + gain * st[EN + j]


def warm() -> None:
    """Load (or compile, the first time on a machine) every kernel of this module."""
    st = np.zeros(SIZE)
    hist = np.zeros((3, 8))
    hist[0] = np.arange(8) * 0.002
    track_force(st, hist, np.zeros(4), 0, 0, 8, 0.5, 0.002, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                np.empty(3))
    z = np.zeros(4)
    ramp_chunk(0.0, 5e-4, 4, 2, 0.008, -0.008, 125.0, z, z, np.zeros((8, 4)), np.zeros((8, 4)),
               np.empty((8, 4)), np.empty(3))


@njit(cache=True, nogil=True)
def ramp_chunk(t0: float, dt: float, n: int, calls: int, period: float, t_prev: float,
               inv: float, r0: np.ndarray, dr: np.ndarray, noise: np.ndarray, floor: np.ndarray,
               chunk: np.ndarray, t0s: np.ndarray) -> None:
    """The EMG chunk of ``SimSubject.emg`` (``_ramp_fractions`` of the next ``calls`` calls of
    ``n`` samples from ``t0``, then ``EmgSynth.peek_ramp`` with amplitude exponent 1): the start
    times of the calls into ``t0s`` (calls + 1), the samples of the first ``len(chunk)`` into
    ``chunk`` from the noise block slices ``noise`` and ``floor``. The same operations in the
    same order: bit-identical."""
    t0s[0] = t0
    for i in range(calls):
        t0s[i + 1] = t0s[i] + dt * n
    ch = chunk.shape[1]
    for row in range(chunk.shape[0]):
        i = row // n
        k = row - i * n + 1
        x = (t0s[i] + dt * k - period - t_prev) * inv
        fr = 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)
        for j in range(ch):
            chunk[row, j] = (r0[j] + fr * dr[j]) * noise[row, j] + floor[row, j]
