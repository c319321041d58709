"""Where to demonstrate next: the goals that most lower the predicted landing error over a library's
goal area (:func:`pipeline.core.uncertainty.propose_goals` on a grid, weighted by the error the
leave-one-out residuals predict there)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from pipeline.core.uncertainty import error_field, propose_goals
from pipeline.domain.library import Library

__all__ = ["AREA_STEP_M", "MAX_AREA_POINTS", "next_goals"]


AREA_STEP_M = 0.1
"""Grid of the goal area that proposals are scored on and chosen from, m (coarser for a large area)."""
MAX_AREA_POINTS = 2500
"""Most grid points: the greedy search holds a (points x points) distance matrix."""


def next_goals(lib: Library, n: int, errors: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """The ``n`` goals to demonstrate next: those that most lower the predicted landing error over the
    examples' goal area (their bounding box, on a grid): the radius scale weighted by the error the
    leave-one-out ``errors (n,)`` of the examples predict there (:func:`propose_goals`)."""
    gx, gy = lib.frame.goal_xy
    goals = lib.goals[:, [gx, gy]]
    lo, hi = goals.min(axis=0), goals.max(axis=0)
    step = max(AREA_STEP_M, float(np.sqrt(np.prod(hi - lo + AREA_STEP_M) / MAX_AREA_POINTS)))
    xs, ys = (np.arange(lo[k], hi[k] + 1e-9, step) for k in range(2))
    xx, yy = np.meshgrid(xs, ys)
    area = np.column_stack([xx.ravel(), yy.ravel()])
    weights = error_field(goals, errors, area) if errors is not None and np.isfinite(errors).any() else None
    return propose_goals(goals, area, area, n, weights)
