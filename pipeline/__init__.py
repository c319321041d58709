"""Synthesize goal-directed movements from a library of example movements (Ude et al. 2010).

The public Python API (see the README for a worked example)::

    import pipeline as pl

    demos = pl.Demonstrations.read("out/demo/designed")       # or pl.simulate_grid(0.5)
    lib = pl.Library.build(demos)                              # or pl.Library.load("LIB")
    batch = pl.synthesize_many(lib, goals)                     # goals (g, 2) in m: a status per goal
    batch.table()                                              # pandas: one row per goal
    movement = batch.movement(0)                               # times, states, release
    rows = pl.leave_one_out(lib, demos)                        # accuracy without a simulator
"""

from __future__ import annotations

import importlib
from typing import Any

_API = {
    "Demonstrations": "pipeline.domain.demonstrations",
    "simulate_grid": "pipeline.domain.designed",
    "Coverage": "pipeline.domain.evaluation",
    "LooRow": "pipeline.domain.evaluation",
    "coverage": "pipeline.domain.evaluation",
    "leave_one_out": "pipeline.domain.evaluation",
    "loo_summary": "pipeline.domain.evaluation",
    "BuildError": "pipeline.domain.library",
    "BuildOptions": "pipeline.domain.library",
    "Library": "pipeline.domain.library",
    "CARTESIAN": "pipeline.domain.space",
    "MovementSpace": "pipeline.domain.space",
    "RobotSpec": "pipeline.domain.space",
    "Batch": "pipeline.domain.synthesis",
    "SynthesisError": "pipeline.domain.synthesis",
    "SynthesizedMovement": "pipeline.domain.synthesis",
    "synthesize_many": "pipeline.domain.synthesis",
    "landing_uncertainty": "pipeline.domain.synthesis",
    "with_uncertainty": "pipeline.domain.synthesis",
    "PipelineError": "pipeline.errors",
    "Refusal": "pipeline.domain.synthesis",
    "joint_trajectory": "pipeline.synthesize",
    "write_movement_mcap": "pipeline.synthesize",
    "write_trajectory_goal": "pipeline.synthesize",
}
__all__ = sorted([*_API, "__version__"])


def __getattr__(name: str) -> Any:
    """The API is loaded on first use, so that ``pipeline --help`` and the CLI start fast."""
    if name == "__version__":
        from importlib.metadata import PackageNotFoundError, version

        try:
            return version("throwlib-pipeline")
        except PackageNotFoundError:  # a source tree that was never installed
            return "0+unknown"
    if name not in _API:
        raise AttributeError(f"module 'pipeline' has no attribute '{name}'")
    value = getattr(importlib.import_module(_API[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_API) | {"__version__"})
