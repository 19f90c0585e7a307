"""Compiled kernel of the tick's per-sample work in a trial (numba, ``cache=True``).

:func:`trial_block` runs, for the samples of one :meth:`backend.rt.tick.Tick.step` block, what the
tick's per-sample loop does while a trial runs: the cursor ramp and the trajectory
(:class:`backend.control.trajectory.EllipseTrajectory`), :meth:`backend.rt.trial.RunningTrial.sample`
with the paper's objective (:class:`backend.control.objective.Objective` and its output
:class:`backend.control.filters.SosFilter`), the revolution log
(:meth:`backend.control.evidence.RevolutionLog.add`) and the seeker's per-sample step (the classic
:class:`backend.control.esc.ExtremumSeeker`, 1-D, or :class:`backend.control.seekers.model.ModelSeeker`),
the θ rate limiter and the telemetry row. Each is the reference's arithmetic, operation by
operation and in the same order (no fastmath, so no FMA contraction): the rows are bit-identical
(tests/rt/test_tick_kernel.py). The seekers' and the trajectory's per-sample steps are the
functions of :mod:`backend.control._block_kernels` (which also run the control core's block
calls), on this state vector's slots.

It stops, returning the index of the sample it did not run, *before* any sample whose work it does
not cover, so that the tick's Python path runs that sample with the objects' state: the end of the
trial, the objective's once-per-window refresh of its sums, a revolution the log or the model
seeker closes (a row appended, a least-squares update), the seeker's start, the end of the model
seeker's opening sweep (its decision), non-finite activations. The convergence criterion is not in
:func:`trial_block`: it reads the rows' θ̂ afterwards (it does not feed back into the loop), in
:func:`tick_block`'s call after the block, or from the tick in Python.

:func:`robot_law` is the robot cycle's control law; :func:`robot_cycle` the whole cycle after a
good read (end-effector kinematics, P in the display plane, the safety motion check, the law),
whose kinematics are a different formula from Pinocchio's (equal to rounding, docs/kernels.md).

The trial state is one float64 vector, indices below; :mod:`backend.rt.fastpath` packs it from the
Python objects and writes it back. Import this module only when the kernel is about to run.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from core.jit import guard_cache, load

# tick_block compiles in the EMG chain's kernel (numba's cache checks this file only)
guard_cache(__file__, "../control/_kernels.py", "../control/_convergence_run.py", "../control/_block_kernels.py")

from numba import njit  # noqa: E402

from backend.control import _block_kernels as _kb  # noqa: E402
from backend.control._block_kernels import esc_sample as _esc_sample  # noqa: E402
from backend.control._block_kernels import model_sample as _model_sample  # noqa: E402
from backend.control._block_kernels import model_stops as _model_stops  # noqa: E402
from backend.control._block_kernels import objective_sample as _objective_sample  # noqa: E402
from backend.control._block_kernels import trajectory_sample as _trajectory_sample  # noqa: E402
from backend.control._convergence_run import S_CONV, S_SIZE  # noqa: E402
from backend.control._kernels import convergence_run, emg_envelope_checked  # noqa: E402

# ---- indices into the state vector (st) -------------------------------------------------------
# tick
K_K = 0            # EMG samples since start (an integer)
K_TLOOP = 1
K_THETA = 2        # θ shown
K_FLAGS = 3        # tick.flags (the rate-limit bit)
K_LAST_EMG = 4     # safety.last_emg_t
K_RAMP_X = 5
K_RAMP_STOPPED = 6
K_RAMP_RATE = 7
K_PDES = 8         # 2 values
K_PUV = 10         # 2 values (input, per block)
K_BASE_FLAGS = 12  # input, per block
K_DT = 13
K_THETA_LIM = 14
K_TRIAL_ID = 15
K_WROW = 16        # 4 row weights (trial.weights)
# trial
K_T = 20
K_SAMPLES = 21
K_J = 22
K_JF = 23
K_THETA_HAT = 24
K_JSUM = 25
K_JN = 26
K_ESC_HOLD = 27
K_TRACK_SQ = 28
K_TRACK_N = 29
K_CONV_SENT = 30
K_T_END = 31
K_ESC_PENDING = 32
K_ESC_START = 33
K_SEEK_RAW = 34
K_SEEKER = 35      # 0: none yet (θ̂ held), 1: classic, 2: model
# objective
K_SUMS = 36        # 4 values
K_COUNT = 40
K_POS = 41
K_NWIN = 42
K_OW = 43          # 4 objective weights
K_HAS_FILTER = 47
K_NSEC = 48
K_Z = 49           # 2 per section, up to MAX_SECTIONS
MAX_SECTIONS = 4
K_COEF = 57        # 5 per section (b0, b1, b2, a1, a2), up to MAX_SECTIONS
# revolution log
K_HAS_REVLOG = 77
K_RL_N = 78
K_RL_C = 79
K_RL_S = 80
K_RL_NREV = 81
# trajectory
K_PHASE = 82
K_HAS_TLAST = 83
K_TLAST = 84
K_TA = 85
K_TB = 86
K_MORPH_LEFT = 87
K_MORPH_TOTAL = 88
K_MORPH_A0 = 89
K_MORPH_B0 = 90
K_ELL_A = 91
K_ELL_B = 92
K_OMEGA = 93
# row layout
K_COL_RP = 94      # first column of q, dq, τ
K_N_RP = 95        # joints
K_COL_FLAGS = 96
K_WIDTH = 97
K_RATE_BIT = 98    # core.telemetry.SafetyFlag.THETA_RATE_LIMITED
K_HOLD_BIT = 99    # core.telemetry.SafetyFlag.ESC_HOLD
# seeker state from here
K_S = 100
# classic (ExtremumSeeker, 1-D)
C_N, C_FRESH, C_HOLDING, C_HP, C_YPREV, C_TH, C_XI, C_DPREV, C_THETA = range(100, 109)
C_HPC, C_HPG, C_LPC, C_LPG, C_NWARM, C_WRAP, C_A, C_W, C_PHI, C_KDT, C_MAXSTEP, C_LO, C_HI, C_DT = range(109, 123)
# model (ModelSeeker)
M_T, M_HOLDING, M_BN, M_BC2, M_BS2, M_BC4, M_BS4, M_THETA_HAT, M_SWEEP, M_AMP, M_PHASE = range(100, 111)
M_TARGET, M_AMP_TARGET, M_REVS, M_SWEEP_TOTAL, M_SWEEP_STEP, M_ASTEP, M_DPHASE, M_MAXSTEP, M_NREV, M_DT = range(111, 121)
# the convergence criterion in tick_block (after the block's rows)
K_CONV_ON = 123    # 1: tick_block runs the criterion (the trial has a seeker, the detector's state is arrays)
K_CONV_ARM = 124   # the criterion's arming time (RunningTrial._conv_arm_s)
K_CONV_R = 125     # convergence_run's result, when tick_block returns it flagged (CONV_NOTE)
STATE_SIZE = 128
# the seekers' and the trajectory's slots follow backend.control._block_kernels' relative layout
# (its per-sample functions run on them with C_N, M_T and K_PHASE as the base)
assert (C_HPC - C_N, C_DT - C_N, C_THETA - C_N) == (_kb.E_HPC, _kb.E_DT, _kb.E_THETA)
assert (M_TARGET - M_T, M_REVS - M_T, M_DT - M_T, M_PHASE - M_T) == (_kb.M_TARGET, _kb.M_REVS, _kb.M_DT, _kb.M_PHASE)
assert (K_OMEGA - K_PHASE, K_MORPH_B0 - K_PHASE) == (_kb.T_OMEGA, _kb.T_B0)
assert (K_COUNT - K_SUMS, K_NWIN - K_SUMS, K_OW - K_SUMS, K_HAS_FILTER - K_SUMS, K_NSEC - K_SUMS, K_Z - K_SUMS,
        K_COEF - K_SUMS, MAX_SECTIONS) == (_kb.O_COUNT, _kb.O_NWIN, _kb.O_W, _kb.O_HAS_FILTER, _kb.O_NSEC, _kb.O_Z,
                                           _kb.O_COEF, _kb.O_MAX_SECTIONS)
#: added to tick_block's count when the criterion declared convergence or its rings must grow
#: (st[K_CONV_R]: the row of the declaration, or -2 - the row that did not fit)
CONV_NOTE = 1024

_PI = math.pi
_HALF_PI = 0.5 * math.pi


@njit(cache=True, nogil=True)
def trial_block(st: np.ndarray, buf: np.ndarray, rows: np.ndarray, emg: np.ndarray, act: np.ndarray,
                qdt: np.ndarray, j0: int) -> int:
    """Samples ``j0..`` of the block (``rows.shape[0]`` of them; ``emg``/``act`` the block's raw
    EMG and activations, all valid; ``qdt`` the robot's part of the row, q, dq and τ in one
    vector: the tick's three arrays are views of it). Returns
    the index of the first sample not run (``rows.shape[0]`` when all were)."""
    n_blk = rows.shape[0]
    dt = st[K_DT]
    nwin = int(st[K_NWIN])
    seeker = int(st[K_SEEKER])
    has_revlog = st[K_HAS_REVLOG] != 0.0
    rl_nrev = st[K_RL_NREV]
    col_rp = int(st[K_COL_RP])
    n_rp = int(st[K_N_RP])
    col_flags = int(st[K_COL_FLAGS])
    width = int(st[K_WIDTH])
    theta_lim = st[K_THETA_LIM]
    for j in range(j0, n_blk):
        # ---- stop before a sample this kernel does not cover (nothing mutated yet)
        t = st[K_T] + dt
        if t >= st[K_T_END]:
            return j
        x0 = act[j, 0]
        x1 = act[j, 1]
        x2 = act[j, 2]
        x3 = act[j, 3]
        if not math.isfinite(x0 + x1 + x2 + x3):
            return j
        pos = int(st[K_POS])
        if pos + 1 == nwin:
            return j  # the objective's refresh of its sums
        count = st[K_COUNT]
        count_after = count + 1.0 if count < nwin else count
        full_after = count_after >= nwin
        if has_revlog and full_after and st[K_RL_N] + 1.0 >= rl_nrev:
            return j
        if seeker == 0 and st[K_ESC_PENDING] != 0.0 and t >= st[K_ESC_START] and full_after:
            return j  # the seeker starts at this sample
        if seeker == 2 and _model_stops(st, M_T, 0.0):
            return j  # the model's update at a revolution's end, or the sweep's end with a decision (J is finite here)

        # ---- the tick's sample
        k = st[K_K] + 1.0
        st[K_K] = k
        t_loop = k * dt
        st[K_TLOOP] = t_loop
        st[K_LAST_EMG] = t_loop
        flags = int(st[K_BASE_FLAGS])
        theta = st[K_THETA]

        # cursor ramp (running) and trajectory step
        rx = st[K_RAMP_X]
        if rx >= 1.0:
            adv = dt
        else:
            v = rx + st[K_RAMP_RATE]
            rx = v if v < 1.0 else 1.0
            if rx > 0.0:
                st[K_RAMP_X] = rx
                st[K_RAMP_STOPPED] = 0.0
                adv = dt * rx * rx * (3.0 - 2.0 * rx)
            else:
                st[K_RAMP_STOPPED] = 1.0
                adv = 0.0
        if rx >= 1.0 or rx > 0.0:
            # EllipseTrajectory.step (backend.control._block_kernels.trajectory_sample, on the K_PHASE.. slots)
            pd0, pd1 = _trajectory_sample(st, K_PHASE, adv, theta)
            st[K_PDES] = pd0
            st[K_PDES + 1] = pd1

        # ---- RunningTrial.sample
        st[K_T] = t
        st[K_SAMPLES] += 1.0
        # Objective.step (backend.control._block_kernels.objective_sample, on the K_SUMS.. slots)
        jv, jf = _objective_sample(st, K_SUMS, buf, pos, x0, x1, x2, x3, count_after)
        st[K_J] = jv
        st[K_JF] = jf
        theta_hat = st[K_THETA_HAT]
        if full_after:
            st[K_JSUM] += jv
            st[K_JN] += 1.0
            if has_revlog:  # RevolutionLog.add (the closing sample is excluded above)
                st[K_RL_C] += math.cos(2.0 * theta)
                st[K_RL_S] += math.sin(2.0 * theta)
                st[K_RL_N] += 1.0
        holding = False
        if seeker == 0:
            theta_cmd = theta_hat
        elif seeker == 1:
            # ExtremumSeeker.step (backend.control._block_kernels.esc_sample, on the C_* slots)
            theta_cmd = _esc_sample(st, C_N, jv if st[K_SEEK_RAW] != 0.0 else jf)
            theta_hat = st[C_TH]
            holding = st[C_HOLDING] != 0.0
        else:
            # ModelSeeker.step under the θ shown (_block_kernels.model_sample, on the M_* slots)
            theta_cmd = _model_sample(st, M_T, jv if st[K_SEEK_RAW] != 0.0 else jf, theta)
            theta_hat = st[M_THETA_HAT]
            holding = st[M_HOLDING] != 0.0
        st[K_THETA_HAT] = theta_hat

        # ---- θ rate limiter (backend.control.motion.limit_theta)
        diff = theta_cmd - theta
        diff -= _PI * round(diff / _PI)
        if diff > theta_lim:
            diff = theta_lim
            rate_flag = 1
        elif diff < -theta_lim:
            diff = -theta_lim
            rate_flag = 1
        else:
            rate_flag = 0
        theta += diff
        if theta > _HALF_PI:
            theta -= _PI
        elif theta <= -_HALF_PI:
            theta += _PI
        st[K_THETA] = theta
        flags_rate = rate_flag * int(st[K_RATE_BIT])
        st[K_FLAGS] = float(flags_rate)
        flags |= flags_rate
        if seeker != 0 and holding:
            flags |= int(st[K_HOLD_BIT])
            st[K_ESC_HOLD] += 1.0
        p_uv0 = st[K_PUV]
        p_uv1 = st[K_PUV + 1]
        p_des0 = st[K_PDES]
        p_des1 = st[K_PDES + 1]
        if j == 0:
            ex = p_uv0 - p_des0
            ey = p_uv1 - p_des1
            st[K_TRACK_SQ] += ex * ex + ey * ey
            st[K_TRACK_N] += 1.0

        # ---- the row
        r = rows[j]
        r[0] = t
        r[1] = emg[j, 0]
        r[2] = emg[j, 1]
        r[3] = emg[j, 2]
        r[4] = emg[j, 3]
        r[5] = x0
        r[6] = x1
        r[7] = x2
        r[8] = x3
        r[9] = jv
        r[10] = jf
        r[11] = theta
        r[12] = theta_hat
        r[13] = p_uv0
        r[14] = p_uv1
        r[15] = p_des0
        r[16] = p_des1
        for i in range(3 * n_rp):
            r[col_rp + i] = qdt[i]
        c = col_flags
        r[c] = float(flags)
        r[c + 1] = st[K_TRIAL_ID]
        r[c + 2] = st[K_CONV_SENT]
        r[c + 3] = st[K_WROW]
        r[c + 4] = st[K_WROW + 1]
        r[c + 5] = st[K_WROW + 2]
        r[c + 6] = st[K_WROW + 3]
        for i in range(c + 7, width):
            r[i] = math.nan
    return n_blk


@njit(cache=True, nogil=True)
def tick_block(emg: np.ndarray, act: np.ndarray, lim: float, bp_k: np.ndarray, bp_zi: np.ndarray,
               lp_k: np.ndarray, lp_zi: np.ndarray, norm_k: np.ndarray, flags: int, st: np.ndarray,
               buf: np.ndarray, rows: np.ndarray, qdt: np.ndarray, det_st: np.ndarray,
               det_ring: np.ndarray, p_uv0: float, p_uv1: float, base_flags: int) -> int:
    """The tick's block in one call: the EMG chain with its saturation check
    (``backend.control._kernels.emg_envelope_checked``: the block's activations into ``act``),
    then :func:`trial_block` from the first sample, then (with ``st[K_CONV_ON]``) the
    convergence criterion on the rows it wrote (``convergence_run`` on the detector's state
    ``det_st``, ``det_ring``: what ``Tick._kernel_after`` does in Python, the same calls on the
    same rows). Returns -1, nothing changed, when a sample is out of ``±lim`` (or NaN): the
    tick's Python check then handles the block; else what :func:`trial_block` returns (the
    activations of the whole block are in ``act`` either way), plus CONV_NOTE when the
    criterion has something for the tick to do (see K_CONV_R). ``p_uv0, p_uv1, base_flags``: the
    block's inputs st[K_PUV:K_PUV+2], st[K_BASE_FLAGS] (scalars cost the call less than writes
    into ``st`` from Python)."""
    if not emg_envelope_checked(emg, act, lim, bp_k, bp_zi, lp_k, lp_zi, norm_k, flags):
        return -1
    st[K_PUV] = p_uv0
    st[K_PUV + 1] = p_uv1
    st[K_BASE_FLAGS] = base_flags
    n = trial_block(st, buf, rows, emg, act, qdt, 0)
    if n > 0 and st[K_CONV_ON] != 0.0 and st[K_T] >= st[K_CONV_ARM] and det_st[S_CONV] == 0.0:
        # the first sample at t >= the arming time (the rows' trial time)
        arm = st[K_CONV_ARM]
        i0 = 0
        while i0 < n and rows[i0, 0] < arm:
            i0 += 1
        r = convergence_run(det_st, det_ring, rows, i0, n, 0, 12)  # 12: theta_hat_rad's column
        if r != -1:
            st[K_CONV_R] = r
            return n + CONV_NOTE
    return n


def direct_entry(dispatcher: Any, args: tuple[Any, ...]) -> Any:
    """The compiled function of ``dispatcher`` for exactly the numba types of ``args``
    (``Dispatcher.get_overload``), which a call reaches without the dispatcher's type resolution
    of every argument: with a dozen array arguments that resolution is about half of a call's
    cost. ``dispatcher`` itself when no such signature is compiled (or loaded) yet or numba does
    not give it. The compiled function converts its arguments as those types without checking
    them: call it only with arguments of the very types of ``args`` (the same arrays, or arrays
    made the same way; floats where ``args`` had floats, ints where it had ints)."""
    try:
        sig = tuple(dispatcher.typeof_pyval(a) for a in args)
        fn = dispatcher.get_overload(sig)
    except Exception:  # noqa: BLE001 (not compiled for these types, or another numba: the dispatcher)
        return dispatcher
    return fn if callable(fn) else dispatcher


def warm() -> None:
    """Load (or compile, the first time on a machine) the kernels."""
    warm_robot()
    warm_cycle()
    st = np.zeros(STATE_SIZE)
    st[K_DT] = 5e-4
    st[K_T_END] = -1.0  # stops at once: loads the code without running a sample
    trial_block(st, np.zeros((4, 4)), np.zeros((1, 40)), np.zeros((1, 4)), np.zeros((1, 4)), np.zeros(12), 0)
    # the EMG chain's argument types as EmgChain builds them: band-pass and low-pass coefficients
    # (sections, 7) and states (sections, 2, channels), normalisation (3, channels), int flags
    k = np.zeros((1, 7))
    zi = np.zeros((1, 2, 4))
    tick_block(np.zeros((1, 4)), np.empty((1, 4)), 1.0, k, zi, k, zi.copy(), np.zeros((3, 4)), 0, st,
               np.zeros((4, 4)), np.zeros((1, 40)), np.zeros(12), np.zeros(S_SIZE), np.zeros((4, 4)), 0.0, 0.0, 0)


# ---- the robot cycle's interaction and control law --------------------------------------------
# robot state vector (rs): in and out
R_FADE_VALUE, R_FADE_RATE, R_FADE_ACTIVE, R_IWORK, R_IFORCE_MAX, R_IP0, R_IP1, R_FU, R_FV = range(9)
R_PU, R_PV, R_PDES0, R_PDES1, R_SAT, R_USE_FADE = range(9, 15)
R_SIZE = 15
# law and controller constants (rp): kind 0 none, 1 resist, 2 assist
P_N, P_KIND, P_DAMPING, P_STIFFNESS, P_CAP, P_FAR, P_HARD_CAP = range(7)
P_U = 7   # 3 values
P_V = 10  # 3 values
P_KP = 13  # then kd, qd, lim: n values each


@njit(cache=True, nogil=True)
def robot_law(rs: np.ndarray, rp: np.ndarray, q: np.ndarray, dq: np.ndarray, g: np.ndarray,
              jac: np.ndarray, tau: np.ndarray) -> bool:
    """One robot cycle's torques, not in the safe state and without assistance: with
    ``rs[R_USE_FADE]`` the exercise's interaction (:meth:`backend.rt.tick.Tick._interaction_cycle`:
    the fade, the law :meth:`backend.control.robot.InteractionLaw.force`, the work and peak force,
    ``Jᵀ F`` through :meth:`backend.control.robot.PdGravityController.compute_with_torque`),
    otherwise the posture law alone (:meth:`~backend.control.robot.PdGravityController.compute_into`).
    ``g`` = g(q); ``jac`` the (3, n) linear Jacobian (unused without the fade). Writes the state
    into ``rs``, the torques into ``tau`` and returns True; returns False, changing nothing, when
    a torque is not finite (the reference's general path then runs)."""
    n = int(rp[P_N])
    k_kd = P_KP + n
    k_qd = P_KP + 2 * n
    k_lim = P_KP + 3 * n
    # the posture law (compute_into), unsaturated base torques kept
    base = np.empty(n)
    taus = np.empty(n)
    sat = False
    for i in range(n):
        t = rp[P_KP + i] * (rp[k_qd + i] - q[i]) - rp[k_kd + i] * dq[i] + g[i]
        if not math.isfinite(t):
            return False
        base[i] = t
        li = rp[k_lim + i]
        if t > li:
            t = li
            sat = True
        elif t < -li:
            t = -li
            sat = True
        taus[i] = t
    if rs[R_USE_FADE] == 0.0:
        for i in range(n):
            tau[i] = taus[i]
        rs[R_SAT] = 1.0 if sat else 0.0
        return True
    # InteractionFade.step
    fade_active = rs[R_FADE_ACTIVE]
    rate = rs[R_FADE_RATE]
    f = rs[R_FADE_VALUE] + rate
    if f >= 1.0:
        f = 1.0
        rate = 0.0
    elif f <= 0.0:
        f = 0.0
        rate = 0.0
        fade_active = 0.0
    gain = f * f * (3.0 - 2.0 * f)
    vx = jac[0, 0] * dq[0]
    vy = jac[1, 0] * dq[0]
    vz = jac[2, 0] * dq[0]
    for i in range(1, n):
        d = dq[i]
        vx += jac[0, i] * d
        vy += jac[1, i] * d
        vz += jac[2, i] * d
    ux = rp[P_U]
    uy = rp[P_U + 1]
    uz = rp[P_U + 2]
    wx = rp[P_V]
    wy = rp[P_V + 1]
    wz = rp[P_V + 2]
    vu = vx * ux + vy * uy + vz * uz
    vv = vx * wx + vy * wy + vz * wz
    pu = rs[R_PU]
    pv = rs[R_PV]
    iwork = rs[R_IWORK]
    fu0 = rs[R_FU]
    fv0 = rs[R_FV]
    if fu0 != 0.0 or fv0 != 0.0:
        iwork += fu0 * (pu - rs[R_IP0]) + fv0 * (pv - rs[R_IP1])
    # InteractionLaw.force
    kind = rp[P_KIND]
    fu = 0.0
    fv = 0.0
    fade = gain
    if fade > 0.0 and kind != 0.0:
        live = True
        if kind == 1.0:
            fu = -rp[P_DAMPING] * vu
            fv = -rp[P_DAMPING] * vv
        else:
            eu = rs[R_PDES0] - pu
            ev = rs[R_PDES1] - pv
            dist = math.sqrt(eu * eu + ev * ev)
            far = rp[P_FAR]
            if dist >= 2.0 * far:
                live = False
            else:
                if dist > far:
                    fade *= (2.0 * far - dist) / far
                k = rp[P_STIFFNESS]
                fu = k * eu
                fv = k * ev
                mag = k * dist
                if mag > rp[P_CAP]:
                    r = rp[P_CAP] / mag
                    fu *= r
                    fv *= r
        if live:
            fu *= fade
            fv *= fade
            mag = math.sqrt(fu * fu + fv * fv)
            if mag > rp[P_HARD_CAP]:
                r = rp[P_HARD_CAP] / mag
                fu *= r
                fv *= r
        else:
            fu = 0.0
            fv = 0.0
    iforce_max = rs[R_IFORCE_MAX]
    if fu == 0.0 and fv == 0.0:
        fu_out = 0.0
        fv_out = 0.0
        sat_out = sat
    else:
        fx = fu * ux + fv * wx
        fy = fu * uy + fv * wy
        fz = fu * uz + fv * wz
        # compute_with_torque: ex = Jᵀ F, one scale so that no joint leaves its limit
        scale = 1.0
        for i in range(n):
            e = jac[0, i] * fx + jac[1, i] * fy + jac[2, i] * fz
            if e == 0.0 or not math.isfinite(e):
                if not math.isfinite(e):
                    scale = 0.0
                continue
            b = base[i]  # = the saturated τ where nothing saturated
            li = rp[k_lim + i]
            ab = b if b >= 0.0 else -b
            room = li if li > ab else ab
            s_i = (room - b) / e if e > 0.0 else (-room - b) / e
            if s_i < scale:
                scale = s_i if s_i > 0.0 else 0.0
        sat_out = False
        for i in range(n):
            e = jac[0, i] * fx + jac[1, i] * fy + jac[2, i] * fz
            t = base[i] + scale * e
            li = rp[k_lim + i]
            if t > li:
                t = li
                sat_out = True
            elif t < -li:
                t = -li
                sat_out = True
            taus[i] = t
        fu_out = fu * scale
        fv_out = fv * scale
        m = math.sqrt(fu_out * fu_out + fv_out * fv_out)
        if m > iforce_max:
            iforce_max = m
    # commit
    rs[R_FADE_VALUE] = f
    rs[R_FADE_RATE] = rate
    rs[R_FADE_ACTIVE] = fade_active
    rs[R_IWORK] = iwork
    rs[R_IP0] = pu
    rs[R_IP1] = pv
    rs[R_FU] = fu_out
    rs[R_FV] = fv_out
    rs[R_IFORCE_MAX] = iforce_max
    rs[R_SAT] = 1.0 if sat_out else 0.0
    for i in range(n):
        tau[i] = taus[i]
    return True


def warm_robot() -> None:
    rs = np.zeros(R_SIZE)
    rp = np.zeros(P_KP + 16)
    rp[P_N] = 4
    robot_law(rs, rp, np.zeros(4), np.zeros(4), np.zeros(4), np.zeros((3, 4)), np.zeros(4))


# ---- the robot cycle: kinematics, display-plane projection, the safety motion check, the law ---
# constants (cp): joints, plane centre c, u, v, normal n (3 each), workspace radius², depth limit,
# the end-effector point in the last joint's frame (3), the joints' velocity limits (n), then per
# joint its placement in the parent's frame: R (9, row-major), p (3); then the gravity vector (3)
# and per joint its body's mass and centre of mass in the joint's frame (4)
Y_N = 0
Y_C = 1
Y_U = 4
Y_V = 7
Y_NRM = 10
Y_R2 = 13
Y_DEPTH = 14
Y_EE = 15
Y_DQLIM = 18
# outputs (co): p_uv (2), depth, the end-effector position (3), and after CYCLE_DONE the law's
# saturation flag and whether the fade is active (rs[R_SAT], rs[R_FADE_ACTIVE]: one read of co
# gives the tick all it reads after a cycle)
O_PU, O_PV, O_DEPTH, O_PX, O_PY, O_PZ, O_SAT, O_FADE = range(8)
O_SIZE = 8
# robot_cycle's return codes
CYCLE_DONE = 0      # torques in tau, law state in rs
CYCLE_TRIP = 1      # the motion check trips (SafetySupervisor.check_motion decides the same)
CYCLE_LAW = 2       # a torque is not finite: nothing changed, the reference's law runs


@njit(cache=True, nogil=True, inline="always")
def _kinematics(cp: np.ndarray, q: np.ndarray, jac: np.ndarray, wk: np.ndarray, co: np.ndarray) -> None:
    """End-effector position (into ``co[O_PX:]``) and linear Jacobian (world-aligned, into
    ``jac``) of the revolute-z serial chain in ``cp``: hardware.sim._kernels.ee_kinematics'
    arithmetic (joint placement R_i·Rz(q_i), p_i onto the parent's pose; ``J_i = z_i × (p − o_i)``),
    without allocating (``wk``: 12 n scratch values)."""
    n = int(cp[Y_N])
    k_ch = Y_DQLIM + n
    for i in range(n):
        c = math.cos(q[i])
        s = math.sin(q[i])
        b = k_ch + 12 * i
        # world rotation of joint i in wk[12 i : 12 i + 9], origin in wk[12 i + 9 : 12 i + 12]
        w = 12 * i
        if i == 0:
            for r in range(3):
                p0 = cp[b + 3 * r]
                p1 = cp[b + 3 * r + 1]
                wk[w + 3 * r] = p0 * c + p1 * s
                wk[w + 3 * r + 1] = -p0 * s + p1 * c
                wk[w + 3 * r + 2] = cp[b + 3 * r + 2]
                wk[w + 9 + r] = cp[b + 9 + r]
        else:
            pw = w - 12
            l00 = cp[b] * c + cp[b + 1] * s
            l01 = -cp[b] * s + cp[b + 1] * c
            l02 = cp[b + 2]
            l10 = cp[b + 3] * c + cp[b + 4] * s
            l11 = -cp[b + 3] * s + cp[b + 4] * c
            l12 = cp[b + 5]
            l20 = cp[b + 6] * c + cp[b + 7] * s
            l21 = -cp[b + 6] * s + cp[b + 7] * c
            l22 = cp[b + 8]
            for r in range(3):
                r0 = wk[pw + 3 * r]
                r1 = wk[pw + 3 * r + 1]
                r2 = wk[pw + 3 * r + 2]
                wk[w + 9 + r] = wk[pw + 9 + r] + r0 * cp[b + 9] + r1 * cp[b + 10] + r2 * cp[b + 11]
                wk[w + 3 * r] = r0 * l00 + r1 * l10 + r2 * l20
                wk[w + 3 * r + 1] = r0 * l01 + r1 * l11 + r2 * l21
                wk[w + 3 * r + 2] = r0 * l02 + r1 * l12 + r2 * l22
    w = 12 * (n - 1)
    for r in range(3):
        co[O_PX + r] = (wk[w + 9 + r] + wk[w + 3 * r] * cp[Y_EE] + wk[w + 3 * r + 1] * cp[Y_EE + 1]
                        + wk[w + 3 * r + 2] * cp[Y_EE + 2])
    px = co[O_PX]
    py = co[O_PY]
    pz = co[O_PZ]
    for i in range(n):
        w = 12 * i
        zx = wk[w + 2]
        zy = wk[w + 5]
        zz = wk[w + 8]
        dx = px - wk[w + 9]
        dy = py - wk[w + 10]
        dz = pz - wk[w + 11]
        jac[0, i] = zy * dz - zz * dy
        jac[1, i] = zz * dx - zx * dz
        jac[2, i] = zx * dy - zy * dx


@njit(cache=True, nogil=True, inline="always")
def _gravity(cp: np.ndarray, wk: np.ndarray, g: np.ndarray) -> None:
    """The generalized gravity torques (what holds the arm still; Pinocchio's
    ``computeGeneralizedGravity`` of the chain in ``cp``) at the joint frames :func:`_kinematics`
    left in ``wk``: ``g_i = -z_i · ((S_i - M_i o_i) × g)`` with ``M_i``, ``S_i`` the mass and the
    first mass moment of the bodies from joint i to the tip (summed from the tip)."""
    n = int(cp[Y_N])
    k = Y_DQLIM + 13 * n
    gx = cp[k]
    gy = cp[k + 1]
    gz = cp[k + 2]
    m_sum = 0.0
    sx = 0.0
    sy = 0.0
    sz = 0.0
    for i in range(n - 1, -1, -1):
        w = 12 * i
        b = k + 3 + 4 * i
        m = cp[b]
        lx = cp[b + 1]
        ly = cp[b + 2]
        lz = cp[b + 3]
        ox = wk[w + 9]
        oy = wk[w + 10]
        oz = wk[w + 11]
        # the body's centre of mass in the world: o_i + R_i · lever
        cx = ox + wk[w] * lx + wk[w + 1] * ly + wk[w + 2] * lz
        cy = oy + wk[w + 3] * lx + wk[w + 4] * ly + wk[w + 5] * lz
        cz = oz + wk[w + 6] * lx + wk[w + 7] * ly + wk[w + 8] * lz
        m_sum += m
        sx += m * cx
        sy += m * cy
        sz += m * cz
        rx = sx - m_sum * ox
        ry = sy - m_sum * oy
        rz = sz - m_sum * oz
        # z_i · (r × g)
        g[i] = -(wk[w + 2] * (ry * gz - rz * gy) + wk[w + 5] * (rz * gx - rx * gz)
                 + wk[w + 8] * (rx * gy - ry * gx))


@njit(cache=True, nogil=True)
def robot_cycle(rs: np.ndarray, rp: np.ndarray, cp: np.ndarray, q: np.ndarray, dq: np.ndarray,
                g: np.ndarray, jac: np.ndarray, wk: np.ndarray, co: np.ndarray, tau: np.ndarray) -> int:
    """One robot cycle after a good read, not in the safe state, without assistance
    (:meth:`backend.rt.tick.Tick._robot_cycle`): the end-effector position and Jacobian
    (:func:`_kinematics`), P in the display plane and the depth off it (into ``co``), the motion
    check of :meth:`backend.rt.safety.SafetySupervisor.check_motion` (the same comparisons on the
    same values: it returns CYCLE_TRIP, the law not run, exactly when that method trips on
    ``dq`` and ``co``'s p_uv and depth), then :func:`robot_law` (``rs[R_PU:R_PV+1]`` set here
    from this cycle's P when the fade runs) with the gravity torques ``g``, or, when ``g`` is
    empty, with the chain's own (:func:`_gravity`, into ``wk[12 n:13 n]``). Returns CYCLE_DONE
    (``co[O_SAT]``, ``co[O_FADE]`` then the law's saturation flag and the fade's activity),
    CYCLE_TRIP or CYCLE_LAW."""
    n = int(cp[Y_N])
    _kinematics(cp, q, jac, wk, co)
    dx = co[O_PX] - cp[Y_C]
    dy = co[O_PY] - cp[Y_C + 1]
    dz = co[O_PZ] - cp[Y_C + 2]
    pu = dx * cp[Y_U] + dy * cp[Y_U + 1] + dz * cp[Y_U + 2]
    pv = dx * cp[Y_V] + dy * cp[Y_V + 1] + dz * cp[Y_V + 2]
    depth = dx * cp[Y_NRM] + dy * cp[Y_NRM + 1] + dz * cp[Y_NRM + 2]
    co[O_PU] = pu
    co[O_PV] = pv
    co[O_DEPTH] = depth
    # SafetySupervisor.check_motion's tests, in its order
    for i in range(n):
        v = dq[i]
        if abs(v) > cp[Y_DQLIM + i] or not math.isfinite(v):
            return CYCLE_TRIP
    r2 = pu * pu + pv * pv
    if not (math.isfinite(r2) and math.isfinite(depth)):
        return CYCLE_TRIP
    if r2 > cp[Y_R2] or abs(depth) > cp[Y_DEPTH]:
        return CYCLE_TRIP
    if rs[R_USE_FADE] != 0.0:
        rs[R_PU] = pu
        rs[R_PV] = pv
    if g.shape[0] == 0:
        gg = wk[12 * n:13 * n]
        _gravity(cp, wk, gg)
        if not robot_law(rs, rp, q, dq, gg, jac, tau):
            return CYCLE_LAW
    elif not robot_law(rs, rp, q, dq, g, jac, tau):
        return CYCLE_LAW
    co[O_SAT] = rs[R_SAT]
    co[O_FADE] = rs[R_FADE_ACTIVE]
    return CYCLE_DONE


# robot_cycle_packed's modes: what it sets in the law state before the cycle
PACK_NONE = 0      # nothing: the tick packed the whole state (Tick._law_pack)
PACK_TARGET = 1    # the fade runs on the state the last cycle left: only P_des (and the flags) set here
PACK_NO_FADE = 2   # the posture law alone


@njit(cache=True, nogil=True, inline="always")
def _apply_pack(rs: np.ndarray, mode: int, pdes0: float, pdes1: float) -> None:
    # what the tick's _law_pack would have set in the law state for ``mode`` (PACK_*): with
    # PACK_TARGET the fade's flags and the target, with PACK_NO_FADE the posture law alone
    if mode == PACK_TARGET:
        rs[R_FADE_ACTIVE] = 1.0
        rs[R_PDES0] = pdes0
        rs[R_PDES1] = pdes1
        rs[R_USE_FADE] = 1.0
    elif mode == PACK_NO_FADE:
        rs[R_USE_FADE] = 0.0


@njit(cache=True, nogil=True)
def robot_cycle_packed(cyc: np.ndarray, rp: np.ndarray, cp: np.ndarray, qdt: np.ndarray, g: np.ndarray,
                       jac: np.ndarray, mode: int, pdes0: float, pdes1: float) -> int:
    """:func:`robot_cycle` on the tick's packed vectors, in fewer arguments (each array argument
    costs the call ~60 ns): ``cyc`` holds the law state (R_SIZE), the outputs (O_SIZE) and the
    kinematics scratch (13 n) in that order, ``jac`` is a (3, n) view of ``cyc`` too (after the
    outputs), ``qdt`` holds q, dq and τ. ``mode`` (PACK_*) sets what the tick's ``_law_pack``
    would have set in the state vector: with PACK_TARGET the fade's flags and the target
    ``pdes0, pdes1``, with PACK_NO_FADE the posture law alone."""
    n = int(cp[Y_N])
    rs = cyc[0:R_SIZE]
    co = cyc[R_SIZE:R_SIZE + O_SIZE]
    k_wk = R_SIZE + O_SIZE + 3 * n
    wk = cyc[k_wk:k_wk + 13 * n]
    _apply_pack(rs, mode, pdes0, pdes1)
    return robot_cycle(rs, rp, cp, qdt[0:n], qdt[n:2 * n], g, jac, wk, co, qdt[2 * n:3 * n])


def cycle_rp_size(n: int) -> int:
    """The robot law's constants' length for ``n`` joints (robot_law's ``rp``)."""
    return P_KP + 4 * n


def cycle_cp_size(n: int) -> int:
    """:func:`cycle_params`' length for ``n`` joints."""
    return Y_DQLIM + 17 * n + 3


@njit(cache=True, nogil=True)
def robot_cycle_own(cyc: np.ndarray, qdt: np.ndarray, mode: int, pdes0: float, pdes1: float) -> int:
    """:func:`robot_cycle_packed` with the chain's own gravity and the constants in ``cyc`` too,
    in two array arguments instead of six (each costs the call ~60 ns): ``cyc`` holds the law
    state (R_SIZE), the outputs (O_SIZE), the Jacobian (3 n), the kinematics scratch (13 n), the
    law's constants ``rp`` (:func:`cycle_rp_size`) and the cycle's (:func:`cycle_cp_size`) in
    that order; ``n`` is ``qdt``'s length / 3 (q, dq and τ)."""
    n = qdt.shape[0] // 3
    k_jac = R_SIZE + O_SIZE
    k_wk = k_jac + 3 * n
    k_rp = k_wk + 13 * n
    k_cp = k_rp + P_KP + 4 * n
    rs = cyc[0:R_SIZE]
    co = cyc[R_SIZE:k_jac]
    jac = cyc[k_jac:k_wk].reshape((3, n))
    wk = cyc[k_wk:k_rp]
    rp = cyc[k_rp:k_cp]
    cp = cyc[k_cp:k_cp + Y_DQLIM + 17 * n + 3]
    _apply_pack(rs, mode, pdes0, pdes1)
    # an empty g (a view, nothing allocated): robot_cycle computes the chain's gravity
    return robot_cycle(rs, rp, cp, qdt[0:n], qdt[n:2 * n], wk[0:0], jac, wk, co, qdt[2 * n:3 * n])


def cycle_params(pin_model: object, frame_id: int, center: np.ndarray, u: np.ndarray, v: np.ndarray,
                 normal: np.ndarray, radius2: float, depth_max: float, dq_lim: list[float]) -> np.ndarray:
    """:func:`robot_cycle`'s constants from a Pinocchio model of revolute-z joints in a serial
    chain with the end-effector frame on the last joint (raises ValueError otherwise)."""
    pm: object = pin_model
    n = pm.njoints - 1  # type: ignore[attr-defined]
    if list(pm.parents)[1:] != list(range(n)):  # type: ignore[attr-defined]
        raise ValueError("robot_cycle needs a serial chain")
    for i in range(1, n + 1):
        if pm.joints[i].shortname() != "JointModelRZ":  # type: ignore[attr-defined]
            raise ValueError(f"joint {i} is not revolute-z")
    frame = pm.frames[frame_id]  # type: ignore[attr-defined]
    parent = frame.parentJoint if hasattr(frame, "parentJoint") else frame.parent
    if parent != n or len(dq_lim) != n:
        raise ValueError("robot_cycle needs the end-effector on the last joint, one limit per joint")
    out = [float(n), *np.asarray(center, float).tolist(), *np.asarray(u, float).tolist(),
           *np.asarray(v, float).tolist(), *np.asarray(normal, float).tolist(), float(radius2),
           float(depth_max), *np.asarray(frame.placement.translation, float).tolist(), *dq_lim]
    for i in range(1, n + 1):
        pl = pm.jointPlacements[i]  # type: ignore[attr-defined]
        out += np.asarray(pl.rotation, float).ravel().tolist()
        out += np.asarray(pl.translation, float).tolist()
    out += np.asarray(pm.gravity.linear, float).tolist()  # type: ignore[attr-defined]
    for i in range(1, n + 1):
        inertia = pm.inertias[i]  # type: ignore[attr-defined]
        out += [float(inertia.mass), *np.asarray(inertia.lever, float).tolist()]
    return np.array(out)


def warm_cycle() -> None:
    rs = np.zeros(R_SIZE)
    rp = np.zeros(P_KP + 16)
    rp[P_N] = 4
    cp = np.zeros(Y_DQLIM + 4 + 48 + 3 + 16)
    cp[Y_N] = 4
    for g in (np.zeros(4), np.zeros(0)):
        robot_cycle(rs, rp, cp, np.zeros(4), np.zeros(4), g, np.zeros((3, 4)), np.zeros(52),
                    np.zeros(O_SIZE), np.zeros(4))
        cyc = np.zeros(R_SIZE + O_SIZE + 16 * 4)
        jac = cyc[R_SIZE + O_SIZE:R_SIZE + O_SIZE + 12].reshape(3, 4)
        for mode in (PACK_NONE, PACK_TARGET):
            robot_cycle_packed(cyc, rp, cp, np.zeros(12), g, jac, mode, 0.0, 0.0)
    # loaded, not run (its argument types: the tick's vectors, an int and two floats)
    load(robot_cycle_own, np.zeros(R_SIZE + O_SIZE + 16 * 4 + cycle_rp_size(4) + cycle_cp_size(4)), np.zeros(12),
         PACK_NONE, 0.0, 0.0)
