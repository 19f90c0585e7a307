"""The tick's compiled path in a trial: which trials it covers, and its state.

:class:`TrialKernel` holds the float vector the kernel :func:`backend.rt._kernels.trial_block`
works on, packed once from the Python objects (the tick, the running trial, its objective and
output filter, revolution log, trajectory and seeker) when the plan is built. After every block
it runs, what the loop reads between steps is written back (the tick's θ, cursor and clock, the
trajectory); the rest (the tick's flags, EMG time stamp and cursor ramp, the trial's time, J, J_f
and θ̂, the objective's window sums and filter, the revolution log, the seeker's internals, the
trial's statistics) is written back by :meth:`TrialKernel.flush`, which the tick calls before
anything else reads or changes them: the Python path, a command, the end of a trial, the tick's
``run``/``objective``/``esc``/``t_trial``/``J``/``J_f``/``theta_hat``/``status`` properties. While a
plan lives only the kernel changes that state; the tick flushes and drops the plan whenever
anything else may (a sample run by the Python path, a command, a new trial or seeker).

Covered (:func:`supports`): the paper's objective (:class:`backend.control.objective.Objective`,
exactly that class, output filter of at most ``MAX_SECTIONS`` sections or none), and no seeker yet,
the classic ESC (1-D) or the model seeker (exactly those classes), no probe, at most 4 EMG
channels in the row layout the kernel writes. Anything else (another objective or seeker from
the registries, a subclass, a probe) runs on the Python path, unchanged.

Import this module only when the kernel is about to run (it imports numba).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from backend.control._convergence_run import S_SIZE
from backend.control.convergence import ConvergenceDetector
from backend.control.esc import ExtremumSeeker
from backend.control.objective import Objective
from backend.control.seekers.classic import ClassicSeeker
from backend.control.seekers.model import ModelSeeker
from backend.rt import _kernels as kn
from core.telemetry import FIELDS, SafetyFlag

__all__ = ["TrialKernel", "supports"]

# tick_block's detector arguments when the criterion is not in its call (their types, not used)
_NO_DET_ST = np.zeros(S_SIZE)
_NO_DET_RING = np.zeros((4, 1))
_CONV_NOTE = kn.CONV_NOTE

assert (kn.K_K, kn.K_TLOOP, kn.K_THETA, kn.K_FLAGS, kn.K_LAST_EMG, kn.K_RAMP_X, kn.K_RAMP_STOPPED,
        kn.K_PDES) == (0, 1, 2, 3, 4, 5, 6, 8)
assert (kn.K_SAMPLES, kn.K_J, kn.K_JF, kn.K_THETA_HAT) == (kn.K_T + 1, kn.K_T + 2, kn.K_T + 3, kn.K_T + 4)
assert tuple(range(kn.K_PHASE + 1, kn.K_PHASE + 6)) == (
    kn.K_HAS_TLAST, kn.K_TLAST, kn.K_TA, kn.K_TB, kn.K_MORPH_LEFT)
# the kernel writes the row's first fields at fixed columns
assert FIELDS["t_s"].start == 0 and FIELDS["emg_v"].start == 1 and FIELDS["act_v"].start == 5
assert FIELDS["J"].start == 9 and FIELDS["theta_hat_rad"].start == 12 and FIELDS["p_des_m"].start == 15
assert FIELDS["q_rad"].start == 17


def supports(run: Any) -> bool:
    """True when the kernel covers this running trial's objective and seeker (see the module doc)."""
    if run.probe is not None:
        return False
    obj = run.objective
    if type(obj) is not Objective:
        return False
    flt = obj._filter
    if flt is not None and (flt._n_channels != 1 or flt._n_sections > kn.MAX_SECTIONS or not flt._initialised):
        return False
    esc = run.esc
    if esc is None:
        return True
    if type(esc) is ClassicSeeker:
        return type(esc.esc) is ExtremumSeeker and not esc.esc._vec
    return type(esc) is ModelSeeker


class TrialKernel:
    """The kernel's state for one running trial and seeker (see the module docstring)."""

    def __init__(self, tick: Any, run: Any) -> None:
        self.run = run
        self.esc = esc = run.esc
        self.tick = tick
        st: list[Any] = [0.0] * kn.STATE_SIZE  # filled as a list, one array at the end (cheaper)
        # tick
        st[kn.K_K] = tick.k
        st[kn.K_TLOOP] = tick.t_loop
        st[kn.K_THETA] = tick.theta
        st[kn.K_FLAGS] = tick.flags
        st[kn.K_LAST_EMG] = tick.safety.last_emg_t
        ramp = tick._ramp
        st[kn.K_RAMP_X] = ramp.x
        st[kn.K_RAMP_STOPPED] = 1.0 if ramp.stopped else 0.0
        st[kn.K_RAMP_RATE] = ramp.rate
        st[kn.K_PDES:kn.K_PDES + 2] = tick._p_des_l
        st[kn.K_DT] = tick.dt
        st[kn.K_THETA_LIM] = tick._theta_step_max
        cfg = run.cfg
        st[kn.K_TRIAL_ID] = cfg.trial_id
        st[kn.K_WROW:kn.K_WROW + 4] = cfg.weights
        # trial
        st[kn.K_T] = run.t
        st[kn.K_SAMPLES] = run.samples
        st[kn.K_J] = run.J
        st[kn.K_JF] = run.J_f
        st[kn.K_THETA_HAT] = run.theta_hat
        st[kn.K_JSUM] = run.j_sum
        st[kn.K_JN] = run.j_n
        st[kn.K_ESC_HOLD] = run.esc_hold
        st[kn.K_TRACK_SQ] = run.track_sq
        st[kn.K_TRACK_N] = run.track_n
        st[kn.K_CONV_SENT] = 1.0 if run.converged_sent else 0.0
        st[kn.K_T_END] = cfg.max_duration_s - 0.5 * tick.dt
        st[kn.K_ESC_PENDING] = 1.0 if run._esc_pending else 0.0
        st[kn.K_ESC_START] = run._esc_start_s
        st[kn.K_SEEK_RAW] = 1.0 if run._seek_raw else 0.0
        # objective
        obj = run.objective
        self.obj = obj
        self.buf = obj._buf
        st[kn.K_SUMS:kn.K_SUMS + 4] = obj._sums
        st[kn.K_COUNT] = obj._count
        st[kn.K_POS] = obj._pos
        st[kn.K_NWIN] = obj._n
        st[kn.K_OW:kn.K_OW + 4] = obj._wl
        flt = obj._filter
        self.flt = flt
        if flt is not None:
            if not flt._list_live:
                flt._sync_to_list()
            nsec = flt._n_sections
            st[kn.K_HAS_FILTER] = 1.0
            st[kn.K_NSEC] = nsec
            st[kn.K_Z:kn.K_Z + 2 * nsec] = flt._z
            st[kn.K_COEF:kn.K_COEF + 5 * nsec] = [c for sec in flt._coefs for c in sec]
            self._z_hi = kn.K_Z + 2 * nsec
        # revolution log
        rl = run.revlog
        self.revlog = rl
        if rl is not None:
            st[kn.K_HAS_REVLOG] = 1.0
            st[kn.K_RL_N] = rl._n
            st[kn.K_RL_C] = rl._c
            st[kn.K_RL_S] = rl._s
            st[kn.K_RL_NREV] = rl._n_rev
        # trajectory
        tr = tick._trajectory  # (the tick's property would flush: the plan it had is dropped already)
        self.traj = tr
        st[kn.K_PHASE] = tr.phase_rad
        st[kn.K_HAS_TLAST] = 0.0 if tr._theta_last is None else 1.0
        st[kn.K_TLAST] = 0.0 if tr._theta_last is None else tr._theta_last
        st[kn.K_TA] = tr._a
        st[kn.K_TB] = tr._b
        st[kn.K_MORPH_LEFT] = tr._morph_left
        if tr._morph_left > 0.0:
            st[kn.K_MORPH_TOTAL] = tr._morph_total
            st[kn.K_MORPH_A0], st[kn.K_MORPH_B0] = tr._morph_from
        st[kn.K_ELL_A] = tr.ellipse.semi_major_m
        st[kn.K_ELL_B] = tr.ellipse.semi_minor_m
        st[kn.K_OMEGA] = tr._omega
        # row layout
        lay = tick.layout
        st[kn.K_COL_RP] = lay.fields["q_rad"].start
        st[kn.K_N_RP] = tick.n_joints
        st[kn.K_COL_FLAGS] = lay.fields["flags"].start
        st[kn.K_WIDTH] = lay.width
        st[kn.K_RATE_BIT] = int(SafetyFlag.THETA_RATE_LIMITED)
        st[kn.K_HOLD_BIT] = int(SafetyFlag.ESC_HOLD)
        # the convergence criterion in the one-call block (Tick._kernel_after's, the same calls on
        # the same rows) when the seeker runs and the detector is the array-state one; the tick
        # runs it otherwise (conv_in_kernel False)
        det = run.detector
        self.det = det
        self.conv_in_kernel = (esc is not None and type(det) is ConvergenceDetector
                               and type(det._st) is np.ndarray and type(det._ring) is np.ndarray)
        if self.conv_in_kernel:
            st[kn.K_CONV_ON] = 1.0
            st[kn.K_CONV_ARM] = run._conv_arm_s
            self._det_st = det._st
        else:
            self._det_st = _NO_DET_ST
        # seeker
        if esc is None:
            st[kn.K_SEEKER] = 0.0
            self._unpack_seeker = self._unpack_none
        elif type(esc) is ClassicSeeker:
            e = esc.esc
            self.e = e
            st[kn.K_SEEKER] = 1.0
            st[kn.C_N:kn.C_THETA + 1] = (e._n, 1.0 if e._fresh else 0.0, 1.0 if e._holding else 0.0, e._hp,
                                         e._y_prev, e._th, e._xi, e._d_prev, e._theta)
            st[kn.C_HPC:kn.C_DT + 1] = (e._hp_c, e._hp_g, e._lp_c, e._lp_g, e._n_warm, 1.0 if e._wrap else 0.0,
                                        e._a, e._w, e._phi, e._kdt, e._max_step, e._lo, e._hi, e._dt)
            self._unpack_seeker = self._unpack_classic
        else:
            m = esc
            st[kn.K_SEEKER] = 2.0
            st[kn.M_T:kn.M_PHASE + 1] = (m._t, 1.0 if m._holding else 0.0, m._bn, m._bc2, m._bs2, m._bc4, m._bs4,
                                         m._theta_hat, m._sweep, m._amp, m._phase)
            st[kn.M_TARGET:kn.M_DT + 1] = (m._target, m._amp_target, m._revs, m._sweep_total, m._sweep_step,
                                           m._a_step, m._dphase, m._max_step, m._n_rev, m._dt)
            self._unpack_seeker = self._unpack_model
        assert len(st) == kn.STATE_SIZE
        self.st = np.array(st, dtype=np.float64)
        # the write-back's runs of the state vector, as views made once (the vector is never replaced)
        self._st_tick = self.st[:10]
        self._st_pdes = self.st[kn.K_PDES:kn.K_PDES + 2]  # the cursor, of which tick.p_des is a copy
        # run_fused's arguments after the chain's that are the same arrays for the plan's life:
        # its state, the objective's window, the tick's rows and q/dq/τ, the detector's state
        self._tail = (self.st, self.buf, tick.rows, tick._qdt, self._det_st)
        self._ramp = ramp
        self._kernel = kn.trial_block
        self._fused = kn.tick_block
        self._morphing = tr._morph_left > 0.0
        self.dirty = False  # the objects lack state only the kernel holds (flush writes it back)
        #: EmgChain.block_args() as the tick last got it for this plan (None: ask again); the tick
        #: forgets it before it calls the chain any other way
        self.chain_args: tuple[Any, ...] | None = None

    def run_block(self, rows: np.ndarray, samples: np.ndarray, env: np.ndarray, p_uv: list[float],
                  base_flags: int, qdt: np.ndarray) -> int:
        """Run the block's samples from the first; returns how many ran (the Python path runs
        the rest). The objects hold the kernel's state on return. ``qdt``: the tick's q, dq and τ
        (one vector, of which its three arrays are views). The convergence criterion is left to
        the tick (Tick._kernel_after)."""
        st = self.st
        st[kn.K_PUV] = p_uv[0]
        st[kn.K_PUV + 1] = p_uv[1]
        st[kn.K_BASE_FLAGS] = base_flags
        n = self._kernel(st, self.buf, rows, samples, env, qdt, 0)
        if n:
            self._unpack()
            self.dirty = True
        return n

    def run_fused(self, samples: np.ndarray, env: np.ndarray, lim: float, chain_args: tuple[Any, ...],
                  p_uv: list[float], base_flags: int) -> int:
        """:meth:`run_block` with the EMG chain in the same compiled call
        (``backend.rt._kernels.tick_block``: the envelopes into ``env``, ``chain_args`` from
        ``EmgChain.block_args``) and, with :attr:`conv_in_kernel`, the convergence criterion on
        the rows (a declaration, or rings to grow, handed to ``Tick._kernel_note``); -1, nothing
        changed, when a sample is out of ``±lim``. The rows and q/dq/τ are the tick's."""
        st = self.st
        p0, p1 = p_uv
        ring = self.det._ring if self.conv_in_kernel else _NO_DET_RING
        # tick_block's compiled function for these argument types (kn.direct_entry), kept by the
        # tick with the chain's arguments it was found for: every other argument is of one type
        # for the tick's life (its own arrays, the detector's, a 2-D float64 C block from
        # kernel_array and np.empty, Python floats and ints); the dispatcher until it is found
        tick = self.tick
        fn_args = tick._fused_direct
        if fn_args[1] is chain_args and samples.ndim == 2:
            n = fn_args[0](samples, env, lim, *chain_args, *self._tail, ring, p0, p1, base_flags)
        else:
            args = (samples, env, lim, *chain_args, *self._tail, ring, p0, p1, base_flags)
            n = self._fused(*args)
            if samples.ndim == 2:
                # found only from floats and an int where later calls may bring either (the
                # compiled function takes an int for a float, not the other way round)
                ok = type(p0) is float and type(p1) is float and type(base_flags) is int and type(lim) is float
                tick._fused_direct = (kn.direct_entry(self._fused, args) if ok else self._fused, chain_args)
        if n > 0:
            self._unpack()
            self.dirty = True
            if n >= _CONV_NOTE:
                n -= _CONV_NOTE
                self.tick._kernel_note(self.run, self, n, int(st[kn.K_CONV_R]))
        return n

    def trial_time(self) -> float:
        """The trial's time after the last block the kernel ran (``run.t`` once flushed)."""
        return self.st.item(kn.K_T)

    def converged(self) -> None:
        """The criterion was met (the tick runs it after the kernel): later rows say so."""
        self.st[kn.K_CONV_SENT] = 1.0

    # ------------------------------------------------------------------ write back
    def _unpack(self) -> None:
        # What the loop reads between blocks: the tick's clock, θ and cursor. The tick's flags,
        # the EMG time stamp, the cursor ramp, the trajectory and the trial's t, J, J_f and θ̂ are
        # written back by flush (the tick flushes before anything reads them: its trajectory,
        # t_trial/J/J_f/theta_hat/status properties, the Python path, commands, the trial's end).
        # A contiguous index run unpacked in one assignment (order asserted at import).
        tick = self.tick
        k, tick.t_loop, tick.theta, _, _, _, _, _, p0, p1 = self._st_tick.tolist()
        tick.k = int(k)
        tick._p_des_l = [p0, p1]
        # tick.p_des, a new array, is made from the cursor slots when read (Tick.p_des: the
        # display may keep the one it is given); only the next block changes them, and unpacks
        tick._p_des = None
        tick._p_des_src = self._st_pdes

    def flush(self) -> None:
        """Write the rest of the kernel's state back (see the module docstring)."""
        self.dirty = False
        v = self.st.tolist()
        tick = self.tick
        tick.flags = int(v[kn.K_FLAGS])
        tick.safety.last_emg_t = v[kn.K_LAST_EMG]
        ramp = self._ramp
        ramp.x = v[kn.K_RAMP_X]
        ramp.stopped = v[kn.K_RAMP_STOPPED] != 0.0
        tr = self.traj
        tr.phase_rad = v[kn.K_PHASE]
        if v[kn.K_HAS_TLAST] != 0.0:
            tr._theta_last = v[kn.K_TLAST]
        if self._morphing:
            morph_left = v[kn.K_MORPH_LEFT]
            tr._a = v[kn.K_TA]
            tr._b = v[kn.K_TB]
            tr._morph_left = morph_left
            self._morphing = morph_left > 0.0
        run = self.run
        run.t = v[kn.K_T]
        run.J = v[kn.K_J]
        run.J_f = v[kn.K_JF]
        run.theta_hat = v[kn.K_THETA_HAT]
        run.samples = int(v[kn.K_SAMPLES])
        run.j_sum = v[kn.K_JSUM]
        run.j_n = int(v[kn.K_JN])
        run.esc_hold = int(v[kn.K_ESC_HOLD])
        run.track_sq = v[kn.K_TRACK_SQ]
        run.track_n = int(v[kn.K_TRACK_N])
        obj = self.obj
        obj._sums = v[kn.K_SUMS:kn.K_SUMS + 4]
        obj._count = int(v[kn.K_COUNT])
        obj._pos = int(v[kn.K_POS])
        if self.flt is not None:
            self.flt._z = v[kn.K_Z:self._z_hi]
        rl = self.revlog
        if rl is not None:
            rl._n = int(v[kn.K_RL_N])
            rl._c = v[kn.K_RL_C]
            rl._s = v[kn.K_RL_S]
        self._unpack_seeker(v)

    def _unpack_none(self, v: list[float]) -> None:
        pass

    def _unpack_classic(self, v: list[float]) -> None:
        e = self.e
        e._n = int(v[kn.C_N])
        e._fresh = v[kn.C_FRESH] != 0.0
        e._holding = v[kn.C_HOLDING] != 0.0
        e._hp = v[kn.C_HP]
        e._y_prev = v[kn.C_YPREV]
        e._th = v[kn.C_TH]
        e._xi = v[kn.C_XI]
        e._d_prev = v[kn.C_DPREV]
        e._theta = v[kn.C_THETA]

    def _unpack_model(self, v: list[float]) -> None:
        m = self.esc
        m._t = v[kn.M_T]
        m._holding = v[kn.M_HOLDING] != 0.0
        m._bn = int(v[kn.M_BN])
        m._bc2 = v[kn.M_BC2]
        m._bs2 = v[kn.M_BS2]
        m._bc4 = v[kn.M_BC4]
        m._bs4 = v[kn.M_BS4]
        m._theta_hat = v[kn.M_THETA_HAT]
        m._sweep = v[kn.M_SWEEP]
        m._amp = v[kn.M_AMP]
        m._phase = v[kn.M_PHASE]
