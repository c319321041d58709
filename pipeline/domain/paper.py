"""The figures Ude et al. (2010) report, for comparison in benchmarks and reports."""

from __future__ import annotations

__all__ = ["CELLS", "PAPER_CM", "PAPER_ROBOT_LINE_CM"]

PAPER_CARTESIAN_CM: dict[str, dict[float, dict[str, float]]] = {
    # Ude et al. 2010, Table I (positions and velocities) and Table II (positions only), Cartesian space.
    "pos+vel": {
        0.25: {"mean_full_cm": 1.70, "mean_reduced_cm": 1.28, "max_full_cm": 9.63, "max_reduced_cm": 4.67},
        0.5: {"mean_full_cm": 2.25, "mean_reduced_cm": 1.40, "max_full_cm": 13.79, "max_reduced_cm": 6.01},
        1.0: {"mean_full_cm": 9.85, "mean_reduced_cm": 6.37, "max_full_cm": 37.71, "max_reduced_cm": 13.23},
    },
    "pos": {
        0.25: {"mean_full_cm": 2.25, "mean_reduced_cm": 1.60, "max_full_cm": 9.69, "max_reduced_cm": 4.58},
        0.5: {"mean_full_cm": 2.43, "mean_reduced_cm": 1.61, "max_full_cm": 13.77, "max_reduced_cm": 5.91},
        1.0: {"mean_full_cm": 10.23, "mean_reduced_cm": 6.40, "max_full_cm": 37.78, "max_reduced_cm": 12.94},
    },
}
PAPER_JOINT_CM: dict[str, dict[float, dict[str, float]]] = {
    # Ude et al. 2010, Tables I and II, joint space.
    "pos+vel": {
        0.25: {"mean_full_cm": 2.18, "mean_reduced_cm": 1.52, "max_full_cm": 10.39, "max_reduced_cm": 5.79},
        0.5: {"mean_full_cm": 2.72, "mean_reduced_cm": 1.75, "max_full_cm": 12.57, "max_reduced_cm": 7.08},
        1.0: {"mean_full_cm": 10.15, "mean_reduced_cm": 7.03, "max_full_cm": 38.97, "max_reduced_cm": 15.27},
    },
    "pos": {
        0.25: {"mean_full_cm": 2.25, "mean_reduced_cm": 1.50, "max_full_cm": 10.03, "max_reduced_cm": 4.89},
        0.5: {"mean_full_cm": 2.41, "mean_reduced_cm": 1.54, "max_full_cm": 13.35, "max_reduced_cm": 6.17},
        1.0: {"mean_full_cm": 10.39, "mean_reduced_cm": 6.55, "max_full_cm": 38.31, "max_reduced_cm": 13.34},
    },
}
PAPER_CM = {"cartesian": PAPER_CARTESIAN_CM, "joint": PAPER_JOINT_CM}
CELLS = ("mean_full_cm", "mean_reduced_cm", "max_full_cm", "max_reduced_cm")

PAPER_ROBOT_LINE_CM = 3.36
"""Average landing error of the paper's robot experiment (five examples along a line), cm."""
