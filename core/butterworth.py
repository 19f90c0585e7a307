"""Digital Butterworth designs as second-order sections, and their steady-state initial
conditions, in numpy alone.

Why: importing ``scipy.signal`` costs 1.0-1.5 s of a fresh process (it parses the docstrings of
its whole API at import), more than the rest of a simulating command's start-up, and the only
things the running code wanted from it were Butterworth designs (the EMG chain's band-pass and
low-pass, the objective's output low-pass, the synthesiser's motion-artefact band-pass) and their
``sosfilt_zi``. :func:`butter_sos` and :func:`sosfilt_zi` compute them here.

Bit for bit: the telemetry rows depend on these coefficients (the golden recordings in
``tests/rt/data`` do), so the computation is the one ``scipy.signal.butter(N, Wn, btype,
output="sos", fs=fs)`` performs, step for step with the same numpy operations on the same dtypes
(the prototype's poles ``-exp(iπm/2N)``, the tangent pre-warp at ``fs = 2``, the low-pass to
low/high/band-pass/band-stop transform, the bilinear transform, then the pairing of poles and
zeros into sections by distance, worst-damped pole first, each section's polynomials by
``np.convolve``), only specialised to what a digital Butterworth design can meet (no analog
output, one pairing rule, the prototype has no zeros). ``tests/core/test_butterworth.py``
compares the bytes with the installed scipy over orders 1-20, the four band types and hundreds
of edges and rates; if a scipy release changed its arithmetic, that test says so (the project's
numbers follow this module, not the installed scipy).

Arguments are not validated beyond their shape: :func:`backend.control.filters.butter_sos` is
the checked entry point (band edges against the Nyquist limit, warnings near it).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["KINDS", "butter_sos", "sosfilt_zi"]

#: The band types :func:`butter_sos` designs.
KINDS = ("lowpass", "highpass", "bandpass", "bandstop")

_TOL = 100 * np.finfo(np.float64).eps  # "real" and "same real part" for the pairing


def butter_sos(order: int, edges: float | Sequence[float], kind: str, fs: float) -> np.ndarray:
    """The ``(n_sections, 6)`` second-order sections of a digital Butterworth filter of
    prototype order ``order`` (1-20), ``kind`` one of :data:`KINDS`, -3 dB edge(s) ``edges`` in
    Hz (one for low/high-pass, ``(low, high)`` for band-pass/-stop) at sample rate ``fs`` Hz:
    bit-identical to ``scipy.signal.butter(order, edges, kind, output="sos", fs=fs)``."""
    n = int(order)
    if not 1 <= n <= 20:
        raise ValueError(f"order must be 1-20, got {order!r}")
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    fs = float(fs)
    # edges as fractions of Nyquist, then pre-warped for the bilinear transform at fs = 2
    wn = np.asarray(edges, dtype=np.float64) / (fs / 2)
    band = kind in ("bandpass", "bandstop")
    if wn.ndim != (1 if band else 0) or (band and wn.shape[0] != 2):
        raise ValueError(f"a {kind} takes {'two edges' if band else 'one edge'}, got {edges!r}")
    if np.any(wn <= 0) or np.any(wn >= 1) or (band and not wn[0] < wn[1]):
        raise ValueError(f"edges must be increasing, in (0, fs/2 = {fs / 2:g}), got {edges!r}")
    warped = 2 * 2.0 * np.tan(np.pi * wn / 2.0)

    poles = -np.exp(1j * np.pi * np.arange(-n + 1, n, 2, dtype=np.float64) / (2 * n))
    no_zeros = np.asarray([], dtype=np.float64)
    if kind == "lowpass":
        w0 = float(warped)
        zeros, poles, gain = w0 * no_zeros, w0 * poles, 1.0 * w0**n
    elif kind == "highpass":
        w0 = float(warped)
        zeros = np.concatenate((w0 / no_zeros, np.zeros(n)))
        gain = 1.0 * np.real(np.prod(-no_zeros) / np.prod(-poles))
        poles = w0 / poles
    else:
        bw = float(warped[1] - warped[0])
        w0 = float(np.sqrt(warped[0] * warped[1]))
        z0 = no_zeros.astype(np.complex128)  # the prototype's (empty) zeros, promoted with the poles
        if kind == "bandpass":
            pl = (poles * bw / 2).astype(np.complex128)
            root = np.sqrt(pl**2 - w0**2)
            poles = np.concatenate((pl + root, pl - root))
            zl = (z0 * bw / 2).astype(np.complex128)
            zroot = np.sqrt(zl**2 - w0**2)
            zeros = np.concatenate((np.concatenate((zl + zroot, zl - zroot)), np.zeros(n)))
            gain = 1.0 * bw**n
        else:
            ph = ((bw / 2) / poles).astype(np.complex128)
            root = np.sqrt(ph**2 - w0**2)
            zh = ((bw / 2) / z0).astype(np.complex128)
            zroot = np.sqrt(zh**2 - w0**2)
            zeros = np.concatenate((zh + zroot, zh - zroot))
            zeros = np.concatenate((np.concatenate((zeros, np.full(n, +1j * w0))), np.full(n, -1j * w0)))
            gain = 1.0 * np.real(np.prod(-z0) / np.prod(-poles))
            poles = np.concatenate((ph + root, ph - root))

    # bilinear transform at fs = 2 (2·fs = 4); zeros at infinity go to z = -1
    k4 = 2.0 * 2.0
    extra = poles.shape[0] - zeros.shape[0]
    zd = np.concatenate(((k4 + zeros) / (k4 - zeros), -np.ones(extra)))
    pd = (k4 + poles) / (k4 - poles)
    gain = gain * np.real(np.prod(k4 - zeros) / np.prod(k4 - poles))
    return _sections(zd, pd, gain)


def _split(r: np.ndarray) -> np.ndarray:
    """The roots ``r`` (conjugate pairs and reals) as one array: the pairs' upper halves (by real
    part, then |imag|, a run of equal real parts ordered by |imag|), then the reals, ascending."""
    if r.size == 0:
        return r
    r = r[np.lexsort((abs(r.imag), r.real))]
    is_real = abs(r.imag) <= _TOL * abs(r)
    reals = r[is_real].real
    if len(reals) == len(r):
        return np.concatenate((np.array([]), reals))
    cplx = r[~is_real]
    upper = cplx[cplx.imag > 0]
    lower = cplx[cplx.imag < 0]
    if len(upper) != len(lower):
        raise ValueError("a complex root without its conjugate")
    same = np.diff(upper.real) <= _TOL * abs(upper[:-1])
    edges = np.diff(np.concatenate(([0], same, [0])))
    for a, b in zip(np.nonzero(edges > 0)[0], np.nonzero(edges < 0)[0], strict=True):
        for run in (upper[a : b + 1], lower[a : b + 1]):
            run[...] = run[np.lexsort([abs(run.imag)])]
    if any(abs(upper - lower.conj()) > _TOL * abs(lower)):
        raise ValueError("a complex root without its conjugate")
    return np.concatenate(((upper + lower.conj()) / 2, reals))


def _poly(roots: list) -> np.ndarray:
    """Monic polynomial with ``roots``, highest power first: one ``np.convolve`` per root; real
    when the roots' imaginary parts are those of their conjugates."""
    r = np.asarray(roots)
    if r.shape[0] == 0:
        return np.asarray(1.0, dtype=np.real(r).dtype)
    c = np.ones((1,), dtype=r.dtype)
    one = np.ones_like(r[0])
    for root in r:
        c = np.convolve(c, np.stack((one, -root)), mode="full")
    if np.iscomplexobj(c):
        rc = np.asarray(r, dtype=np.complex128)
        if np.all(np.sort(np.imag(rc)) == np.sort(np.imag(np.conj(rc)))):
            c = np.asarray(np.real(c), copy=True)
    return c


def _section(zeros: list, poles: list) -> np.ndarray:
    """One row ``[b0, b1, b2, a0, a1, a2]`` from its zeros and poles, unit gain; a first-order
    part right-aligned (``b = [0, b0, b1]``)."""
    r = np.asarray(zeros)
    k = np.asarray(1, dtype=np.result_type(np.real(r), np.real(np.asarray(poles)), 1))
    b = np.multiply(np.atleast_1d(k), _poly(zeros))
    a = np.atleast_1d(np.asarray(_poly(poles)))
    row = np.zeros(6)
    row[3 - len(b) : 3] = b
    row[6 - len(a) : 6] = a
    return row


def _nearest(roots: np.ndarray, to: complex, which: str) -> int:
    """Index of the root nearest ``to`` among all (``"any"``), the real or the complex ones."""
    order = np.argsort(np.abs(roots - to))
    if which == "any":
        return int(order[0])
    real = np.isreal(roots[order])
    return int(order[np.nonzero(real if which == "real" else ~real)[0][0]])


def _worst(p: np.ndarray) -> int:
    """The pole nearest the unit circle (it gets the last free section, the one applied last)."""
    return int(np.argmin(np.abs(1 - np.abs(p))))


def _sections(z: np.ndarray, p: np.ndarray, k: object) -> np.ndarray:
    """Digital zeros, poles and gain into second-order sections, pairing each pole (worst-damped
    first, filling the sections from the last) with its nearest zeros; the gain goes into the
    first section."""
    z = np.asarray(z)
    p = np.asarray(p)
    gain = np.asarray(k)
    # as many zeros as poles already (the bilinear transform saw to it); an odd count gets a
    # pole and a zero at the origin
    n_sec = (max(len(p), len(z)) + 1) // 2
    if len(p) % 2 == 1:
        p = np.concatenate((p, [0.0]))
        z = np.concatenate((z, [0.0]))
    z = _split(z)
    p = _split(p)
    if not np.isreal(gain):
        raise ValueError("the gain must be real")
    gain = gain.real
    sos = np.zeros((n_sec, 6))
    for si in range(n_sec - 1, -1, -1):
        i = _worst(p)
        p1 = p[i]
        p = np.delete(p, i)
        if np.isreal(p1) and np.isreal(p).sum() == 0:
            # the last real pole: one real zero, padded with a pole and a zero at the origin
            j = _nearest(z, p1, "real")
            z1 = z[j]
            z = np.delete(z, j)
            sos[si] = _section([z1, 0], [p1, 0])
        elif (len(p) + 1 == len(z) and not np.isreal(p1) and np.isreal(p).sum() == 1
              and np.isreal(z).sum() == 1):
            # a real pole and a real zero remain for later: this pair takes a complex zero pair
            j = _nearest(z, p1, "complex")
            z1 = z[j]
            z = np.delete(z, j)
            sos[si] = _section([z1, z1.conj()], [p1, p1.conj()])
        else:
            if np.isreal(p1):
                reals = np.flatnonzero(np.isreal(p))
                j = reals[_worst(p[reals])]
                p2 = p[j]
                p = np.delete(p, j)
            else:
                p2 = p1.conj()
            if len(z) > 0:
                j = _nearest(z, p1, "any")
                z1 = z[j]
                z = np.delete(z, j)
                if not np.isreal(z1):
                    sos[si] = _section([z1, z1.conj()], [p1, p2])
                elif len(z) > 0:
                    j = _nearest(z, p1, "real")
                    z2 = z[j]
                    z = np.delete(z, j)
                    sos[si] = _section([z1, z2], [p1, p2])
                else:
                    sos[si] = _section([z1], [p1, p2])
            else:
                sos[si] = _section([], [p1, p2])
    if len(p) or len(z):
        raise AssertionError("zeros or poles left unpaired")
    sos[0][:3] *= gain
    return sos


def sosfilt_zi(sos: np.ndarray) -> np.ndarray:
    """``(n_sections, 2)`` initial state of a transposed-direct-form-II cascade at the steady
    state of a unit step (each section's state scaled by the DC gain of the sections before it):
    bit-identical to ``scipy.signal.sosfilt_zi`` for float64 sections with ``a0 != 0``."""
    sos = np.asarray(sos)
    if sos.ndim != 2 or sos.shape[1] != 6:
        raise ValueError(f"sos must be (n_sections, 6), got shape {sos.shape}")
    if np.issubdtype(sos.dtype, np.integer) or sos.dtype == np.bool_:
        sos = sos.astype(np.float64)
    zi = np.empty((sos.shape[0], 2), dtype=sos.dtype)
    scale = 1.0
    for s in range(sos.shape[0]):
        b = sos[s, :3]
        a = sos[s, 3:]
        zi[s] = scale * _lfilter_zi(b, a)
        scale *= np.sum(b) / np.sum(a)
    return zi


def _lfilter_zi(b: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Steady-state state of one section ``b``/``a`` (3 each) for a unit step: the solution of
    ``(I - Aᵀ) z = b[1:] - a[1:] b[0]`` with ``A`` the companion matrix of ``a`` (scipy's
    ``lfilter_zi``, for a section whose leading denominator coefficient is not 0)."""
    while a.shape[0] > 1 and a[0] == 0.0:
        a = a[1:]
    if a[0] != 1.0:
        b = b / a[0]
        a = a / a[0]
    n = max(a.shape[0], b.shape[0])
    if a.shape[0] < n:
        a = np.concatenate((a, np.zeros(n - a.shape[0], dtype=a.dtype)))
    elif b.shape[0] < n:
        b = np.concatenate((b, np.zeros(n - b.shape[0], dtype=b.dtype)))
    companion = np.zeros((n - 1, n - 1), dtype=(-a[1:] / (1.0 * a[0:1])).dtype)
    companion[0, :] = -a[1:] / (1.0 * a[0:1])
    companion[np.arange(1, n - 1), np.arange(0, n - 2)] = 1
    lhs = np.asarray(np.eye(n - 1) - companion.T, dtype=np.result_type(a, b))
    return np.linalg.solve(lhs, b[1:] - a[1:] * b[0])
