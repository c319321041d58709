"""The paper's designed throwing demonstrations (§IV-A) as a :class:`Demonstrations` set."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from pipeline.core.throw_design import ThrowScenario, design_throw
from pipeline.domain.demonstrations import Demonstrations
from pipeline.domain.flight import BallFlight
from pipeline.errors import PipelineError

__all__ = ["DesignError", "designed_demonstrations", "simulate_grid"]


class DesignError(PipelineError, ValueError):
    """Options the designed demonstrations cannot be made with."""


MIN_SPACING_M = 0.03
"""Closest basket grid: baskets nearer than the repeated-throw tolerance (20 mm) would be one target."""


def simulate_grid(spacing: float, scenario: ThrowScenario | None = None) -> Demonstrations:
    """Designed throws for baskets on a regular grid of ``spacing`` m over the scenario's area."""
    scenario = scenario or ThrowScenario()
    if not isinstance(spacing, int | float | np.number) or not (np.isfinite(spacing) and spacing > 0):
        raise DesignError(f"grid spacing must be a positive number of metres, got {spacing}")
    if spacing < MIN_SPACING_M:
        raise DesignError(
            f"grid spacing must be at least {MIN_SPACING_M:g} m, so that neighbouring baskets stay distinct "
            f"targets, got {spacing}"
        )
    return designed_demonstrations(scenario.area_grid(spacing), scenario, f"simulate:ude2007:grid={spacing:g}m")


def designed_demonstrations(goals: ArrayLike, scenario: ThrowScenario | None = None,
                            source: str = "simulate:ude2007") -> Demonstrations:  # fmt: skip
    """Designed throws (§IV-A) for baskets at ``goals (n, 2)``, m."""
    scenario = scenario or ThrowScenario()
    g = np.atleast_2d(np.asarray(goals, dtype=np.float64))
    if g.ndim != 2 or g.shape[1] != 2 or not np.all(np.isfinite(g)):
        raise DesignError(f"goals must be finite (n, 2) basket positions in metres, got shape {g.shape}")
    throws = [design_throw(x, scenario) for x in g]
    n = len(throws)
    return Demonstrations(
        ids=[f"throw_{i:03d}_x{x[0]:.3f}_y{x[1]:.3f}" for i, x in enumerate(g)],
        sources=[source] * n,
        goals=g,
        durations=np.array([t.duration for t in throws]),
        release_times=np.array([t.release_time for t in throws]),
        outcomes=["designed"] * n,
        miss_distances=np.zeros(n),
        times=[t.t for t in throws],
        positions=[t.position for t in throws],
        velocities=[t.velocity for t in throws],
        goal_names=["basket_x", "basket_y"],
        goal_units=["m", "m"],
        goal_height=scenario.basket_height,
        base_xy=scenario.base_xy,
        flight=BallFlight(scenario.flight, "designed"),
    )
