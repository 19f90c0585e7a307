"""Compiled block kernels of the control core (numba, ``cache=True``), beside their references.

One call runs a whole block of samples (a Trigno frame of 27, say) of one control block, with the
operations of its per-sample ``step`` in the same order, so each is bit-identical to calling that
``step`` once per sample:

- :func:`objective_block` is :meth:`backend.control.objective.Objective.step` (the revolution
  window's running sums, the weighted mean J and the output filter's biquads);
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

# -- objective_block: st = sums (4), count, pos, window N, weights (4), sections
O_SUMS, O_COUNT, O_POS, O_N, O_W, O_NSEC = 0, 4, 5, 6, 7, 11
O_SIZE = 12

# -- esc_block: p (constants), s (state), as ExtremumSeeker's 1-D slots
E_HPC, E_HPG, E_LPC, E_LPG, E_NWARM, E_WRAP, E_A, E_W, E_PHI, E_KDT, E_MAXSTEP, E_LO, E_HI, E_DT = range(14)
E_P_SIZE = 14
S_N, S_FRESH, S_HOLDING, S_HP, S_YPREV, S_TH, S_XI, S_DPREV, S_THETA = range(9)
S_SIZE = 9

# -- model_block: p (constants), s (state), as ModelSeeker's slots
MP_DT, MP_NREV, MP_MAXSTEP, MP_SWEEP_TOTAL, MP_SWEEP_STEP, MP_ASTEP, MP_DPHASE = range(7)
MP_SIZE = 7
M_T, M_HOLDING, M_BN, M_BC2, M_BS2, M_BC4, M_BS4, M_THETA_HAT, M_SWEEP, M_AMP, M_PHASE = range(11)
M_TARGET, M_AMP_TARGET, M_REVS, M_LAST = range(11, 15)
M_SIZE = 15

# -- trajectory_block: s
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


@njit(cache=True, nogil=True)
def objective_block(st: np.ndarray, buf: np.ndarray, coef: np.ndarray, z: np.ndarray, m: np.ndarray,
                    j_out: np.ndarray, jf_out: np.ndarray, i0: int) -> int:
    """Rows ``i0..`` of ``m`` (n, 4) through the window ``buf`` (N, 4) and the output filter
    (``coef`` (nsec, 5) rows b0 b1 b2 a1 a2, ``z`` (2·nsec,) its state; nsec = 0: no filter, J_f =
    J). A non-finite row gives NaN, NaN and changes nothing (as ``step``). Returns the index of
    the first row not run: ``n``, or a row that would close the window (its exact refresh)."""
    n = m.shape[0]
    nwin = int(st[O_N])
    nsec = int(st[O_NSEC])
    w0 = st[O_W]
    w1 = st[O_W + 1]
    w2 = st[O_W + 2]
    w3 = st[O_W + 3]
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
        s0 = st[O_SUMS] + (x0 - buf[pos, 0])
        s1 = st[O_SUMS + 1] + (x1 - buf[pos, 1])
        s2 = st[O_SUMS + 2] + (x2 - buf[pos, 2])
        s3 = st[O_SUMS + 3] + (x3 - buf[pos, 3])
        buf[pos, 0] = x0
        buf[pos, 1] = x1
        buf[pos, 2] = x2
        buf[pos, 3] = x3
        st[O_SUMS] = s0
        st[O_SUMS + 1] = s1
        st[O_SUMS + 2] = s2
        st[O_SUMS + 3] = s3
        count = st[O_COUNT]
        if count < nwin:
            count += 1.0
            st[O_COUNT] = count
        st[O_POS] = pos + 1
        jv = (w0 * s0 + w1 * s1 + w2 * s2 + w3 * s3) / count
        xf = jv
        for sec in range(nsec):
            zi = 2 * sec
            y = coef[sec, 0] * xf + z[zi]
            z[zi] = coef[sec, 1] * xf - coef[sec, 3] * y + z[zi + 1]
            z[zi + 1] = coef[sec, 2] * xf - coef[sec, 4] * y
            xf = y
        j_out[i] = jv
        jf_out[i] = xf
    return n


@njit(cache=True, nogil=True)
def esc_block(p: np.ndarray, s: np.ndarray, j: np.ndarray, out: np.ndarray) -> None:
    """``ExtremumSeeker.step`` (one parameter) for every value of ``j``; ``out`` the returned θ."""
    n_warm = p[E_NWARM]
    wrap = p[E_WRAP] != 0.0
    a = p[E_A]
    w = p[E_W]
    dt = p[E_DT]
    for i in range(j.shape[0]):
        jv = j[i]
        k = s[S_N]
        if math.isfinite(jv):
            if s[S_FRESH] != 0.0:
                s[S_YPREV] = jv
                s[S_HP] = 0.0
                s[S_FRESH] = 0.0
                s[S_HOLDING] = 0.0
            hp = p[E_HPC] * s[S_HP] + p[E_HPG] * (jv - s[S_YPREV])
            s[S_HP] = hp
            s[S_YPREV] = jv
            d = hp * math.sin(w * (k * dt) - p[E_PHI])
            xi = p[E_LPC] * s[S_XI] + p[E_LPG] * (d + s[S_DPREV])
            s[S_DPREV] = d
            s[S_XI] = xi
            if k >= n_warm:
                dth = p[E_KDT] * xi
                ms = p[E_MAXSTEP]
                if dth > ms:
                    dth = ms
                elif dth < -ms:
                    dth = -ms
                th = s[S_TH] + dth
                if wrap:
                    if th > _HALF_PI or th <= -_HALF_PI:
                        th = _wrap_half_pi(th)
                elif th > p[E_HI]:
                    th = p[E_HI]
                elif th < p[E_LO]:
                    th = p[E_LO]
                s[S_TH] = th
        else:
            s[S_HOLDING] = 1.0
            s[S_FRESH] = 1.0
        k += 1.0
        s[S_N] = k
        theta = s[S_TH] + a * math.sin(w * (k * dt))
        s[S_THETA] = theta
        out[i] = theta


@njit(cache=True, nogil=True)
def model_block(p: np.ndarray, s: np.ndarray, j: np.ndarray, applied: np.ndarray, closed: bool,
                out: np.ndarray, i0: int) -> int:
    """``ModelSeeker.step`` for values ``i0..`` of ``j``; the applied orientation of value ``i`` is
    ``applied[i]``, or with ``closed`` the previous output (``s[M_LAST]``; ``applied`` unused).
    Stops before a value whose step would update the fit (the revolution's last) or end the
    opening sweep with a decision; returns its index (``len(j)`` when all ran)."""
    n = j.shape[0]
    for i in range(i0, n):
        jv = j[i]
        finite = jv == jv and jv - jv == 0.0
        if finite and s[M_BN] + 1.0 >= p[MP_NREV]:
            return i
        sweeping = s[M_SWEEP] < p[MP_SWEEP_TOTAL]
        if (sweeping and finite and s[M_REVS] != 0.0
                and s[M_SWEEP] + p[MP_SWEEP_STEP] >= p[MP_SWEEP_TOTAL]):
            return i
        th_app = s[M_LAST] if closed else applied[i]
        s[M_T] += p[MP_DT]
        th = s[M_THETA_HAT]
        if finite:
            s[M_HOLDING] = 0.0
            c = math.cos(2.0 * th_app)
            sn = math.sin(2.0 * th_app)
            s[M_BC2] += c
            s[M_BS2] += sn
            s[M_BC4] += 2.0 * c * c - 1.0
            s[M_BS4] += 2.0 * sn * c
            s[M_BN] += 1.0
            d = s[M_TARGET] - th
            if d > _HALF_PI or d <= -_HALF_PI:
                d = _wrap_half_pi(d)
            m = p[MP_MAXSTEP]
            if d > m:
                d = m
            elif d < -m:
                d = -m
            th = th + d
            if th > _HALF_PI or th <= -_HALF_PI:
                th = _wrap_half_pi(th)
            s[M_THETA_HAT] = th
        else:
            s[M_HOLDING] = 1.0
            s[M_BN] = 0.0
            s[M_BC2] = 0.0
            s[M_BS2] = 0.0
            s[M_BC4] = 0.0
            s[M_BS4] = 0.0
        if sweeping:
            if s[M_HOLDING] == 0.0:
                sw = s[M_SWEEP] + p[MP_SWEEP_STEP]
                if sw >= p[MP_SWEEP_TOTAL]:
                    sw = p[MP_SWEEP_TOTAL]  # no fit yet: no decision (stopped above otherwise)
                s[M_SWEEP] = sw
            o = th + s[M_SWEEP]
        else:
            da = s[M_AMP_TARGET] - s[M_AMP]
            a_step = p[MP_ASTEP]
            if da > a_step:
                da = a_step
            elif da < -a_step:
                da = -a_step
            amp = s[M_AMP] + da
            s[M_AMP] = amp
            ph = s[M_PHASE] + p[MP_DPHASE]
            if ph > 2.0 * _PI:
                ph -= 2.0 * _PI
            s[M_PHASE] = ph
            o = th + amp * math.sin(ph)
        if o > _HALF_PI or o <= -_HALF_PI:
            o = _wrap_half_pi(o)
        s[M_LAST] = o
        out[i] = o
    return n


@njit(cache=True, nogil=True)
def trajectory_block(s: np.ndarray, dt: float, theta: np.ndarray, out: np.ndarray) -> None:
    """``EllipseTrajectory.step(dt, theta[i])`` for every ``i``; ``out`` (n, 2) the P_des."""
    for i in range(theta.shape[0]):
        th = theta[i]
        phase = s[T_PHASE] + s[T_OMEGA] * dt
        if phase >= _TWO_PI or phase < 0.0:
            phase %= _TWO_PI
        ml = s[T_MORPH_LEFT]
        if ml > 0.0:
            left = ml - abs(dt)
            if left <= 0.0:
                s[T_MORPH_LEFT] = 0.0
                s[T_A] = s[T_ELL_A]
                s[T_B] = s[T_ELL_B]
            else:
                s[T_MORPH_LEFT] = left
                x = 1.0 - left / s[T_MORPH_TOTAL]
                wm = x * x * (3.0 - 2.0 * x)
                a0 = s[T_A0]
                b0 = s[T_B0]
                s[T_A] = a0 + wm * (s[T_ELL_A] - a0)
                s[T_B] = b0 + wm * (s[T_ELL_B] - b0)
        # EllipseTrajectory._follow: a turn of θ by more than π/2 shifts the phase by π
        if s[T_HAS_LAST] != 0.0:
            d = th - s[T_LAST]
            if d > _PI or d < -_PI:
                d -= _TWO_PI * round(d / _TWO_PI)
            if d > 0.5 * _PI or d < -0.5 * _PI:
                ph = phase + _PI
                phase = ph - _TWO_PI if ph >= _TWO_PI else ph
        s[T_HAS_LAST] = 1.0
        s[T_LAST] = th
        s[T_PHASE] = phase
        ca = math.cos(phase) * s[T_A]
        sb = math.sin(phase) * s[T_B]
        ct = math.cos(th)
        st = math.sin(th)
        out[i, 0] = ct * ca - st * sb
        out[i, 1] = st * ca + ct * sb


def warm() -> None:
    """Load (or compile, the first time on a machine) every kernel of this module."""
    st = np.zeros(O_SIZE)
    st[O_N] = 4.0
    objective_block(st, np.zeros((4, 4)), np.zeros((1, 5)), np.zeros(2), np.zeros((1, 4)),
                    np.empty(1), np.empty(1), 0)
    esc_block(np.zeros(E_P_SIZE), np.zeros(S_SIZE), np.zeros(1), np.empty(1))
    mp = np.zeros(MP_SIZE)
    mp[MP_NREV] = 4.0
    model_block(mp, np.zeros(M_SIZE), np.zeros(1), np.zeros(1), True, np.empty(1), 0)
    trajectory_block(np.zeros(T_SIZE), 0.0005, np.zeros(1), np.empty((1, 2)))
