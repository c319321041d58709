"""Peak joint rates of re-timed B-spline movements, vectorized over goals: what a limit check needs.

A movement ``q(t) = sum_k B_k(t / T) c_k`` has ``d^r q / dt^r = sum_k B_k^(r)(s) c_k / T^r``; the
peaks are taken on a dense grid of normalized time, the same for every goal, so a batch is a few
matrix products.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from pipeline.core.bspline import evaluate_orders, n_basis

CHECK_POINTS = 1001
"""Grid of normalized time the peaks are taken on (1 ms apart for a 1 s movement, finer than the 500 Hz
a controller is sent)."""
CHUNK = 256


def peak_rates(
    knots: NDArray[np.float64],
    coefficients: NDArray[np.float64],
    durations: NDArray[np.float64],
    orders: tuple[int, ...] = (1, 2),
    points: int = CHECK_POINTS,
) -> dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """Per derivative order ``r``: the peak ``|d^r q / dt^r|`` ``(g, D)`` of each goal's movement
    (coefficients ``(g, N, D)``, durations ``(g,)`` s) and the time it is reached ``(g, D)``, s."""
    s = np.linspace(0.0, 1.0, points)
    g, _, d = coefficients.shape
    out = {r: (np.zeros((g, d)), np.zeros((g, d))) for r in orders}
    bases = evaluate_orders(np.eye(n_basis(knots)), knots, s, tuple(orders))  # (S, N) each
    for r, basis in zip(orders, bases, strict=True):
        for lo in range(0, g, CHUNK):
            c = coefficients[lo : lo + CHUNK]
            rate = np.abs(np.einsum("sn,gnd->gsd", basis, c)) / durations[lo : lo + CHUNK, None, None] ** r
            k = np.argmax(rate, axis=1)  # (g, D)
            out[r][0][lo : lo + CHUNK] = np.take_along_axis(rate, k[:, None, :], axis=1)[:, 0, :]
            out[r][1][lo : lo + CHUNK] = s[k] * durations[lo : lo + CHUNK, None]
    return out
