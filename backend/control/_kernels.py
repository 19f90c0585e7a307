"""Compiled kernels for the control blocks (numba, ``cache=True``), beside their references.

- :func:`emg_envelope` is :meth:`backend.control.emg.EmgChain.process` (band-pass -> |x| ->
  low-pass, optional MVC normalisation) on a whole block in one call. Each SOS section is the
  transposed direct form II biquad of :meth:`backend.control.filters.SosFilter.step_values`,
  evaluated sample by sample with the same operations in the same order (numba does not contract
  to FMA without fastmath), so it is bit-identical to the per-sample path; the block reference
  (state-space matrices) differs from both by rounding only (see tests/control/test_kernels.py).

Import this module only when a kernel is about to run (it imports numba).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from backend.control._convergence_run import S_CAP, S_SIZE
from backend.control._convergence_run import run_samples as _run_samples

#: flag bits of :func:`emg_envelope`
HAS_BP, BP_INIT, RECTIFY, HAS_LP, LP_INIT, HAS_NORM = 1, 2, 4, 8, 16, 32


def filter_params(sos: np.ndarray, zi_unit: np.ndarray) -> np.ndarray:
    """One filter's constants for :func:`emg_envelope`: rows ``[b0, b1, b2, a1, a2, u0, u1]``
    per section (``u`` the state for a constant unit input)."""
    return np.ascontiguousarray(np.column_stack([sos[:, 0:3], sos[:, 4:6], zi_unit]))


@njit(cache=True, nogil=True)
def _section_pass(k: np.ndarray, zi: np.ndarray, ch: int, x: float, init: bool) -> float:
    if init:
        for s in range(k.shape[0]):
            zi[s, 0, ch] = k[s, 5] * x
            zi[s, 1, ch] = k[s, 6] * x
    for s in range(k.shape[0]):
        y = k[s, 0] * x + zi[s, 0, ch]
        zi[s, 0, ch] = k[s, 1] * x - k[s, 3] * y + zi[s, 1, ch]
        zi[s, 1, ch] = k[s, 2] * x - k[s, 4] * y
        x = y
    return x


@njit(cache=True, nogil=True)
def emg_envelope(x: np.ndarray, out: np.ndarray, bp_k: np.ndarray, bp_zi: np.ndarray,
                 lp_k: np.ndarray, lp_zi: np.ndarray, norm_k: np.ndarray, flags: int) -> None:
    """Raw EMG ``x`` (n, n_channels) volts -> envelopes in ``out``; filter states in place.

    ``bp_k``/``lp_k`` from :func:`filter_params`, ``bp_zi``/``lp_zi`` the filters' states
    (n_sections, 2, n_channels); ``norm_k`` rows rest_v, 1/(mvc_v - rest_v), clip_max per
    channel; ``flags`` the bits above (``*_INIT``: that filter takes its steady state from its
    first input, the chain's start-up).
    """
    n, nch = x.shape
    has_bp = (flags & HAS_BP) != 0
    has_lp = (flags & HAS_LP) != 0
    rectify = (flags & RECTIFY) != 0
    has_norm = (flags & HAS_NORM) != 0
    for i in range(n):
        bp_init = i == 0 and (flags & BP_INIT) != 0
        lp_init = i == 0 and (flags & LP_INIT) != 0
        for ch in range(nch):
            v = x[i, ch]
            if has_bp:
                v = _section_pass(bp_k, bp_zi, ch, v, bp_init)
            if rectify and v < 0.0:
                v = -v
            if has_lp:
                v = _section_pass(lp_k, lp_zi, ch, v, lp_init)
            if has_norm:
                v = (v - norm_k[0, ch]) * norm_k[1, ch]
                if v < 0.0:
                    v = 0.0
                elif v > norm_k[2, ch]:
                    v = norm_k[2, ch]
            out[i, ch] = v


@njit(cache=True, nogil=True)
def emg_envelope_checked(x: np.ndarray, out: np.ndarray, lim: float, bp_k: np.ndarray, bp_zi: np.ndarray,
                         lp_k: np.ndarray, lp_zi: np.ndarray, norm_k: np.ndarray, flags: int) -> bool:
    """:func:`emg_envelope` when every sample is within ``±lim`` (``-lim < v < lim``: NaN fails,
    the tick's saturation test); False, nothing changed, when one is not."""
    n, nch = x.shape
    for i in range(n):
        for ch in range(nch):
            v = x[i, ch]
            if not -lim < v < lim:
                return False
    emg_envelope(x, out, bp_k, bp_zi, lp_k, lp_zi, norm_k, flags)
    return True


def warm() -> None:
    """Load (or compile, the first time on a machine) every kernel of this module."""
    x = np.zeros((2, 1))
    k = np.zeros((1, 7))
    zi = np.zeros((1, 2, 1))
    emg_envelope(x, np.empty((2, 1)), k, zi, k, zi.copy(), np.zeros((3, 1)),
                 HAS_BP | BP_INIT | RECTIFY | HAS_LP | LP_INIT | HAS_NORM)
    emg_envelope_checked(x, np.empty((2, 1)), 1.0, k, zi, k, zi.copy(), np.zeros((3, 1)),
                         HAS_BP | BP_INIT | RECTIFY | HAS_LP | LP_INIT | HAS_NORM)
    warm_convergence()


# the convergence criterion: backend.control._convergence_run.run_samples, the same function compiled
convergence_run = njit(cache=True, nogil=True)(_run_samples)


def warm_convergence() -> None:
    st = np.zeros(S_SIZE)
    st[S_CAP] = 4.0
    convergence_run(st, np.zeros((4, 4)), np.zeros((1, 2)), 0, 1, 0, 1)
