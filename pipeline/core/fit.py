"""Least-squares spline fits of many time-normalized examples on one shared knot vector.

All examples are stacked into one :class:`SampleSet`: ``n`` samples in total, each with its
example index, normalized time ``s`` in [0, 1], position ``p`` (D values) and, optionally, the
velocity with respect to normalized time ``dp/ds = T_i * dp/dt`` (D values).

The per-example normal equations ``G_i b = r_i`` (``G_i`` of shape ``(N, N)``, ``r_i`` of shape
``(N, D)``) are the building blocks of the paper's eq. (6): its weighted sparse system is the
weighted sum of these Gram matrices, which is what makes batched synthesis cheap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from pipeline.core.bspline import DEGREE, SplineError, design_matrix, n_basis


@dataclass(frozen=True)
class SampleSet:
    """Samples of all examples, stacked.

    Attributes:
        example: ``(n,)`` int, index of the example each sample belongs to (0 .. n_examples-1).
        s: ``(n,)`` normalized time ``t / T_i`` in [0, 1].
        position: ``(n, D)`` positions (m, or rad in joint space).
        velocity: ``(n, D)`` velocity with respect to normalized time (m or rad per unit s),
            or ``None`` when only positions are fitted.
        n_examples: number of examples.
    """

    example: NDArray[np.int64]
    s: NDArray[np.float64]
    position: NDArray[np.float64]
    velocity: NDArray[np.float64] | None
    n_examples: int

    def __post_init__(self) -> None:
        n = self.s.shape[0]
        if self.example.shape != (n,) or self.position.ndim != 2 or self.position.shape[0] != n:
            raise SplineError(
                f"samples: example {self.example.shape}, s {self.s.shape} and position "
                f"{self.position.shape} must describe the same {n} samples"
            )
        if self.velocity is not None and self.velocity.shape != self.position.shape:
            raise SplineError(
                f"samples: velocity shape {self.velocity.shape} differs from position shape {self.position.shape}"
            )

    @property
    def dim(self) -> int:
        return int(self.position.shape[1])

    @staticmethod
    def from_examples(
        times: list[NDArray[np.float64]],
        durations: NDArray[np.float64],
        positions: list[NDArray[np.float64]],
        velocities: list[NDArray[np.float64]] | None = None,
    ) -> SampleSet:
        """Stack examples given in real time: ``times[i]`` (s) ``(n_i,)``, ``positions[i]`` ``(n_i, D)``,
        ``velocities[i]`` (per second) ``(n_i, D)``; ``durations[i] = T_i`` (s)."""
        durations = np.asarray(durations, dtype=np.float64)
        counts = np.array([len(t) for t in times])
        example = np.repeat(np.arange(len(times)), counts)
        s = np.concatenate([np.asarray(t, dtype=np.float64) / d for t, d in zip(times, durations, strict=True)])
        p = np.concatenate(positions).astype(np.float64)
        v = None
        if velocities is not None:
            v = np.concatenate(
                [np.asarray(vi, dtype=np.float64) * d for vi, d in zip(velocities, durations, strict=True)]
            )
        return SampleSet(example, np.clip(s, 0.0, 1.0), p, v, len(times))


def _block_design(samples: SampleSet, knots: NDArray[np.float64], nu: int, degree: int) -> sp.csr_array:
    """``(n, n_examples * N)`` matrix whose row j holds the basis row of sample j in its example's block."""
    a = design_matrix(samples.s, knots, degree, nu).tocsr()
    n = n_basis(knots, degree)
    rows_of = np.repeat(np.arange(a.shape[0]), np.diff(a.indptr))
    cols = a.indices + samples.example[rows_of] * n
    return sp.csr_array((a.data, cols, a.indptr), shape=(a.shape[0], samples.n_examples * n))


def normal_equations(
    samples: SampleSet,
    knots: NDArray[np.float64],
    velocity_weight: float = 0.0,
    degree: int = DEGREE,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per-example Gram matrices ``G (n_examples, N, N)`` and right-hand sides ``r (n_examples, N, D)``.

    ``G_i = A_i^T A_i + w A'_i^T A'_i`` and ``r_i = A_i^T p_i + w A'_i^T (dp/ds)_i`` with ``A_i`` the
    collocation matrix of example i, ``A'_i`` its derivative and ``w = velocity_weight`` (the
    velocity rows are used only when the samples carry velocities and ``w > 0``).
    """
    n = n_basis(knots, degree)
    x = _block_design(samples, knots, 0, degree)
    gram = (x.T @ x).tocoo()
    rhs = x.T @ samples.position
    if velocity_weight > 0:
        if samples.velocity is None:
            raise SplineError("a velocity weight was given but the samples carry no velocities")
        xd = _block_design(samples, knots, 1, degree)
        gram = (gram + velocity_weight * (xd.T @ xd)).tocoo()
        rhs = rhs + velocity_weight * (xd.T @ samples.velocity)
    g = np.zeros((samples.n_examples, n, n))
    g[gram.row // n, gram.row % n, gram.col % n] = gram.data
    return g, np.asarray(rhs).reshape(samples.n_examples, n, samples.dim)


def solve_examples(gram: NDArray[np.float64], rhs: NDArray[np.float64]) -> NDArray[np.float64]:
    """Each example's own least-squares coefficients ``(n_examples, N, D)``."""
    return np.asarray(np.linalg.solve(gram, rhs), dtype=np.float64)


def evaluate_samples(
    samples: SampleSet,
    knots: NDArray[np.float64],
    coefficients: NDArray[np.float64],
    nu: int = 0,
    degree: int = DEGREE,
) -> NDArray[np.float64]:
    """Value (``nu = 0``) or normalized-time derivative of every sample's own example spline, ``(n, D)``."""
    x = _block_design(samples, knots, nu, degree)
    return np.asarray(x @ coefficients.reshape(-1, coefficients.shape[-1]))


def sample_errors(
    samples: SampleSet,
    knots: NDArray[np.float64],
    coefficients: NDArray[np.float64],
    velocity_weight: float = 0.0,
    degree: int = DEGREE,
) -> NDArray[np.float64]:
    """Squared error of every sample, ``||dp||^2 + w ||d(dp/ds)||^2`` (eq. 2, squared), shape ``(n,)``."""
    err = np.sum((evaluate_samples(samples, knots, coefficients, 0, degree) - samples.position) ** 2, axis=1)
    if velocity_weight > 0 and samples.velocity is not None:
        dv = evaluate_samples(samples, knots, coefficients, 1, degree) - samples.velocity
        err = err + velocity_weight * np.sum(dv**2, axis=1)
    return np.asarray(err, dtype=np.float64)


def state_at(
    t: NDArray[np.float64], p: NDArray[np.float64], v: NDArray[np.float64], tq: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Position and velocity ``(D,)`` at time ``tq`` between samples ``t (n,)`` of positions and
    velocities ``(n, D)``: the cubic Hermite segment through the two samples around it."""
    from scipy.interpolate import CubicHermiteSpline

    k = int(np.clip(np.searchsorted(t, tq), 1, len(t) - 1))
    h = CubicHermiteSpline(t[k - 1 : k + 1], p[k - 1 : k + 1], v[k - 1 : k + 1], axis=0)
    return np.asarray(h(tq)), np.asarray(h(tq, 1))
