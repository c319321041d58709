"""Field extraction from decoded ROS messages (rosbags objects or mcap_ros* objects/dicts), by type."""

from __future__ import annotations

from typing import Any

import pipeline.io.ros.fastmsg as fastmsg
from pipeline.io.ros.recording import stamp_ns

__all__ = ["POSITION_TYPES", "TF_TYPES", "header_stamp", "joint_state", "position_of", "tf_records"]

TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
POSITION_TYPES = (
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PointStamped",
    "geometry_msgs/msg/TransformStamped",
    "geometry_msgs/msg/Vector3Stamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "nav_msgs/msg/Odometry",
)
JOINT_TYPES = ("sensor_msgs/msg/JointState", "control_msgs/msg/JointTrajectoryControllerState")
"""Joint positions: measured (JointState) or a controller's desired ones (its state's ``desired`` point;
``reference`` in newer ros2_control)."""


def _get(obj: Any, name: str) -> Any:
    return obj[name] if isinstance(obj, dict) else getattr(obj, name)


def _opt(obj: Any, name: str) -> Any:
    return obj.get(name) if isinstance(obj, dict) else getattr(obj, name, None)


def _xyz(v: Any) -> tuple[float, float, float]:
    return float(_get(v, "x")), float(_get(v, "y")), float(_get(v, "z"))


def _xyzw(v: Any) -> tuple[float, float, float, float]:
    return float(_get(v, "x")), float(_get(v, "y")), float(_get(v, "z")), float(_get(v, "w"))


def header_stamp(msg: Any) -> int:
    """Header stamp of a message, ns (0 when it has no header)."""
    header = msg.get("header") if isinstance(msg, dict) else getattr(msg, "header", None)
    return stamp_ns(_get(header, "stamp")) if header is not None else 0


def position_of(msgtype: str, msg: Any) -> fastmsg.Record:
    """``(frame_id, "", stamp_ns, xyz, xyzw or None)`` of a position message of ``POSITION_TYPES``."""
    frame = str(_get(_get(msg, "header"), "frame_id"))
    name = msgtype.rsplit("/", 1)[-1]
    stamp = header_stamp(msg)
    if name == "PoseStamped":
        pose = _get(msg, "pose")
        return frame, "", stamp, _xyz(_get(pose, "position")), _xyzw(_get(pose, "orientation"))
    if name in ("PoseWithCovarianceStamped", "Odometry"):
        pose = _get(_get(msg, "pose"), "pose")
        return frame, "", stamp, _xyz(_get(pose, "position")), _xyzw(_get(pose, "orientation"))
    if name == "PointStamped":
        return frame, "", stamp, _xyz(_get(msg, "point")), None
    if name == "Vector3Stamped":
        return frame, "", stamp, _xyz(_get(msg, "vector")), None
    if name == "TransformStamped":
        tr = _get(msg, "transform")
        return (
            frame,
            str(_get(msg, "child_frame_id")),
            stamp,
            _xyz(_get(tr, "translation")),
            _xyzw(_get(tr, "rotation")),
        )
    raise ValueError(f"unsupported position type {msgtype}")


def tf_records(msg: Any) -> list[fastmsg.Record]:
    """``(parent, child, stamp_ns, xyz, xyzw)`` of every transform in a decoded TF message."""
    out: list[fastmsg.Record] = []
    for tr in _get(msg, "transforms"):
        header, tt = _get(tr, "header"), _get(tr, "transform")
        out.append(
            (
                str(_get(header, "frame_id")),
                str(_get(tr, "child_frame_id")),
                stamp_ns(_get(header, "stamp")),
                _xyz(_get(tt, "translation")),
                _xyzw(_get(tt, "rotation")),
            )
        )
    return out


def joint_state(msg: Any, msgtype: str = JOINT_TYPES[0]) -> tuple[int, list[str], list[float], list[float] | None]:
    """``(stamp_ns, names, positions, velocities or None)`` of a JointState, or of the desired point of a
    JointTrajectoryControllerState (velocities only when complete)."""
    if msgtype.endswith("JointTrajectoryControllerState"):
        point = _opt(msg, "desired")
        if point is None or len(_opt(point, "positions") if _opt(point, "positions") is not None else []) == 0:
            point = _opt(msg, "reference")
        if point is None:
            raise ValueError("a controller state without a desired or reference point")
        names = [str(n) for n in _get(msg, "joint_names")]
        pos = [float(v) for v in _get(point, "positions")]
        vel_raw = _opt(point, "velocities")
        vel = [float(v) for v in vel_raw] if vel_raw is not None and len(vel_raw) == len(pos) else None
        return header_stamp(msg), names, pos, vel
    names = [str(n) for n in _get(msg, "name")]
    pos = [float(v) for v in _get(msg, "position")]
    vel_raw = list(_get(msg, "velocity"))
    vel = [float(v) for v in vel_raw] if len(vel_raw) == len(pos) else None
    return header_stamp(msg), names, pos, vel
