"""Compiled static optimisation (numba, ``cache=True``), beside its reference
:meth:`hardware.sim.muscles.StaticOptimizer.solve`.

The same semi-smooth Newton iteration on the dual (bound status of every activation, a 4×4
Cholesky on the free set, the exact piecewise-quadratic line search when the status changes),
with the dot products summed in index order instead of by BLAS: it agrees with the reference to
rounding, not bit for bit (tests/hardware/test_sim_kernels.py). Where the reference's Cholesky
would fail (a non-positive pivot) the kernel reports it and the reference solves that call.

Import this module only when the kernel is about to run (it imports numba).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _side(v: float) -> int:
    # np.searchsorted([0, 1], v): v <= 0 -> 0, 0 < v <= 1 -> 1, otherwise (v > 1, NaN) -> 2
    if v <= 0.0:
        return 0
    if v <= 1.0:
        return 1
    return 2


@njit(cache=True, nogil=True)
def _clip01(v: float) -> float:
    if v < 0.0:
        v = 0.0
    if v > 1.0:
        v = 1.0
    return v


@njit(cache=True, nogil=True)
def _line_search(s: np.ndarray, g: np.ndarray, lam: np.ndarray, d: np.ndarray,
                 tau: np.ndarray, eps: float) -> float:
    m, n = d.shape[0], s.shape[0]
    dd = 0.0
    dl = 0.0
    dt = 0.0
    for k in range(m):
        dd += d[k] * d[k]
        dl += d[k] * lam[k]
        dt += d[k] * tau[k]
    bp = np.empty(2 * n)
    nb = 0
    for i in range(n):
        if g[i] != 0.0:
            for x in (s[i] / g[i], (s[i] - 1.0) / g[i]):
                if math.isfinite(x) and x > 1e-12:
                    bp[nb] = x
                    nb += 1
    bps = np.sort(bp[:nb])
    ts = np.empty(nb + 2)
    ts[0] = 0.0
    for i in range(nb):
        ts[i + 1] = bps[i]
    ts[nb + 1] = bps[nb - 1] + 1.0 if nb > 0 else 1.0
    nt = nb + 2
    dphi = np.empty(nt)
    for j in range(nt):
        ag = 0.0
        for i in range(n):
            ag += _clip01(s[i] - ts[j] * g[i]) * g[i]
        dphi[j] = -(ag + eps * (dl - ts[j] * dd) - dt)
    lo, hi = 0, nt  # np.searchsorted(dphi, 0.0), side "left"
    while lo < hi:
        mid = lo + ((hi - lo) >> 1)
        if dphi[mid] < 0.0:
            lo = mid + 1
        else:
            hi = mid
    k = lo
    if k == 0:
        return 0.0
    if k >= nt:
        t0, t1 = ts[nt - 2], ts[nt - 1]
        slope = (dphi[nt - 1] - dphi[nt - 2]) / (t1 - t0)
        return t1 - dphi[nt - 1] / slope if slope > 0.0 else t1
    t0, t1 = ts[k - 1], ts[k]
    f0, f1 = dphi[k - 1], dphi[k]
    return t0 - f0 * (t1 - t0) / (f1 - f0) if f1 > f0 else t1


@njit(cache=True, nogil=True)
def _chol_solve(h: np.ndarray, eps: float, r: np.ndarray, x: np.ndarray) -> bool:
    """(h + eps I) x = r by Cholesky; False where a pivot is not positive (the reference's
    float Cholesky raises there and LAPACK takes over)."""
    m = r.shape[0]
    low = np.zeros((m, m))
    for j in range(m):
        d = h[j, j] + eps
        for k in range(j):
            d -= low[j, k] * low[j, k]
        if not d > 0.0 and d == d:
            return False
        d = math.sqrt(d)
        low[j, j] = d
        for i in range(j + 1, m):
            v = h[i, j]
            for k in range(j):
                v -= low[i, k] * low[j, k]
            low[i, j] = v / d
    y = np.empty(m)
    for i in range(m):
        v = r[i]
        for k in range(i):
            v -= low[i, k] * y[k]
        y[i] = v / low[i, i]
    for i in range(m - 1, -1, -1):
        v = y[i]
        for k in range(i + 1, m):
            v -= low[k, i] * x[k]
        x[i] = v / low[i, i]
    return True


@njit(cache=True, nogil=True)
def solve(c: np.ndarray, tau: np.ndarray, lam: np.ndarray, eps_rel: float, tol_nm: float,
          max_iter: int, a: np.ndarray, residual: np.ndarray) -> int:
    """Activations into ``a`` (n,) and ``C a − τ`` into ``residual`` (m,) for ``c`` (m, n),
    ``tau`` (m,); ``lam`` (m,) the warm start, updated in place. Returns the iterations, or -1
    (nothing updated) where the reference must take over."""
    m, n = c.shape
    sq = 0.0
    for k in range(m):
        for i in range(n):
            sq += c[k, i] * c[k, i]
    eps = eps_rel * sq / m
    lm = lam.copy()
    s = np.empty(n)
    side = np.empty(n, dtype=np.int64)
    for i in range(n):
        v = 0.0
        for k in range(m):
            v += c[k, i] * lm[k]
        s[i] = v
        side[i] = _side(v)
        a[i] = _clip01(v)
    r = np.empty(m)

    def resid() -> float:
        rr = 0.0
        for k in range(m):
            v = 0.0
            for i in range(n):
                v += c[k, i] * a[i]
            r[k] = v + eps * lm[k] - tau[k]
            rr += r[k] * r[k]
        return rr

    rr = resid()
    tol2 = (0.1 * tol_nm) ** 2
    h = np.empty((m, m))
    d = np.empty(m)
    g = np.empty(n)
    s_new = np.empty(n)
    side_new = np.empty(n, dtype=np.int64)
    it = 0
    while it < max_iter and rr > tol2:
        it += 1
        for p in range(m):
            for q in range(m):
                v = 0.0
                for i in range(n):
                    if side[i] == 1:
                        v += c[p, i] * c[q, i]
                h[p, q] = v
        if not _chol_solve(h, eps, r, d):
            return -1
        same = True
        for i in range(n):
            v = 0.0
            for k in range(m):
                v += c[k, i] * d[k]
            g[i] = v
            s_new[i] = s[i] - v
            side_new[i] = _side(s_new[i])
            if side_new[i] != side[i]:
                same = False
        if same:
            for k in range(m):
                lm[k] = lm[k] - d[k]
        else:
            t = _line_search(s, g, lm, d, tau, eps)
            for i in range(n):
                s_new[i] = s[i] - t * g[i]
                side_new[i] = _side(s_new[i])
            for k in range(m):
                lm[k] = lm[k] - t * d[k]
        for i in range(n):
            s[i] = s_new[i]
            side[i] = side_new[i]
            a[i] = _clip01(s[i])
        rr = resid()
    for k in range(m):
        lam[k] = lm[k]
        v = 0.0
        for i in range(n):
            v += c[k, i] * a[i]
        residual[k] = v - tau[k]
    return it


def warm() -> None:
    """Load (or compile, the first time on a machine) the kernel."""
    c = np.array([[1.0, 0.5, -0.5], [0.2, 1.0, 0.3]])
    solve(c, np.array([0.3, 0.2]), np.zeros(2), 1e-9, 1e-3, 40, np.empty(3), np.empty(2))
