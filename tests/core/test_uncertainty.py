"""The landing radius model: its support features against geometry done by hand, its calibration on
residuals of a known law, and proposals that fill the gaps of a design."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.core.uncertainty import (
    OUTSIDE_WEIGHT,
    error_field,
    fit_landing_uncertainty,
    fold_scales,
    propose_goals,
    support_features,
)

SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


def test_support_features_are_the_distances_by_hand():
    q = np.array([[0.5, 0.5], [2.0, 0.5], [-1.0, -1.0], [0.5, 1.25]])
    d_nn, outside = support_features(SQUARE, q)
    assert np.allclose(d_nn, [np.sqrt(0.5), np.hypot(1.0, 0.5), np.sqrt(2.0), np.hypot(0.5, 0.25)])
    assert np.allclose(outside, [0.0, 1.0, np.sqrt(2.0), 0.25])  # to the nearest edge or corner


def test_the_radius_is_calibrated_on_residuals_of_a_known_law():
    """Errors that scale with the support (uniform on [0, 2c s]): the 90 % radius holds for about 90 % of
    folds held out in turn, within the binomial spread of n folds."""
    rng = np.random.default_rng(4)
    goals = rng.uniform(0.0, 5.0, (200, 2))
    s = fold_scales(goals)
    errors = rng.uniform(0.0, 2.0, len(goals)) * 0.01 * s
    u = fit_landing_uncertainty(goals, errors)
    assert u is not None and u.n_folds == 200
    spread = 3 * np.sqrt(0.9 * 0.1 / u.n_folds)
    assert abs(u.coverage - 0.9) < spread
    assert u.ratio == pytest.approx(2.0 * 0.01 * 0.9, rel=0.1)  # the law's own 90 % quantile
    far = np.array([[20.0, 2.5]])  # extrapolated: a larger radius than anywhere inside
    assert u.radius(goals, far)[0] > u.radius(goals, goals[:1])[0] + OUTSIDE_WEIGHT * 10 * u.ratio
    assert fit_landing_uncertainty(goals[:4], errors[:4]) is None  # too few folds to learn from


def test_proposals_fill_the_gaps_where_the_errors_are():
    xx, yy = np.meshgrid(np.arange(5.0), np.arange(3.0))
    grid = np.column_stack([xx.ravel(), yy.ravel()])
    hole = grid[7]  # (2, 1): the middle of the design
    design = np.delete(grid, 7, axis=0)
    fx, fy = np.meshgrid(np.linspace(0, 4, 41), np.linspace(0, 2, 21))
    area = np.column_stack([fx.ravel(), fy.ravel()])
    (first,) = propose_goals(design, area, area, 1)
    assert np.linalg.norm(first - hole) <= 0.1 + 1e-9  # the hole, to the area grid and the tie between neighbours
    # errors large on the left: the proposals move there
    errors = np.where(design[:, 0] < 1.5, 1.0, 0.01)
    picks = propose_goals(grid, area, area, 3, error_field(grid, np.where(grid[:, 0] < 1.5, 1.0, 0.01), area))
    assert np.all(picks[:, 0] < 1.5), picks
    assert error_field(design, errors, design[:1])[0] == pytest.approx(errors[0], rel=1e-6)


@pytest.mark.parametrize("seed", range(6))
def test_hull_without_qhull_is_qhulls(seed):
    """The monotone-chain hull has Qhull's vertices (collinear and repeated goals dropped), and the distance
    outside it is the distance to the nearest of Qhull's edges."""
    from scipy.spatial import ConvexHull, Delaunay

    from pipeline.core.uncertainty import _hull_2d, _outside_hull_2d

    rng = np.random.default_rng(seed)
    p = rng.uniform(0, 4, (int(rng.integers(4, 60)), 2))
    if seed % 2:
        p = np.round(p * 2) / 2  # a grid: points on the hull's edges, repeated goals
    hull = ConvexHull(p)
    assert {tuple(v) for v in _hull_2d(p)} == {tuple(v) for v in p[hull.vertices]}
    q = np.r_[rng.uniform(-2, 6, (300, 2)), p]
    a, b = p[hull.simplices[:, 0]], p[hull.simplices[:, 1]]
    t = np.clip(np.einsum("gek,ek->ge", q[:, None] - a, b - a) / np.sum((b - a) ** 2, axis=1), 0, 1)
    edge = np.min(np.linalg.norm(q[:, None] - (a + t[..., None] * (b - a)), axis=2), axis=1)
    got = _outside_hull_2d(p, q)
    inside = Delaunay(p[hull.vertices]).find_simplex(q) >= 0
    assert np.array_equal(got == 0, inside | (edge == 0))
    assert np.allclose(got[~inside], edge[~inside], rtol=0, atol=1e-12)
