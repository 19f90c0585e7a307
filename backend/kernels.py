"""Loading every compiled kernel before a loop starts.

The switch (:data:`core.jit.ENABLED`) and the array helper live in :mod:`core.jit`; this module
knows where the kernels are, in backend and in hardware, so it lives in backend, the package
that may import both.
"""

from __future__ import annotations

import time

from core import jit

__all__ = ["warm_up"]


def warm_up() -> float:
    """Load every kernel now (compiling any missing from the cache); returns the seconds spent.

    The RT process calls this before its loop, so no deadline pays for importing numba.
    """
    if not jit.ENABLED:
        return 0.0
    t0 = time.perf_counter()
    from backend.control import _kernels as control_kernels
    from backend.rt import _kernels as rt_kernels
    from hardware.sim import _emg_kernels as emg_kernels
    from hardware.sim import _kernels as sim_kernels
    from hardware.sim import _muscle_kernels as muscle_kernels
    from hardware.sim import _rig_kernels as rig_kernels
    from hardware.sim import _static_opt
    from hardware.sim import _subject_kernels as subject_kernels

    control_kernels.warm()
    rt_kernels.warm()
    sim_kernels.warm()
    _static_opt.warm()
    subject_kernels.warm()
    muscle_kernels.warm()
    emg_kernels.warm()
    rig_kernels.warm()
    return time.perf_counter() - t0
