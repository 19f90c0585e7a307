"""Compiled kernels for the EMG synthesis (numba, ``cache=True``), beside their references in
:mod:`hardware.sim.emg_synth`.

- :func:`impulse_energy`: the sum of squares of a second-order-section cascade's impulse response
  over ``n`` samples, what ``emg_synth._unit_gain`` gets from ``scipy.signal.sosfilt`` and
  ``np.sum``: the same direct-form-II-transposed recursion as scipy's compiled ``_sosfilt`` and
  numpy's pairwise summation (blocks of 8 accumulators up to 128 elements, halves above), so the
  result is bit-identical (tests/hardware/test_sim_kernels.py). The subject redesigns the
  shaping filter of every channel whose fatigue-shifted spectrum moved, up to every 128 ms block.
- :func:`sosfilt_rows`: the shaping filter run over a noise block, what ``emg_synth`` otherwise
  gets from scipy's compiled cascade (``scipy.signal._sosfilt._sosfilt``): the same recursion in
  the same order, bit-identical (tests/hardware/test_emg_synth.py); with it, a simulated run never
  imports ``scipy.signal`` (over a second of start-up).
- :func:`shape_block`: the whole noise block's shaping (every channel's cascade and gain) in one
  call, the same recursion as :func:`sosfilt_rows`.

Import this module only when a kernel is about to run (it imports numba).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _block_sum(a: np.ndarray, lo: int, n: int) -> float:
    # numpy's pairwise_sum on a leaf (n <= 128; numpy/_core/src/umath/loops_utils.h.src)
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    end = n - (n % 8)
    while i < end:
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True, nogil=True)
def _pairwise_sum(a: np.ndarray, n: int) -> float:
    """numpy's pairwise summation of ``a[:n]``: above 128 elements, the sum of the two halves
    (the first rounded down to a multiple of 8), each summed the same way. Iterative (a
    recursive kernel does not load from numba's cache reliably): a post-order walk."""
    if n <= 128:
        return _block_sum(a, 0, n)
    stack_lo = np.empty(64, dtype=np.int64)
    stack_n = np.empty(64, dtype=np.int64)
    stack_seen = np.zeros(64, dtype=np.int64)
    vals = np.empty(64)
    top = 0
    nv = 0
    stack_lo[0] = 0
    stack_n[0] = n
    stack_seen[0] = 0
    while top >= 0:
        lo, m = stack_lo[top], stack_n[top]
        if m <= 128:
            vals[nv] = _block_sum(a, lo, m)
            nv += 1
            top -= 1
        elif stack_seen[top] == 0:
            stack_seen[top] = 1
            n2 = m // 2
            n2 -= n2 % 8
            # push the right half, then the left (the left is summed first)
            stack_lo[top + 1], stack_n[top + 1], stack_seen[top + 1] = lo + n2, m - n2, 0
            stack_lo[top + 2], stack_n[top + 2], stack_seen[top + 2] = lo, n2, 0
            top += 2
        else:
            # both halves done: vals holds ..., left, right (the left was finished first)
            left = vals[nv - 2]
            right = vals[nv - 1]
            nv -= 2
            vals[nv] = left + right
            nv += 1
            top -= 1
    return vals[0]


@njit(cache=True, nogil=True)
def impulse_energy(sos: np.ndarray, n: int) -> float:
    """``np.sum(h * h)`` for ``h = scipy.signal.sosfilt(sos, unit impulse of n samples)``."""
    n_sec = sos.shape[0]
    zi = np.zeros((n_sec, 2))
    sq = np.empty(n)
    for k in range(n):
        x = 1.0 if k == 0 else 0.0
        for s in range(n_sec):
            y = sos[s, 0] * x + zi[s, 0]
            zi[s, 0] = sos[s, 1] * x - sos[s, 4] * y + zi[s, 1]
            zi[s, 1] = sos[s, 2] * x - sos[s, 5] * y
            x = y
        sq[k] = x * x
    return _pairwise_sum(sq, n)


@njit(cache=True, nogil=True)
def sosfilt_rows(sos: np.ndarray, x: np.ndarray, zi: np.ndarray) -> None:
    """Each row of ``x`` (m, n) filtered in place through the cascade ``sos`` (n_sections, 6,
    ``a0 = 1``), the transposed-direct-form-II state ``zi`` (m, n_sections, 2) carried in place:
    scipy's ``_sosfilt(sos, x, zi)``, operation for operation."""
    n_sec = sos.shape[0]
    for i in range(x.shape[0]):
        for k in range(x.shape[1]):
            v = x[i, k]
            for s in range(n_sec):
                y = sos[s, 0] * v + zi[i, s, 0]
                zi[i, s, 0] = sos[s, 1] * v - sos[s, 4] * y + zi[i, s, 1]
                zi[i, s, 1] = sos[s, 2] * v - sos[s, 5] * y
                v = y
            x[i, k] = v


@njit(cache=True, nogil=True)
def shape_block(sos: np.ndarray, w: np.ndarray, zi: np.ndarray, norm: np.ndarray,
                out: np.ndarray) -> None:
    """A noise block's shaping, every channel in one call: column ``c`` of ``w`` (n, ch) through
    the cascade ``sos[c]`` (ch, n_sections, 6, ``a0 = 1``) with the state ``zi[c]`` (ch,
    n_sections, 2, carried in place), times ``norm[c]``, into column ``c`` of ``out`` (n, ch).
    What ``EmgSynth._next_block`` otherwise does in four :func:`sosfilt_rows` calls on the
    transposed block and a ``np.multiply``: the same operations on the same values, so
    bit-identical (tests/hardware/test_sim_kernels.py), without the transposed copy, the
    per-channel slices and three of the four calls (~15 of the block's ~45 µs)."""
    n_sec = sos.shape[1]
    for c in range(w.shape[1]):
        g = norm[c]
        for k in range(w.shape[0]):
            v = w[k, c]
            for s in range(n_sec):
                y = sos[c, s, 0] * v + zi[c, s, 0]
                zi[c, s, 0] = sos[c, s, 1] * v - sos[c, s, 4] * y + zi[c, s, 1]
                zi[c, s, 1] = sos[c, s, 2] * v - sos[c, s, 5] * y
                v = y
            out[k, c] = v * g


def warm() -> None:
    """Load (or compile, the first time on a machine) every kernel of this module."""
    sos = np.array([[1.0, 0.0, 0.0, 1.0, -0.5, 0.0]])
    impulse_energy(sos, 256)
    sosfilt_rows(sos, np.zeros((1, 4)), np.zeros((1, 1, 2)))
    shape_block(sos[None], np.zeros((4, 1)), np.zeros((1, 1, 2)), np.ones(1), np.zeros((4, 1)))
