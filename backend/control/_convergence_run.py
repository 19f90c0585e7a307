"""The convergence criterion's per-sample step on array state (:func:`run_samples`): the
reference :class:`backend.control.convergence.ConvergenceDetector` runs it in Python and
``backend.control._kernels.convergence_run`` is it compiled (numba). No imports beyond math and
numpy, so that both may import it."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

# The detector's state: one float64 vector (indices below) and four rings of ``cap`` values: the
# current stretch's times and unwrapped values by sample index modulo ``cap`` (the stretch is the
# contiguous indices ``start .. index-1``; ``wh`` the first not yet dropped), and the monotonic
# queues of sample indices for the running max and min (absolute head and tail counters).
S_INDEX, S_START, S_SUM, S_HAS_RAW, S_RAW, S_UNW, S_WH, S_XH, S_XT, S_NH, S_NT = range(11)
S_CONV, S_DECL, S_WSTART, S_SOL, S_CAP, S_LIMIT, S_HOLD, S_HAS_PERIOD, S_PERIOD = range(11, 20)
S_SIZE = 20


def run_samples(st: np.ndarray, ring: np.ndarray, x: Any, i0: int, n: int, ct: int, cth: int) -> int:
    """The criterion on samples ``i0 .. n-1`` of ``x`` (time ``x[i][ct]``, θ̂ ``x[i][cth]``; the
    criterion of :mod:`backend.control.convergence`'s docstring; compiled as
    ``backend.control._kernels.convergence_run``, the same operations). ``ring`` (4, cap): the
    stretch's times and values, the max and min queues. Returns the index ``i`` of the sample at
    which convergence was declared (it stops there), -1 when it was not (or already was), or
    ``-2 - i`` when sample ``i`` would overflow the rings (nothing of it done: grow them and call
    again from ``i``)."""
    if st[S_CONV] != 0.0:
        return -1
    wt = ring[0]
    wv = ring[1]
    mx = ring[2]
    mn = ring[3]
    cap = int(st[S_CAP])
    limit = st[S_LIMIT]
    hold = st[S_HOLD]
    has_period = st[S_HAS_PERIOD] != 0.0
    period = st[S_PERIOD]
    for i in range(i0, n):
        xi = x[i]
        th = xi[cth]
        t = xi[ct]
        index = int(st[S_INDEX])
        if not math.isfinite(th):
            st[S_XH] = 0.0
            st[S_XT] = 0.0
            st[S_NH] = 0.0
            st[S_NT] = 0.0
            st[S_SUM] = 0.0
            st[S_HAS_RAW] = 0.0
            st[S_INDEX] = float(index + 1)
            st[S_START] = float(index + 1)
            st[S_WH] = float(index + 1)
            continue
        start = int(st[S_START])
        if index + 1 - start > cap:
            return -2 - i
        if st[S_HAS_RAW] == 0.0 or not has_period:
            value = th
        else:
            # _wrap(th - raw, period)
            d = th - st[S_RAW]
            half = 0.5 * period
            y = d - period * math.floor((d + half) / period)
            value = st[S_UNW] + (half if y == -half else y)
        st[S_HAS_RAW] = 1.0
        st[S_RAW] = th
        st[S_UNW] = value
        k = index
        st[S_INDEX] = float(k + 1)
        wt[k % cap] = t
        wv[k % cap] = value
        st[S_SUM] += value
        xh = int(st[S_XH])
        xt = int(st[S_XT])
        nh = int(st[S_NH])
        nt = int(st[S_NT])
        while xt > xh and wv[int(mx[(xt - 1) % cap]) % cap] <= value:
            xt -= 1
        mx[xt % cap] = k
        xt += 1
        while nt > nh and wv[int(mn[(nt - 1) % cap]) % cap] >= value:
            nt -= 1
        mn[nt % cap] = k
        nt += 1
        while True:
            kx = int(mx[xh % cap])
            kn = int(mn[nh % cap])
            if not wv[kx % cap] - wv[kn % cap] > limit:
                break
            # The stretch must begin after whichever extreme came first.
            if kx < kn:
                start = kx + 1
                xh += 1
            else:
                start = kn + 1
                nh += 1
            while int(mx[xh % cap]) < start:
                xh += 1
            while int(mn[nh % cap]) < start:
                nh += 1
        st[S_START] = float(start)
        wh = int(st[S_WH])
        sm = st[S_SUM]
        while wh < start:
            sm -= wv[wh % cap]
            wh += 1
        st[S_SUM] = sm
        st[S_WH] = float(wh)
        t_start = wt[start % cap]
        if t - t_start >= hold:
            mean = sm / (k + 1 - start)
            st[S_CONV] = 1.0
            st[S_DECL] = t
            st[S_WSTART] = t_start
            if has_period:
                half = 0.5 * period
                y = mean - period * math.floor((mean + half) / period)
                st[S_SOL] = half if y == -half else y
            else:
                st[S_SOL] = mean
            st[S_WH] = float(k + 1)  # the stretch is cleared
            xh = xt
            nh = nt
        st[S_XH] = float(xh)
        st[S_XT] = float(xt)
        st[S_NH] = float(nh)
        st[S_NT] = float(nt)
        if st[S_CONV] != 0.0:
            return i
    return -1
