"""The direct decoders agree with rosbags' full deserialization on the same bytes."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from pipeline.io.ros import fastmsg

ROS2 = get_typestore(Stores.ROS2_HUMBLE)
ROS1 = get_typestore(Stores.ROS1_NOETIC)
ROS1.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms\n", "tf2_msgs/msg/TFMessage"))


def _header(store, k, frame):
    T = store.types
    stamp = T["builtin_interfaces/msg/Time"](sec=1_700_000_000 + k, nanosec=123_456_789 - k)
    if store is ROS1:
        return T["std_msgs/msg/Header"](seq=k, stamp=stamp, frame_id=frame)
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)


def _tf(store, k, frames):
    T = store.types
    rng = np.random.default_rng(k)
    trs = []
    for parent, child in frames:
        v, q = rng.normal(size=3), rng.normal(size=4)
        tr = T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](*map(float, v)),
            rotation=T["geometry_msgs/msg/Quaternion"](*map(float, q)),
        )
        trs.append(
            T["geometry_msgs/msg/TransformStamped"](
                header=_header(store, k, parent), child_frame_id=child, transform=tr
            )
        )
    return T["tf2_msgs/msg/TFMessage"](transforms=trs)


# frame names of several lengths exercise every alignment case
FRAMES = [("w", "h"), ("world", "mocap/right_hand"), ("mocap", "ab"), ("x" * 7, "y" * 8)]


@pytest.mark.parametrize("store", [ROS2, ROS1], ids=["cdr", "ros1"])
@pytest.mark.parametrize("n", [1, 2, 4])
def test_tf_matches_rosbags(store, n):
    for k in range(8):
        msg = _tf(store, k, FRAMES[:n])
        if store is ROS2:
            data, enc = bytes(store.serialize_cdr(msg, "tf2_msgs/msg/TFMessage")), "cdr"
        else:
            data, enc = bytes(store.serialize_ros1(msg, "tf2_msgs/msg/TFMessage")), "ros1"
        recs = fastmsg.decode(enc, "tf2_msgs/msg/TFMessage", data)
        assert recs is not None and len(recs) == n
        for rec, tr in zip(recs, msg.transforms, strict=True):
            assert rec[0] == tr.header.frame_id and rec[1] == tr.child_frame_id
            assert rec[2] == tr.header.stamp.sec * 10**9 + tr.header.stamp.nanosec
            t, q = tr.transform.translation, tr.transform.rotation
            assert rec[3] == (t.x, t.y, t.z) and rec[4] == (q.x, q.y, q.z, q.w)


@pytest.mark.parametrize("store", [ROS2, ROS1], ids=["cdr", "ros1"])
@pytest.mark.parametrize("frame", ["", "w", "world", "mocap_frame"])
def test_point_and_pose_match_rosbags(store, frame):
    T = store.types
    enc = "cdr" if store is ROS2 else "ros1"
    ser = store.serialize_cdr if store is ROS2 else store.serialize_ros1
    pt = T["geometry_msgs/msg/PointStamped"](
        header=_header(store, 3, frame), point=T["geometry_msgs/msg/Point"](1.5, -2.0, 3.25)
    )
    rec = fastmsg.decode(enc, "geometry_msgs/msg/PointStamped", bytes(ser(pt, "geometry_msgs/msg/PointStamped")))
    assert rec == [(frame, "", (1_700_000_003) * 10**9 + 123_456_786, (1.5, -2.0, 3.25), None)]
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](1.0, 2.0, 3.0),
        orientation=T["geometry_msgs/msg/Quaternion"](0.0, 0.6, 0.0, 0.8),
    )
    ps = T["geometry_msgs/msg/PoseStamped"](header=_header(store, 3, frame), pose=pose)
    rec = fastmsg.decode(enc, "geometry_msgs/msg/PoseStamped", bytes(ser(ps, "geometry_msgs/msg/PoseStamped")))
    assert rec is not None and rec[0][3] == (1.0, 2.0, 3.0) and rec[0][4] == (0.0, 0.6, 0.0, 0.8)


def test_unknown_or_damaged_payloads_fall_back():
    msg = _tf(ROS2, 0, FRAMES[:2])
    data = bytes(ROS2.serialize_cdr(msg, "tf2_msgs/msg/TFMessage"))
    assert fastmsg.decode("cdr", "tf2_msgs/msg/TFMessage", data[:-9]) is None  # cut short
    assert fastmsg.decode("cdr", "tf2_msgs/msg/TFMessage", data + bytes(16)) is None  # trailing junk
    assert fastmsg.decode("cdr", "sensor_msgs/msg/JointState", data) is None
    assert fastmsg.decode("json", "tf2_msgs/msg/TFMessage", data) is None
