"""Giving freed heap memory back to the system between the phases of a big run.

glibc's allocator keeps the memory of freed small and medium blocks (a block's Python floats,
a timeseries block's strings) in its heap; on a 10-million-row log those pages stay resident
beside the next phase's data and raise the peak.  :func:`trim` (``malloc_trim(0)``: free pages
anywhere in the heap go back to the system) is called between phases; elsewhere (no glibc) it
does nothing.
"""
from __future__ import annotations

import ctypes
import ctypes.util

_libc = None


def trim() -> None:
    """Return the heap's free pages to the system (glibc ``malloc_trim``); a no-op without glibc."""
    global _libc
    if _libc is None:
        try:
            lib = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
            _libc = lib if hasattr(lib, "malloc_trim") else False
        except OSError:
            _libc = False
    if _libc:
        _libc.malloc_trim(0)
