"""Batched solver for symmetric positive definite banded systems.

LAPACK's banded routines (``scipy.linalg.solveh_banded``) solve one system per call; synthesis solves
thousands of small systems with the same band, one per query goal. Here the loops run over the
rows of the band (a few hundred) and every step is vectorized over the batch.

Storage is lower band, column-wise: ``ab[g, j, d] = A_g[j + d, j]`` for ``d = 0 .. b``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


class NotPositiveDefinite(ArithmeticError):
    """A pivot of the Cholesky factorization was not positive; ``batch`` holds the failing systems."""

    def __init__(self, batch: NDArray[np.int64]) -> None:
        super().__init__(f"{batch.size} system(s) are not positive definite")
        self.batch = batch


def band_from_dense(a: NDArray[np.float64], bandwidth: int) -> NDArray[np.float64]:
    """Lower band storage ``(g, n, b + 1)`` of dense symmetric matrices ``(g, n, n)`` (for tests)."""
    g, n, _ = a.shape
    ab = np.zeros((g, n, bandwidth + 1))
    for d in range(bandwidth + 1):
        ab[:, : n - d, d] = np.diagonal(a, offset=-d, axis1=1, axis2=2)
    return ab


def cholesky_solve_banded(ab: NDArray[np.float64], rhs: NDArray[np.float64]) -> NDArray[np.float64]:
    """Solve ``A_g x_g = rhs_g`` for banded SPD ``A_g`` given in lower band storage.

    Args:
        ab: ``(g, n, b + 1)`` lower band of each matrix; not modified.
        rhs: ``(g, n, k)`` right-hand sides.

    Returns:
        ``(g, n, k)`` solutions.

    Raises:
        NotPositiveDefinite: naming the systems whose factorization broke down.
    """
    g, n, w = ab.shape
    b = w - 1
    # The batch is the last (contiguous) axis: every step below is a few strided vector operations over
    # all goals at once. Pad with b identity rows so that every column update has a full window.
    fac = np.zeros((n + b, w, g))
    fac[:n] = ab.transpose(1, 2, 0)
    fac[n:, 0] = 1.0
    bad = np.zeros(g, dtype=bool)
    for j in range(n):
        piv = fac[j, 0]
        bad |= ~(piv > 0)
        root = np.sqrt(np.where(piv > 0, piv, 1.0))
        fac[j, 0] = root
        col = fac[j, 1:] / root
        fac[j, 1:] = col
        # A[j+1+d2, j+1+d1] -= L[j+1+d2, j] L[j+1+d1, j] (d1 <= d2), stored at column j+1+d1, offset d2-d1.
        for d1 in range(b):
            fac[j + 1 + d1, : b - d1] -= col[d1] * col[d1:]
    if bad.any():
        raise NotPositiveDefinite(np.nonzero(bad)[0])
    lower = fac[:n]
    pad = np.zeros((n + b, rhs.shape[2], g))
    pad[:n] = np.asarray(rhs, dtype=np.float64).transpose(1, 2, 0)
    # Forward: L y = rhs, column-oriented (subtract column j from the rows below it).
    for j in range(n):
        pad[j] /= lower[j, 0]
        pad[j + 1 : j + 1 + b] -= lower[j, 1:, None, :] * pad[j][None]
    # Backward: L^T x = y.
    for j in range(n - 1, -1, -1):
        pad[j] -= np.einsum("dg,dkg->kg", lower[j, 1:], pad[j + 1 : j + 1 + b])
        pad[j] /= lower[j, 0]
    return np.ascontiguousarray(pad[:n].transpose(2, 0, 1))
