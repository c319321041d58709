"""Leave-one-out and coverage on designed libraries."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.benchmark import evaluate_library
from pipeline.core.throw_design import ThrowScenario
from pipeline.domain.evaluation import coverage, leave_one_out, loo_summary
from pipeline.domain.library import BuildOptions, Library
from pipeline.domain.synthesis import synthesize

pytestmark = pytest.mark.slow


def test_library_without_an_example_never_uses_it(library_05m):
    i = 20
    fold = library_05m.without(i)
    assert len(fold.ids) == 44 and library_05m.ids[i] not in fold.ids
    mv = synthesize(fold, library_05m.goals[i][None])[0]
    assert mv.contributors and all(eid != library_05m.ids[i] for eid, _ in mv.contributors)
    # the held-out goal is supported by its neighbours, whose kernel radii grew to reach it
    assert np.all(fold.regressor.scales >= np.delete(library_05m.regressor.scales, i) - 1e-12)


def test_leave_one_out_agrees_with_the_benchmark_in_order_of_magnitude(demos_05m):
    # the paper's timing (no flight aim): with the aim both errors are at rounding level, and their ratio noise
    library_05m = Library.build(demos_05m, BuildOptions(aim="none"))
    rows = leave_one_out(library_05m)  # shared knots: the library alone
    assert len(rows) == 4 * 45 and not any(r.refused for r in rows)
    summary = {s["method"]: s for s in loo_summary(rows)}
    sc = ThrowScenario()
    test = sc.area_grid(0.25)
    bench_cm = float(np.mean(evaluate_library(library_05m, test, "linear", sc.basket_height))) * 100
    loo_cm = summary["linear"]["landing_mean_m"] * 100
    assert 0.1 < loo_cm / bench_cm < 10, (loo_cm, bench_cm)
    # a held-out example is harder than a goal between examples, and nearest is worst
    assert loo_cm > bench_cm
    assert summary["nearest"]["landing_mean_m"] * 100 > summary["linear"]["landing_mean_m"] * 100
    assert all(np.isfinite(r.hand_rms_m) and r.hand_rms_m > 0 for r in rows)


def test_refit_folds_rebuild_the_knots(demos_1m):
    from pipeline.domain.library import BuildOptions, Library

    lib = Library.build(demos_1m, BuildOptions())
    shared = leave_one_out(lib, methods=("linear",))
    refit = leave_one_out(lib, demos_1m, methods=("linear",))
    assert [r.example_id for r in refit] == list(lib.ids)
    a = np.array([r.hand_rms_m for r in shared])
    b = np.array([r.hand_rms_m for r in refit])
    assert np.all(np.isfinite(b)) and not np.allclose(a, b, rtol=1e-9)  # other knots, other fits
    assert np.allclose(a, b, rtol=0.5)  # but the same picture


def test_coverage_classes(library_05m):
    cov = coverage(library_05m)
    f = cov.fractions()
    assert f["interpolated"] > 0.4 and f["refused"] > 0 and sum(f.values()) == pytest.approx(1.0)
    xx, yy = np.meshgrid(cov.x, cov.y)
    centre = np.argmin(np.hypot(xx - 3.2, yy - 1.1))
    corner = np.argmin(np.hypot(xx - cov.x[0], yy - cov.y[0]))
    assert cov.status.ravel()[centre] == 0 and cov.support.ravel()[centre] >= 3
    assert cov.status.ravel()[corner] == 2  # far outside the basket area: no example reaches it
    # where the map says refused, synthesis refuses too
    from pipeline.errors import PipelineError

    with pytest.raises(PipelineError):
        synthesize(library_05m, [[cov.x[0], cov.y[0]]])


@pytest.mark.parametrize("options", [BuildOptions(), BuildOptions(fit="pos", aim="none")])
def test_fold_libraries_are_the_folds_built_from_scratch(demos_1m, options):
    """Leave-one-out's folds share the knot search and the fits, yet each is the library that building
    its examples from scratch gives; the rows (every method) agree with those of such folds to 1e-9."""
    from pipeline.domain import evaluation
    from pipeline.domain.library import fold_libraries

    lib = Library.build(demos_1m, options)
    n = len(lib.ids)
    folds = dict(fold_libraries(demos_1m, options))
    assert sorted(folds) == list(range(n))
    expect_rows = []
    for i in range(n):
        alone = Library.build(demos_1m.subset([k for k in range(n) if k != i]), options)
        fold = folds[i]
        assert np.array_equal(fold.manifest.knots, alone.manifest.knots)
        assert fold.manifest.fit == alone.manifest.fit and fold.manifest.choices == alone.manifest.choices
        assert fold.ids == alone.ids and np.array_equal(fold.regressor.scales, alone.regressor.scales)
        for name in ("gram", "rhs", "coefficients"):
            assert np.array_equal(getattr(fold.regressor, name), getattr(alone.regressor, name)), name
        assert np.array_equal(fold.fit_rms, alone.fit_rms) and np.array_equal(fold.fit_max, alone.fit_max)
        expect_rows += evaluation._fold_rows(lib, demos_1m, alone, i, evaluation.METHODS, None)
    rows = leave_one_out(lib, demos_1m, options)
    assert [(r.example_id, r.method, r.refused) for r in rows] == [
        (r.example_id, r.method, r.refused) for r in expect_rows
    ]
    for name in ("trajectory_rms", "hand_rms_m", "duration_error_s", "release_error_s", "landing_error_m"):
        a = np.array([getattr(r, name) for r in rows])
        b = np.array([getattr(r, name) for r in expect_rows])
        assert np.allclose(a, b, rtol=0, atol=1e-9, equal_nan=True), name


def test_local_folds_are_the_library_without_each_example(library_05m):
    """The shared-buffer folds of the radius model are ``without(i)`` timed locally: the same arrays,
    radii and ids, and the same landing errors at the held-out goals."""
    from dataclasses import replace

    from pipeline.core.choices import TimingChoice
    from pipeline.domain.synthesis import synthesize_many

    seen = 0
    for i, fold in library_05m.local_folds():
        ref = library_05m.without(i)
        assert fold.ids == ref.ids and fold.sources == ref.sources and fold.manifest.timing.mode == "local"
        for a, b in zip(
            (fold.regressor.goals, fold.regressor.scales, fold.regressor.band, fold.regressor.rhs, fold.durations),
            (ref.regressor.goals, ref.regressor.scales, ref.regressor.band, ref.regressor.rhs, ref.durations),
            strict=True,
        ):
            assert np.array_equal(a, b)
        m = ref.manifest
        ref = replace(ref, manifest=replace(m, timing=replace(m.timing, mode=TimingChoice.LOCAL)))
        args = {"max_miss": np.inf, "allow_over_limits": True, "check_limits": False}
        goal = library_05m.goals[i]
        assert (
            synthesize_many(fold, goal, **args).landing_error[0] == synthesize_many(ref, goal, **args).landing_error[0]
        )
        seen += 1
    assert seen == len(library_05m.ids)


def test_each_fold_has_the_sample_rate_of_its_own_examples(demos_1m):
    """The folds take their examples' rates from the whole set's (computed once): with examples sampled
    at different rates, each fold's library states the median of the rates of the examples it holds."""
    from dataclasses import replace

    from pipeline.domain.library import fold_libraries

    def thinned(a, k):  # every k-th sample and the last: the same movement at a k-th of the rate
        return a[np.unique(np.r_[np.arange(0, len(a), k), len(a) - 1])]

    strides = [1 + k % 2 for k in range(len(demos_1m))]
    demos = replace(
        demos_1m,
        times=[thinned(t, k) for t, k in zip(demos_1m.times, strides, strict=True)],
        positions=[thinned(p, k) for p, k in zip(demos_1m.positions, strides, strict=True)],
        velocities=[thinned(v, k) for v, k in zip(demos_1m.velocities, strides, strict=True)],
    )
    rates = [1.0 / np.median(np.diff(t)) for t in demos.times]
    expect = {i: float(np.median(np.delete(rates, i))) for i in range(len(demos))}
    assert len(set(expect.values())) > 1  # the folds' rates differ: a fold given another's would show
    got = {i: lib.manifest.sample_rate_hz for i, lib in fold_libraries(demos, BuildOptions())}
    assert got == expect
