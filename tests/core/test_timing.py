import numpy as np
import pytest
from scipy.interpolate import NdBSpline

from pipeline.core.timing import TimingError, TimingFunction, fit_timing, tensor_design


def _f(q):
    return np.column_stack([1.0 + 0.2 * q[:, 0] - 0.05 * q[:, 0] * q[:, 1], 0.5 + 0.1 * np.sin(q[:, 1])])


def test_grid_is_interpolated_and_smooth_between():
    gx, gy = np.meshgrid(np.linspace(1.2, 5.2, 9), np.linspace(0.1, 2.1, 5))
    q = np.column_stack([gx.ravel(), gy.ravel()])
    tf = fit_timing(q, _f(q))
    assert np.allclose(tf(q), _f(q), atol=1e-12)
    rng = np.random.default_rng(0)
    test = np.column_stack([rng.uniform(1.2, 5.2, 200), rng.uniform(0.1, 2.1, 200)])
    assert np.max(np.abs(tf(test) - _f(test))) < 1e-3


def test_scattered_goals_are_smoothed_not_interpolated_wildly():
    rng = np.random.default_rng(1)
    q = np.column_stack([rng.uniform(0, 4, 40), rng.uniform(0, 2, 40)])
    tf = fit_timing(q, _f(q))
    assert tf.coefficients.shape[:2] == (6, 6)
    assert np.max(np.abs(tf(q) - _f(q))) < 5e-3


def test_round_trip_through_dict():
    q = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    tf = fit_timing(q, _f(q))
    again = TimingFunction.from_dict(tf.to_dict())
    assert np.allclose(again([[0.3, 0.7]]), tf([[0.3, 0.7]]))


def test_bad_inputs():
    with pytest.raises(TimingError, match="1 timing values per example but 2 names"):
        fit_timing([[0.0], [1.0]], [1.0, 2.0])
    with pytest.raises(TimingError, match="timing values must be finite"):
        fit_timing([[0.0], [1.0]], [[1.0, np.nan], [1.0, 1.0]])
    tf = fit_timing([[0.0, 0.0], [1.0, 1.0]], [[1.0, 0.5], [2.0, 1.0]])
    with pytest.raises(TimingError, match="goal has 3 dimensions, the timing function has 2"):
        tf([[0.0, 0.0, 0.0]])


def test_tensor_design_and_evaluation_match_scipy_inside_and_beyond_the_box():
    """The tensor-product basis against scipy's NdBSpline (a dense reference): 1, 2 and 3 goal dimensions,
    degrees 0 to 3, goals inside the box and far outside it (extrapolated)."""
    rng = np.random.default_rng(5)
    for degrees, counts in (((3,), (7,)), ((3, 1), (6, 2)), ((2, 0, 3), (4, 1, 5))):
        knots = []
        for k, nb in zip(degrees, counts, strict=True):
            if k == 0:
                knots.append(np.array([0.5, 2.5]))
            else:
                knots.append(
                    np.concatenate([np.zeros(k + 1), np.linspace(0, 2, nb - k + 1)[1:-1], np.full(k + 1, 2.0)])
                )
        q = rng.uniform(-1.0, 3.0, (50, len(degrees)))
        dense = NdBSpline.design_matrix(q, tuple(knots), degrees, extrapolate=True).toarray()
        ours = tensor_design(q, tuple(knots), degrees)
        assert ours.shape == (50, int(np.prod(counts)))
        assert np.max(np.abs(ours - dense[:, : ours.shape[1]])) < 1e-12
        coef = rng.normal(size=(*counts, 2))
        tf = TimingFunction(tuple(knots), degrees, coef, ("a", "b"))
        ref = NdBSpline(tuple(knots), coef, degrees, extrapolate=True)(q)
        assert np.max(np.abs(tf(q) - ref)) < 1e-11


def test_a_goal_dimension_that_varies_by_rounding_only_is_constant():
    """Goals on a line whose other coordinate differs by rounding (achieved, not designed goals): that
    dimension gets one constant basis function, so the line is interpolated as a 1-D grid and a goal
    beside it is not extrapolated over a 1e-16 m interval (which multiplied rounding errors by 1e12)."""
    x = np.linspace(1.37, 2.18, 5)
    y = 0.1 + np.array([1.3e-16, 0.0, 2.7e-17, 1.3e-16, 0.0])
    q = np.column_stack([x, y])
    tf = fit_timing(q, _f(q))
    assert tf.degrees[1] == 0 and tf.coefficients.shape[:2] == (5, 1)
    assert np.allclose(tf(q), _f(q), atol=1e-12)  # interpolated, one basis function per goal
    beside = np.column_stack([x, np.full(5, 0.1 - 5e-5)])
    assert np.array_equal(tf(beside), tf(np.column_stack([x, np.full(5, 0.1)])))
