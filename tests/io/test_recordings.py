"""MCAP variants written with the real `mcap` writer: ROS 1 encoding, JSON encoding, no index or summary."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.writer import CompressionType, IndexType, Writer
from rosbags.typesys import Stores, get_typestore

from pipeline.io.ros.recording import Recording, RecordingError, detect_format
from pipeline.io.topic_map import TopicMap
from pipeline.io.tracks import read_recording

N = 40


def _points(k):
    return 0.1 * k, -0.2 * k, 1.0 + 0.01 * k


def _write_ros1_mcap(path):
    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    text, _ = ts.generate_msgdef("geometry_msgs/msg/PointStamped", ros_version=1)
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros1", library="test")
        sid = w.register_schema("geometry_msgs/PointStamped", "ros1msg", text.encode())
        cid = w.register_channel("/hand", "ros1", sid)
        for k in range(N):
            stamp = T["builtin_interfaces/msg/Time"](sec=7, nanosec=k * 1_000_000)
            msg = T["geometry_msgs/msg/PointStamped"](
                header=T["std_msgs/msg/Header"](seq=k, stamp=stamp, frame_id="world"),
                point=T["geometry_msgs/msg/Point"](*_points(k)),
            )
            data = ts.serialize_ros1(msg, "geometry_msgs/msg/PointStamped")
            w.add_message(cid, log_time=7 * 10**9 + k * 10**6 + 50, data=bytes(data), publish_time=0)
        w.finish()


def _write_json_mcap(path, indexed=True):
    schema = {"type": "object", "properties": {"header": {"type": "object"}, "point": {"type": "object"}}}
    with open(path, "wb") as f:
        kwargs = {}
        if not indexed:
            kwargs = dict(index_types=IndexType.NONE, use_chunking=False, use_statistics=False,
                          use_summary_offsets=False, repeat_channels=False, repeat_schemas=False)  # fmt: skip
        w = Writer(f, compression=CompressionType.NONE, **kwargs)
        w.start()
        sid = w.register_schema("geometry_msgs/msg/PointStamped", "jsonschema", json.dumps(schema).encode())
        cid = w.register_channel("/hand", "json", sid)
        for k in range(N):
            x, y, z = _points(k)
            msg = {"header": {"stamp": {"sec": 7, "nanosec": k * 1_000_000}, "frame_id": "world"},
                   "point": {"x": x, "y": y, "z": z}}  # fmt: skip
            w.add_message(cid, log_time=7 * 10**9 + k * 10**6, data=json.dumps(msg).encode(), publish_time=0)
        w.finish()


@pytest.mark.parametrize("kind", ["ros1", "json", "json-unindexed"])
def test_mcap_variants_ingest(tmp_path, kind):
    path = tmp_path / f"{kind}.mcap"
    if kind == "ros1":
        _write_ros1_mcap(path)
    else:
        _write_json_mcap(path, indexed=kind == "json")
    assert detect_format(path) == "mcap"
    msgs = list(Recording(path).messages())
    assert len(msgs) == N and all(m.msg is not None for m in msgs)
    rec = read_recording(path, TopicMap.from_dict({"hand": {"topic": "/hand"}}))
    assert rec.messages_used == N
    assert np.allclose(rec.positions["hand"]["position"], [_points(k) for k in range(N)])
    assert np.allclose(rec.positions["hand"]["t_s"], 7 + np.arange(N) * 1e-3)


def test_unknown_files(tmp_path):
    (tmp_path / "folder").mkdir()
    with pytest.raises(RecordingError, match="a folder without metadata.yaml is not a ROS 2 bag"):
        detect_format(tmp_path / "folder")
    with pytest.raises(RecordingError, match="no such file"):
        detect_format(tmp_path / "missing.mcap")
