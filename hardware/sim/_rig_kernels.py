"""The simulated rig's robot period as one compiled call (numba, ``cache=True``).

- :func:`rig_period`: what ``SimRobot.write`` runs per 2 ms period with the built-in subject and
  the kernels on: the torque's finiteness check, the subject's hand force
  (:func:`hardware.sim._subject_kernels.track_force`, from the hand position and velocity the
  previous compiled step left in ``kin``), then the WAM step with ``τ + FᵀJ`` and the new state's
  end-effector kinematics (:func:`hardware.sim._kernels.rk4_free_steps_kin`), plus a second copy
  of the new joint state for ``SimRobot.read``, and, when the subject's EMG chunk holds the
  period's samples, their copy into the EMG source's ring with their stamps
  (``SimSubject.emg`` serving the chunk, then ``SimEmg.push_from``). The same kernels in the same order as the two
  calls it replaces (``SimSubject._track_compiled``, ``SimWam.step_rig``): bit-identical.

Layout of ``out`` (:data:`OUT_SIZE`): ``q`` 0:4, ``dq`` 4:8, the read copy ``q`` 8:12, ``dq``
12:16, the kinematics ``kin`` 16:34 (``[p, J row-major, J·dq]``), the force 34:37, ``τ + FᵀJ``
37:41. Every slice is a view the rig hands out (the new state's arrays, the force), so ``out`` is
a fresh array per period and never written again.

numba's cache checks this file only: after editing ``_kernels.py`` or ``_subject_kernels.py``,
the functions they give this module are recompiled when this file's cache is cleared (touch it or
remove ``__pycache__/_rig_kernels*``).

Import this module only when a kernel is about to run (it imports numba).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hardware.sim._kernels import rk4_free_steps_kin
from hardware.sim._subject_kernels import track_force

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


@njit(cache=True, nogil=True)
def rig_period(trk: np.ndarray, hist: np.ndarray, nbuf: np.ndarray, noise_i: int, h_start: int,
               h_n: int, t: float, dt: float, kpar: np.ndarray, kee: np.ndarray,
               q: np.ndarray, dq: np.ndarray, kin: np.ndarray, tau: np.ndarray, h: float,
               substeps: int, out: np.ndarray, chunk: np.ndarray, row0: int, n_emg: int,
               ring_t: np.ndarray, ring_x: np.ndarray, tail: int, base: float,
               offsets: np.ndarray) -> int:
    """One robot period (module docstring); ``kin`` the kinematics of ``(q, dq)``. With
    ``row0 >= 0`` the period's EMG, rows ``row0 : row0 + n_emg`` of the subject's ``chunk``, is
    copied into the EMG source's ring at ``tail`` (no wrap), stamped ``base + offsets[r]``
    (``SimEmg.push_from``'s sums)."""
    for j in range(4):
        if not math.isfinite(tau[j]):
            return BAD_TAU
    f = out[FORCE:FORCE + 3]
    track_force(trk, hist, nbuf, noise_i, h_start, h_n, t, dt, kin[0], kin[1], kin[2],
                kin[15], kin[16], kin[17], f)
    if row0 >= 0:
        for r in range(n_emg):
            ring_t[tail + r] = base + offsets[r]
            for c in range(ring_x.shape[1]):
                ring_x[tail + r, c] = chunk[row0 + r, c]
    if not (math.isfinite(f[0]) and math.isfinite(f[1]) and math.isfinite(f[2])):
        return BAD_FORCE
    qv = out[0:8].reshape(2, 4)
    jac = kin[3:15].reshape(3, 4)
    if not rk4_free_steps_kin(kpar, kee, q, dq, tau, f, jac, h, substeps, qv,
                              out[TAU_TOTAL:TAU_TOTAL + 4], out[KIN:KIN + 18]):
        return NEAR_STOP
    for j in range(8):
        out[READ_Q + j] = out[j]
    return OK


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
    rig_period(np.zeros(sk.SIZE), hist, np.zeros(4), 0, 0, 8, 0.5, 0.002, par, ee,
               np.array(NOMINAL_Q, dtype=float), np.zeros(4), np.zeros(18), np.zeros(4), 1e-3, 1,
               np.empty(OUT_SIZE), np.zeros((8, 4)), 0, 4, np.zeros(8), np.zeros((8, 4)), 0, 0.0,
               np.arange(5) * 5e-4)
