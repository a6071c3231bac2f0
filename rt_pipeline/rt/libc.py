"""The C library through ctypes, loaded once per process (clock_nanosleep, prctl, mlockall, malloc_trim)."""

from __future__ import annotations

import ctypes
import ctypes.util
import functools


@functools.cache
def libc() -> ctypes.CDLL | None:
    """The process's C library (errno kept for ``ctypes.get_errno``), None where there is none to load."""
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    except OSError:
        return None
