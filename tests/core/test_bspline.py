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
