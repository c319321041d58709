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
from collections.abc import Callable
from dataclasses import dataclass, field

import numba
import numpy as np
from numpy.typing import NDArray

from pipeline.core.banded import NotPositiveDefinite
from pipeline.core.bspline import DEGREE, SplineError, clamped_knots, insert_knot_rows
from pipeline.core.fit import (
    SampleSet,
    basis_rows,
    normal_bands,
    normal_bands_after_insertion,
    sample_errors,
    solve_bands,
)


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
    if tolerance <= 0:
        raise SplineError(f"knot tolerance must be positive, got {tolerance}")
    counts = np.bincount(samples.example, minlength=samples.n_examples)
    if counts.min() < degree + 1:
        raise SplineError(
            f"example {int(np.argmin(counts))} has {int(counts.min())} samples; "
            f"a degree-{degree} spline needs at least {degree + 1}"
        )
    # Typical spacing of the sparsest example's samples in normalized time.
    step = max(float(np.median(np.diff(samples.s[samples.example == int(np.argmin(counts))]))), 1e-12)
    gap, end_gap = max(min_samples_per_span, 1) * step, (degree + 1) * step
    interior: list[float] = []
    history: list[float] = []
    knots = clamped_knots(interior, degree)
    rows = basis_rows(samples, knots, degree)
    band, rhs = normal_bands(samples, knots, velocity_weight, degree, rows)
    spans = SpanCounts(samples, knots, min_samples_per_span, degree)
    while True:
        try:
            coeffs = solve_bands(band, rhs)
        except NotPositiveDefinite:
            raise SplineError("a knot span holds too few samples of some example: its fit is not unique") from None
        err2 = sample_errors(samples, knots, coeffs, velocity_weight, degree, rows)
        worst = float(np.sqrt(err2.max()))
        history.append(worst)
        if on_knot is not None:
            on_knot(len(interior), worst)
        if worst <= tolerance:
            return KnotResult(knots, worst, history, True, "tolerance met")
        if len(interior) >= max_interior_knots:
            return KnotResult(knots, worst, history, False, f"reached {max_interior_knots} interior knots")
        if len(history) > plateau_knots and worst > (1 - plateau_gain) * history[-1 - plateau_knots]:
            # Noisy (recorded) data: more knots would fit the noise, not the movement.
            return KnotResult(
                knots, worst, history, True,
                f"error plateau: the last {plateau_knots} knots gained less than {plateau_gain:.0%} (noise floor)",
            )  # fmt: skip
        # Worst samples first (stable sort: ties in sample order); the first admissible one wins.
        # Sites too close to a knot (fewer samples than needed between them) are not candidates.
        cand, inside = np.empty_like(err2), np.empty(err2.shape, dtype=np.bool_)
        _candidates(np.ascontiguousarray(samples.s), spans.distinct, err2, gap, end_gap, cand, inside)
        order = _worst_first(cand, max_candidates)
        for j in order[inside[order]]:
            if spans.admits(float(samples.s[j])):
                break
        else:
            return KnotResult(
                knots, worst, history, False, f"none of the {max_candidates} worst samples is an admissible knot"
            )
        new = float(samples.s[j])
        interior.append(new)
        knots = clamped_knots(interior, degree)
        spans.insert(new)
        # only the sites near the new knot, and the basis columns they touch, are evaluated again
        rows = insert_knot_rows(samples.s, rows, knots, new, degree)
        band, rhs = normal_bands_after_insertion(samples, knots, new, (band, rhs), velocity_weight, degree, rows)


@numba.njit(cache=True, error_model="numpy")
def _candidates(  # pragma: no cover - compiled
    s: NDArray[np.float64],
    distinct: NDArray[np.float64],
    err2: NDArray[np.float64],
    gap: float,
    end_gap: float,
    out: NDArray[np.float64],
    inside: NDArray[np.bool_],
) -> None:
    """``inside[k]``: site ``s[k]`` is far enough from the knots ``distinct`` to become one (``gap`` from
    each neighbour, ``end_gap`` from 0 and 1); ``out[k] = err2[k]`` there, else -1. A site's span follows
    the previous site's while the sites increase (within an example), so the search walks instead of
    bisecting: one pass, where numpy took eight over all samples."""
    last = distinct.size - 1
    pos = 1
    prev = np.inf
    for k in range(s.size):
        u = s[k]
        if not u >= prev:  # a new example (or a NaN): search from the start
            pos = 1
        while pos < last and distinct[pos] < u:  # the first knot >= u, within [1, last]
            pos += 1
        prev = u
        need_left = end_gap if pos == 1 else gap
        need_right = end_gap if pos == last else gap
        ok = (u - distinct[pos - 1] >= need_left) and (distinct[pos] - u >= need_right)
        inside[k] = ok
        out[k] = err2[k] if ok else -1.0


def _worst_first(values: NDArray[np.float64], k: int) -> NDArray[np.int64]:
    """Indices of the ``k`` largest values, largest first, ties in index order: the first ``k`` of a
    stable descending sort, without sorting all of them."""
    n = values.size
    k = min(k, n)
    kth = np.partition(values, n - k)[n - k]
    cand = np.nonzero(values >= kth)[0]
    return np.asarray(cand[np.lexsort((cand, -values[cand]))][:k], dtype=np.int64)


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

    @property
    def well_sampled(self) -> bool:
        """Whether every span of the knots holds enough samples of every example."""
        return bool(self._ok.all())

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
        """The span ``knot`` falls in and its counts left and right of it; None for a knot already there."""
        d = self.distinct
        m = d.size - 1
        k = min(max(int(np.searchsorted(d, knot, side="right")) - 1, 0), m - 1)
        if knot in (d[k], d[k + 1]):
            return None
        s, example = self._by_site
        lo = 0 if k == 0 else int(np.searchsorted(s, d[k], side="left"))
        hi = s.size if k == m - 1 else int(np.searchsorted(s, d[k + 1], side="left"))
        mid = int(np.searchsorted(s, knot, side="left"))
        left = np.bincount(example[lo:mid], minlength=self._samples.n_examples)
        right = np.bincount(example[mid:hi], minlength=self._samples.n_examples)
        return k, left, right

    def admits(self, knot: float) -> bool:
        """:func:`spans_well_sampled` of the knots with ``knot`` added."""
        split = self._split(knot)
        if split is None:  # the distinct knots, and so the spans, stay as they are
            return self.well_sampled
        k, left, right = split
        # the other spans keep their counts and their place (end or inner); the two halves are spans k and
        # k + 1 of the m + 1 spans with the new knot
        pair = self._span_ok(np.column_stack([left, right]), np.array([k, k + 1]), self.distinct.size)
        return bool(np.delete(self._ok, k).all() and pair.all())

    def insert(self, knot: float) -> None:
        """Add ``knot`` (as :meth:`admits` saw it)."""
        split = self._split(knot)
        if split is None:
            return
        k, left, right = split
        self.distinct = np.insert(self.distinct, k + 1, knot)
        self.counts = np.concatenate([self.counts[:, :k], left[:, None], right[:, None], self.counts[:, k + 1 :]], 1)
        m = self.distinct.size - 1
        self._ok = self._span_ok(self.counts, np.arange(m), m)
