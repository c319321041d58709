import numpy as np
import pytest

from pipeline.core.timing import TimingError, TimingFunction, fit_timing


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
