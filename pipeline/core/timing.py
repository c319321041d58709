"""Timing of synthesized movements as a function of the goal (Ude et al. 2010, §III-C, eqs. 10–12).

Duration ``T`` and release time ``t_r`` of the examples are approximated by a multivariate
(tensor-product) B-spline ``f_t: R^m -> R^k`` on a uniform subdivision of the goals' bounding box,
fitted by least squares (eq. 10) and evaluated as :class:`scipy.interpolate.NdBSpline` would (eq. 11),
from the compiled basis rows of each dimension.
On a full grid of goals the basis has one function per grid line along each dimension (at most
``max_basis``), so the grid is interpolated; scattered goals get about ``n**(1/m)`` functions per
dimension and are smoothed. The minimum-norm least-squares solution keeps rank-deficient layouts
(a goal dimension that barely varies) well defined.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.core.bspline import rows_at
from pipeline.errors import PipelineError


class TimingError(PipelineError, ValueError):
    """Goals or timing values that a timing function cannot be fitted to."""


@dataclass(frozen=True)
class TimingFunction:
    """A tensor-product B-spline from goals ``(m,)`` to timing values ``(k,)`` (s).

    Attributes:
        knots: one knot vector per goal dimension.
        degrees: polynomial degree per goal dimension.
        coefficients: ``(n_1, ..., n_m, k)``.
        names: name of each output, e.g. ``("duration_s", "release_time_s")``.
    """

    knots: tuple[NDArray[np.float64], ...]
    degrees: tuple[int, ...]
    coefficients: NDArray[np.float64]
    names: tuple[str, ...]

    def __call__(self, goals: ArrayLike) -> NDArray[np.float64]:
        """Timing values ``(g, k)`` at goals ``(g, m)``; extrapolates linearly-smoothly beyond the box."""
        q = np.atleast_2d(np.asarray(goals, dtype=np.float64))
        if q.shape[1] != len(self.knots):
            raise TimingError(f"goal has {q.shape[1]} dimensions, the timing function has {len(self.knots)}")
        if len(q) == 0:
            return np.zeros((0, len(self.names)))
        design = tensor_design(q, self.knots, self.degrees)
        return np.asarray(design @ self.coefficients.reshape(design.shape[1], -1), dtype=np.float64)

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": "tensor_bspline",
            "names": list(self.names),
            "degrees": list(self.degrees),
            "knots": [k.tolist() for k in self.knots],
            "coefficients": self.coefficients.tolist(),
        }

    @staticmethod
    def from_dict(d: dict[str, Any]) -> TimingFunction:
        return TimingFunction(
            tuple(np.asarray(k, dtype=np.float64) for k in d["knots"]),
            tuple(int(k) for k in d["degrees"]),
            np.asarray(d["coefficients"], dtype=np.float64),
            tuple(d["names"]),
        )


SAME_LEVEL = 1e-9
"""Goal coordinates closer than this (relative to their size) are one level of the timing function's grid."""


def _levels(values: NDArray[np.float64], rel_tol: float = 0.01) -> int:
    """Distinct coordinate levels, counting values within ``rel_tol`` of the range as one (a grid of
    goals that were achieved rather than designed is still a grid). A dimension that varies by rounding
    only is one level: a basis over it would extrapolate the rounding errors."""
    v = np.sort(values)
    span = float(v[-1] - v[0])
    if span <= SAME_LEVEL * max(1.0, abs(float(v[0])), abs(float(v[-1]))):
        return 1
    return int(1 + np.sum(np.diff(v) > rel_tol * span))


def _axis_basis(values: NDArray[np.float64], nb: int, degree: int) -> tuple[NDArray[np.float64], int]:
    """Clamped uniform knots with ``nb`` basis functions over the range of ``values``."""
    lo, hi = float(values.min()), float(values.max())
    if nb <= 1:  # one level (:func:`_levels`): a constant
        return np.array([lo - 1.0, lo + 1.0]), 0
    k = min(degree, nb - 1)
    inner = np.linspace(lo, hi, nb - k + 1)[1:-1]
    return np.concatenate([np.full(k + 1, lo), inner, np.full(k + 1, hi)]), k


def fit_timing(
    goals: ArrayLike,
    values: ArrayLike,
    names: tuple[str, ...] = ("duration_s", "release_time_s"),
    degree: int = 3,
    max_basis: int = 12,
) -> TimingFunction:
    """Least-squares tensor-product B-spline through ``values (n, k)`` at ``goals (n, m)`` (eq. 10)."""
    q = np.atleast_2d(np.asarray(goals, dtype=np.float64))
    y = np.asarray(values, dtype=np.float64).reshape(len(q), -1)
    if y.shape[1] != len(names):
        raise TimingError(f"{y.shape[1]} timing values per example but {len(names)} names")
    if not np.all(np.isfinite(y)):
        raise TimingError("timing values must be finite")
    n, m = q.shape
    distinct = [_levels(q[:, d]) for d in range(m)]
    # A full grid of goals gets one basis function per grid line (interpolation); scattered goals
    # get about n**(1/m) per dimension, so that the fit stays overdetermined.
    per_axis = distinct if int(np.prod(distinct)) == n else [min(u, max(2, int(n ** (1 / m)))) for u in distinct]
    axes = [_axis_basis(q[:, d], min(per_axis[d], max_basis), degree) for d in range(m)]
    knots = tuple(a[0] for a in axes)
    degrees = tuple(a[1] for a in axes)
    shape = tuple(len(t) - k - 1 for t, k in zip(knots, degrees, strict=True))
    design = tensor_design(q, knots, degrees)
    coef, *_ = np.linalg.lstsq(design, y, rcond=None)
    return TimingFunction(knots, degrees, np.asarray(coef, dtype=np.float64).reshape(*shape, y.shape[1]), names)


def tensor_design(
    goals: NDArray[np.float64], knots: tuple[NDArray[np.float64], ...], degrees: tuple[int, ...]
) -> NDArray[np.float64]:
    """Dense design matrix ``(g, n_1 * ... * n_m)`` of the tensor-product basis at ``goals (g, m)``,
    extrapolated beyond the knots (C order over the dimensions, as ``coefficients.reshape``)."""
    design = np.ones((len(goals), 1))
    for d, (t, k) in enumerate(zip(knots, degrees, strict=True)):
        first, val, _ = rows_at(goals[:, d], t, k, extrapolate=True)
        axis = np.zeros((len(goals), len(t) - k - 1))
        np.put_along_axis(axis, first[:, None] + np.arange(k + 1), val, axis=1)
        design = (design[:, :, None] * axis[:, None, :]).reshape(len(goals), -1)
    return design
