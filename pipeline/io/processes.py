"""Worker processes that end with the process that started them."""

from __future__ import annotations

import ctypes
import ctypes.util
import signal

__all__ = ["die_with_parent"]

_PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """In a worker: ask the kernel to kill this process when its parent dies (Linux ``prctl``), so that
    a killed run leaves no workers behind. Elsewhere a no-op."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        pass
