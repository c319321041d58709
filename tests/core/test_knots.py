import functools
import threading
import time

import numpy as np
import pytest

from pipeline.core import bspline
from pipeline.core.bspline import SplineError
from pipeline.core.fit import SampleSet, normal_equations, sample_errors, solve_examples
from pipeline.core.knots import (
    FoldStart,
    SpanCounts,
    extract_common_knots,
    extract_common_knots_folds,
    finish_fold,
    spans_well_sampled,
)


def _samples(demos, with_velocity=True):
    return SampleSet.from_examples(
        demos.times, demos.durations, demos.positions, demos.velocities if with_velocity else None
    )


def test_tolerance_met_error_decreases_and_schoenberg_whitney_holds(demos_1m):
    smp = _samples(demos_1m, with_velocity=False)
    res = extract_common_knots(smp, tolerance=1e-3)
    assert res.converged and res.stopped_because == "tolerance met"
    assert res.max_error <= 1e-3
    assert res.history[-1] < res.history[0] / 100
    # overall trend: the running minimum reaches the final error and insertions mostly help
    assert np.mean(np.diff(res.history) < 0) > 0.7
    assert len(res.history) == len(res.knots) - 12 + 1
    # every example individually satisfies Schoenberg-Whitney on the common knots
    for i in range(smp.n_examples):
        assert bspline.schoenberg_whitney(smp.s[smp.example == i], res.knots)
    assert spans_well_sampled(smp, res.knots)
    # the reported error is the true error of the final fit
    g, r = normal_equations(smp, res.knots)
    err = np.sqrt(sample_errors(smp, res.knots, solve_examples(g, r)).max())
    assert err == pytest.approx(res.max_error)


def test_deterministic(demos_1m):
    smp = _samples(demos_1m, with_velocity=False)
    a = extract_common_knots(smp, tolerance=2e-3)
    b = extract_common_knots(smp, tolerance=2e-3)
    assert np.array_equal(a.knots, b.knots)


def test_knot_inserted_at_worst_sample():
    # one example with a sharp feature at s = 0.3: the first knot goes where the error is largest
    t = np.linspace(0, 1, 501)
    p = np.column_stack([np.tanh((t - 0.3) * 40), np.zeros_like(t), np.zeros_like(t)])
    smp = SampleSet.from_examples([t], np.array([1.0]), [p])
    g, r = normal_equations(smp, bspline.clamped_knots())
    e = sample_errors(smp, bspline.clamped_knots(), solve_examples(g, r))
    res = extract_common_knots(smp, tolerance=1e-9, max_interior_knots=1)
    assert res.knots[6] == pytest.approx(t[np.argmax(e)])
    assert not res.converged and res.stopped_because == "reached 1 interior knots"


def test_velocity_criterion_puts_more_knots_near_release(demos_1m):
    pos = extract_common_knots(_samples(demos_1m), 1e-3, velocity_weight=0.0)
    vel = extract_common_knots(_samples(demos_1m), 1e-3, velocity_weight=0.01)
    s_r = np.mean(demos_1m.release_times / demos_1m.durations)

    def near(k):
        inner = np.unique(k)[1:-1]
        return np.sum(np.abs(inner - s_r) < 0.1)

    assert near(vel.knots) > near(pos.knots)


def test_spans_guard_rejects_sparse_span():
    t = np.r_[np.linspace(0, 0.5, 200), np.linspace(0.9, 1, 50)]
    smp = SampleSet.from_examples([t], np.array([1.0]), [np.zeros((t.size, 1))])
    assert spans_well_sampled(smp, bspline.clamped_knots([0.5]))
    assert not spans_well_sampled(smp, bspline.clamped_knots([0.6, 0.8]))


@pytest.mark.parametrize("seed", range(6))
def test_span_counts_answer_as_spans_well_sampled_knot_after_knot(seed):
    """Irregular examples (uneven rates, a gap, repeated and end sites), candidates anywhere: inside spans,
    on knots and on samples, next to 0 and 1; the incremental answer is the full count's. Samples in
    examples' time order are counted by bisection of each example's run, others (odd seeds, shuffled)
    over the sites sorted."""
    rng = np.random.default_rng(seed)
    times = []
    for n in rng.integers(30, 90, 5):
        t = np.sort(np.r_[rng.uniform(0, 1, n), 0.0, 1.0, np.repeat(rng.uniform(0, 1), 3)])
        times.append(t[(t < 0.45) | (t > 0.52)] if seed % 2 else t)  # a gap in every other case
    smp = SampleSet.from_examples(times, np.ones(len(times)), [np.zeros((t.size, 1)) for t in times])
    if seed % 2:
        mix = rng.permutation(smp.s.size)
        smp = SampleSet(smp.example[mix], smp.s[mix], smp.position[mix], None, smp.n_examples)
    assert (smp.runs[0] is None) is (seed % 2 == 0)
    interior: list[float] = []
    spans = SpanCounts(smp, bspline.clamped_knots(interior), min_samples_per_span=2)
    tried = 0
    while tried < 200 and len(interior) < 12:
        cand = float(rng.choice([rng.uniform(0, 1), rng.choice(smp.s), 1e-9, 1 - 1e-9, *(interior or [0.5])]))
        if not 0.0 < cand < 1.0:  # a sample at an end: no interior knot
            continue
        expect = spans_well_sampled(smp, bspline.clamped_knots([*interior, cand]), 2)
        assert spans.admits(cand) == expect, (interior, cand)
        tried += 1
        if expect and cand not in interior:
            interior.append(cand)
            spans.insert(cand)
            full = SpanCounts(smp, bspline.clamped_knots(interior), 2)
            assert np.array_equal(spans.counts, full.counts) and np.array_equal(spans.distinct, full.distinct)
    assert len(interior) >= 3


def test_bad_tolerance_and_too_short_example():
    t = np.linspace(0, 1, 4)
    smp = SampleSet.from_examples([t], np.array([1.0]), [np.zeros((4, 3))])
    with pytest.raises(ValueError, match="knot tolerance must be positive, got 0"):
        extract_common_knots(smp, 0)
    with pytest.raises(ValueError, match="example 0 has 4 samples; a degree-5 spline needs at least 6"):
        extract_common_knots(smp, 1e-3)


@pytest.mark.parametrize("seed", range(4))
def test_candidate_filter_is_the_numpy_rule(seed):
    """The compiled one-pass filter against the rule written with numpy: examples one after another (the
    sites fall back at each new one), sites on knots, at 0 and 1, next to the end spans, and a NaN."""
    from pipeline.core.knots import _top_candidates

    rng = np.random.default_rng(seed)
    s = np.concatenate([np.sort(np.r_[rng.uniform(0, 1, n), 0.0, 1.0]) for n in rng.integers(5, 80, 6)])
    knots = bspline.clamped_knots(np.sort(rng.uniform(0.02, 0.98, int(rng.integers(0, 9)))))
    distinct = np.unique(knots)
    s[rng.integers(0, s.size, 5)] = rng.choice(distinct, 5)
    s[7] = np.nan
    err2 = rng.random(s.size)
    gap, end_gap = 0.01, 0.03
    pos = np.clip(np.searchsorted(distinct, s), 1, distinct.size - 1)
    left, right = s - distinct[pos - 1], distinct[pos] - s
    with np.errstate(invalid="ignore"):
        inside = (left >= np.where(pos == 1, end_gap, gap)) & (
            right >= np.where(pos == distinct.size - 1, end_gap, gap)
        )
    top_v, top_i = np.empty(s.size), np.empty(s.size, dtype=np.int64)  # room for every site: all admissible
    c = _top_candidates(s, distinct, err2, gap, end_gap, top_v, top_i)
    got = np.zeros(s.size, dtype=np.bool_)
    got[top_i[:c]] = True
    out = np.full(s.size, -1.0)
    out[top_i[:c]] = top_v[:c]
    assert np.array_equal(got, inside) and inside.any() and not inside.all()
    assert np.array_equal(out, np.where(inside, err2, -1.0))


def _noisy(seed: int, n_examples: int = 8) -> SampleSet:
    """Examples with a sharp feature each and measurement noise; example 3 is sampled more sparsely (its
    fold spaces the candidates differently), example 5 has a gap."""
    rng = np.random.default_rng(seed)
    times, pos = [], []
    for k in range(n_examples):
        t = np.linspace(0, 1, 120 if k == 3 else 200)
        if k == 5:  # a gap where the others change fastest: knots there are admissible only without it
            t = t[(t < 0.45) | (t > 0.55)]
        feature = np.tanh((t - rng.uniform(0.4, 0.6)) * rng.uniform(5, 30))
        p = np.column_stack([feature, np.sin(3 * t + k), t**2]) + rng.normal(0, 2e-4, (t.size, 3))
        times.append(t)
        pos.append(p)
    return SampleSet.from_examples(times, np.ones(n_examples), pos)


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize(("tolerance", "max_knots"), [(1e-3, 40), (1e-2, 40), (1e-3, 10)])
def test_fold_knots_are_each_folds_own_search(tolerance, max_knots, threads):
    """The shared search gives every fold the knots, error history and stop of searching it from scratch:
    folds that stay on the shared path to its end, folds that leave it (where a knot refused for the
    held-out example alone is theirs), and one that never joins it; stopped by tolerance, plateau or cap;
    the folds that go on alone on threads as well."""
    kinds = set()
    for seed in range(3):
        smp = _noisy(seed)
        got = list(extract_common_knots_folds(smp, tolerance, 0.0, max_knots, threads=threads))
        assert sorted(e for e, _, _ in got) == list(range(8))
        for e, result, shared in got:
            alone = extract_common_knots(smp.without(e), tolerance, 0.0, max_knots)
            assert np.array_equal(result.knots, alone.knots), (seed, e)
            assert result.history == alone.history and result.stopped_because == alone.stopped_because
            assert result.converged == alone.converged and result.max_error == alone.max_error
            kinds.add(shared)
        assert not dict((e, shared) for e, _, shared in got)[3]  # the sparse example's: alone from the start
        if threads == 1:
            assert got[0][0] == 3  # first: where it leaves (before the shared search's first step)
    assert kinds == {True, False}


def test_fold_threads_stop_with_the_caller_and_pass_on_errors(monkeypatch):
    """Folds on threads: the states of those not finished hold at most the memory budget, or ``threads``
    wait for a thread where they are larger (each holds a copy of the search's state); a caller that stops
    early stops them (those waiting never start, those running stop at their next knot); a fold's error
    reaches the caller, as without threads."""
    from pipeline.core import knots

    smp = _noisy(1)
    waiting, held = [], []
    run = knots._Threads.run

    def counted(self, *args):
        yield from run(self, *args)
        waiting.append(len(self.pending) - self.n)
        held.append(self.held)

    monkeypatch.setattr(knots._Threads, "run", counted)
    monkeypatch.setattr(knots, "FOLD_STATES_BYTES", 0)  # no budget: 2 threads' worth of folds at most
    assert len(list(extract_common_knots_folds(smp, 1e-3, 0.0, 40, threads=2))) == 8
    assert waiting and max(waiting) <= 2
    assert not [t for t in threading.enumerate() if t.name.startswith("fold")]  # the pool's threads joined
    state = knots._Search(smp, knots._Params(1e-3, 0.0, 40, 2, 256, 10, 0.05, bspline.DEGREE)).without(0).nbytes
    monkeypatch.setattr(knots, "FOLD_STATES_BYTES", 5 * state)  # room for 5 of them: the search runs ahead
    serial_run = knots._serial_run

    def late(*args):  # folds slower than the shared search's steps, whatever the machine
        time.sleep(0.05)
        return serial_run(*args)

    monkeypatch.setattr(knots, "_serial_run", late)
    waiting.clear()
    assert len(list(extract_common_knots_folds(smp, 1e-3, 0.0, 40, threads=2))) == 8
    assert max(waiting) > 2 and max(held) <= 5 * state * 1.01

    steps = []
    search_run = knots._Search.run

    def slow(self, history, on_knot=None):  # a fold that would take 10 s, or more
        def tick(n, worst):
            steps.append(n)
            on_knot(n, worst)
            time.sleep(0.25)

        return search_run(self, history, tick)

    monkeypatch.setattr(knots._Search, "run", slow)
    full = knots._Search(smp, knots._Params(1e-3, 0.0, 40, 2, 256, 10, 0.05, bspline.DEGREE))
    runner = knots._Threads(2)
    for e in range(4):  # 2 run, 2 wait
        assert list(runner.run(e, functools.partial(knots._same, full.without(e)), [])) == []
    runner.__exit__(None, None, None)  # as when the caller stops early: the running folds stop at their next knot
    assert len(steps) <= 8 and all(f.done() for f in runner.pending)
    assert not [t for t in threading.enumerate() if t.name.startswith("fold")]

    def fails(self, *args):
        raise SplineError("a fold's own failure")

    monkeypatch.setattr(knots._Search, "run", fails)
    with pytest.raises(SplineError, match="a fold's own failure"):
        list(extract_common_knots_folds(smp, 1e-3, 0.0, 40, threads=2))


@pytest.mark.parametrize(("tolerance", "max_knots"), [(1e-3, 40), (1e-3, 10)])
def test_deferred_folds_finish_as_they_would_have(tolerance, max_knots):
    """With ``defer``, a fold that leaves the shared search comes out as a FoldStart; finish_fold, from the
    samples alone, gives what the shared search would have: the same knots, history and stop."""
    for seed in range(2):
        smp = _noisy(seed)
        inline = {e: r for e, r, _ in extract_common_knots_folds(smp, tolerance, 0.0, max_knots)}
        deferred = list(extract_common_knots_folds(smp, tolerance, 0.0, max_knots, defer=True))
        assert any(isinstance(r, FoldStart) and r.interior for _, r, _ in deferred)  # some leave it midway
        for e, r, _ in deferred:
            done = finish_fold(smp, r) if isinstance(r, FoldStart) else r
            assert np.array_equal(done.knots, inline[e].knots) and done.history == inline[e].history
            assert done.stopped_because == inline[e].stopped_because and done.max_error == inline[e].max_error


@pytest.mark.parametrize("seed", range(3))
def test_failing_names_the_examples_that_refuse_a_knot(seed):
    """:meth:`SpanCounts.failing` is the set of examples whose own samples fail the span rule with the knot."""
    rng = np.random.default_rng(seed)
    times = [np.sort(rng.uniform(0, 1, n)) for n in rng.integers(25, 60, 5)]
    smp = SampleSet.from_examples(times, np.ones(5), [np.zeros((t.size, 1)) for t in times])
    interior = [0.3, 0.7]
    spans = SpanCounts(smp, bspline.clamped_knots(interior), 2)
    for cand in rng.uniform(0.01, 0.99, 40):
        knots = bspline.clamped_knots([*interior, float(cand)])
        own = [i for i in range(5) if not spans_well_sampled(_one(times[i]), knots, 2)]
        assert spans.failing(float(cand)).tolist() == own
        assert spans.admits(float(cand)) == (not own)


def _one(t: np.ndarray) -> SampleSet:
    return SampleSet.from_examples([t], np.ones(1), [np.zeros((t.size, 1))])


@pytest.mark.parametrize("seed", range(6))
def test_top_candidates_are_the_worst_first_of_the_candidates(seed):
    """The one-pass heap gives the first ``k`` of a stable descending sort of the admissible sites' errors:
    ties (repeated errors) in site order, fewer admissible sites than ``k``, and ``k`` of 1."""
    from pipeline.core.knots import _top_candidates

    rng = np.random.default_rng(seed)
    s = np.concatenate([np.sort(np.r_[rng.uniform(0, 1, n), 0.0, 1.0]) for n in rng.integers(5, 400, 6)])
    distinct = np.unique(bspline.clamped_knots(np.sort(rng.uniform(0.02, 0.98, int(rng.integers(0, 12))))))
    err2 = rng.choice(rng.random(40), s.size) if seed % 2 else rng.random(s.size)  # many ties, or none
    pos = np.clip(np.searchsorted(distinct, s), 1, distinct.size - 1)  # the admissible sites, with numpy
    left, right = s - distinct[pos - 1], distinct[pos] - s
    inside = (left >= np.where(pos == 1, 0.03, 0.01)) & (right >= np.where(pos == distinct.size - 1, 0.03, 0.01))
    admissible = np.flatnonzero(inside)
    ranked = admissible[np.argsort(-err2[admissible], kind="stable")]  # worst first, ties in site order
    for k in (1, 7, 256, s.size + 5):
        expect = ranked[:k]
        top_v, top_i = np.empty(k), np.empty(k, dtype=np.int64)
        c = _top_candidates(s, distinct, err2, 0.01, 0.03, top_v, top_i)
        got = top_i[:c][np.lexsort((top_i[:c], -top_v[:c]))]
        assert np.array_equal(got, expect), k
        assert c == min(k, int(inside.sum()))


@pytest.mark.parametrize("grid", [False, True])
def test_the_worst_site_without_a_scan_is_the_scans_first(grid):
    """``_Search._worst`` takes the first of the worst sites when it may become a knot, without the scan
    over all sites; whatever the errors (ties, NaN, the worst next to a knot or an end), it is the site
    that :func:`knots._top_candidates` ranks first. On a grid of sites, with knots at sites, distances equal
    the candidates' spacing."""
    from pipeline.core import knots

    if grid:
        t = [np.linspace(0.0, 1.0, 201)] * 3
        smp = SampleSet.from_examples(t, np.ones(3), [np.sin(3 * x + k)[:, None] * np.ones(3) for k, x in enumerate(t)])
    else:
        smp = _noisy(2)
    search = knots._Search(smp, knots._Params(1e-3, 0.0, 40, 2, 256, 10, 0.05, bspline.DEGREE))
    for u in (0.3, 0.52, 0.55, 0.8):
        search.insert(float(smp.s[np.argmin(np.abs(smp.s - u))]))
    s = np.ascontiguousarray(smp.s)
    rng = np.random.default_rng(6)
    taken = scanned = 0
    for trial in range(400):
        err2 = np.round(rng.random(s.size), 2)  # many ties
        worst = np.flatnonzero(err2 == err2.max())
        if trial % 4 == 1:  # the worst at a knot or an end, or at the candidates' spacing from one
            knot = rng.choice(search.spans.distinct)
            away = rng.choice([0.0, search.between, search.end_gap]) * rng.choice([-1.0, 1.0])
            err2[np.argmin(np.abs(s - knot - away))] = 2.0
        elif trial % 4 == 2:
            err2[rng.integers(s.size)] = np.nan
        elif trial % 4 == 3:
            err2[worst[-1]] = 1.0 + 1e-16 * trial
        top_v, top_i = np.empty(1), np.empty(1, dtype=np.int64)
        c = knots._top_candidates(s, search.spans.distinct, err2, search.between, search.end_gap, top_v, top_i)
        fast = search._worst(s, err2)
        assert fast == (int(top_i[0]) if c else None)
        j = int(np.argmax(err2))
        taken += fast == j and not np.isnan(err2[j])
        scanned += fast != j or np.isnan(err2[j])
    assert taken > 100 and scanned > 100  # both ways were taken
    nan, top_i = np.full(s.size, np.nan), np.empty(1, dtype=np.int64)  # every error NaN: the scan's first site
    c = knots._top_candidates(s, search.spans.distinct, nan, search.between, search.end_gap, np.empty(1), top_i)
    assert c == 1 and search._worst(s, nan) == int(top_i[0])
