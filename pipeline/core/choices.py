"""Every choice an option takes, one ``StrEnum`` each, shared by the CLI's ``click.Choice`` and the
dataclasses that hold the options (a member equals its string, so ``"linear"`` and ``Method.LINEAR``
are the same value). Kept free of imports, so that the CLI starts fast."""

from __future__ import annotations

from enum import StrEnum

__all__ = ["AimChoice", "Fit", "FrameChoice", "Method", "TimingChoice", "values"]


class Method(StrEnum):
    """How synthesis regresses a goal's coefficients (``pipeline.core.regression``)."""

    CONSTANT = "constant"
    LINEAR = "linear"
    BLEND = "blend"
    NEAREST = "nearest"


class Fit(StrEnum):
    """Rows of the fits: positions and velocities (the paper's Table I), or positions (Table II)."""

    POS = "pos"
    POS_VEL = "pos+vel"


class FrameChoice(StrEnum):
    """The frame a library stores its examples in; ``auto`` chooses from the demonstrations."""

    AUTO = "auto"
    WORLD = "world"
    GOAL_FACING = "goal_facing"


class TimingChoice(StrEnum):
    """The timing model: the paper's B-spline of the goal, the local model, or chosen by fit."""

    AUTO = "auto"
    SPLINE = "spline"
    LOCAL = "local"


class AimChoice(StrEnum):
    """Whether the duration is aimed by the flight model, or as the timing model gives it."""

    AUTO = "auto"
    FLIGHT = "flight"
    NONE = "none"


def values(choice: type[StrEnum], auto: bool = True) -> list[str]:
    """The strings of ``choice`` for ``click.Choice`` (without ``auto`` when ``auto`` is False)."""
    return [c.value for c in choice if auto or c.value != "auto"]
