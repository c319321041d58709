import numpy as np
import pytest

from pipeline.core.banded import NotPositiveDefinite, band_from_dense, cholesky_solve_banded, local_normal_solve


@pytest.mark.parametrize(("n", "b"), [(1, 0), (7, 2), (40, 5), (60, 17)])
def test_matches_dense_solve(n, b):
    rng = np.random.default_rng(n)
    g = 5
    m = rng.normal(size=(g, n, n))
    mask = np.abs(np.subtract.outer(np.arange(n), np.arange(n))) <= b
    a = np.einsum("gij,gkj->gik", m * mask, m * mask) * mask + n * np.eye(n)
    rhs = rng.normal(size=(g, n, 3))
    x = cholesky_solve_banded(band_from_dense(a, b), rhs)
    ref = np.linalg.solve(a, rhs)
    for k in range(g):  # both backward stable: n eps cond(a) of the solution each (norm-wise)
        tol = 2 * n * np.finfo(float).eps * np.linalg.cond(a[k]) * np.linalg.norm(ref[k])
        assert tol < 1e-6 * np.linalg.norm(ref[k]) and np.linalg.norm(x[k] - ref[k]) <= tol


def test_not_positive_definite_names_the_system():
    a = np.stack([np.eye(4), -np.eye(4), np.eye(4)])
    with pytest.raises(NotPositiveDefinite) as err:
        cholesky_solve_banded(band_from_dense(a, 1), np.ones((3, 4, 1)))
    assert err.value.batch.tolist() == [1]


def _spd_band(rng, n, h):
    """A Gram matrix of random B-spline-like rows: banded with half-bandwidth h, SPD."""
    rows = np.zeros((4 * n, n))
    for r in range(4 * n):
        k = rng.integers(0, n - h)
        rows[r, k : k + h + 1] = rng.random(h + 1)
    return rows.T @ rows


@pytest.mark.parametrize(("g", "p", "dim"), [(1, 1, 3), (70, 3, 3), (129, 3, 7), (65, 1, 2)])
def test_local_normal_solve_matches_dense_assembly(g, p, dim):
    """Goal counts off the tile size and padded supports (zero weights) against the dense normal equations."""
    rng = np.random.default_rng(g + p)
    n_ex, nb, h = 9, 20, 5
    gram = np.stack([_spd_band(rng, nb, h) for _ in range(n_ex)])
    gband = band_from_dense(gram, h)
    rhs = rng.normal(size=(n_ex, nb, dim))
    support = np.stack([rng.permutation(n_ex)[:6] for _ in range(g)])
    w = rng.random((g, 6))
    w[:, 4:] = 0.0  # padding
    z = np.concatenate([np.ones((g, 6, 1)), rng.normal(size=(g, 6, p - 1))], axis=2)
    x = local_normal_solve(gband, rhs, support, w, z)
    into = np.full((g + 3, nb, dim), np.nan)  # a caller's result, the goals a slice of it
    assert local_normal_solve(gband, rhs, support, w, z, into[2 : g + 2]) is not None
    np.testing.assert_array_equal(into[2 : g + 2], x)
    assert np.isnan(into[:2]).all() and np.isnan(into[g + 2 :]).all()  # nothing written outside it
    for bad in (into[:g, :, :-1], into[:g].astype(np.float32), into[:g, :, ::-1]):  # shape, type, order
        with pytest.raises(ValueError, match="out must be"):
            local_normal_solve(gband, rhs, support, w, z, bad)
    for k in range(g):
        a = sum(w[k, s] * np.kron(gram[support[k, s]], np.outer(z[k, s], z[k, s])) for s in range(6))
        r = sum(w[k, s] * np.kron(rhs[support[k, s]], z[k, s][:, None]) for s in range(6))
        ref = np.linalg.solve(a, r).reshape(nb, p, dim)[:, 0]
        # both solves are backward stable: each is within n eps cond(a) of the exact solution (norm-wise)
        tol = 2 * a.shape[0] * np.finfo(float).eps * np.linalg.cond(a) * np.linalg.norm(ref)
        assert tol < 1e-3 * np.linalg.norm(ref)  # the bound itself says something
        assert np.linalg.norm(x[k] - ref) <= tol


def test_local_normal_solve_names_the_singular_goal():
    gram = np.stack([np.eye(6)] * 2)
    rhs = np.ones((2, 6, 1))
    w = np.array([[1.0, 0.5], [0.0, 0.0], [1.0, 0.0]])  # goal 1 has no weight at all
    with pytest.raises(NotPositiveDefinite) as err:
        local_normal_solve(band_from_dense(gram, 0), rhs, np.array([[0, 1]] * 3), w, np.ones((3, 2, 1)))
    assert err.value.batch.tolist() == [1]
