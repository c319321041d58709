"""Bulk CDR encoding: byte for byte what rosbags serializes, message by message."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.io import cdr
from pipeline.io import mcap_writer as mw


@pytest.mark.parametrize("frame", ["world", "w", "map_frame_x", ""])
def test_bulk_encoding_equals_rosbags(frame):
    T = mw.TYPESTORE.types
    rng = np.random.default_rng(2)
    n = 7
    stamps = 1_700_000_000_000_000_000 + np.arange(n) * 2_000_123 + rng.integers(0, 1000, n)
    p = rng.normal(size=(n, 3))
    ident = np.array([0.0, 0.0, 0.0, 1.0])
    zero = np.zeros(3)
    got = {
        "geometry_msgs/msg/PointStamped": cdr.point_stamped(stamps, frame, p),
        "geometry_msgs/msg/PoseStamped": cdr.pose_stamped(stamps, frame, p),
        "geometry_msgs/msg/TwistStamped": cdr.twist_stamped(stamps, frame, p),
        "tf2_msgs/msg/TFMessage": cdr.tf_message(stamps, frame, "hand_" + frame, p),
    }
    for k in range(n):
        s = int(stamps[k])
        rot = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
        tr = T["geometry_msgs/msg/TransformStamped"](
            header=mw.header(s, frame), child_frame_id="hand_" + frame,
            transform=T["geometry_msgs/msg/Transform"](translation=mw.vector3(p[k]), rotation=rot),
        )  # fmt: skip
        want = {
            "geometry_msgs/msg/PointStamped": mw.point_stamped(s, frame, p[k]),
            "geometry_msgs/msg/PoseStamped": mw.pose_stamped(s, frame, p[k], ident),
            "geometry_msgs/msg/TwistStamped": mw.twist_stamped(s, frame, p[k], zero),
            "tf2_msgs/msg/TFMessage": T["tf2_msgs/msg/TFMessage"](transforms=[tr]),
        }
        for typename, msg in want.items():
            assert got[typename][k] == bytes(mw.TYPESTORE.serialize_cdr(msg, typename)), (typename, k)
