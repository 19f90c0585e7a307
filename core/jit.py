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

import importlib.util
import os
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
    if (type(x) is np.ndarray and x.dtype == np.float64 and x.flags.c_contiguous
            and x.flags.writeable):
        return x
    return np.array(x, dtype=np.float64, order="C")
