"""Compiled muscle update of the simulated subject (numba, ``cache=True``), beside its reference
:meth:`hardware.sim.subject.SimSubject._muscle_update`.

- :func:`muscle_step`: everything of one muscle update after the arm's inverse dynamics, in one
  call: the moment arms (``Arm.shoulder_frames`` + ``MuscleGeometry.moment_arms_flat``), the
  force-velocity factor (``force_velocity``), the capacities, static optimisation (the kernel
  ``hardware.sim._static_opt.solve``), activation dynamics (``ActivationDynamics.step``), the
  three-compartment fatigue (the kernel ``hardware.sim._kernels.fatigue_step``), the channel mix,
  the channel frequency scale (``SimSubject._channel_freq_scale``) and the EMG ramp amplitudes
  (``EmgSynth.ramp_amplitudes``). The same formulas element by element; the reference's small
  matrix products (``dot``) are BLAS sums, here index-order sums, so results agree to rounding
  (tests/hardware/test_sim_kernels.py). Where the static-optimisation kernel hands a call back
  (a failed pivot) nothing is updated and the reference runs the update.

Import this module only when a kernel is about to run (it imports numba).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hardware.sim._kernels import fatigue_step
from hardware.sim._static_opt import solve

_FV_K = 0.25
_FV_SLOPE = 2.0 * (1.0 + 1.0 / _FV_K) / 0.8


@njit(cache=True, nogil=True)
def moment_arms(q: np.ndarray, map_t: np.ndarray, r: np.ndarray) -> None:
    """``R(q)`` (4, n) into ``r``: ``Arm.shoulder_frames`` then ``MuscleGeometry.moment_arms_flat``
    with ``map_t`` its ``_map_t`` (6n, 12)."""
    n = r.shape[1]
    c1, s1 = math.cos(q[0]), math.sin(q[0])
    c2, s2 = math.cos(q[1]), math.sin(q[1])
    c3, s3 = math.cos(q[2]), math.sin(q[2])
    s1s2 = s1 * s2
    c1s2 = c1 * s2
    feat = np.empty(12)
    feat[0] = c1 * c3 + s1s2 * s3
    feat[1] = -s1 * c2
    feat[2] = c1 * s3 - s1s2 * c3
    feat[3] = s1 * c3 - c1s2 * s3
    feat[4] = c1 * c2
    feat[5] = s1 * s3 + c1s2 * c3
    feat[6] = -c2 * s3
    feat[7] = -s2
    feat[8] = c2 * c3
    feat[9] = math.cos(q[3])
    feat[10] = math.sin(q[3])
    feat[11] = 1.0
    axes = (0.0, 0.0, 1.0, -c1, -s1, 0.0, -s1 * c2, c1 * c2, -s2)
    out = np.empty(6 * n)
    for i in range(6 * n):
        v = 0.0
        for k in range(12):
            v += map_t[i, k] * feat[k]
        out[i] = v
    for i in range(n):
        inv_sh = out[4 * n + i] ** -0.5
        inv_el = out[5 * n + i] ** -0.5
        o0, o1, o2 = out[3 * i], out[3 * i + 1], out[3 * i + 2]
        for a in range(3):
            r[a, i] = (axes[3 * a] * o0 + axes[3 * a + 1] * o1 + axes[3 * a + 2] * o2) * inv_sh
        r[3, i] = out[3 * n + i] * inv_el


@njit(cache=True, nogil=True)
def muscle_step(q: np.ndarray, dq: np.ndarray, tau: np.ndarray, map_t: np.ndarray,
                neg_inv_vmax: np.ndarray, fmax: np.ndarray, use_fv: bool, lam: np.ndarray,
                eps_rel: float, tol_nm: float, max_iter: int, a_prev: np.ndarray,
                k_act: float, k_deact: float, fatigue_on: bool, m_r: np.ndarray,
                m_a: np.ndarray, m_f: np.ndarray, fatigue_rate: np.ndarray,
                recovery_rate: np.ndarray, ld: float, lr: float, n_sub: int, h: float,
                mix: np.ndarray, mdf_drop: float, gains: np.ndarray, linear_amp: bool,
                ch_prev: np.ndarray):
    """One muscle update after the inverse dynamics (module docstring). Returns ``(iterations,
    feasible, a, M_R, M_A, M_F, channels, freq_scale, ramp_a0, ramp_da)``; iterations < 0: the
    static optimisation handed the call back, nothing was updated. ``lam`` is updated in place;
    the fatigue arrays are new (the inputs when ``fatigue_on`` is False)."""
    m, n = 4, fmax.shape[0]
    r = np.empty((m, n))
    moment_arms(q, map_t, r)
    rc = np.empty(n)
    cap = np.empty(n)
    for i in range(n):
        rc[i] = 1.0 - m_f[i]
        cap[i] = fmax[i] * rc[i]
    if use_fv:
        for i in range(n):
            v = 0.0
            for k in range(m):
                v += dq[k] * r[k, i]
            v = v * neg_inv_vmax[i]
            if v < 0.0:
                v = max(v, -0.95)
                fv = (1.0 + v) / (1.0 - v / _FV_K)
            else:
                v = min(v, 2.0)
                fv = 1.8 - 0.8 * math.exp(-v * _FV_SLOPE)
            cap[i] = cap[i] * fv
    c = np.empty((m, n))
    for k in range(m):
        for i in range(n):
            c[k, i] = r[k, i] * cap[i]
    u = np.empty(n)
    residual = np.empty(m)
    it = solve(c, tau, lam, eps_rel, tol_nm, max_iter, u, residual)
    a = np.empty(n)
    ch = np.empty(4)
    fsc = np.empty(4)
    r0 = np.empty(4)
    dr = np.empty(4)
    if it < 0:
        return it, False, a, m_r, m_a, m_f, ch, fsc, r0, dr
    feasible = True
    for k in range(m):
        if not abs(residual[k]) <= tol_nm:
            feasible = False
    for i in range(n):
        d = u[i] - a_prev[i]
        a[i] = a_prev[i] + d * (k_act if d > 0.0 else k_deact)
    if fatigue_on:
        tl = np.empty(n)
        for i in range(n):
            tl[i] = a[i] * rc[i]
        m_r, m_a, m_f = fatigue_step(tl, m_r, m_a, m_f, fatigue_rate, recovery_rate, ld, lr,
                                     n_sub, h)
    for j in range(4):
        v = 0.0
        w = 0.0
        for i in range(n):
            v += mix[j, i] * a[i]
            w += mix[j, i] * m_f[i]
        ch[j] = v
        s = 1.0 - mdf_drop * w
        fsc[j] = min(max(s, 0.3), 1.0)
        lo = min(max(ch_prev[j], 0.0), 1.0)
        hi = min(max(v, 0.0), 1.0)
        if linear_amp:
            lo *= gains[j]
            hi *= gains[j]
        r0[j] = lo
        dr[j] = hi - lo
    return it, feasible, a, m_r, m_a, m_f, ch, fsc, r0, dr


def warm() -> None:
    """Load (or compile, the first time on a machine) every kernel of this module."""
    n = 3
    z = np.zeros(n)
    one = np.ones(n)
    map_t = np.zeros((6 * n, 12))
    map_t[4 * n :, 11] = 1.0
    muscle_step(np.zeros(4), np.zeros(4), np.zeros(4), map_t, -one, one, True, np.zeros(4),
                1e-9, 1e-3, 40, z, 0.5, 0.2, True, one.copy(), z.copy(), z.copy(), one * 0.01,
                one * 0.001, 10.0, 10.0, 1, 0.002, np.ones((4, n)), 0.1, np.ones(4), True,
                np.zeros(4))
