"""The switch for MyoSeek's compiled (numba) kernels.

The kernels live beside the reference code they implement (``backend/control/_kernels.py``,
``hardware/sim/_kernels.py``) and are imported on first use, never at package import: importing
numba costs about a second, and compiling is paid once per machine because every kernel is
``cache=True`` (the cache sits in ``__pycache__`` next to the module).

``MYOSEEK_KERNELS=0`` (or ``false``/``off``/``no``) runs the pure-Python reference paths everywhere;
so does a missing numba. Tests flip :data:`ENABLED` to compare both paths in one process.

The switch lives in :mod:`core` because kernels sit on both sides (backend and hardware); the
function that loads them all before a loop, :func:`backend.kernels.warm_up`, lives in backend,
the one package that may import both.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
from pathlib import Path
from typing import Any

import numpy as np

ENABLED: bool = (
    os.environ.get("MYOSEEK_KERNELS", "1").strip().lower() not in ("0", "false", "off", "no")
    and importlib.util.find_spec("numba") is not None
)


def kernel_array(x: object) -> Any:
    """``x`` as the one array type the kernels are compiled for (float64, C order, writeable);
    ``x`` itself when it already is one. Any other type (a read-only view of a device buffer,
    float32, a strided slice) would make numba compile a new specialisation on the spot, which in
    the RT loop would be a stall of seconds."""
    if type(x) is np.ndarray:
        dt = x.dtype
        if dt is _F64 or dt == _F64:  # the interned float64 dtype first (cheaper than ==)
            f = x.flags  # one flags object for both tests
            if f.c_contiguous and f.writeable:
                return x
    return np.array(x, dtype=np.float64, order="C")


_F64 = np.dtype(np.float64)


def load(kernel: Any, *args: object) -> None:
    """Load ``kernel``'s compiled code for the argument types of ``args`` without running it:
    from numba's cache, or compiled now when the cache lacks that signature. The types are the
    ones a call with ``args`` would dispatch on (``typeof_pyval``), so a later call with values
    of the same types finds the code loaded. For warm-ups whose real arguments would need a
    model built first (``hardware.sim._rig_kernels.warm``: a subject's muscle constants)."""
    kernel.compile(tuple(kernel.typeof_pyval(a) for a in args))


def entry_point(kernel: Any, *args: object) -> Any:
    """:func:`load` ``kernel`` for the argument types of ``args``, then its compiled function for
    exactly those types: called directly it skips the dispatcher's typing of every argument and
    never compiles, and it reads its arguments as those types without checking them, so its
    caller must pass exactly those types (``hardware.sim._rig_kernels.rig_period_entry``,
    ``hardware.sim.subject._muscle_entries``)."""
    sig = tuple(kernel.typeof_pyval(a) for a in args)
    kernel.compile(sig)
    return kernel.overloads[sig].entry_point


def guard_cache(module_file: str, *dependencies: str) -> bool:
    """Drop the numba cache of ``module_file`` when a kernel module it compiles in has changed.

    numba's cache checks only the file a function is defined in: a kernel module that calls the
    kernels of other modules (``hardware/sim/_rig_kernels.py`` calls those of ``_kernels.py``,
    ``_subject_kernels.py``, ...) would otherwise keep running the old code of an edited
    dependency, silently. Call this at the top of such a module, before its first ``@njit``, with
    the dependencies' module files (paths, or names relative to ``module_file``'s directory): a
    digest of their contents is kept beside the cache (``__pycache__/<module>.deps``); when it
    differs, that module's cache files (``<module>.*.nbi``/``.nbc``, in ``__pycache__`` or under
    ``NUMBA_CACHE_DIR``) are removed, so numba compiles afresh. Returns True when it removed them.
    Costs one read of the dependencies (~0.1 ms); never raises (a read-only tree keeps its cache).
    """
    here = Path(module_file).resolve()
    stem = here.stem
    h = hashlib.sha256()
    for dep in dependencies:
        path = Path(dep) if os.path.isabs(dep) else here.parent / dep
        try:
            h.update(path.read_bytes())
        except OSError:
            h.update(b"missing:" + str(path).encode())
    digest = h.hexdigest()
    stamp = here.parent / "__pycache__" / f"{stem}.deps"
    try:
        if stamp.read_text() == digest:
            return False
    except OSError:
        pass
    removed = False
    roots = [here.parent / "__pycache__"]
    if os.environ.get("NUMBA_CACHE_DIR"):
        roots.append(Path(os.environ["NUMBA_CACHE_DIR"]))
    try:
        for root in roots:
            if root.is_dir():
                for f in (*root.rglob(f"{stem}.*.nbi"), *root.rglob(f"{stem}.*.nbc")):
                    f.unlink(missing_ok=True)
                    removed = True
        stamp.parent.mkdir(exist_ok=True)
        stamp.write_text(digest)
    except OSError:
        return removed
    return removed
