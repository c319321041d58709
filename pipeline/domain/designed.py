"""The paper's designed throwing demonstrations (§IV-A) as a :class:`Demonstrations` set."""

from __future__ import annotations

import numpy as np

from pipeline.core.throw_design import ThrowScenario, design_throw
from pipeline.domain.demonstrations import Demonstrations
from pipeline.domain.flight import BallFlight
from pipeline.errors import PipelineError

__all__ = ["DesignError", "simulate_grid"]


class DesignError(PipelineError, ValueError):
    """Options the designed demonstrations cannot be made with."""


def simulate_grid(spacing: float, scenario: ThrowScenario | None = None) -> Demonstrations:
    """Designed throws for baskets on a regular grid of ``spacing`` m over the scenario's area."""
    scenario = scenario or ThrowScenario()
    if not isinstance(spacing, int | float | np.number) or not (np.isfinite(spacing) and spacing > 0):
        raise DesignError(f"grid spacing must be a positive number of metres, got {spacing}")
    goals = scenario.area_grid(spacing)
    throws = [design_throw(g, scenario) for g in goals]
    n = len(throws)
    return Demonstrations(
        ids=[f"throw_{i:03d}_x{g[0]:.3f}_y{g[1]:.3f}" for i, g in enumerate(goals)],
        sources=[f"simulate:ude2007:grid={spacing:g}m"] * n,
        goals=goals,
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
