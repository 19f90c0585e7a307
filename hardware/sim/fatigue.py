"""Three-compartment muscle fatigue (Xia & Frey-Law 2008, *J. Biomech.* 41:3046), vectorised over
muscles.

Each muscle's motor-unit pool is split into resting ``M_R``, active ``M_A`` and fatigued
``M_F`` fractions (``M_R + M_A + M_F = 1``)::

    dM_A/dt =  C(t) − F·M_A
    dM_R/dt = −C(t) + R·M_F
    dM_F/dt =  F·M_A − R·M_F

The controller ``C(t)`` recruits resting units until the active pool meets the target load
``TL`` (fraction of the fresh maximal force):

* ``M_A < TL`` and ``M_R > TL − M_A``: ``C = L_D·(TL − M_A)``,
* ``M_A < TL`` and ``M_R ≤ TL − M_A``: ``C = L_D·M_R`` (not enough resting units left),
* ``M_A ≥ TL``: ``C = L_R·(TL − M_A)`` (relax the surplus).

Rates (s⁻¹): ``F = 0.00825``, ``R = 0.00076`` (shoulder-like values after Frey-Law
et al. 2012 and Looft et al. 2018), ``L_D = L_R = 10`` (Xia & Frey-Law 2008). The residual capacity
``RC = 1 − M_F`` is the most force the muscle can now give (fraction of fresh MVC); the subject
model divides the required force by it, so the neural drive, and with it the EMG amplitude, for
the same force grows as the muscle fatigues. Fatigue persists until :meth:`reset`; with
``enabled = False`` the state is frozen (used to measure steady-state landscapes).

Integration: explicit Euler with sub-steps so that ``L·h ≤ 0.5`` (the controller is the only
fast term; ``F`` and ``R`` are ~1e-2 s⁻¹), which keeps the fractions in [0, 1] and their sum at 1.
"""

from __future__ import annotations

import math

import numpy as np

from core import jit
from core.errors import ConfigurationError

__all__ = ["FatigueError", "ThreeCompartmentFatigue"]


class FatigueError(ConfigurationError, ValueError):
    """Bad fatigue-model parameters or inputs."""


class ThreeCompartmentFatigue:
    """The three-compartment model for ``n`` muscles.

    Parameters (s⁻¹): ``fatigue_rate`` F, ``recovery_rate`` R, ``develop_gain`` L_D,
    ``relax_gain`` L_R; scalars or one per muscle.
    """

    def __init__(
        self,
        n: int,
        fatigue_rate: float | np.ndarray = 0.00825,
        recovery_rate: float | np.ndarray = 0.00076,
        develop_gain: float = 10.0,
        relax_gain: float = 10.0,
    ) -> None:
        if not (isinstance(n, int) and n >= 1):
            raise FatigueError(f"n must be a positive integer, got {n!r}")
        self.n = n
        self.fatigue_rate = self._rate(fatigue_rate, "fatigue_rate")
        self.recovery_rate = self._rate(recovery_rate, "recovery_rate")
        for name, v in (("develop_gain", develop_gain), ("relax_gain", relax_gain)):
            if not (isinstance(v, int | float) and 0.0 < v <= 1000.0):
                raise FatigueError(f"{name} must be a number in (0, 1000] s⁻¹, got {v!r}")
        self.develop_gain = float(develop_gain)
        self.relax_gain = float(relax_gain)
        self._h_max = 0.5 / max(self.develop_gain, self.relax_gain)
        self.enabled = True
        self.m_r = np.ones(n)
        self.m_a = np.zeros(n)
        self.m_f = np.zeros(n)

    def _rate(self, v: float | np.ndarray, name: str) -> np.ndarray:
        try:
            arr = np.broadcast_to(np.asarray(v, dtype=float), (self.n,)).copy()
        except ValueError as exc:
            raise FatigueError(
                f"{name} must be one value or {self.n} values (s⁻¹), got {v!r}"
            ) from exc
        if not (np.isfinite(arr).all() and (arr >= 0.0).all() and (arr <= 1.0).all()):
            raise FatigueError(
                f"{name} must be in [0, 1] s⁻¹ (one value or one per muscle), got {v!r}"
            )
        return arr

    def reset(self) -> None:
        """Fully rested: ``M_R = 1``, ``M_A = M_F = 0``."""
        self.m_r[:] = 1.0
        self.m_a[:] = 0.0
        self.m_f[:] = 0.0

    @property
    def residual_capacity(self) -> np.ndarray:
        """``1 − M_F`` (n,): the fraction of the fresh maximal force still available."""
        return 1.0 - self.m_f

    def step(self, target_load: np.ndarray, dt_s: float) -> None:
        """Advance ``dt_s`` with target loads ``TL`` (n,) in [0, 1] (fraction of fresh MVC).
        Does nothing while :attr:`enabled` is False."""
        if not self.enabled or dt_s <= 0.0:
            return
        n_sub = max(1, math.ceil(dt_s / self._h_max))
        h = dt_s / n_sub
        if jit.ENABLED:
            from hardware.sim._kernels import fatigue_step

            tl = jit.kernel_array(target_load)
            if tl.shape != (self.n,):
                tl = np.ascontiguousarray(np.broadcast_to(tl, (self.n,)))
            self.m_r, self.m_a, self.m_f = fatigue_step(
                tl, self.m_r, self.m_a, self.m_f,
                self.fatigue_rate, self.recovery_rate, self.develop_gain, self.relax_gain, n_sub, h)
            return
        tl = np.minimum(np.maximum(target_load, 0.0), 1.0)
        f, r = self.fatigue_rate, self.recovery_rate
        ld, lr = self.develop_gain, self.relax_gain
        m_r, m_a, m_f = self.m_r, self.m_a, self.m_f
        for k in range(n_sub):
            gap = tl - m_a
            if ld == lr:
                # M_R >= 0, so min(gap, M_R) is the gap itself whenever gap <= 0: one branch.
                c = np.minimum(gap, m_r)
                c *= ld
            else:
                c = np.where(gap > 0.0, ld * np.minimum(gap, m_r), lr * gap)
            fa = f * m_a
            rf = r * m_f
            m_a = m_a + h * (c - fa)
            if k + 1 < n_sub:  # the last sub-step's M_R is replaced by 1 − M_A − M_F below
                m_r = m_r + h * (rf - c)
            m_f = m_f + h * (fa - rf)
        # Guard the simplex against rounding over long runs.
        m_a = np.minimum(np.maximum(m_a, 0.0), 1.0)
        m_f = np.minimum(np.maximum(m_f, 0.0), 1.0)
        self.m_a, self.m_f = m_a, m_f
        self.m_r = np.maximum(1.0 - m_a - m_f, 0.0)

    def rest(self, duration_s: float) -> None:
        """Recover at rest for ``duration_s`` (no load): active units relax at once and the
        fatigued pool decays as ``M_F(t) = M_F(0)·exp(−R t)`` (exact)."""
        if not (isinstance(duration_s, int | float) and duration_s >= 0.0):
            raise FatigueError(f"duration_s must be a number >= 0 s, got {duration_s!r}")
        if not self.enabled:
            return
        self.m_f = self.m_f * np.exp(-self.recovery_rate * float(duration_s))
        self.m_a = np.zeros(self.n)
        self.m_r = 1.0 - self.m_f

    def state(self) -> dict[str, list[float]]:
        """Plain-Python copy of the compartments and the residual capacity."""
        return {
            "M_R": self.m_r.tolist(),
            "M_A": self.m_a.tolist(),
            "M_F": self.m_f.tolist(),
            "residual_capacity": self.residual_capacity.tolist(),
        }
