"""Bulk CDR encoding: byte for byte what rosbags serializes, message by message."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.io import cdr
from pipeline.io import mcap_writer as mw


@pytest.mark.parametrize("frame", ["world", "w", "map_frame_x", ""])
def test_bulk_encoding_equals_rosbags(frame):
    T = mw.typestore().types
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
        "builtin_interfaces/msg/Time": cdr.time(stamps),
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
            "builtin_interfaces/msg/Time": mw.stamp(s),
        }
        for typename, msg in want.items():
            assert got[typename][k] == bytes(mw.typestore().serialize_cdr(msg, typename)), (typename, k)


def _rosbags_marker(t_ns, frame_id, m):
    """The same Marker as rosbags message objects, field by field."""
    T = mw.typestore().types
    strip = m.kind == cdr.LINE_STRIP
    centre = np.zeros(3) if strip else m.points[0]
    pose = T["geometry_msgs/msg/Pose"](
        position=mw.point(centre), orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    )
    point = T["geometry_msgs/msg/Point"]
    return T["visualization_msgs/msg/Marker"](
        header=mw.header(t_ns, frame_id), ns=m.ns, id=0, type=m.kind, action=0, pose=pose,
        scale=mw.vector3(np.asarray(m.scale)), color=T["std_msgs/msg/ColorRGBA"](*m.color),
        lifetime=mw.duration(0), frame_locked=False,
        points=[point(x=x, y=y, z=z) for x, y, z in m.points.tolist()] if strip else [], colors=[],
        texture_resource="",
        texture=T["sensor_msgs/msg/CompressedImage"](header=mw.header(0, ""), format="", data=np.zeros(0, np.uint8)),
        uv_coordinates=[], text="", mesh_resource="",
        mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
        mesh_use_embedded_materials=False,
    )  # fmt: skip


@pytest.mark.parametrize("frame", ["world", "w", "ümlaut_frame", ""])
@pytest.mark.parametrize("n_path", [0, 1, 2, 57])
def test_marker_array_equals_rosbags(frame, n_path):
    rng = np.random.default_rng(n_path)
    markers = [
        cdr.Marker("basket", cdr.CYLINDER, rng.normal(size=(1, 3)), (0.3, 0.3, 0.02), (0.2, 0.6, 1.0, 0.8)),
        cdr.Marker("hand_path", cdr.LINE_STRIP, rng.normal(size=(n_path, 3)), (0.01, 0.0, 0.0), (1.0, 0.5, 0.1, 1.0)),
        cdr.Marker("r", cdr.SPHERE, rng.normal(size=(1, 3)), (0.06, 0.06, 0.06), (1.0, 0.1, 0.1, 0.33)),
    ]
    t = 1_700_000_000_123_456_789
    want = mw.typestore().types["visualization_msgs/msg/MarkerArray"](
        markers=[_rosbags_marker(t, frame, m) for m in markers]
    )
    got = cdr.marker_array(t, frame, markers)
    assert got == bytes(mw.typestore().serialize_cdr(want, "visualization_msgs/msg/MarkerArray"))
    assert cdr.marker_array(t, frame, []) == bytes(
        mw.typestore().serialize_cdr(want.__class__(markers=[]), "visualization_msgs/msg/MarkerArray")
    )
