import numpy as np
import pytest

from pipeline.core.banded import NotPositiveDefinite, band_from_dense, cholesky_solve_banded


@pytest.mark.parametrize(("n", "b"), [(1, 0), (7, 2), (40, 5), (60, 17)])
def test_matches_dense_solve(n, b):
    rng = np.random.default_rng(n)
    g = 5
    m = rng.normal(size=(g, n, n))
    mask = np.abs(np.subtract.outer(np.arange(n), np.arange(n))) <= b
    a = np.einsum("gij,gkj->gik", m * mask, m * mask) * mask + n * np.eye(n)
    rhs = rng.normal(size=(g, n, 3))
    x = cholesky_solve_banded(band_from_dense(a, b), rhs)
    assert np.allclose(x, np.linalg.solve(a, rhs), rtol=1e-10, atol=1e-12)


def test_not_positive_definite_names_the_system():
    a = np.stack([np.eye(4), -np.eye(4), np.eye(4)])
    with pytest.raises(NotPositiveDefinite) as err:
        cholesky_solve_banded(band_from_dense(a, 1), np.ones((3, 4, 1)))
    assert err.value.batch.tolist() == [1]
