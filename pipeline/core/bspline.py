"""Clamped B-splines on the normalized time interval [0, 1] (Ude et al. 2010, §III, eq. 1).

A movement is ``M(s) = sum_k b_k B_k(s)`` with ``B_k`` the degree-5 ("fifth order") B-spline
basis on a clamped knot vector: ``degree + 1`` copies of 0, the interior knots, ``degree + 1``
copies of 1. Coefficients ``b`` have shape ``(N, D)`` for ``N`` basis functions and a
``D``-dimensional trajectory (3 for a Cartesian hand path, 7 for a 7-DoF arm).

The basis is evaluated with :func:`scipy.interpolate.BSpline.design_matrix`; derivative bases use
the standard identity that the derivative of a degree-p spline is a degree-(p-1) spline on the
knot vector with its first and last knot removed.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import BSpline

from pipeline.errors import PipelineError

DEGREE = 5
"""Polynomial degree of the movement splines (the paper's "fifth order")."""


class SplineError(PipelineError, ValueError):
    """Invalid knots, parameters or data for a spline operation."""


def clamped_knots(interior: ArrayLike = (), degree: int = DEGREE) -> NDArray[np.float64]:
    """Clamped knot vector on [0, 1]: ``degree + 1`` zeros, sorted ``interior``, ``degree + 1`` ones.

    With no interior knots and degree 5 this is the paper's initial sequence K1 of 12 knots.
    """
    inner = np.sort(np.asarray(interior, dtype=np.float64).ravel())
    if inner.size and (inner[0] <= 0.0 or inner[-1] >= 1.0):
        raise SplineError(f"interior knots must lie strictly inside (0, 1), got [{inner[0]}, {inner[-1]}]")
    return np.concatenate([np.zeros(degree + 1), inner, np.ones(degree + 1)])


def n_basis(knots: NDArray[np.float64], degree: int = DEGREE) -> int:
    """Number of basis functions defined by a knot vector."""
    return int(len(knots) - degree - 1)


def _check_params(s: NDArray[np.float64], knots: NDArray[np.float64]) -> None:
    if s.ndim != 1:
        raise SplineError(f"parameters must be a 1-D array, got shape {s.shape}")
    if s.size and (np.min(s) < knots[0] or np.max(s) > knots[-1]):
        raise SplineError(f"parameters must lie in [{knots[0]}, {knots[-1]}], got [{np.min(s)}, {np.max(s)}]")


def design_matrix(s: ArrayLike, knots: NDArray[np.float64], degree: int = DEGREE, nu: int = 0) -> sp.csr_array:
    """Sparse collocation matrix ``A[j, k] = d^nu B_k / ds^nu (s_j)``, shape ``(len(s), N)``.

    Every row has exactly ``degree + 1`` stored entries in consecutive columns (for ``nu = 0``).
    """
    x = np.asarray(s, dtype=np.float64)
    _check_params(x, knots)
    if nu == 0:
        return BSpline.design_matrix(x, knots, degree)
    if nu > degree:
        raise SplineError(f"derivative order {nu} exceeds degree {degree}")
    # d/ds sum_k b_k B_{k,p} = sum_k p (b_k - b_{k-1}) / (t_{k+p} - t_k) B_{k,p-1} on t[1:-1].
    n = n_basis(knots, degree)
    span = knots[degree + 1 : degree + n] - knots[1:n]
    scale = np.where(span > 0, degree / np.where(span > 0, span, 1.0), 0.0)
    rows = np.repeat(np.arange(n - 1), 2)
    cols = np.stack([np.arange(n - 1), np.arange(1, n)], axis=1).ravel()
    vals = np.stack([-scale, scale], axis=1).ravel()
    diff = sp.csr_array((vals, (rows, cols)), shape=(n - 1, n))
    lower = design_matrix(x, knots[1:-1], degree - 1, nu - 1)
    return sp.csr_array(lower @ diff)


def basis_rows(
    s: NDArray[np.float64], knots: NDArray[np.float64], degree: int = DEGREE
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Dense per-row view of the basis: values ``(n, degree+1)`` and their column indices ``(n, degree+1)``."""
    a = design_matrix(s, knots, degree)
    return a.data.reshape(-1, degree + 1), a.indices.reshape(-1, degree + 1).astype(np.int64)


def evaluate(
    coefficients: NDArray[np.float64],
    knots: NDArray[np.float64],
    s: ArrayLike,
    nu: int = 0,
    degree: int = DEGREE,
) -> NDArray[np.float64]:
    """Evaluate a spline (coefficients ``(N, D)``) or its ``nu``-th derivative at ``s``: shape ``(len(s), D)``."""
    return evaluate_orders(coefficients, knots, s, (nu,), degree)[0]


def evaluate_orders(
    coefficients: NDArray[np.float64],
    knots: NDArray[np.float64],
    s: ArrayLike,
    orders: tuple[int, ...],
    degree: int = DEGREE,
) -> list[NDArray[np.float64]]:
    """:func:`evaluate` for each derivative order in ``orders``, from one spline object."""
    c = np.asarray(coefficients, dtype=np.float64)
    if c.shape[0] != n_basis(knots, degree):
        raise SplineError(f"expected {n_basis(knots, degree)} coefficients for these knots, got {c.shape[0]}")
    x = np.asarray(s, dtype=np.float64)
    spline = BSpline(knots, c, degree, extrapolate=False)
    return [np.asarray(spline(x, nu)) for nu in orders]


def retime(knots: NDArray[np.float64], duration: float) -> NDArray[np.float64]:
    """Knot vector K' = T * K (eq. 12): the same coefficients then define the movement on [0, T].

    Velocities of the re-timed spline are the normalized ones divided by T, accelerations by T**2.
    """
    if not np.isfinite(duration) or duration <= 0:
        raise SplineError(f"duration must be a positive number of seconds, got {duration}")
    return np.asarray(knots, dtype=np.float64) * float(duration)


def schoenberg_whitney(s: ArrayLike, knots: NDArray[np.float64], degree: int = DEGREE) -> bool:
    """True if the sites ``s`` admit a unique least-squares spline fit on ``knots``.

    Schoenberg–Whitney: there is an increasing subsequence of sites ``x_0 < ... < x_{N-1}`` with
    ``B_k(x_k) != 0`` for every basis function ``k``; checked greedily on the sorted sites.
    """
    x = np.unique(np.asarray(s, dtype=np.float64))
    n = n_basis(knots, degree)
    if x.size < n:
        return False
    values, cols = basis_rows(x, knots, degree)
    used = -1
    for k in range(n):
        hits = np.nonzero(((cols == k) & (values > 0)).any(axis=1))[0]
        hits = hits[hits > used]
        if hits.size == 0:
            return False
        used = int(hits[0])
    return True
