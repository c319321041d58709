"""Topic maps: which topic (and TF child frame) of a recording carries which role (TOML).

For motion-capture exports (C3D, BVH, ASF/AMC, CSV) a role names a ``marker``, several ``markers``
(a rigid body: their mean) or a skeleton ``segment`` instead of a topic, and the map may say the
file's ``up`` axis, its ``scale`` (metres per file unit) and, for AMC files, which store none, the
frame ``rate``.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

from pipeline.errors import PipelineError

__all__ = ["ROLES", "RobotMap", "RoleSpec", "TopicMap", "TopicMapError"]

ROLES = ("hand", "ball", "target", "joints", "release")
MAX_MAP_BYTES = 1 << 20
"""A topic map is a few hundred bytes; more than this is another file."""
POSITION_ROLES = ("hand", "ball", "target")
TIME_SOURCES = ("header", "log")
POINT_KEYS = ("marker", "markers", "segment")


class TopicMapError(PipelineError, ValueError):
    """A topic map that cannot be used."""


@dataclass(frozen=True)
class RoleSpec:
    """One role: its ``topic``, the TF ``child_frame`` when the topic is TF, and the ``time`` source
    (``header`` stamps, the default, or ``log`` times)."""

    role: str
    topic: str
    child_frame: str | None = None
    time: str | None = None
    points: tuple[str, ...] = ()
    """Motion-capture exports: the marker(s) or the segment whose position (mean) the role is."""
    joint: str | None = None
    """``[release]`` of a robot's own log: the gripper or finger joint (of ``[joints]``) whose opening is
    the release, instead of an event topic."""


@dataclass(frozen=True)
class RobotMap:
    """The ``[robot]`` of a map whose ``[joints]`` are a robot's own log: its URDF (a path relative to
    the map file), end-effector frame and where its base sits in ``world``."""

    urdf: Path
    ee_frame: str
    base: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw: float = 0.0
    inverted: bool = False
    limits: Path | None = None
    """ros2_control ``joint_limits.yaml`` (relative to the map file), or None."""

    def to_dict(self) -> dict[str, object]:
        out: dict[str, object] = {"urdf": str(self.urdf), "ee_frame": self.ee_frame, "base": list(self.base),
                                  "yaw": self.yaw, "inverted": self.inverted}  # fmt: skip
        if self.limits is not None:
            out["limits"] = str(self.limits)
        return out


@dataclass(frozen=True)
class TopicMap:
    """The roles of a recording, resolved into ``world_frame``."""

    world_frame: str
    roles: dict[str, RoleSpec]
    up: str | None = None
    """Motion-capture exports: the file's up axis (x, y or z; default: the format's convention)."""
    scale: float | None = None
    """Motion-capture exports: metres per file unit (default: the file's own units)."""
    rate_hz: float | None = None
    """AMC files: the frame rate, Hz (they store none)."""
    max_residual: float | None = None
    """C3D exports: samples whose residual exceeds this (the file's length unit) are gaps."""
    robot: RobotMap | None = None
    """A robot's joint log: the arm whose forward kinematics is the hand (then ``[hand]`` is not needed)."""

    @staticmethod
    def load(path: Path) -> TopicMap:
        """Read and check a TOML topic map; errors name the file."""
        try:
            with open(path, "rb") as f:  # bounded: /dev/zero or a recording given as --map is no map
                data = f.read(MAX_MAP_BYTES + 1)
            if len(data) > MAX_MAP_BYTES:
                raise TopicMapError(f"{path}: larger than {MAX_MAP_BYTES // 1024} KiB: not a topic map")
            text = data.decode("utf-8")
        except FileNotFoundError:
            raise TopicMapError(f"{path}: topic map not found") from None
        except OSError as exc:
            raise TopicMapError(f"{path}: cannot read the topic map ({exc.strerror})") from None
        except UnicodeDecodeError:
            raise TopicMapError(f"{path}: the topic map is not UTF-8 text") from None
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise TopicMapError(f"{path}: not valid TOML ({exc})") from exc
        except RecursionError:
            raise TopicMapError(f"{path}: nested too deeply to be a topic map") from None
        return TopicMap.from_dict(doc, str(path), Path(path).parent)

    @staticmethod
    def from_dict(doc: dict[str, object], where: str = "topic map", folder: Path | None = None) -> TopicMap:
        """A checked map; ``folder`` is where a ``[robot]`` URDF path is relative to (the map's folder)."""
        world = doc.get("world_frame", "world")
        if not isinstance(world, str) or not world.strip("/"):
            raise TopicMapError(f"{where}: world_frame must be a frame name")
        unknown = [
            k for k in doc if k not in (*ROLES, "world_frame", "time", "up", "scale", "rate", "max_residual", "robot")
        ]
        if unknown:
            raise TopicMapError(
                f"{where}: unknown key(s) {', '.join(unknown)}; the keys are world_frame, time, up, scale, rate, "
                "max_residual, robot and "
                f"the roles {', '.join(ROLES)} (each a table: [hand] topic = ..., or segment/marker = ...)"
            )
        up = doc.get("up")
        if up is not None and up not in ("x", "y", "z"):
            raise TopicMapError(f'{where}: up must be "x", "y" or "z", got {up!r}')
        scale, rate, max_residual = (_positive(doc, k, where) for k in ("scale", "rate", "max_residual"))
        default_time = doc.get("time")
        if default_time is not None and default_time not in TIME_SOURCES:
            raise TopicMapError(f'{where}: time must be "header" or "log", got {default_time!r}')
        roles = {role: _role(role, doc[role], where, default_time) for role in ROLES if role in doc}
        robot = _robot(doc["robot"], where, folder) if "robot" in doc else None
        if "release" in roles and roles["release"].joint is not None and "joints" not in roles:
            raise TopicMapError(f"{where}: [release] joint needs the [joints] topic that logs it")
        if robot is not None and "joints" not in roles:
            raise TopicMapError(f"{where}: a [robot] needs the [joints] whose forward kinematics is its hand")
        if "hand" not in roles and robot is None:
            raise TopicMapError(
                f"{where}: the role [hand] is required (or, for a robot's own log, [joints] with a [robot]: "
                'urdf = "arm.urdf", ee_frame = "tool0")'
            )
        return TopicMap(world.lstrip("/"), roles, up, scale, rate, max_residual, robot)

    @property
    def is_mocap(self) -> bool:
        """Roles name markers or segments (a motion-capture export), not topics."""
        return any(r.points for r in self.roles.values())

    def to_dict(self) -> dict[str, object]:
        out: dict[str, object] = {"world_frame": self.world_frame}
        for key, value in (
            ("up", self.up),
            ("scale", self.scale),
            ("rate", self.rate_hz),
            ("max_residual", self.max_residual),
        ):
            if value is not None:
                out[key] = value
        if self.robot is not None:
            out["robot"] = self.robot.to_dict()
        for r in self.roles.values():
            if r.joint is not None:
                out[r.role] = {"joint": r.joint}
                continue
            if r.points:
                out[r.role] = {"markers": list(r.points)} if len(r.points) > 1 else {"segment": r.points[0]}
                continue
            out[r.role] = {k: v for k, v in (("topic", r.topic), ("child_frame", r.child_frame), ("time", r.time)) if v}
        return out


def _robot(spec: object, where: str, folder: Path | None) -> RobotMap:
    if not isinstance(spec, dict):
        raise TopicMapError(f'{where}: [robot] must be a table: urdf = "arm.urdf", ee_frame = "tool0"')
    extra = set(spec) - {"urdf", "ee_frame", "base", "yaw", "inverted", "limits"}
    if extra:
        raise TopicMapError(f"{where}: [robot] has unknown key(s) {', '.join(sorted(extra))}")
    urdf, ee = spec.get("urdf"), spec.get("ee_frame")
    if not isinstance(urdf, str) or not urdf or not isinstance(ee, str) or not ee:
        raise TopicMapError(f'{where}: [robot] needs urdf = "path/to/arm.urdf" and ee_frame = "its hand frame"')
    base = spec.get("base", [0.0, 0.0, 0.0])
    ok = isinstance(base, list) and len(base) == 3
    if not ok or not all(isinstance(v, int | float) and not isinstance(v, bool) and abs(v) < 1e6 for v in base):
        raise TopicMapError(f"{where}: [robot] base must be [x, y, z] in metres, got {base!r}")
    yaw = spec.get("yaw", 0.0)
    if isinstance(yaw, bool) or not isinstance(yaw, int | float) or not abs(yaw) < 1e3:
        raise TopicMapError(f"{where}: [robot] yaw must be a number of radians, got {yaw!r}")
    inverted = spec.get("inverted", False)
    if not isinstance(inverted, bool):
        raise TopicMapError(f"{where}: [robot] inverted must be true or false")
    limits = spec.get("limits")
    if limits is not None and (not isinstance(limits, str) or not limits):
        raise TopicMapError(f"{where}: [robot] limits must name a joint_limits.yaml, got {limits!r}")

    def near(name: str) -> Path:
        p = Path(name)
        return folder / p if not p.is_absolute() and folder is not None else p

    b = [float(v) for v in base]
    return RobotMap(near(urdf), ee, (b[0], b[1], b[2]), float(yaw), inverted, near(limits) if limits else None)


def _positive(doc: dict[str, object], key: str, where: str) -> float | None:
    value = doc.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not (0 < float(value) < 1e9):
        raise TopicMapError(f"{where}: {key} must be a positive number, got {value!r}")
    return float(value)


def _points(role: str, spec: dict[str, object], where: str) -> tuple[str, ...]:
    given = [k for k in POINT_KEYS if k in spec]
    if len(given) > 1 or (given and "topic" in spec):
        raise TopicMapError(f"{where}: [{role}] names its source twice; give one of topic, marker, markers, segment")
    if not given:
        return ()
    value = spec[given[0]]
    names = value if isinstance(value, list) else [value]
    if not names or not all(isinstance(n, str) and n.strip() for n in names):
        raise TopicMapError(f"{where}: [{role}] {given[0]} must name a marker or segment, got {value!r}")
    return tuple(n.strip() for n in names)  # type: ignore[union-attr]


def _role(role: str, spec: object, where: str, default_time: object = None) -> RoleSpec:
    if isinstance(spec, dict) and role in ("hand", "ball", "target"):
        points = _points(role, spec, where)
        if points:
            extra = set(spec) - set(POINT_KEYS)
            if extra:
                raise TopicMapError(f"{where}: [{role}] has unknown key(s) {', '.join(sorted(extra))}")
            return RoleSpec(role, "", points=points)
    if role == "release" and isinstance(spec, dict) and "joint" in spec:
        joint = spec["joint"]
        if set(spec) != {"joint"} or not isinstance(joint, str) or not joint:
            raise TopicMapError(f'{where}: [release] joint = "finger_joint" names one joint of [joints], alone')
        return RoleSpec(role, "", joint=joint)
    if not isinstance(spec, dict) or not isinstance(spec.get("topic"), str) or not spec["topic"]:
        raise TopicMapError(f'{where}: [{role}] needs topic = "/some/topic" (or, in a mocap export, segment = ...)')
    extra = set(spec) - {"topic", "child_frame", "time"}
    if extra:
        raise TopicMapError(f"{where}: [{role}] has unknown key(s) {', '.join(sorted(extra))}")
    time = spec.get("time", default_time)
    if time is not None and time not in TIME_SOURCES:
        raise TopicMapError(f'{where}: [{role}] time must be "header" or "log", got {time!r}')
    child = spec.get("child_frame")
    if child is not None and (not isinstance(child, str) or not child.strip("/")):
        raise TopicMapError(f"{where}: [{role}] child_frame must be a frame name, got {child!r}")
    return RoleSpec(role, spec["topic"], child.lstrip("/") if child else None, time)
