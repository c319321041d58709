"""Write a simulated session as a lab would record it: MCAP (ROS 2) and ROS 1 ``.bag``.

Mocap-style: hand and ball on ``/tf`` as transforms from the mocap frame (``tf2_msgs/TFMessage``,
one message per frame with the markers seen in it), the mocap frame placed in ``world`` on
``/tf_static``, the basket as ``geometry_msgs/PointStamped`` on ``/basket/position`` at 10 Hz.
Header stamps are the frame times; log times add a small receive latency.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from pipeline.core import transforms as tf
from pipeline.core.session import Session
from pipeline.io import mcap_writer as mw
from pipeline.io.atomic import atomic_file

EPOCH_NS = 1_700_000_000_000_000_000
"""Wall-clock time of a session's start (2023-11-14), so stamps look like a real recording's."""
HAND_FRAME = "mocap/right_hand"
BALL_FRAME = "mocap/ball"
MOCAP_FRAME = "mocap"
WORLD_FRAME = "world"
MOCAP_IN_WORLD = (np.array([0.3, -0.2, 0.0]), float(np.radians(10.0)))
"""Where the mocap system's origin sits in world: translation (m) and yaw (rad)."""

TOPIC_MAP = f"""# Topic map for recordings written by `pipeline simulate --as-recording`.
world_frame = "{WORLD_FRAME}"

[hand]
topic = "/tf"
child_frame = "{HAND_FRAME}"

[ball]
topic = "/tf"
child_frame = "{BALL_FRAME}"

[target]
topic = "/basket/position"
"""

_TF2_MSG = "geometry_msgs/TransformStamped[] transforms\n"


def _frames(session: Session, latency: tuple[float, float], seed: int) -> Iterator[tuple[int, int, str, Any]]:
    """``(log_ns, stamp_ns, kind, payload)`` for every message, in log-time order."""
    rng = np.random.default_rng(seed + 1)
    t_w, yaw = MOCAP_IN_WORLD
    q_wm = tf.yaw_quaternion(yaw)
    inv_t, inv_q = tf.invert(t_w, q_wm)
    hand_m = tf.rotate(np.broadcast_to(inv_q, (len(session.t), 4)), session.hand) + inv_t
    ball_m = tf.rotate(np.broadcast_to(inv_q, (len(session.t), 4)), session.ball) + inv_t
    stamps = EPOCH_NS + np.round(session.t * 1e9).astype(np.int64)
    lat = np.round(rng.uniform(*latency, size=len(stamps)) * 1e6).astype(np.int64)
    events: list[tuple[int, int, str, Any]] = [(EPOCH_NS, EPOCH_NS, "static", (t_w, q_wm))]
    for k in range(len(stamps)):
        seen = []
        if np.isfinite(hand_m[k, 0]):
            seen.append((HAND_FRAME, hand_m[k]))
        if np.isfinite(ball_m[k, 0]):
            seen.append((BALL_FRAME, ball_m[k]))
        if seen:
            events.append((int(stamps[k] + lat[k]), int(stamps[k]), "tf", seen))
    bst = EPOCH_NS + np.round(session.basket_t * 1e9).astype(np.int64)
    blat = np.round(rng.uniform(*latency, size=len(bst)) * 1e6).astype(np.int64)
    events += [(int(s + la), int(s), "basket", p) for s, la, p in zip(bst, blat, session.basket, strict=True)]
    events.sort(key=lambda e: e[0])
    return iter(events)


def write_mcap(session: Session, path: Path, latency_ms: tuple[float, float] = (1.0, 1.5), seed: int = 0) -> Path:
    """The session as an MCAP file with ROS 2 (CDR) messages."""
    T = mw.typestore().types
    ident = np.array([0.0, 0.0, 0.0, 1.0])

    def transform(stamp: int, parent: str, child: str, t: NDArray[np.float64], q: NDArray[np.float64]) -> Any:
        rot = T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))
        tr = T["geometry_msgs/msg/Transform"](translation=mw.vector3(t), rotation=rot)
        return T["geometry_msgs/msg/TransformStamped"](
            header=mw.header(stamp, parent), child_frame_id=child, transform=tr
        )

    with mw.Ros2McapWriter(path) as w:
        ch_static = w.channel("/tf_static", "tf2_msgs/msg/TFMessage")
        ch_tf = w.channel("/tf", "tf2_msgs/msg/TFMessage")
        ch_basket = w.channel("/basket/position", "geometry_msgs/msg/PointStamped")
        for log_ns, stamp, kind, payload in _frames(session, latency_ms, seed):
            if kind == "static":
                msg = T["tf2_msgs/msg/TFMessage"](transforms=[transform(stamp, WORLD_FRAME, MOCAP_FRAME, *payload)])
                w.write(ch_static, msg, log_ns)
            elif kind == "tf":
                trs = [transform(stamp, MOCAP_FRAME, child, p, ident) for child, p in payload]
                w.write(ch_tf, T["tf2_msgs/msg/TFMessage"](transforms=trs), log_ns)
            else:
                w.write(ch_basket, mw.point_stamped(stamp, WORLD_FRAME, payload), log_ns)
    return path


def write_bag(session: Session, path: Path, latency_ms: tuple[float, float] = (1.0, 1.5), seed: int = 0) -> Path:
    """The same session as a ROS 1 bag with LZ4 chunks (``rosbags`` writer, Noetic types plus tf2_msgs/TFMessage)."""
    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg(_TF2_MSG, "tf2_msgs/msg/TFMessage"))
    T = store.types
    seq = {"tf": 0, "basket": 0}

    def header(stamp: int, frame: str, kind: str) -> Any:
        seq[kind] += 1
        time = T["builtin_interfaces/msg/Time"](sec=stamp // 1_000_000_000, nanosec=stamp % 1_000_000_000)
        return T["std_msgs/msg/Header"](seq=seq[kind], stamp=time, frame_id=frame)

    def transform(stamp: int, parent: str, child: str, t: NDArray[np.float64], q: NDArray[np.float64]) -> Any:
        rot = T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))
        vec = T["geometry_msgs/msg/Vector3"](x=float(t[0]), y=float(t[1]), z=float(t[2]))
        tr = T["geometry_msgs/msg/Transform"](translation=vec, rotation=rot)
        return T["geometry_msgs/msg/TransformStamped"](
            header=header(stamp, parent, "tf"), child_frame_id=child, transform=tr
        )

    ident = np.array([0.0, 0.0, 0.0, 1.0])
    with atomic_file(Path(path)) as tmp:
        tmp.unlink()  # the rosbags writer refuses to overwrite
        writer = Ros1Writer(tmp)
        writer.set_compression(Ros1Writer.CompressionFormat.LZ4)
        with writer as w:
            c_static = w.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=store, latching=1)
            c_tf = w.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=store)
            c_basket = w.add_connection("/basket/position", "geometry_msgs/msg/PointStamped", typestore=store)
            for log_ns, stamp, kind, payload in _frames(session, latency_ms, seed):
                if kind == "static":
                    msg = T["tf2_msgs/msg/TFMessage"](transforms=[transform(stamp, WORLD_FRAME, MOCAP_FRAME, *payload)])
                    w.write(c_static, log_ns, store.serialize_ros1(msg, "tf2_msgs/msg/TFMessage"))
                elif kind == "tf":
                    trs = [transform(stamp, MOCAP_FRAME, child, p, ident) for child, p in payload]
                    msg = T["tf2_msgs/msg/TFMessage"](transforms=trs)
                    w.write(c_tf, log_ns, store.serialize_ros1(msg, "tf2_msgs/msg/TFMessage"))
                else:
                    pt = T["geometry_msgs/msg/Point"](x=float(payload[0]), y=float(payload[1]), z=float(payload[2]))
                    msg = T["geometry_msgs/msg/PointStamped"](header=header(stamp, WORLD_FRAME, "basket"), point=pt)
                    w.write(c_basket, log_ns, store.serialize_ros1(msg, "geometry_msgs/msg/PointStamped"))
    return path
