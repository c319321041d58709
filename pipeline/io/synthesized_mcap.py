"""The MCAP file of one synthesized throw (topics in ``schemas/synthesized.json``), written from arrays.

:class:`ThrowFile` holds everything the file carries, so that writing needs neither the library nor the
compiled solvers (nor Pinocchio): a helper process that imports only this module can write it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.io import cdr
from pipeline.io import mcap_writer as mw

__all__ = ["FRAME_ID", "HAND_FRAME", "ArmTrack", "ThrowFile", "write_throw", "write_throws"]

FRAME_ID = "world"
HAND_FRAME = "synthesized_hand"


@dataclass(frozen=True)
class ArmTrack:
    """The arm of a joint-space throw: its URDF, the joints ``q, qd, qdd (n, J)`` (rad, rad/s, rad/s²) and
    its links from forward kinematics, ``link_t (n, L, 3)`` (m) and ``link_q (n, L, 4)`` (xyzw) of each
    ``links[l] = (parent, child)``; the root link ``root`` sits in ``world`` at ``base (3,)``, ``base_q (4,)``."""

    urdf: str
    joint_names: tuple[str, ...]
    root: str
    base: NDArray[np.float64]
    base_q: NDArray[np.float64]
    links: tuple[tuple[str, str], ...]
    link_t: NDArray[np.float64]
    link_q: NDArray[np.float64]
    q: NDArray[np.float64]
    qd: NDArray[np.float64]
    qdd: NDArray[np.float64]
    fixed: tuple[bool, ...] = ()
    """Per link: fixed to its parent (a fixed joint), so sent once on ``/tf_static``."""


@dataclass(frozen=True)
class ThrowFile:
    """One synthesized throw as its MCAP file holds it (frame ``world``, m, m/s, ns since the epoch).

    ``ns (n,)`` stamps the hand ``hand (n, 3)`` and its velocity ``hand_velocity (n, 3)``; ``goal (3,)`` is
    the basket; ``release (3,)`` at ``release_ns`` and the predicted flight ``flight (k, 3)`` at
    ``flight_ns (k,)`` when there is a release; ``metadata`` is the ``synthesis`` record."""

    ns: NDArray[np.int64]
    goal: NDArray[np.float64]
    hand: NDArray[np.float64]
    hand_velocity: NDArray[np.float64]
    metadata: dict[str, str]
    release_ns: int | None = None
    release: NDArray[np.float64] | None = None
    flight_ns: NDArray[np.int64] | None = None
    flight: NDArray[np.float64] | None = None
    arm: ArmTrack | None = None


def write_throw(throw: ThrowFile, path: Path, atomic: bool = True) -> Path:
    """Write ``throw`` to ``path``; ``atomic=False`` inside a temporary folder that is swapped in whole."""
    ns = throw.ns
    with mw.Ros2McapWriter(path, atomic) as w:
        ch_goal = w.channel("/goal", "geometry_msgs/msg/PointStamped")
        w.write_many(ch_goal, cdr.point_stamped(ns[:1], FRAME_ID, throw.goal[None]), ns[:1])
        ch_hand = w.channel("/synthesized/hand", "geometry_msgs/msg/PoseStamped")
        ch_vel = w.channel("/synthesized/hand_velocity", "geometry_msgs/msg/TwistStamped")
        w.write_many(ch_hand, cdr.pose_stamped(ns, FRAME_ID, throw.hand), ns)  # one encoding pass per topic
        w.write_many(ch_vel, cdr.twist_stamped(ns, FRAME_ID, throw.hand_velocity), ns)
        if throw.arm is not None:
            _write_arm(w, throw.arm, ns)
        else:
            ch_tf = w.channel("/tf", "tf2_msgs/msg/TFMessage")  # the hand as a frame 3-D panels follow
            w.write_many(ch_tf, cdr.tf_message(ns, FRAME_ID, HAND_FRAME, throw.hand), ns)
        if throw.release_ns is not None and throw.release is not None:
            t_r = np.array([throw.release_ns], dtype=np.int64)
            ch_rel = w.channel("/synthesized/release", "geometry_msgs/msg/PointStamped")
            w.write_many(ch_rel, cdr.point_stamped(t_r, FRAME_ID, throw.release[None]), t_r)
            ch_rt = w.channel("/synthesized/release_time", "builtin_interfaces/msg/Time")
            w.write_many(ch_rt, cdr.time(t_r), t_r)
            if throw.flight is not None and throw.flight_ns is not None:
                ch_ball = w.channel("/synthesized/ball", "geometry_msgs/msg/PointStamped")
                w.write_many(ch_ball, cdr.point_stamped(throw.flight_ns, FRAME_ID, throw.flight), throw.flight_ns)
        ch_mk = w.channel("/markers", "visualization_msgs/msg/MarkerArray")
        markers = mw.scene_markers(int(ns[0]), FRAME_ID, throw.goal, throw.hand, throw.release, throw.flight)
        w.write_many(ch_mk, [markers], ns[:1])
        w.metadata("synthesis", throw.metadata)
    return path


def write_throws(jobs: list[tuple[ThrowFile, Path]]) -> None:
    """Write each ``(throw, path)`` at its own name (inside a folder that is swapped in whole)."""
    for throw, path in jobs:
        write_throw(throw, path, atomic=False)


def _write_arm(w: mw.Ros2McapWriter, arm: ArmTrack, ns: NDArray[np.int64]) -> None:
    """Joint states, the arm's TF tree (``world -> root`` static, the links per sample), its URDF and the
    joints as one ``trajectory_msgs/JointTrajectory`` (what ``joint_trajectory_controller`` takes: the
    points of ``/synthesized/joint_states`` with ``time_from_start`` from the first, stamped at the first)."""
    T = mw.typestore().types
    t0 = int(ns[0])
    w.attachment("robot_description.urdf", "application/xml", arm.urdf.encode(), t0)
    ch_desc = w.channel("/robot_description", "std_msgs/msg/String")
    w.write(ch_desc, T["std_msgs/msg/String"](data=arm.urdf), t0)
    ch_static = w.channel("/tf_static", "tf2_msgs/msg/TFMessage")
    fixed = arm.fixed or (False,) * len(arm.links)
    static = [_transform(t0, FRAME_ID, arm.root, arm.base, arm.base_q)] + [
        _transform(t0, parent, child, arm.link_t[0, j], arm.link_q[0, j])
        for j, (parent, child) in enumerate(arm.links) if fixed[j]
    ]  # fmt: skip
    w.write(ch_static, T["tf2_msgs/msg/TFMessage"](transforms=static), t0)
    moving = [j for j in range(len(arm.links)) if not fixed[j]]
    ch_js = w.channel("/synthesized/joint_states", "sensor_msgs/msg/JointState")
    ch_tf = w.channel("/tf", "tf2_msgs/msg/TFMessage")
    names = list(arm.joint_names)
    for k in range(len(ns)):
        tk = int(ns[k])
        js = T["sensor_msgs/msg/JointState"](
            header=mw.header(tk, ""), name=names, position=arm.q[k].astype(np.float64),
            velocity=arm.qd[k].astype(np.float64), effort=np.zeros(0),
        )  # fmt: skip
        w.write(ch_js, js, tk)
        trs = [_transform(tk, *arm.links[j], arm.link_t[k, j], arm.link_q[k, j]) for j in moving]
        w.write(ch_tf, T["tf2_msgs/msg/TFMessage"](transforms=trs), tk)
    # stamp zero: "start on receipt", as a controller given this file later must read it (not the past)
    ch = w.channel("/synthesized/joint_trajectory", "trajectory_msgs/msg/JointTrajectory")
    w.write(ch, mw.joint_trajectory(0, names, ns - ns[0], arm.q, arm.qd, arm.qdd), t0)


def _transform(stamp: int, parent: str, child: str, t: NDArray[np.float64], q: NDArray[np.float64]) -> Any:
    T = mw.typestore().types
    rot = T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))
    tr = T["geometry_msgs/msg/Transform"](translation=mw.vector3(t), rotation=rot)
    return T["geometry_msgs/msg/TransformStamped"](header=mw.header(stamp, parent), child_frame_id=child, transform=tr)
