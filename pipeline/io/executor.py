"""Where a stage's independent tasks run: this machine's processes (``local``, the default) or a Ray
cluster (``ray``), behind one small interface.

A stage hands :meth:`Executor.run` a function ``fn(job, shared)``, its jobs and one ``shared`` value (a
topic map, a library); it gets ``(index, result)`` pairs back as tasks finish, so that it can write
each result at once. ``shared`` crosses to the workers once: into each local worker at its start, into
Ray's object store once per run (tasks receive it zero-copy, never pickled per task).

A task whose worker dies (killed, out of memory) is one failed task on Ray, reported as a
:class:`TaskFailure` in place of its result, while the others go on; the local pool cannot survive a
dead worker and raises :class:`~pipeline.io.processes.HelperError`.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, BrokenExecutor, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from pipeline.errors import PipelineError
from pipeline.io.processes import HelperError, die_with_parent, usable_cores

__all__ = [
    "EXECUTORS",
    "Executor",
    "ExecutorError",
    "LocalExecutor",
    "RayExecutor",
    "TaskFailure",
    "executor_of",
    "make_executor",
]

EXECUTORS = ("local", "ray")
RAY_HINT = "pip install 'throwlib-pipeline[ray]' (or, in a clone, pip install -e '.[ray]')"


class ExecutorError(PipelineError, ValueError):
    """An executor that cannot be started (Ray missing, a cluster that cannot be reached)."""


@dataclass(frozen=True)
class TaskFailure:
    """A task that ended without a result: its worker died or the cluster lost it."""

    reason: str


_SHARED: Any = None


def _worker_start(shared: Any) -> None:
    global _SHARED
    die_with_parent()
    _SHARED = shared


def _start_method() -> str:
    """``fork`` (fast: the workers have this process's imports) unless GNU OpenMP is loaded here (numba's
    parallel kernels), whose threads a forked child cannot use: then ``spawn``."""
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as maps:
            return "spawn" if "libgomp" in maps.read() else "fork"
    except OSError:  # not Linux
        return "spawn"


def _one_thread() -> None:
    """In a worker: numba's parallel kernels on one thread (a worker is a core; n workers on n cores must
    not run n x n threads). numba is set where it is imported already: a job that imports it later runs
    its first kernels with numba's default."""
    numba = sys.modules.get("numba")
    if numba is not None:
        numba.set_num_threads(1)


def _call(fn: Callable[[Any, Any], Any], job: Any) -> Any:
    _one_thread()
    return fn(job, _SHARED)


def _batch(fn: Callable[[Any, Any], Any], jobs: list[Any], shared: Any) -> list[Any]:
    """One Ray task: ``fn`` over a few jobs (fewer tasks: Ray's cost per task is paid once per batch)."""
    out = []
    for job in jobs:
        _one_thread()
        out.append(fn(job, shared))
    return out


class Executor:
    """Runs ``fn(job, shared)`` over jobs; subclasses say where."""

    name = "executor"
    workers = 1

    def run(
        self, fn: Callable[[Any, Any], Any], jobs: Sequence[Any], shared: Any = None, seconds_per_job: float = 0.0
    ) -> Iterator[tuple[int, Any]]:
        """``(index, fn(jobs[index], shared))`` for every job, in the order the tasks finish; ``fn`` must be
        a module-level function (it is imported by name in the workers). ``seconds_per_job``: about how
        long a job takes, where an executor batches short ones."""
        raise NotImplementedError

    def close(self) -> None:
        """Release what :meth:`run` started (a local Ray instance)."""

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class LocalExecutor(Executor):
    """This machine's processes: ``workers`` of them (default: one per usable core, at most one per job);
    one worker runs the jobs in this process."""

    name = "local"

    def __init__(self, workers: int | None = None) -> None:
        if workers is not None and workers < 1:
            raise ExecutorError(f"--workers must be at least 1, got {workers}")
        self.workers = workers or usable_cores()

    def run(
        self, fn: Callable[[Any, Any], Any], jobs: Sequence[Any], shared: Any = None, seconds_per_job: float = 0.0
    ) -> Iterator[tuple[int, Any]]:
        n = min(self.workers, len(jobs))
        if n <= 1:
            for i, job in enumerate(jobs):
                yield i, fn(job, shared)
            return
        context = multiprocessing.get_context(_start_method())
        with ProcessPoolExecutor(n, mp_context=context, initializer=_worker_start, initargs=(shared,)) as pool:
            pending = {pool.submit(_call, fn, job): i for i, job in enumerate(jobs)}
            try:
                while pending:
                    finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for f in finished:
                        i = pending.pop(f)
                        try:
                            yield i, f.result()
                        except BrokenExecutor as err:
                            raise HelperError(f"a worker process died before finishing its jobs ({err})") from None
            finally:
                for f in pending:
                    f.cancel()


class RayExecutor(Executor):
    """Tasks on a Ray cluster: the one at ``address`` (or ``RAY_ADDRESS``), else a local instance started
    here with ``workers`` CPUs (default: the usable cores) and stopped by :meth:`close`. One CPU per task;
    at most ``4 x`` the cluster's CPUs are in flight, so that a run of 100,000 recordings does not queue
    them all at once."""

    name = "ray"
    batch_s = 0.5
    """About how long one task should run: jobs are batched up to it (``run``'s ``seconds_per_job``)."""

    def __init__(self, address: str | None = None, workers: int | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise ExecutorError(f"--executor ray needs Ray, which is not installed: {RAY_HINT}") from None
        if workers is not None and workers < 1:
            raise ExecutorError(f"--workers must be at least 1, got {workers}")
        self._ray = ray
        self._started = False
        address = address or os.environ.get("RAY_ADDRESS") or None
        if not ray.is_initialized():
            options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                       "logging_level": logging.ERROR, "configure_logging": True}  # fmt: skip
            if address is None:
                options["num_cpus"] = workers or usable_cores()
            try:
                ray.init(address=address, **options)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                where = f"the Ray cluster at {address}" if address else "a local Ray instance"
                raise ExecutorError(f"cannot start {where}: {str(exc).splitlines()[0] if str(exc) else exc}") from None
            self._started = True
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.workers = min(workers, cpus) if workers else cpus
        self._task: Any = None  # the remote form of _batch, made once

    def run(
        self, fn: Callable[[Any, Any], Any], jobs: Sequence[Any], shared: Any = None, seconds_per_job: float = 0.0
    ) -> Iterator[tuple[int, Any]]:
        """As :meth:`Executor.run`; jobs that take about ``seconds_per_job`` each go a few to a task (up
        to :attr:`batch_s` per task, and never fewer than 4 tasks per worker), so that Ray's fixed cost per
        task stays small against the work. A batch whose worker dies fails as a whole."""
        ray = self._ray
        if self._task is None:
            self._task = ray.remote(num_cpus=1, max_retries=0)(_batch)
        task = self._task
        ref = ray.put(shared)  # once: every task gets the same object, zero-copy for arrays
        size = 1
        if seconds_per_job > 0:
            size = max(1, min(int(self.batch_s / seconds_per_job), len(jobs) // (4 * self.workers)))
        batches = [list(range(lo, min(lo + size, len(jobs)))) for lo in range(0, len(jobs), size)]
        limit = 4 * self.workers
        pending: dict[Any, list[int]] = {}
        todo = iter(batches)
        try:
            while True:
                while len(pending) < limit:
                    nxt = next(todo, None)
                    if nxt is None:
                        break
                    pending[task.remote(fn, [jobs[i] for i in nxt], ref)] = nxt
                if not pending:
                    return
                done, _ = ray.wait(list(pending), num_returns=1)
                for r in done:
                    index = pending.pop(r)
                    try:
                        results = ray.get(r)
                    except ray.exceptions.RayTaskError as exc:  # fn raised: a bug, not the input's fault
                        raise exc.as_instanceof_cause() from None
                    except ray.exceptions.RayError as exc:  # the worker died or the task was lost
                        results = [TaskFailure(f"its task failed on the cluster ({type(exc).__name__})")] * len(index)
                    yield from zip(index, results, strict=True)
        finally:
            for r in pending:
                ray.cancel(r, force=True)

    def close(self) -> None:
        if self._started:
            self._ray.shutdown()
            self._started = False


@contextmanager
def executor_of(kind: str, workers: int | None, address: str | None = None) -> Iterator[Executor | None]:
    """For a stage whose work stays in this process by default: None where it does (``local`` with at
    most one worker), else the executor, closed after the block."""
    if kind == "local" and address is None and (workers or 1) == 1:
        yield None
        return
    with make_executor(kind, workers, address) as runner:
        yield runner


def make_executor(kind: str = "local", workers: int | None = None, address: str | None = None) -> Executor:
    """The executor named ``kind`` (one of :data:`EXECUTORS`); ``address`` only goes with ``ray``."""
    if kind == "local":
        if address is not None:
            raise ExecutorError("--ray-address goes with --executor ray")
        return LocalExecutor(workers)
    if kind == "ray":
        return RayExecutor(address, workers)
    raise ExecutorError(f"unknown executor '{kind}' (use {' or '.join(EXECUTORS)})")
