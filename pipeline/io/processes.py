"""Worker processes that end with the process that started them."""

from __future__ import annotations

import ctypes
import ctypes.util
import importlib
import multiprocessing
import os
import signal
from collections.abc import Callable
from concurrent.futures import BrokenExecutor, Future, ProcessPoolExecutor
from typing import Any

from pipeline.errors import PipelineError

__all__ = ["HelperError", "Helpers", "die_with_parent", "usable_cores"]

_PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """In a worker: ask the kernel to kill this process when its parent dies (Linux ``prctl``), so that
    a killed run leaves no workers behind. Elsewhere a no-op."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        pass


class HelperError(PipelineError):
    """A helper process died (killed, or out of memory) before it finished its jobs."""


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity where the system has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def _helper_start(modules: tuple[str, ...]) -> None:
    die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is for the main process, which stops the helpers
    for name in modules:
        importlib.import_module(name)


class Helpers:
    """Processes on spare cores that take jobs while this one goes on working.

    :meth:`offer` hands ``fn(*args)`` to a helper when one has room (``backlog`` jobs queued per helper)
    and returns False otherwise, so that the caller runs the job itself: the work is shared however
    fast each side turns out to be. A job's error is raised by a later :meth:`offer` or on leaving the
    ``with`` block, which waits for every job; leaving it on an error cancels the queued jobs and waits
    for the running ones, so that nothing is written after the caller has cleaned up.

    Helpers are spawned, not forked (numba's OpenMP threads do not survive a fork), start at once
    importing ``modules`` (while the caller prepares), ignore Ctrl-C and die with this process. With
    ``n = 0``, or where processes cannot be started, every offer is declined.
    """

    def __init__(self, n: int, modules: tuple[str, ...] = (), backlog: int = 2) -> None:
        self._running: list[Future[Any]] = []
        self._room = max(n, 0) * backlog
        self._pool: ProcessPoolExecutor | None = None
        if n <= 0:
            return
        try:
            self._pool = ProcessPoolExecutor(
                n, mp_context=multiprocessing.get_context("spawn"), initializer=_helper_start, initargs=(modules,)
            )
            for _ in range(n):  # a spawning pool starts a process per submitted job: all of them now
                self._pool.submit(int)
        except OSError:  # no semaphores or no processes here: the caller does all the work
            self._pool = None

    def offer(self, fn: Callable[..., Any], *args: Any) -> bool:
        """Run ``fn(*args)`` in a helper if one has room (True), else leave it to the caller (False)."""
        if self._pool is None:
            return False
        self._collect(block=False)
        if len(self._running) >= self._room:
            return False
        self._running.append(self._pool.submit(fn, *args))
        return True

    def _collect(self, block: bool) -> None:
        still = []
        for f in self._running:
            if block or f.done():
                try:
                    f.result()
                except BrokenExecutor as err:
                    raise HelperError(f"a helper process died before finishing its jobs ({err})") from None
            else:
                still.append(f)
        self._running = still

    def __enter__(self) -> Helpers:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: object) -> None:
        if self._pool is None:
            return
        try:
            if exc_type is None:
                self._collect(block=True)
        finally:
            self._pool.shutdown(wait=True, cancel_futures=True)
