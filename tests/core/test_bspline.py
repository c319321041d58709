import numpy as np
import pytest
from scipy.interpolate import BSpline

from pipeline.core import bspline
from pipeline.core.bspline import SplineError


def test_initial_knots_are_the_papers_K1():
    k = bspline.clamped_knots()
    assert k.tolist() == [0.0] * 6 + [1.0] * 6
    assert bspline.n_basis(k) == 6


def test_partition_of_unity_and_nonnegativity():
    k = bspline.clamped_knots([0.1, 0.35, 0.36, 0.8])
    s = np.linspace(0, 1, 1001)
    a = bspline.design_matrix(s, k).toarray()
    assert np.allclose(a.sum(axis=1), 1.0, atol=1e-13)
    assert a.min() >= 0
    # derivatives of a partition of unity sum to zero
    assert np.allclose(bspline.design_matrix(s, k, nu=1).toarray().sum(axis=1), 0.0, atol=1e-9)
    assert np.allclose(bspline.design_matrix(s, k, nu=2).toarray().sum(axis=1), 0.0, atol=1e-7)


@pytest.mark.parametrize("nu", [1, 2, 3])
def test_derivative_basis_matches_scipy_derivative(nu):
    rng = np.random.default_rng(1)
    k = bspline.clamped_knots(np.sort(rng.random(7)))
    c = rng.normal(size=(bspline.n_basis(k), 3))
    s = np.linspace(0, 1, 301)
    ours = bspline.design_matrix(s, k, nu=nu) @ c
    ref = BSpline(k, c, 5).derivative(nu)(s)
    assert np.allclose(ours, ref, rtol=1e-10, atol=1e-8 * np.abs(ref).max())


def test_derivative_against_dense_finite_differences():
    k = bspline.clamped_knots([0.3, 0.6])
    c = np.random.default_rng(2).normal(size=(bspline.n_basis(k), 2))
    s = np.linspace(0.01, 0.99, 50)
    h = 1e-6
    fd = (bspline.evaluate(c, k, s + h) - bspline.evaluate(c, k, s - h)) / (2 * h)
    assert np.allclose(bspline.evaluate(c, k, s, nu=1), fd, atol=1e-6)


def test_retime_scales_velocity_by_one_over_T_and_acceleration_by_one_over_T2():
    k = bspline.clamped_knots([0.25, 0.5, 0.75])
    c = np.random.default_rng(3).normal(size=(bspline.n_basis(k), 3))
    T = 1.37
    kt = bspline.retime(k, T)
    s = np.linspace(0, 1, 77)
    assert np.allclose(bspline.evaluate(c, kt, s * T), bspline.evaluate(c, k, s))
    assert np.allclose(bspline.evaluate(c, kt, s * T, nu=1), bspline.evaluate(c, k, s, nu=1) / T)
    assert np.allclose(bspline.evaluate(c, kt, s * T, nu=2), bspline.evaluate(c, k, s, nu=2) / T**2)


def test_schoenberg_whitney():
    k = bspline.clamped_knots([0.5])
    assert bspline.schoenberg_whitney(np.linspace(0, 1, 20), k)
    assert not bspline.schoenberg_whitney(np.linspace(0, 1, 6), k)  # 7 basis functions, 6 sites
    assert bspline.schoenberg_whitney(np.r_[np.linspace(0, 0.4, 10), 1.0], k)
    assert not bspline.schoenberg_whitney(np.linspace(0, 0.4, 10), k)  # nothing beyond the interior knot


def test_bad_inputs():
    with pytest.raises(SplineError, match=r"interior knots must lie strictly inside \(0, 1\), got \[0.0, 0.5\]"):
        bspline.clamped_knots([0.0, 0.5])
    with pytest.raises(SplineError, match=r"parameters must lie in \[0.0, 1.0\], got \[-0.1, 1.0\]"):
        bspline.design_matrix([-0.1, 1.0], bspline.clamped_knots())
    with pytest.raises(SplineError, match="duration must be a positive number of seconds, got 0"):
        bspline.retime(bspline.clamped_knots(), 0)
    with pytest.raises(SplineError, match="expected 6 coefficients for these knots, got 5"):
        bspline.evaluate(np.zeros((5, 3)), bspline.clamped_knots(), [0.5])


def test_rows_at_are_the_non_zero_columns_of_the_design_matrices():
    """The compiled de Boor rows (values and first derivatives) against scipy's collocation matrices, on
    uneven knots, at both ends and exactly on interior knots."""
    knots = bspline.clamped_knots([0.1, 0.15, 0.5, 0.52, 0.9])
    s = np.concatenate([[0.0, 1.0, 0.1, 0.5, 0.9], np.random.default_rng(2).random(200)])
    first, val, der = bspline.rows_at(s, knots)
    for nu, rows in ((0, val), (1, der)):
        dense = bspline.design_matrix(s, knots, nu=nu).toarray()
        ours = np.zeros_like(dense)
        np.put_along_axis(ours, first[:, None] + np.arange(bspline.DEGREE + 1), rows, axis=1)
        assert np.max(np.abs(ours - dense)) < 1e-12 * max(1.0, np.abs(dense).max())
    with pytest.raises(bspline.SplineError, match=r"parameters must lie in \[0.0, 1.0\]"):
        bspline.rows_at(np.array([1.5]), knots)


def test_extrapolated_rows_follow_the_end_polynomials_as_scipy_does():
    knots = bspline.clamped_knots([0.2, 0.7], degree=3)
    c = np.random.default_rng(3).normal(size=bspline.n_basis(knots, 3))
    s = np.array([-0.5, -0.01, 0.0, 0.5, 1.0, 1.02, 2.0])
    first, val, der = bspline.rows_at(s, knots, 3, extrapolate=True)
    cols = first[:, None] + np.arange(4)
    ref = BSpline(knots, c, 3, extrapolate=True)
    assert np.allclose(np.sum(val * c[cols], axis=1), ref(s), rtol=0, atol=1e-12)
    assert np.allclose(np.sum(der * c[cols], axis=1), ref(s, 1), rtol=0, atol=1e-11)


@pytest.mark.parametrize("shape", [(), (3,), (2, 4)])
def test_evaluate_orders_against_scipy_every_derivative_and_nan_outside(shape):
    """The compiled evaluation against scipy's BSpline (a dense reference), for every derivative order up
    to the degree (beyond it: zero), on uneven knots with a repeated interior knot, at the ends, on the knots and
    outside the range (NaN, as ``extrapolate=False``)."""
    rng = np.random.default_rng(4)
    knots = bspline.clamped_knots([0.1, 0.35, 0.35, 0.36, 0.8])
    c = rng.normal(size=(bspline.n_basis(knots), *shape))
    s = np.concatenate([[0.0, 1.0, 0.1, 0.35, 0.8, -0.2, 1.3, np.nan], rng.random(300)])
    orders = (0, 1, 2, 3, 4, 5)
    ours = bspline.evaluate_orders(c, knots, s, (*orders, 6, 7))
    for nu, got in zip(orders, ours[: len(orders)], strict=True):
        ref = BSpline(knots, c, bspline.DEGREE, extrapolate=False)(s, nu)
        assert got.shape == ref.shape == (len(s), *shape)
        assert np.array_equal(np.isnan(got), np.isnan(ref))
        ok = ~np.isnan(ref)
        assert np.max(np.abs(got[ok] - ref[ok])) <= 1e-9 * max(1.0, np.abs(ref[ok]).max())
    assert np.all(np.isnan(ours[0][5:8]))
    for beyond in ours[-2:]:
        assert np.all(beyond[np.isfinite(ours[0])] == 0.0) and np.all(np.isnan(beyond[5:8]))


@pytest.mark.parametrize("by_runs", [False, True])
def test_rows_after_a_knot_insertion_equal_a_fresh_evaluation_bit_for_bit(by_runs):
    """The knot search's incremental rows: sites near the new knot evaluated again, the others shifted,
    equal to evaluating every site on the new knots (ends, sites on knots, a repeated knot included);
    ``by_runs``: the sites' increasing runs bisected (here short runs of random sites, and long ones)."""
    rng = np.random.default_rng(5)
    s = np.concatenate([[0.0, 1.0], rng.random(3000), np.linspace(0, 1, 41)])
    interior = list(np.sort(rng.random(12)))
    for new in [*rng.random(6), 1e-3, 0.999, interior[4]]:  # the last one is already a knot
        old_knots = bspline.clamped_knots(interior)
        new_knots = bspline.clamped_knots(sorted([*interior, new]))
        rows = bspline.rows_at(s, old_knots)
        runs = bspline.increasing_runs(s) if by_runs else None
        got = bspline.insert_knot_rows(s, rows, new_knots, new, runs=runs)
        want = bspline.rows_at(s, new_knots)
        for g, w in zip(got, want, strict=True):
            np.testing.assert_array_equal(g, w)
        interior = sorted({*interior, new})


def test_bisection_is_numpys_searchsorted():
    from pipeline.core.bspline import bisect

    rng = np.random.default_rng(5)
    knots = bspline.clamped_knots(np.sort(np.r_[rng.uniform(0.05, 0.95, 9), 0.5, 0.5]))  # a double knot
    sites = np.r_[rng.uniform(-0.2, 1.2, 200), knots, np.nextafter(knots, 2), np.nextafter(knots, -1),
                  np.nan, np.inf, -np.inf, -0.0]  # fmt: skip
    for right, side in ((True, "right"), (False, "left")):
        got = np.array([bisect(knots, 0, knots.size, float(u), right) for u in sites])
        assert np.array_equal(got, np.searchsorted(knots, sites, side=side))
    lo, hi = 3, knots.size - 4  # within a range: the same as searching the slice
    got = np.array([bisect(knots, lo, hi, float(u), True) for u in sites])
    assert np.array_equal(got, lo + np.searchsorted(knots[lo:hi], sites, side="right"))


def test_the_triangle_written_out_at_degree_5_is_the_loops_bits():
    """:func:`bspline._de_boor_5` (the rows' triangle at the usual degree, in registers) against the loop it
    writes out, on sites in every span of knots close together and far apart, at the ends, and outside."""
    from pipeline.core import jit

    jit.use_jit()
    rng = np.random.default_rng(8)
    for trial in range(60):
        interior = np.sort(np.r_[rng.uniform(0.0, 1.0, 7), 0.4 + 1e-9 * rng.random(2)])
        knots = bspline.clamped_knots(interior)
        nb = bspline.n_basis(knots)
        u = np.r_[rng.uniform(-0.1, 1.1, 2), 0.0, 1.0] if trial % 3 == 0 else rng.random(4)
        span = np.clip(np.searchsorted(knots, u, side="right") - 1, bspline.DEGREE, nb - 1).astype(np.int64)
        v5, d5, v, d = (np.empty(4 * (bspline.DEGREE + 1)) for _ in range(4))
        bspline._de_boor_5(u, span, knots, v5, d5)
        bspline._de_boor(u, span, knots, bspline.DEGREE, v, d, np.empty((5, v.size)))
        np.testing.assert_array_equal(v5, v, strict=True)
        np.testing.assert_array_equal(d5, d, strict=True)
        assert np.all(np.isfinite(v))
