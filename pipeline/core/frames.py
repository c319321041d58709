"""Frames in which a library stores its trajectories.

``world``        positions as recorded (the paper's setting).
``goal_facing``  each example is turned about the vertical (z) axis through a pivot — the
                 thrower's base — so that its goal lies straight ahead along +x; a synthesized
                 movement is turned back towards the query goal. In joint space the same turn is
                 an offset of the first joint, when that joint turns the arm about the vertical
                 through the pivot. This is the symmetry the paper
                 points out in §IV ("a humanoid robot could normally turn towards the basket"):
                 turning towards the goal is then exact, and regression only has to interpolate
                 what really changes with the goal (distance, release speed).

All functions take positions or velocities ``(..., 3)`` in ``world`` (m, m/s; z up) and yaw angles
broadcastable to the leading shape.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.core.choices import FrameChoice
from pipeline.errors import PipelineError

FRAMES: tuple[FrameChoice, ...] = (FrameChoice.WORLD, FrameChoice.GOAL_FACING)


class FrameError(PipelineError, ValueError):
    """A frame that cannot be applied to these data."""


@dataclass(frozen=True)
class TrajectoryFrame:
    """Attributes:
    kind: one of :data:`FRAMES`.
    pivot: ``(x, y)`` of the vertical axis, m (``goal_facing`` only).
    goal_xy: indices of the goal dimensions that are the target's world x and y.
    """

    kind: str = "world"
    pivot: tuple[float, float] = (0.0, 0.0)
    goal_xy: tuple[int, int] = (0, 1)
    joint_axis_z: float = 0.0
    """Joint space: +1 or -1 when the first joint turns the arm about the world's +z or -z axis through
    the pivot (turning towards the goal is then an offset of that joint); 0 for Cartesian."""

    def __post_init__(self) -> None:
        if self.kind not in FRAMES:
            raise FrameError(f"unknown frame '{self.kind}'; choose one of {', '.join(FRAMES)}")

    def yaw(self, goals: ArrayLike) -> NDArray[np.float64]:
        """Heading (rad) from the pivot to each goal ``(g, m)`` -> ``(g,)``; zeros for ``world``."""
        q = np.atleast_2d(np.asarray(goals, dtype=np.float64))
        if self.kind == "world":
            return np.zeros(len(q))
        if q.shape[1] <= max(self.goal_xy):
            raise FrameError(f"goal_facing needs goal dimensions {self.goal_xy}, the goals have {q.shape[1]}")
        dx = q[:, self.goal_xy[0]] - self.pivot[0]
        dy = q[:, self.goal_xy[1]] - self.pivot[1]
        if np.any(np.hypot(dx, dy) == 0):
            raise FrameError("a goal at the pivot has no heading")
        return np.arctan2(dy, dx)

    def to_local(
        self, position: NDArray[np.float64], velocity: NDArray[np.float64] | None, yaw: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        """World -> library frame for samples whose goals have heading ``yaw``."""
        if self.kind == "world":
            return position, velocity
        if self.joint_axis_z:
            q = np.array(position, dtype=np.float64, copy=True)
            q[..., 0] -= self.joint_axis_z * np.asarray(yaw, dtype=np.float64)
            return q, velocity
        origin = np.array([self.pivot[0], self.pivot[1], 0.0])
        neg = -np.asarray(yaw, dtype=np.float64)
        p = rotate_z(position - origin, neg)
        return p, None if velocity is None else rotate_z(velocity, neg)

    def to_world(
        self, position: NDArray[np.float64], velocity: NDArray[np.float64] | None, yaw: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        """Library frame -> world for a movement towards goals of heading ``yaw``."""
        if self.kind == "world":
            return position, velocity
        if self.joint_axis_z:
            q = np.array(position, dtype=np.float64, copy=True)
            q[..., 0] += self.joint_axis_z * np.asarray(yaw, dtype=np.float64)
            return q, velocity
        origin = np.array([self.pivot[0], self.pivot[1], 0.0])
        p = rotate_z(position, yaw) + origin
        return p, None if velocity is None else rotate_z(velocity, yaw)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "pivot": list(self.pivot), "goal_xy": list(self.goal_xy),
                "joint_axis_z": self.joint_axis_z}  # fmt: skip

    @staticmethod
    def from_dict(d: dict[str, Any]) -> TrajectoryFrame:
        pivot = (float(d["pivot"][0]), float(d["pivot"][1]))
        goal_xy = (int(d["goal_xy"][0]), int(d["goal_xy"][1]))
        return TrajectoryFrame(str(d["kind"]), pivot, goal_xy, float(d.get("joint_axis_z", 0.0)))


def rotate_z(v: NDArray[np.float64], yaw: ArrayLike) -> NDArray[np.float64]:
    """Rotate vectors ``(..., 3)`` about +z by ``yaw`` (rad, broadcast against ``v[..., 0]``)."""
    a = np.asarray(yaw, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    x, y = v[..., 0], v[..., 1]
    return np.stack([c * x - s * y, s * x + c * y, v[..., 2]], axis=-1)
