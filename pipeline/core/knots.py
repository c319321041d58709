"""Common knot extraction (Ude et al. 2010, §III-A).

Starting from the clamped sequence K1 = {0 x 6, 1 x 6}, every example is fitted on the current
knots, and a knot is inserted at the normalized time ``s_ij`` of the sample with the largest
squared error over *all* examples, until the largest error falls below a tolerance.

Two guards keep the result well defined:

* Schoenberg–Whitney: a candidate that would leave a knot span with too few samples of some
  example (:func:`spans_well_sampled`) is passed over in favour of the next-worst sample, so
  every example's own least-squares fit stays unique.
* Determinism: candidates are ranked by error, ties by sample order (examples in the given order).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from pipeline.core.banded import NotPositiveDefinite
from pipeline.core.bspline import DEGREE, SplineError, bisect, clamped_knots, increasing_runs, insert_knot_rows
from pipeline.core.fit import (
    SampleSet,
    basis_rows,
    normal_bands,
    normal_bands_after_insertion,
    sample_errors,
    solve_bands,
)
from pipeline.core.jit import kernel, serial_kernels

if TYPE_CHECKING:
    import threading
    from concurrent.futures import Future


@dataclass(frozen=True)
class KnotResult:
    """Outcome of the greedy extraction.

    Attributes:
        knots: the final clamped knot vector K_L.
        max_error: largest per-sample error sqrt(e^2) on the final knots.
        history: largest error before each insertion, then the final one (len = insertions + 1).
        converged: whether ``max_error <= tolerance`` was reached within ``max_knots``.
        stopped_because: a short reason for stopping.
    """

    knots: NDArray[np.float64]
    max_error: float
    history: list[float] = field(default_factory=list)
    converged: bool = True
    stopped_because: str = "tolerance met"


@dataclass(frozen=True)
class _Params:
    tolerance: float
    velocity_weight: float
    max_interior_knots: int
    min_samples_per_span: int
    max_candidates: int
    plateau_knots: int
    plateau_gain: float
    degree: int


def extract_common_knots(
    samples: SampleSet,
    tolerance: float,
    velocity_weight: float = 0.0,
    max_interior_knots: int = 120,
    min_samples_per_span: int = 2,
    max_candidates: int = 256,
    plateau_knots: int = 10,
    plateau_gain: float = 0.05,
    degree: int = DEGREE,
    on_knot: Callable[[int, float], None] | None = None,
) -> KnotResult:
    """Greedy common knot sequence for all examples in ``samples``; ``on_knot(interior knots, worst
    error)`` is called at each step (a progress bar).

    Args:
        samples: stacked, time-normalized examples.
        tolerance: stop when every sample's error ``sqrt(||dp||^2 + w ||d(dp/ds)||^2)`` is at most this
            (m, or rad in joint space).
        velocity_weight: ``w``; 0 is the paper's criterion on positions only.
        max_interior_knots: stop (not converged) after this many insertions.
        min_samples_per_span: samples of every example that every knot span must hold (see
            :func:`spans_well_sampled`).
        max_candidates: how many of the worst samples are tried as the next knot before giving up.
        plateau_knots, plateau_gain: stop, at the data's noise floor, when the last ``plateau_knots``
            insertions lowered the largest error by less than the fraction ``plateau_gain``.
    """
    params = _Params(tolerance, velocity_weight, max_interior_knots, min_samples_per_span, max_candidates,
                     plateau_knots, plateau_gain, degree)  # fmt: skip
    return _Search(samples, params).run([], on_knot)


def extract_common_knots_folds(
    samples: SampleSet,
    tolerance: float,
    velocity_weight: float = 0.0,
    max_interior_knots: int = 120,
    min_samples_per_span: int = 2,
    max_candidates: int = 256,
    plateau_knots: int = 10,
    plateau_gain: float = 0.05,
    degree: int = DEGREE,
    defer: bool = False,
    threads: int = 1,
) -> Iterator[tuple[int, KnotResult | FoldStart, bool]]:
    """:func:`extract_common_knots` of ``samples`` without example ``e``, for every ``e``: the leave-one-out
    folds' knots, the same as searching each fold from scratch, yielded as ``(e, result, shared)`` in the
    order the folds finish; with ``defer``, a fold that goes on alone is yielded as the
    :class:`FoldStart` that :func:`finish_fold` completes (elsewhere: a task of its own).

    Every example is fitted on its own, so while the folds' knots agree every fold's fits and errors are
    the full search's without one example: one search serves all folds, and a fold leaves it only at the
    step where the held-out example decides (it holds the worst sample, it alone made a better candidate
    inadmissible, or without it the search stops, or goes on, where the full one does not). From there
    the fold goes on alone, from the full search's state without the example. ``shared``: the fold's
    knots are the full search's at the step it stopped (folds that share them share their fits too).
    ``threads`` (without ``defer``): the folds that go on alone run on that many threads beside the shared
    search, each with the kernels' serial builds (:func:`pipeline.core.jit.serial_kernels`); the same
    results, and at most ``threads`` folds wait for a thread (each holds a copy of the search's state).
    """
    params = _Params(tolerance, velocity_weight, max_interior_knots, min_samples_per_span, max_candidates,
                     plateau_knots, plateau_gain, degree)  # fmt: skip
    full = _Search(samples, params)
    if defer or threads <= 1:
        yield from _folds(samples, params, full, defer, _Inline())
        return
    # this thread's parallel loops would spin against the folds' threads: its kernels run serial too, as do
    # the caller's between the folds yielded
    with _Threads(threads) as runner, serial_kernels():
        yield from _folds(samples, params, full, defer, runner)
        yield from runner.rest()


def _folds(
    samples: SampleSet, params: _Params, full: _Search, defer: bool, runner: _Inline
) -> Iterator[tuple[int, KnotResult | FoldStart, bool]]:
    """:func:`extract_common_knots_folds` from the full search ``full``; the folds that go on alone are
    run by ``runner``, which yields each as it finishes."""
    n = samples.n_examples
    counts, steps = _steps(samples, params)
    on_path: list[int] = []
    for e in range(n):
        others = np.delete(np.arange(n), e)
        if steps[others[np.argmin(counts[others])]] != full.gap:  # the fold's candidate spacing differs
            if defer:
                yield e, FoldStart(e, (), (), params), False
            else:  # alone from the start
                alone_samples = samples.without(e)
                yield from runner.run(e, functools.partial(_Search, alone_samples, params), [], alone_samples.nbytes)
        else:
            on_path.append(e)
    history: list[float] = []
    fold_history: dict[int, list[float]] = {e: [] for e in on_path}
    order, runs, _ = samples.runs
    while on_path:
        yield from runner.finished()
        err2 = full.errors()
        per = np.maximum.reduceat(err2 if order is None else err2[order], runs[:-1])  # each example's worst
        top = int(np.argmax(per))
        runner_up = float(np.max(np.delete(per, top)))
        history.append(float(np.sqrt(per[top])))
        stop = full.stopped(history)
        chosen, rejected = (None, []) if stop is not None else full.choose(err2)
        # folds for which a candidate that the full search passed over is admissible: it failed for their example only
        alone: set[int] = set()
        for c in rejected:
            failing = full.spans.failing(float(samples.s[c]))
            if failing.size == 1 and failing[0] != samples.example[c]:
                alone.add(int(failing[0]))
        still = []
        for e in on_path:
            own = fold_history[e]
            own.append(float(np.sqrt(runner_up if e == top else per[top])))
            result = full.stopped(own)
            if result is not None:
                yield e, result, True
            elif chosen is None or samples.example[chosen] == e or e in alone:
                if defer:
                    yield e, FoldStart(e, tuple(full.interior), tuple(own[:-1]), params), False
                else:
                    state = full.without(e)  # now: the full search goes on
                    yield from runner.run(e, functools.partial(_same, state), own[:-1], state.nbytes)
            else:
                still.append(e)
        on_path = still
        if chosen is not None and on_path:
            full.insert(float(samples.s[chosen]))


FOLD_STATES_BYTES = 256 * 2**20
"""Bytes that the copies of the search's state held by leave-one-out folds not yet finished on threads may
take (more when ``2 threads`` of them are larger): the more wait, the further the shared search runs ahead
and the sooner the last folds start."""


class _Inline:
    """Folds that go on alone, run where they leave the shared search."""

    def run(
        self, e: int, search: Callable[[], _Search], history: list[float], nbytes: int = 0
    ) -> Iterator[tuple[int, KnotResult, bool]]:
        """Fold ``e`` from ``search`` (which holds ``nbytes`` until the fold has run) and ``history``."""
        yield e, search().run(history), False

    def finished(self) -> Iterator[tuple[int, KnotResult, bool]]:
        """The folds run elsewhere that have finished since last asked."""
        yield from ()


class _Threads(_Inline):
    """Folds that go on alone, run on ``n`` threads with the kernels' serial builds. Those not finished hold
    at most ``budget`` bytes of the search's state (the shared search waits for one to finish first), or
    ``2 n`` folds where their states are larger: the shared search then runs ahead of them by little."""

    def __init__(self, n: int, budget: int | None = None) -> None:
        import threading
        from concurrent.futures import ThreadPoolExecutor

        self.n, self.budget = n, FOLD_STATES_BYTES if budget is None else budget
        self.pool = ThreadPoolExecutor(n, thread_name_prefix="fold")
        self.pending: dict[Future[KnotResult], tuple[int, int]] = {}  # each fold's example and its state's bytes
        self.stop = threading.Event()

    def __enter__(self) -> _Threads:
        return self

    def __exit__(self, *exc: object) -> None:
        # also when the caller stops early (or Ctrl-C): the folds waiting are dropped, those running stop
        # at their next knot
        self.stop.set()
        self.pool.shutdown(wait=True, cancel_futures=True)

    def run(
        self, e: int, search: Callable[[], _Search], history: list[float], nbytes: int = 0
    ) -> Iterator[tuple[int, KnotResult, bool]]:
        from concurrent.futures import FIRST_COMPLETED, wait

        # each holds a copy of the search's state: memory stays bounded
        while len(self.pending) >= 2 * self.n and self.held + nbytes > self.budget:
            yield from self._done(wait(self.pending, return_when=FIRST_COMPLETED).done)
        self.pending[self.pool.submit(_serial_run, search, history, self.stop)] = (e, nbytes)

    @property
    def held(self) -> int:
        """Bytes of the states that the folds not yet finished hold."""
        return sum(b for _, b in self.pending.values())

    def finished(self) -> Iterator[tuple[int, KnotResult, bool]]:
        yield from self._done([f for f in self.pending if f.done()])

    def rest(self) -> Iterator[tuple[int, KnotResult, bool]]:
        from concurrent.futures import as_completed

        yield from self._done(as_completed(list(self.pending)))

    def _done(self, futures: Iterable[Future[KnotResult]]) -> Iterator[tuple[int, KnotResult, bool]]:
        for f in futures:
            e, _ = self.pending.pop(f)
            yield e, f.result(), False


def _same(search: _Search) -> _Search:
    """The search as given: a fold's state copied when it left the shared search (bound now, not later)."""
    return search


class _Stopped(Exception):
    """A fold's search stopped because its caller did."""


def _serial_run(search: Callable[[], _Search], history: list[float], stop: threading.Event) -> KnotResult:
    def check(n: int, worst: float) -> None:
        if stop.is_set():
            raise _Stopped

    with serial_kernels():
        return search().run(history, check)


@dataclass(frozen=True)
class FoldStart:
    """Where a leave-one-out fold leaves the shared search: the held-out example, the interior knots the
    search had inserted by then (in order) and the fold's own error history before each of them."""

    example: int
    interior: tuple[float, ...]
    history: tuple[float, ...]
    params: _Params


def finish_fold(samples: SampleSet, start: FoldStart) -> KnotResult:
    """The knots of the fold ``start`` describes: its search rebuilt from ``samples`` without the example,
    the shared knots inserted as the shared search inserted them, then run on alone. The same result as
    the fold finished inside :func:`extract_common_knots_folds`, at the cost of the shared steps again:
    what lets folds run as independent tasks."""
    search = _Search(samples.without(start.example), start.params)
    for knot in start.interior:
        search.insert(knot)
    return search.run(list(start.history))


def _gap(samples: SampleSet, params: _Params) -> float:
    """Typical spacing of the sparsest example's samples in normalized time (the candidates' spacing)."""
    counts, steps = _steps(samples, params, sparsest_only=True)
    return float(steps[int(np.argmin(counts))])


def _steps(
    samples: SampleSet, params: _Params, sparsest_only: bool = False
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Each example's sample count and median sample spacing in normalized time (at least 1e-12; with
    ``sparsest_only``, only the first sparsest example's, the rest NaN); an example with too few samples
    for the degree is an error."""
    counts = np.bincount(samples.example, minlength=samples.n_examples)
    if counts.min() < params.degree + 1:
        raise SplineError(
            f"example {int(np.argmin(counts))} has {int(counts.min())} samples; "
            f"a degree-{params.degree} spline needs at least {params.degree + 1}"
        )
    order = np.argsort(samples.example, kind="stable")  # each example's sites as one run, in their order
    s, bounds = samples.s[order], np.concatenate([[0], np.cumsum(counts)])
    steps = np.full(samples.n_examples, np.nan)
    for k in [int(np.argmin(counts))] if sparsest_only else range(samples.n_examples):
        steps[k] = max(float(np.median(np.diff(s[bounds[k] : bounds[k + 1]]))), 1e-12)
    return counts, steps


class _Search:
    """The greedy search's state on its current knots: every sample's basis rows, every example's normal
    equations (lower bands) and sample counts per span, all updated knot by knot."""

    def __init__(self, samples: SampleSet, params: _Params, state: _Search | None = None, drop: int = -1) -> None:
        if params.tolerance <= 0:
            raise SplineError(f"knot tolerance must be positive, got {params.tolerance}")
        self.samples, self.params = samples, params
        self.gap = _gap(samples, params)
        p = params.degree
        self.between, self.end_gap = max(params.min_samples_per_span, 1) * self.gap, (p + 1) * self.gap
        if state is None:
            self.interior: list[float] = []
            self.knots = clamped_knots(self.interior, p)
            self.rows = basis_rows(samples, self.knots, p)
            self.band, self.rhs = normal_bands(samples, self.knots, params.velocity_weight, p, self.rows)
        else:  # ``state`` without example ``drop``: every example's fit is its own, so the rest stays as it is
            self.interior, self.knots = list(state.interior), state.knots
            first, val, der = (state.samples.rows_without(a, drop) for a in state.rows)
            self.rows = (first, val, der)
            self.band, self.rhs = np.delete(state.band, drop, axis=0), np.delete(state.rhs, drop, axis=0)
        self.spans = SpanCounts(samples, self.knots, params.min_samples_per_span, p)
        self.runs = increasing_runs(samples.s)

    @property
    def nbytes(self) -> int:
        """Bytes of its arrays: the samples, their basis rows, the normal equations and the span counts."""
        return self.samples.nbytes + sum(a.nbytes for a in (*self.rows, self.band, self.rhs, self.spans.counts))

    def without(self, example: int) -> _Search:
        """This search's state for the samples without ``example`` (a fold leaving the shared search)."""
        return _Search(self.samples.without(example), self.params, self, example)

    def errors(self) -> NDArray[np.float64]:
        """Every sample's squared error on the current knots (each example fitted on its own)."""
        try:
            coeffs = solve_bands(self.band, self.rhs)
        except NotPositiveDefinite:
            raise SplineError("a knot span holds too few samples of some example: its fit is not unique") from None
        return sample_errors(
            self.samples, self.knots, coeffs, self.params.velocity_weight, self.params.degree, self.rows
        )

    def stopped(self, history: list[float]) -> KnotResult | None:
        """The result if the search stops here, with ``history`` ending in the current worst error."""
        q, worst = self.params, history[-1]
        if worst <= q.tolerance:
            return KnotResult(self.knots, worst, list(history), True, "tolerance met")
        if len(self.interior) >= q.max_interior_knots:
            return KnotResult(self.knots, worst, list(history), False, f"reached {q.max_interior_knots} interior knots")
        if len(history) > q.plateau_knots and worst > (1 - q.plateau_gain) * history[-1 - q.plateau_knots]:
            # Noisy (recorded) data: more knots would fit the noise, not the movement.
            return KnotResult(
                self.knots, worst, list(history), True,
                f"error plateau: the last {q.plateau_knots} knots gained less than {q.plateau_gain:.0%} (noise floor)",
            )  # fmt: skip
        return None

    def choose(self, err2: NDArray[np.float64]) -> tuple[int | None, list[int]]:
        """The next knot's sample (None if none of the worst is admissible) and the worse ones passed over.

        Worst samples first (stable sort: ties in sample order); the first admissible one wins. Sites too
        close to a knot (fewer samples than needed between them) are not candidates."""
        s = np.ascontiguousarray(self.samples.s)
        k = self.params.max_candidates
        worst = self._worst(s, err2) if k else None
        if worst is None:
            return None, []
        if self.spans.admits(float(s[worst])):  # the worst is a knot: the usual case
            return worst, []
        c, top_v, top_i = 1, np.array([err2[worst]]), np.array([worst], dtype=np.int64)
        if k > 1:  # it is refused: the next worst, in order
            top_v, top_i = np.empty(k), np.empty(k, dtype=np.int64)
            c = _top_candidates(s, self.spans.distinct, err2, self.between, self.end_gap, top_v, top_i)
        rejected: list[int] = []
        for j in top_i[:c][np.lexsort((top_i[:c], -top_v[:c]))]:
            if self.spans.admits(float(s[j])):
                return int(j), rejected
            rejected.append(int(j))
        return None, rejected

    def _worst(self, s: NDArray[np.float64], err2: NDArray[np.float64]) -> int | None:
        """The site that :func:`_top_candidates` ranks first, None if no site may become a knot: the first of
        the worst if it may (the usual case, without a pass over the sites), else the scan's."""
        j = int(np.argmax(err2))  # the first of the worst; a NaN if there is one
        if err2[j] == err2[j] and self._far_from_knots(float(s[j])):
            return j
        top_v, top_i = np.empty(1), np.empty(1, dtype=np.int64)
        return int(top_i[0]) if _top_candidates(s, self.spans.distinct, err2, self.between, self.end_gap, top_v,
                                                top_i) else None  # fmt: skip

    def _far_from_knots(self, u: float) -> bool:
        """:func:`_top_candidates`' test of one site: far enough from its neighbouring knots."""
        d = self.spans.distinct
        last = d.size - 1
        pos = min(max(int(np.searchsorted(d, u, side="left")), 1), last)  # the first knot >= u, within [1, last]
        need_left = self.end_gap if pos == 1 else self.between
        need_right = self.end_gap if pos == last else self.between
        return bool(u - d[pos - 1] >= need_left and d[pos] - u >= need_right)

    def insert(self, new: float) -> None:
        p = self.params.degree
        self.interior.append(new)
        self.knots = clamped_knots(self.interior, p)
        self.spans.insert(new)
        # only the sites near the new knot, and the basis columns they touch, are evaluated again
        self.rows = insert_knot_rows(self.samples.s, self.rows, self.knots, new, p, self.runs)
        self.band, self.rhs = normal_bands_after_insertion(
            self.samples, self.knots, new, (self.band, self.rhs), self.params.velocity_weight, p, self.rows
        )

    def run(self, history: list[float], on_knot: Callable[[int, float], None] | None = None) -> KnotResult:
        """Search on from the current knots; ``history``: the worst errors before each earlier insertion."""
        history = list(history)
        while True:
            err2 = self.errors()
            history.append(float(np.sqrt(err2.max())))
            if on_knot is not None:
                on_knot(len(self.interior), history[-1])
            result = self.stopped(history)
            if result is not None:
                return result
            chosen, _ = self.choose(err2)
            if chosen is None:
                return KnotResult(
                    self.knots, history[-1], history, False,
                    f"none of the {self.params.max_candidates} worst samples is an admissible knot",
                )  # fmt: skip
            self.insert(float(self.samples.s[chosen]))


@kernel(cache=True, error_model="numpy")
def _top_candidates(  # pragma: no cover - compiled
    s: NDArray[np.float64],
    distinct: NDArray[np.float64],
    err2: NDArray[np.float64],
    gap: float,
    end_gap: float,
    top_v: NDArray[np.float64],
    top_i: NDArray[np.int64],
) -> int:
    """The ``k = top_v.size`` worst sites that may become a knot (the first ``k`` of a stable descending sort
    of their ``err2``), into ``top_v``, ``top_i`` in no order; returns how many there are. A site may if it
    is far enough from the knots ``distinct``: ``gap`` from each neighbour, ``end_gap`` from 0 and 1. A
    site's span follows the previous site's while the sites increase (within an example), so the search
    walks instead of bisecting; one pass, with a heap of ``k``, and no array over the samples."""
    k = top_v.size
    c = 0
    if k == 0:
        return 0
    last = distinct.size - 1
    pos = 1
    prev = np.inf
    for j in range(s.size):
        u = s[j]
        if not u >= prev:  # a new example (or a NaN): search from the start
            pos = 1
        while pos < last and distinct[pos] < u:  # the first knot >= u, within [1, last]
            pos += 1
        prev = u
        need_left = end_gap if pos == 1 else gap
        need_right = end_gap if pos == last else gap
        if not ((u - distinct[pos - 1] >= need_left) and (distinct[pos] - u >= need_right)):
            continue
        v = err2[j]
        if c < k:  # sift up: the root is the least bad kept (smallest value; of equal ones, the latest site)
            i = c
            c += 1
            while i > 0:
                up = (i - 1) >> 1
                if top_v[up] < v or (top_v[up] == v and top_i[up] > j):
                    break
                top_v[i], top_i[i] = top_v[up], top_i[up]
                i = up
            top_v[i], top_i[i] = v, j
        elif v > top_v[0]:  # a later site of equal value is never preferred: it sorts after
            i = 0
            while True:  # sift down
                a = 2 * i + 1
                if a >= k:
                    break
                b = a + 1
                if b < k and (top_v[b] < top_v[a] or (top_v[b] == top_v[a] and top_i[b] > top_i[a])):
                    a = b
                if top_v[a] < v or (top_v[a] == v and top_i[a] > j):  # the child is less bad: it goes up
                    top_v[i], top_i[i] = top_v[a], top_i[a]
                    i = a
                else:
                    break
            top_v[i], top_i[i] = v, j
    return c


@kernel(cache=True)
def _split_counts(  # pragma: no cover - compiled
    s: NDArray[np.float64],
    runs: NDArray[np.int64],
    lo: float,
    use_lo: bool,
    knot: float,
    hi: float,
    use_hi: bool,
    left: NDArray[np.int64],
    right: NDArray[np.int64],
) -> None:
    """Each example's sites in ``[lo, knot)`` and in ``[knot, hi)`` (no bound where ``use_lo``/``use_hi``
    is False), for sites in increasing runs (example ``e``: ``runs[e]:runs[e + 1]``), by bisection."""
    for e in range(runs.size - 1):
        r0, r1 = runs[e], runs[e + 1]
        a = bisect(s, r0, r1, lo, False) if use_lo else r0
        b = bisect(s, a, r1, knot, False)
        c = bisect(s, b, r1, hi, False) if use_hi else r1
        left[e], right[e] = b - a, c - b


def spans_well_sampled(
    samples: SampleSet, knots: NDArray[np.float64], min_samples_per_span: int = 2, degree: int = DEGREE
) -> bool:
    """Sufficient Schoenberg–Whitney test for every example at once.

    Each example must have ``degree + 1`` samples in the first and in the last knot span and
    ``min_samples_per_span`` (at least 1) in every other one: then the sites ``x_k`` can be taken
    from span ``max(0, k - degree)`` for basis ``k`` in increasing order, so every example's own
    least-squares fit on ``knots`` is unique.
    """
    return SpanCounts(samples, knots, min_samples_per_span, degree).well_sampled


class SpanCounts:
    """:func:`spans_well_sampled` for one more knot at a time: every example's sample count per span of
    ``knots`` is kept, so that testing a new knot counts only the samples of the span it splits (the
    same answer as :func:`spans_well_sampled` on the knots with it, by the same counting rule)."""

    def __init__(
        self, samples: SampleSet, knots: NDArray[np.float64], min_samples_per_span: int = 2, degree: int = DEGREE
    ) -> None:
        self._samples = samples
        self._inner, self._end = max(min_samples_per_span, 1), max(min_samples_per_span, 1, degree + 1)
        self.distinct = np.unique(knots)
        m = self.distinct.size - 1
        span = np.clip(np.searchsorted(self.distinct, samples.s, side="right") - 1, 0, m - 1)
        self.counts = np.bincount(samples.example * m + span, minlength=samples.n_examples * m).reshape(-1, m)
        self._ok = self._span_ok(self.counts, np.arange(m), m)
        self._n_ok = int(self._ok.sum())
        self._last: tuple[float, tuple[int, NDArray[np.int64], NDArray[np.int64]] | None] | None = None

    @property
    def well_sampled(self) -> bool:
        """Whether every span of the knots holds enough samples of every example."""
        return self._n_ok == self._ok.size

    @functools.cached_property
    def _by_site(self) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """The sites in increasing order and their examples: a span's samples are one run of them."""
        order = np.argsort(self._samples.s, kind="stable")
        return np.ascontiguousarray(self._samples.s[order]), np.ascontiguousarray(self._samples.example[order])

    def _need(self, spans: NDArray[np.int64], m: int) -> NDArray[np.int64]:
        return np.where((spans == 0) | (spans == m - 1), self._end, self._inner)

    def _span_ok(self, counts: NDArray[np.int64], spans: NDArray[np.int64], m: int) -> NDArray[np.bool_]:
        """Whether every example has enough samples in each of ``spans`` (columns of ``counts``) of ``m``."""
        ok: NDArray[np.bool_] = np.all(counts >= self._need(spans, m), axis=0)
        return ok

    def _split(self, knot: float) -> tuple[int, NDArray[np.int64], NDArray[np.int64]] | None:
        """The span ``knot`` falls in and its counts left and right of it; None for a knot already there.
        The last answer is kept: the search asks for its chosen knot twice (admits, then insert)."""
        if self._last is not None and self._last[0] == knot:
            return self._last[1]
        split = self._count_split(knot)
        self._last = (knot, split)
        return split

    def _count_split(self, knot: float) -> tuple[int, NDArray[np.int64], NDArray[np.int64]] | None:
        d = self.distinct
        m = d.size - 1
        k = min(max(int(np.searchsorted(d, knot, side="right")) - 1, 0), m - 1)
        if knot in (d[k], d[k + 1]):
            return None
        order, runs, increasing = self._samples.runs
        if order is None and increasing:  # each example's sites one increasing run: bisect each
            n = self._samples.n_examples
            left, right = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
            _split_counts(self._samples.s, runs, float(d[k]), k > 0, knot, float(d[k + 1]), k < m - 1, left, right)
            return k, left, right
        s, example = self._by_site
        lo = 0 if k == 0 else int(np.searchsorted(s, d[k], side="left"))
        hi = s.size if k == m - 1 else int(np.searchsorted(s, d[k + 1], side="left"))
        mid = int(np.searchsorted(s, knot, side="left"))
        left = np.bincount(example[lo:mid], minlength=self._samples.n_examples)
        right = np.bincount(example[mid:hi], minlength=self._samples.n_examples)
        return k, left, right

    def _half_needs(self, k: int) -> tuple[int, int]:
        """The samples per example that the two halves of span ``k`` need: they are spans ``k`` and ``k + 1``
        of the ``m + 1`` spans with the new knot (an end span needs more)."""
        last = self.distinct.size - 1  # the index of the last span with the new knot
        return (self._end if k == 0 else self._inner), (self._end if k + 1 == last else self._inner)

    def _halves_ok(self, k: int, left: NDArray[np.int64], right: NDArray[np.int64]) -> tuple[bool, bool]:
        """Whether the two halves of span ``k`` hold enough samples of every example."""
        need_left, need_right = self._half_needs(k)
        return bool((left >= need_left).all()), bool((right >= need_right).all())

    def admits(self, knot: float) -> bool:
        """:func:`spans_well_sampled` of the knots with ``knot`` added."""
        split = self._split(knot)
        if split is None:  # the distinct knots, and so the spans, stay as they are
            return self.well_sampled
        k, left, right = split
        # the other spans keep their counts and their place (end or inner)
        if self._n_ok - int(self._ok[k]) != self._ok.size - 1:
            return False
        return all(self._halves_ok(k, left, right))

    def failing(self, knot: float) -> NDArray[np.int64]:
        """The examples for which :meth:`admits` fails: too few of their samples in some span with ``knot``."""
        m = self.distinct.size - 1
        split = self._split(knot)
        if split is None:
            return np.flatnonzero(~np.all(self.counts >= self._need(np.arange(m), m), axis=1))
        k, left, right = split
        others = np.delete(np.arange(m), k)
        bad = ~np.all(self.counts[:, others] >= self._need(others, m), axis=1)
        need_left, need_right = self._half_needs(k)
        return np.flatnonzero(bad | (left < need_left) | (right < need_right))

    def insert(self, knot: float) -> None:
        """Add ``knot`` (as :meth:`admits` saw it)."""
        split = self._split(knot)
        self._last = None
        if split is None:
            return
        k, left, right = split
        halves = self._halves_ok(k, left, right)
        self.distinct = np.insert(self.distinct, k + 1, knot)
        self.counts = np.concatenate([self.counts[:, :k], left[:, None], right[:, None], self.counts[:, k + 1 :]], 1)
        self._ok = np.concatenate([self._ok[:k], halves, self._ok[k + 1 :]])
        self._n_ok = int(self._ok.sum())
