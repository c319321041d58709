"""The movement space of demonstrations and libraries: Cartesian hand paths, or a robot's joints.

A joint-space set carries its robot as a :class:`RobotSpec`: the URDF *text* (never a path that
would have to be opened again), the end-effector frame, where the base sits in ``world`` and the
limits a URDF does not hold. Every arm is built from that spec (:meth:`RobotSpec.arm`), so the
artifacts that carry it work from any working directory and on any machine.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.core.kinematics import Arm
from pipeline.errors import PipelineError
from pipeline.io.joint_limits import JointLimitsError, read_joint_limits

__all__ = ["CARTESIAN", "MovementSpace", "RobotSpec", "SpaceError"]

JsonValue = str | int | float | bool | None | list["JsonValue"] | dict[str, "JsonValue"]


class SpaceError(PipelineError, ValueError):
    """A robot description or movement space that is missing or malformed."""


@dataclass(frozen=True, eq=False)
class RobotSpec:
    """A robot arm as the artifacts carry it.

    Attributes
    ----------
    urdf_text : str
        The URDF document itself.
    ee_frame : str
        Name of the end-effector (hand) frame in the URDF.
    base : tuple of 3 float
        Base position in ``world``, m.
    yaw : float
        Base heading about world z, rad.
    inverted : bool
        The base hangs upside down (its z axis pointing down).
    acceleration_limits : tuple of float or None
        Per joint, rad/s^2 (a URDF carries none; a ``joint_limits.yaml`` does).
    urdf_name : str
        File name the URDF came from; for people only, never opened.
    velocity_limits : tuple of float or None
        Per joint, rad/s, where a ``joint_limits.yaml`` overrides the URDF's.
    jerk_limits : tuple of float or None
        Per joint, rad/s^3.
    """

    urdf_text: str
    ee_frame: str
    base: tuple[float, float, float]
    yaw: float
    inverted: bool
    acceleration_limits: tuple[float, ...] | None = None
    urdf_name: str = "robot.urdf"
    velocity_limits: tuple[float, ...] | None = None
    jerk_limits: tuple[float, ...] | None = None
    _cache: dict[str, Arm] = field(default_factory=dict, repr=False, compare=False)

    @staticmethod
    def from_urdf_file(
        path: Path,
        ee_frame: str,
        base: ArrayLike,
        yaw: float,
        inverted: bool,
        acceleration_limits: ArrayLike | None = None,
        limits_file: Path | None = None,
    ) -> RobotSpec:
        """A spec from a URDF file the user named (the only place a URDF path is read), with the
        velocity, acceleration and jerk limits of a ros2_control ``joint_limits.yaml``
        (``acceleration_limits`` given here win over the file's)."""
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            reason = exc.strerror if isinstance(exc, OSError) else "not UTF-8 text"
            raise SpaceError(f"{p}: cannot read the URDF ({reason})") from exc
        b = np.asarray(base, dtype=np.float64)
        acc = None if acceleration_limits is None else tuple(float(a) for a in np.asarray(acceleration_limits))
        spec = RobotSpec(
            text, ee_frame, (float(b[0]), float(b[1]), float(b[2])), float(yaw), bool(inverted), acc, p.name
        )
        names = spec.arm(where=str(p)).joint_names
        if limits_file is not None:
            try:
                lim = read_joint_limits(limits_file, names)
            except JointLimitsError as exc:
                raise SpaceError(str(exc)) from exc
            spec = replace(
                spec,
                velocity_limits=_whole(lim.velocity, "max_velocity", limits_file),
                acceleration_limits=acc
                if acc is not None
                else _whole(lim.acceleration, "max_acceleration", limits_file),
                jerk_limits=_whole(lim.jerk, "max_jerk", limits_file),
                _cache={},
            )
        return spec

    def speed_limits(self) -> NDArray[np.float64]:
        """Joint speed limits ``(J,)``, rad/s: the limits file's where given, else the URDF's."""
        if self.velocity_limits is not None:
            return np.asarray(self.velocity_limits, dtype=np.float64)
        return np.asarray(self.arm().velocity_limit, dtype=np.float64)

    def jerk_array(self) -> NDArray[np.float64] | None:
        return None if self.jerk_limits is None else np.asarray(self.jerk_limits, dtype=np.float64)

    def arm(self, where: str = "robot URDF") -> Arm:
        """The Pinocchio arm of this spec (built once per spec)."""
        if "arm" not in self._cache:
            self._cache["arm"] = Arm.from_text(
                self.urdf_text, self.ee_frame, self.base, self.yaw, inverted=self.inverted, where=where
            )
        return self._cache["arm"]

    def acceleration_array(self) -> NDArray[np.float64] | None:
        return None if self.acceleration_limits is None else np.asarray(self.acceleration_limits, dtype=np.float64)

    def to_dict(self) -> dict[str, JsonValue]:
        return {
            "urdf": self.urdf_name,
            "urdf_text": self.urdf_text,
            "ee_frame": self.ee_frame,
            "base": list(self.base),
            "yaw": self.yaw,
            "inverted": self.inverted,
            "acceleration_limits": None if self.acceleration_limits is None else list(self.acceleration_limits),
            "velocity_limits": None if self.velocity_limits is None else list(self.velocity_limits),
            "jerk_limits": None if self.jerk_limits is None else list(self.jerk_limits),
        }

    @staticmethod
    def from_dict(d: Mapping[str, object], where: str) -> RobotSpec:
        """The spec stored in an artifact; ``where`` names the artifact in errors."""
        text = d.get("urdf_text")
        if not isinstance(text, str) or not text.strip():
            raise SpaceError(f"{where}: the robot carries no URDF text; retarget again with this version")
        ee = d.get("ee_frame")
        base = d.get("base")
        yaw = d.get("yaw")
        inverted = d.get("inverted")
        if not isinstance(ee, str) or not ee:
            raise SpaceError(f"{where}: robot ee_frame must be a frame name")
        if not (isinstance(base, list) and len(base) == 3 and all(_finite(v) for v in base)):
            raise SpaceError(f"{where}: robot base must be [x, y, z] in metres")
        if not _finite(yaw):
            raise SpaceError(f"{where}: robot yaw must be a finite number (rad)")
        if not isinstance(inverted, bool):
            raise SpaceError(f"{where}: robot inverted must be true or false")
        acc, vel, jerk = (_limits(d, k, where) for k in ("acceleration_limits", "velocity_limits", "jerk_limits"))
        name = d.get("urdf")
        b = [float(v) for v in base]
        return RobotSpec(
            text,
            ee,
            (b[0], b[1], b[2]),
            float(yaw),  # type: ignore[arg-type]
            inverted,
            acc,
            Path(name).name if isinstance(name, str) and name else "robot.urdf",
            vel,
            jerk,
        )


def _limits(d: Mapping[str, object], key: str, where: str) -> tuple[float, ...] | None:
    value = d.get(key)
    if value is None:
        return None
    if not (isinstance(value, list) and value and all(_finite(v) and float(v) > 0 for v in value)):
        raise SpaceError(f"{where}: robot {key} must be positive numbers or null")
    return tuple(float(v) for v in value)


def _whole(values: NDArray[np.float64], what: str, path: Path) -> tuple[float, ...] | None:
    """Limits of every joint, or None if the file gives none; a file giving only some is refused."""
    given = np.isfinite(values)
    if not given.any():
        return None
    if not given.all():
        raise SpaceError(f"{path}: {what} is given for some joints only; give it for every joint of the arm or none")
    return tuple(float(v) for v in values)


def _finite(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


@dataclass(frozen=True, eq=False)
class MovementSpace:
    """Cartesian (``robot`` is None: trajectories are hand positions in ``world``, m) or joint space
    (trajectories are the joints of ``robot``, rad; the hand is their forward kinematics)."""

    robot: RobotSpec | None = None

    @property
    def kind(self) -> str:
        """``"cartesian"`` or ``"joint"``, as the artifacts store it."""
        return "cartesian" if self.robot is None else "joint"

    @property
    def is_joint(self) -> bool:
        return self.robot is not None

    def arm(self) -> Arm:
        """The arm of a joint space; a :class:`SpaceError` for Cartesian."""
        if self.robot is None:
            raise SpaceError("a Cartesian movement space has no arm")
        return self.robot.arm()

    def hand(
        self, position: NDArray[np.float64], velocity: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Hand positions and velocities ``(n, 3)`` in world (m, m/s) of trajectory samples ``(n, D)``:
        the samples themselves in Cartesian space, forward kinematics and Jacobian in joint space."""
        if self.robot is None:
            return position, velocity
        arm = self.robot.arm()
        return arm.fk(position), arm.hand_velocity(position, velocity)

    def hand_positions(self, position: NDArray[np.float64]) -> NDArray[np.float64]:
        """Hand positions ``(n, 3)`` in world of trajectory samples ``(n, D)``."""
        return position if self.robot is None else self.robot.arm().fk(position)

    def units(self) -> str:
        """Unit of the trajectory coordinates."""
        return "m" if self.robot is None else "rad"

    @staticmethod
    def parse(kind: object, robot: Mapping[str, object] | None, where: str) -> MovementSpace:
        """The space an artifact stores as ``space`` and ``robot``."""
        if kind == "cartesian":
            return CARTESIAN
        if kind != "joint":
            raise SpaceError(f"{where}: space must be 'cartesian' or 'joint', got {kind!r}")
        if robot is None:
            raise SpaceError(f"{where}: joint-space data without its robot; retarget again with this version")
        return MovementSpace(RobotSpec.from_dict(robot, where))


CARTESIAN = MovementSpace()
