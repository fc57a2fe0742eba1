"""
`compiled`: a plain-Python loop compiled by numba, cached on disk where that is possible.

With ``cache=True`` numba stores the machine code next to the module, or in the user's cache
directory where that is not writable, so only the first process after an install pays the
compilation (about a second per loop). Where neither is writable numba refuses the cache when
the loop is wrapped; the loop is then compiled in every process. numba itself is imported on
the first call, so processes that never run a compiled loop do not load it.
"""

from __future__ import annotations

from collections.abc import Callable


def compiled(fn: Callable, fastmath: bool = False) -> Callable:
    """Return ``fn`` compiled by numba (``nogil``; ``fastmath`` where reassociation is fine)."""
    import numba
    try:
        return numba.njit(cache=True, nogil=True, fastmath=fastmath)(fn)
    except RuntimeError:         # no writable cache location: compile in every process
        return numba.njit(nogil=True, fastmath=fastmath)(fn)
