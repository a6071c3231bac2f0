"""Per-tick kernels: scalar code on floats compiled by numba in nopython mode, shared by the robot models.

A kernel's machine code is cached on disk beside its module (numba's ``cache=True``), so a process loads it in
well under a second; the first run on a fresh checkout compiles it (seconds). Kernels release the GIL. Without
numba they run as the plain Python they are written in; ``fn.py_func`` is that Python original either way, so
tests can run both and compare. Pure module: no I/O.
"""

from __future__ import annotations

try:
    import numba
except ImportError:  # pragma: no cover - numba is a dependency; without it the kernels run as plain Python
    numba = None


def kernel(fn):
    """Compile ``fn`` as a per-tick kernel (module docstring). Kernels take their constants as numpy arrays or
    float tuples and the state as float tuples, and return tuples or arrays."""
    if numba is None:  # pragma: no cover
        fn.py_func = fn
        return fn
    return numba.njit(cache=True, nogil=True)(fn)
