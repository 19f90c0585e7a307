"""The simulated rig's robot period as one compiled call (numba, ``cache=True``).

- :func:`rig_period`: what ``SimRobot.write`` runs per 2 ms period with the built-in subject and
  the kernels on: the torque's finiteness check, the subject's hand force
  (:func:`hardware.sim._subject_kernels.track_force`, from the hand position and velocity the
  previous compiled step left in ``kin``), then the WAM step with ``τ + FᵀJ`` and the new state's
  end-effector kinematics (:func:`hardware.sim._kernels.rk4_free_steps_kin`), plus a second copy
  of the new joint state for ``SimRobot.read``, and, when the subject's EMG chunk holds the
  period's samples, their copy into the EMG source's ring with their stamps
  (``SimSubject.emg`` serving the chunk, then ``SimEmg.push_from``).
- :func:`muscle_period`: the subject's compiled muscle update, ``_muscle_kernels.arm_update``
  then ``muscle_step``, in one call with the subject's constants in one array
  (:func:`muscle_constants`): the same kernels in the same order, bit-identical to the two calls
  (``SimSubject._muscle_fused``). Its results go into a buffer the caller gives
  (:func:`muscle_results_size`) and it returns a code (``MR_*``): new arrays returned to Python
  cost ~2-5 µs each to box (numba unpickles their type per array), more than the update's copy. The same kernels in the same order as the two
  calls it replaces (``SimSubject._track_compiled``, ``SimWam.step_rig``): bit-identical.
- :func:`muscle_emg_period`: :func:`muscle_period` and then, in the same call, the EMG of the
  period that follows the update (``SimSubject._emg_chunk_compiled``'s chunk, the first samples
  into the EMG source's ring as :func:`rig_period` writes them): ``SimRobot._fused_period`` on a
  muscle-update period, through ``SimSubject._muscle_fused``.

Layout of ``out`` (:data:`OUT_SIZE`): ``q`` 0:4, ``dq`` 4:8, the read copy ``q`` 8:12, ``dq``
12:16, the kinematics ``kin`` 16:34 (``[p, J row-major, J·dq]``), the force 34:37, ``τ + FᵀJ``
37:41. Every slice is a view the rig hands out (the new state's arrays, the force), so ``out`` is
a fresh array per period and never written again; the next period reads it as ``prev``.

The arguments are few on purpose: a numba call costs ~0.2-0.35 µs per array argument and
~0.1-0.15 µs per scalar (measured on the 2-core machine), as much as the WAM step itself
for the 25 arguments of the separate calls; the constants are one array
(:func:`rig_constants`), the EMG ring one buffer (``SimEmg``'s stamps and samples are views
of it).

numba's cache checks this file only; :func:`core.jit.guard_cache` (called below, before the
first kernel) drops this module's cache when one of the kernel modules it compiles in changes.

Import this module only when a kernel is about to run (it imports numba).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from core.jit import entry_point, guard_cache, load

guard_cache(__file__, "_kernels.py", "_muscle_kernels.py", "_subject_kernels.py", "_static_opt.py")

from numba import njit  # noqa: E402

from hardware.sim._kernels import rk4_free_steps_kin  # noqa: E402
from hardware.sim._muscle_kernels import arm_update, muscle_step  # noqa: E402
from hardware.sim._subject_kernels import ramp_chunk, track_force  # noqa: E402

Q = 0
DQ = 4
READ_Q = 8
READ_DQ = 12
KIN = 16
FORCE = 34
TAU_TOTAL = 37
OUT_SIZE = 41

#: :func:`rig_period`'s return codes.
OK = 0
BAD_TAU = 1  # a non-finite torque: nothing ran, nothing changed
BAD_FORCE = 2  # the subject's force is not finite: it is in ``out``, the WAM did not step
NEAR_STOP = 3  # the WAM step gave up near a joint stop: ``τ + FᵀJ`` is in ``out``, no step

# Layout of the constants array (:func:`rig_constants`): the period, the RK4 sub-step and
# sub-step count, the integrator parameters' shape, then the end-effector point (3), the EMG
# stamp offsets (N_OFF of them) and the integrator parameters (row-major).
KC_DT = 0
KC_H = 1
KC_SUB = 2
KC_ROWS = 3
KC_COLS = 4
KC_N_OFF = 5
KC_EE = 8


def rig_constants(kpar: np.ndarray, kee: np.ndarray, offsets: np.ndarray, dt: float,
                  substeps: int) -> np.ndarray:
    """One array of what :func:`rig_period` needs that does not change between periods (one
    argument instead of five: numba's call costs per argument)."""
    n_off = offsets.shape[0]
    kc = np.zeros(KC_EE + 3 + n_off + kpar.size)
    kc[KC_DT] = dt
    kc[KC_H] = dt / substeps
    kc[KC_SUB] = substeps
    kc[KC_ROWS], kc[KC_COLS] = kpar.shape
    kc[KC_N_OFF] = n_off
    kc[KC_EE : KC_EE + 3] = kee
    kc[KC_EE + 3 : KC_EE + 3 + n_off] = offsets
    kc[KC_EE + 3 + n_off :] = kpar.ravel()
    return kc


@njit(cache=True, nogil=True)
def rig_period(trk: np.ndarray, hist: np.ndarray, nbuf: np.ndarray, kc: np.ndarray,
               prev: np.ndarray, tau: np.ndarray, out: np.ndarray, chunk: np.ndarray,
               ring: np.ndarray, noise_i: int, h_start: int, h_n: int, t: float, row0: int,
               n_emg: int, tail: int, base: float, view_j: int, view_t: float, view_u: float,
               view_v: float) -> int:
    """One robot period (module docstring) from the state ``prev`` (``out``'s layout: q, dq and
    their kinematics) with the constants ``kc`` (:func:`rig_constants`). With ``row0 >= 0`` the
    period's EMG, rows ``row0 : row0 + n_emg`` of the subject's ``chunk``, is copied into the EMG
    source's ring (``ring``: stamps (cap,) then samples (cap, ch), flat) at ``tail`` (no wrap),
    stamped ``base + offsets[r]`` (``SimEmg.push_from``'s sums). With ``view_j >= 0`` the
    view the subject was last shown, ``(view_t, view_u, view_v)``, is first stored in the view
    history's slot ``view_j`` (and its twin ``view_j + cap``): ``SimSubject.see``'s stores, which
    ``SimRobot`` defers to this call (``h_start``, ``h_n`` already count it); with a non-finite
    torque it is stored all the same (nothing else runs)."""
    if view_j >= 0:
        cap_h = hist.shape[1] // 2
        hist[0, view_j] = view_t
        hist[0, view_j + cap_h] = view_t
        hist[1, view_j] = view_u
        hist[1, view_j + cap_h] = view_u
        hist[2, view_j] = view_v
        hist[2, view_j + cap_h] = view_v
    for j in range(4):
        if not math.isfinite(tau[j]):
            return BAD_TAU
    dt = kc[KC_DT]
    f = out[FORCE:FORCE + 3]
    kin = prev[KIN:KIN + 18]
    track_force(trk, hist, nbuf, noise_i, h_start, h_n, t, dt, kin[0], kin[1], kin[2],
                kin[15], kin[16], kin[17], f)
    n_off = int(kc[KC_N_OFF])
    if row0 >= 0:
        ch = chunk.shape[1]
        cap = ring.shape[0] // (ch + 1)
        offs = kc[KC_EE + 3 : KC_EE + 3 + n_off]
        ring_x = ring[cap:].reshape(cap, ch)
        for r in range(n_emg):
            ring[tail + r] = base + offs[r]
            for c in range(ch):
                ring_x[tail + r, c] = chunk[row0 + r, c]
    if not (math.isfinite(f[0]) and math.isfinite(f[1]) and math.isfinite(f[2])):
        return BAD_FORCE
    p0 = KC_EE + 3 + n_off
    rows = int(kc[KC_ROWS])
    cols = int(kc[KC_COLS])
    kpar = kc[p0 : p0 + rows * cols].reshape(rows, cols)
    qv = out[0:8].reshape(2, 4)
    jac = kin[3:15].reshape(3, 4)
    if not rk4_free_steps_kin(kpar, kc[KC_EE:KC_EE + 3], prev[Q:Q + 4], prev[DQ:DQ + 4], tau, f,
                              jac, kc[KC_H], int(kc[KC_SUB]), qv,
                              out[TAU_TOTAL:TAU_TOTAL + 4], out[KIN:KIN + 18]):
        return NEAR_STOP
    for j in range(8):
        out[READ_Q + j] = out[j]
    return OK


# Layout of the muscle constants (:func:`muscle_constants`): the muscle count n, the rows of the
# moment-arm map, the force-velocity switch, the static optimisation's eps_rel, tol_nm and
# max_iter, the fatigue gains L_D, L_R, the median-frequency drop, the linear-amplitude switch;
# then the map (rows, 12), -1/v_max (n), F_max (n), the fatigue and recovery rates (n each), the
# channel mix (4, n) and the EMG gains (4), row-major.
MC_HEAD = 10


def muscle_constants(map_t: np.ndarray, neg_inv_vmax: np.ndarray, fmax: np.ndarray,
                     use_fv: bool, eps_rel: float, tol_nm: float, max_iter: int,
                     fatigue_rate: np.ndarray, recovery_rate: np.ndarray, ld: float, lr: float,
                     mix: np.ndarray, mdf_drop: float, gains: np.ndarray,
                     linear_amp: bool) -> np.ndarray:
    """One array of :func:`muscle_step`'s arguments that do not change between updates."""
    n = fmax.shape[0]
    head = [n, map_t.shape[0], 1.0 if use_fv else 0.0, eps_rel, tol_nm, max_iter, ld, lr,
            mdf_drop, 1.0 if linear_amp else 0.0]
    parts = [np.array(head, dtype=float), map_t.ravel(), neg_inv_vmax, fmax,
             np.broadcast_to(fatigue_rate, (n,)), np.broadcast_to(recovery_rate, (n,)),
             mix.ravel(), gains]
    return np.ascontiguousarray(np.concatenate([np.asarray(x, dtype=float) for x in parts]))


# :func:`muscle_period`'s return code: bits of the IK's success, the static optimisation's
# feasibility, and whether the update ran (``muscle_step``'s iterations >= 0; else it handed the
# update back and ``res`` is unchanged).
MR_IK_OK = 1
MR_FEASIBLE = 2
MR_RAN = 4


def muscle_results_size(n: int) -> int:
    """Length of :func:`muscle_period`'s results buffer for ``n`` muscles: the activations,
    the fatigue compartments M_R, M_A, M_F (``n`` each), then the channel activations, the
    frequency scale and the EMG ramp's start and change (4 each)."""
    return 4 * n + 16


@njit(cache=True, nogil=True)
def _store_results(res: np.ndarray, fatigue_on: bool, a: np.ndarray, m_r: np.ndarray,
                   m_a: np.ndarray, m_f: np.ndarray, ch: np.ndarray, fsc: np.ndarray,
                   r0: np.ndarray, dr: np.ndarray) -> None:
    # the fatigue compartments and the frequency scale only when fatigue ran: otherwise the
    # subject keeps its own (which may be this buffer's views: they are left as they are)
    n = a.shape[0]
    res[0:n] = a
    if fatigue_on:
        res[n:2 * n] = m_r
        res[2 * n:3 * n] = m_a
        res[3 * n:4 * n] = m_f
        res[4 * n + 4:4 * n + 8] = fsc
    res[4 * n:4 * n + 4] = ch
    res[4 * n + 8:4 * n + 12] = r0
    res[4 * n + 12:4 * n + 16] = dr


@njit(cache=True, nogil=True)
def muscle_period(arm_par: np.ndarray, mc: np.ndarray, st: np.ndarray, force: np.ndarray,
                  lam: np.ndarray, a_prev: np.ndarray, m_r: np.ndarray, m_a: np.ndarray,
                  m_f: np.ndarray, ch_prev: np.ndarray, hx: float, hy: float, hz: float,
                  dt: float, alpha: float, k_act: float, k_deact: float, n_sub: int,
                  fatigue_on: bool, res: np.ndarray) -> int:
    """``arm_update(arm_par, hx, hy, hz, dt, alpha, st, force)`` then ``muscle_step`` of the rows
    ``st[0], st[1], st[3]`` with the constants ``mc``; ``muscle_step``'s result arrays are
    copied into ``res`` (layout: :func:`muscle_results_size`; no new arrays to box for Python,
    which cost more than the copy) after every input was read, so ``res`` may be the inputs'
    buffer. Returns the ``MR_*`` bits."""
    ok = arm_update(arm_par, hx, hy, hz, dt, alpha, st, force)
    n = int(mc[0])
    rows = int(mc[1])
    p = MC_HEAD
    map_t = mc[p : p + rows * 12].reshape(rows, 12)
    p += rows * 12
    niv = mc[p : p + n]
    fmax = mc[p + n : p + 2 * n]
    fr = mc[p + 2 * n : p + 3 * n]
    rr = mc[p + 3 * n : p + 4 * n]
    p += 4 * n
    mix = mc[p : p + 4 * n].reshape(4, n)
    gains = mc[p + 4 * n : p + 4 * n + 4]
    it, feasible, a, m_r2, m_a2, m_f2, ch, fsc, r0, dr = muscle_step(
        st[0], st[1], st[3], map_t, niv, fmax, mc[2] != 0.0, lam, mc[3], mc[4], int(mc[5]),
        a_prev, k_act, k_deact, fatigue_on, m_r, m_a, m_f, fr, rr, mc[6], mc[7], n_sub,
        dt / n_sub, mix, mc[8], gains, mc[9] != 0.0, ch_prev)
    code = MR_IK_OK if ok else 0
    if it >= 0:
        code |= MR_RAN
        if feasible:
            code |= MR_FEASIBLE
        _store_results(res, fatigue_on, a, m_r2, m_a2, m_f2, ch, fsc, r0, dr)
    return code


@njit(cache=True, nogil=True)
def muscle_emg_period(arm_par: np.ndarray, mc: np.ndarray, st: np.ndarray, force: np.ndarray,
                      lam: np.ndarray, a_prev: np.ndarray, m_r: np.ndarray, m_a: np.ndarray,
                      m_f: np.ndarray, ch_prev: np.ndarray, hx: float, hy: float, hz: float,
                      dt: float, alpha: float, k_act: float, k_deact: float, n_sub: int,
                      fatigue_on: bool, buf: np.ndarray, floor: np.ndarray, p: int,
                      chunk: np.ndarray, t0s: np.ndarray, ring: np.ndarray, offs: np.ndarray,
                      t0: float, emg_dt: float, n: int, calls: int, period: float,
                      t_prev: float, t: float, tail: int, base: float, res: np.ndarray) -> int:
    """:func:`muscle_period`, then, when the update ran (``it >= 0``), the EMG of the period
    that follows it: the subject's chunk (``SimSubject._emg_chunk_compiled``: ``ramp_chunk`` of
    the new ramp from the noise block rows ``p :`` of ``buf``/``floor`` into ``chunk`` and
    ``t0s``, the ramp's inverse duration ``1 / (t - t_prev)`` as ``SimSubject`` computes it) and
    the copy of its first ``n`` rows into the EMG source's ring at ``tail`` stamped
    ``base + offs[r]`` (``SimEmg.push_from``'s fast case, as in :func:`rig_period`). Returns
    :func:`muscle_period`'s code (its results in ``res``)."""
    code = muscle_period(arm_par, mc, st, force, lam, a_prev, m_r, m_a, m_f, ch_prev, hx, hy, hz,
                         dt, alpha, k_act, k_deact, n_sub, fatigue_on, res)
    if code & MR_RAN:
        rows = chunk.shape[0]
        k = res.shape[0] - 16  # 4 n: the ramp's start and change follow
        ramp_chunk(t0, emg_dt, n, calls, period, t_prev, 1.0 / (t - t_prev), res[k + 8:k + 12],
                   res[k + 12:k + 16], buf[p : p + rows], floor[p : p + rows], chunk, t0s)
        ch = chunk.shape[1]
        cap = ring.shape[0] // (ch + 1)
        ring_x = ring[cap:].reshape(cap, ch)
        for r in range(n):
            ring[tail + r] = base + offs[r]
            for c in range(ch):
                ring_x[tail + r, c] = chunk[r, c]
    return code


def rig_period_entry() -> Any:
    """:func:`rig_period`'s compiled entry point for the argument types
    ``SimRobot._fused_period`` passes (float64 C-order arrays, 1-D but for the view history and
    the EMG chunk, 2-D; Python ints and floats: those :func:`warm` loads), loaded (or compiled)
    now. Called directly it skips the dispatcher's typing of the 21 arguments and its
    overload look-up (~0.3 µs of the ~1.1 µs call with 17, timeit on the 2-core machine), and
    it never compiles: the caller must pass exactly these types (an array of another dtype,
    layout, dimension or alignment would be read as this one). ``SimRobot`` does: its arrays
    are its own, the subject's and the EMG ring's (made as float64 C-order arrays), and the
    torque array is checked (``SimRobot._kernel_tau``, ``hardware.sim.rig._tau_array``)."""
    v = np.zeros(1)
    m = np.zeros((1, 1))
    return entry_point(rig_period, v, m, v, v, v, v, v, m, v, 0, 0, 0, 0.0, 0, 0, 0, 0.0, -1, 0.0, 0.0, 0.0)


def warm() -> None:
    """Load (or compile, the first time on a machine) every kernel of this module."""
    from hardware.sim import _subject_kernels as sk
    from hardware.sim._kernels import ee_point, integrator_params
    from hardware.wam.model import NOMINAL_Q, WamModel

    model = WamModel()
    par = integrator_params(model.pin_model, np.zeros(4), np.zeros(4), 1.0, True,
                            np.full(4, -10.0), np.full(4, 10.0))
    ee = ee_point(model.pin_model, model.ee_frame_id)
    hist = np.zeros((3, 8))
    hist[0] = np.arange(8) * 0.002
    kc = rig_constants(par, ee, np.arange(1, 6) * 5e-4, 2e-3, 1)
    prev = np.zeros(OUT_SIZE)
    prev[Q : Q + 4] = NOMINAL_Q
    rig_period(np.zeros(sk.SIZE), hist, np.zeros(4), kc, prev, np.zeros(4), np.empty(OUT_SIZE),
               np.zeros((8, 4)), np.zeros(5 * 8), 0, 0, 8, 0.5, 0, 4, 0, 0.0, -1, 0.0, 0.0, 0.0)
    # The subject's muscle update (SimSubject._muscle_fused's two calls), loaded by signature and
    # not run: its arguments are a subject's constants, and building a throwaway subject here
    # cost the RT process and every sweep worker a model they build again for their trial.
    v = np.zeros(4)
    m = np.zeros((4, 4))
    update = (v, v, m, v, v, v, v, v, v, v, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1, True)
    res = np.zeros(16)  # the results buffer (SimSubject._mres)
    load(muscle_period, *update, res)
    # ... and with the next period's EMG into a ring: the noise block, its row, the chunk, the
    # calls' start times, the ring, the stamp offsets, then the chunk's and the ring's scalars
    load(muscle_emg_period, *update, m, m, 0, m, v, v, v, 0.0, 0.0, 0, 0, 0.0, 0.0, 0.0, 0, 0.0, res)
