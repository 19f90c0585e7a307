"""Loading every compiled kernel before a loop starts.

The switch (:data:`core.jit.ENABLED`) and the array helper live in :mod:`core.jit`; this module
knows where the kernels are, in backend and in hardware, so it lives in backend, the package
that may import both.
"""

from __future__ import annotations

import importlib
import os
import time
from pathlib import Path

from core import jit

__all__ = ["cache_cold", "warm_up"]

#: every kernel module, in the order :func:`warm_up` loads them (each has a ``warm()``)
_MODULES = ("backend.control._kernels", "backend.control._block_kernels", "backend.rt._kernels", "hardware.sim._kernels",
            "hardware.sim._static_opt", "hardware.sim._subject_kernels", "hardware.sim._muscle_kernels",
            "hardware.sim._emg_kernels", "hardware.sim._rig_kernels")


def cache_cold() -> bool:
    """True when some kernel module has no compiled code cached yet (a fresh install or clone,
    an edited kernel module's cache dropped by ``core.jit.guard_cache``): :func:`warm_up` will
    then compile, which takes about a minute on 2 cores (44-140 s measured), not ~1-2 s. Looks for
    numba's index files (``<module>.*.nbi``) in ``__pycache__`` beside each module; with
    ``NUMBA_CACHE_DIR`` set, anywhere under it. False with the kernels off."""
    if not jit.ENABLED:
        return False
    root = Path(__file__).resolve().parents[1]
    cache_dir = os.environ.get("NUMBA_CACHE_DIR")
    for name in _MODULES:
        path = root / (name.replace(".", "/") + ".py")  # not imported: that would import numba
        pattern = f"{path.stem}.*.nbi"
        where = Path(cache_dir).rglob(pattern) if cache_dir else (path.parent / "__pycache__").glob(pattern)
        if next(iter(where), None) is None:
            return True
    return False


def warm_up() -> float:
    """Load every kernel now (compiling any missing from the cache); returns the seconds spent.

    The RT process calls this before its loop, so no deadline pays for importing numba.
    """
    if not jit.ENABLED:
        return 0.0
    t0 = time.perf_counter()
    for name in _MODULES:
        importlib.import_module(name).warm()
    return time.perf_counter() - t0
