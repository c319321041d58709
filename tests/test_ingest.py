"""Ingest of recordings written here by the real writers, and of third-party files."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from pipeline.cli import cli
from pipeline.core.session import SessionOptions, simulate_session
from pipeline.core.throw_design import ThrowScenario
from pipeline.errors import PipelineError
from pipeline.ingest import run
from pipeline.io import mocap_recording
from pipeline.io.topic_map import TopicMap
from pipeline.io.tracks import read_recording

from .conftest import SHARED

EXTERNAL = SHARED / "data" / "external"
needs_shared = pytest.mark.skipif(not EXTERNAL.is_dir(), reason="../shared/data/external is not present")
MAP = TopicMap.from_dict(
    {"world_frame": "world", "hand": {"topic": "/tf", "child_frame": "mocap/right_hand"},
     "ball": {"topic": "/tf", "child_frame": "mocap/ball"}, "target": {"topic": "/basket/position"}}
)  # fmt: skip


@pytest.fixture(scope="module")
def session():
    goals = ThrowScenario().area_grid(1.0)[[0, 7, 14]]
    return simulate_session(goals, options=SessionOptions(rate_hz=250.0, gaps=2, misses=(1,)), seed=3)


@pytest.mark.parametrize("fmt", ["mcap", "bag"])
def test_mocap_session_round_trip_resolves_tf_into_world(tmp_path, session, fmt):
    path = tmp_path / f"s.{fmt}"
    (mocap_recording.write_mcap if fmt == "mcap" else mocap_recording.write_bag)(session, path)
    rec = read_recording(path, MAP)
    assert rec.messages_read == rec.messages_used  # every message used: hand/ball TF, static TF, basket
    seen = np.isfinite(session.hand[:, 0])
    hand = rec.positions["hand"]
    assert len(hand["t_s"]) == seen.sum()
    assert np.allclose(hand["position"], session.hand[seen], atol=1e-9)
    expected_t = mocap_recording.EPOCH_NS / 1e9 + session.t[seen]
    assert np.allclose(hand["t_s"], expected_t, atol=1e-6)
    assert np.all(hand["log_ns"] > hand["stamp_ns"])  # log time = stamp + receive latency
    ball = rec.positions["ball"]
    assert np.allclose(ball["position"], session.ball[np.isfinite(session.ball[:, 0])], atol=1e-9)
    assert np.allclose(rec.positions["target"]["position"], session.basket, atol=1e-9)
    # occlusion gaps are reported, not filled
    hand_gaps = [g for g in rec.gaps if g[0] == "hand"]
    assert len(hand_gaps) == 2 * 3
    assert sum(g[3] for g in hand_gaps) == (~seen).sum()


def test_run_writes_tables_accounting_and_report(tmp_path, session):
    mocap_recording.write_mcap(session, tmp_path / "rec" / "a.mcap")
    mocap_recording.write_bag(session, tmp_path / "rec" / "a.bag")
    done, errors = run([tmp_path / "rec"], MAP, tmp_path / "out", workers=2)
    assert not errors and sorted(r.recording_id for r in done) == ["a.bag", "a.mcap"]
    recs = pd.read_parquet(tmp_path / "out" / "recordings")  # partitioned: pandas reads the folder
    assert set(recs.format) == {"mcap", "ros1"} and recs.sha256.str.len().eq(64).all()
    acc = pd.read_parquet(tmp_path / "out" / "accounting")
    assert acc.groupby("recording_id")["count"].sum().tolist() == recs.messages_read.tolist()
    pos = pd.read_parquet(tmp_path / "out" / "positions")
    assert set(pos.role) == {"hand", "ball", "target"}
    assert "time from header stamps" in (tmp_path / "out" / "report.md").read_text()


def test_pose_stamped_mcap_from_mcap_ros2_writer_with_zero_stamps(tmp_path):
    from mcap_ros2.writer import Writer

    from pipeline.io.mcap_writer import typestore

    path = tmp_path / "pose.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        text, _ = typestore().generate_msgdef("geometry_msgs/msg/PoseStamped", ros_version=2)
        schema = w.register_msgdef("geometry_msgs/msg/PoseStamped", text)
        for k in range(50):
            msg = {"header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "world"},
                   "pose": {"position": {"x": 0.01 * k, "y": 0.0, "z": 1.0},
                            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}  # fmt: skip
            w.write_message("/vicon/hand/hand", schema, msg, log_time=10_000_000 * k + 5, publish_time=0)
        w.write_message("/other", schema, msg, log_time=10**9, publish_time=0)
        w.finish()
    tm = TopicMap.from_dict({"hand": {"topic": "/vicon/hand/hand"}})
    rec = read_recording(path, tm)
    assert rec.time_sources["hand"] == {"source": "log", "reason": "all header stamps are zero"}
    assert np.allclose(rec.positions["hand"]["t_s"], (10_000_000 * np.arange(50) + 5) / 1e9)
    assert np.allclose(rec.positions["hand"]["position"][:, 0], 0.01 * np.arange(50))
    assert ("/other", "geometry_msgs/msg/PoseStamped", "skipped", "topic not in the topic map", 1) in rec.accounting


def test_rosbag2_sqlite_folder(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    bag = tmp_path / "bag2"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        conn = w.add_connection("/hand", "geometry_msgs/msg/PointStamped", typestore=ts)
        for k in range(20):
            stamp = T["builtin_interfaces/msg/Time"](sec=100, nanosec=k * 8_333_333)
            msg = T["geometry_msgs/msg/PointStamped"](
                header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="world"),
                point=T["geometry_msgs/msg/Point"](x=float(k), y=1.0, z=2.0),
            )
            w.write(conn, 100 * 10**9 + k * 8_333_333 + 1000, ts.serialize_cdr(msg, "geometry_msgs/msg/PointStamped"))
    rec = read_recording(bag, TopicMap.from_dict({"hand": {"topic": "/hand"}}))
    assert rec.format == "rosbag2" and len(rec.positions["hand"]["t_s"]) == 20
    assert rec.positions["hand"]["t_s"][1] == pytest.approx(100 + 8_333_333e-9)


def test_bad_inputs_are_one_line_errors(tmp_path, session):
    path = mocap_recording.write_mcap(session, tmp_path / "s.mcap")
    with pytest.raises(PipelineError, match=r"s.mcap: topic /nope of role hand is not in the file \(topics: "):
        read_recording(path, TopicMap.from_dict({"hand": {"topic": "/nope"}}))
    with pytest.raises(PipelineError, match="TF child frame 'mocap/left_hand' of role hand is not in the file"):
        read_recording(path, TopicMap.from_dict({"hand": {"topic": "/tf", "child_frame": "mocap/left_hand"}}))
    with pytest.raises(PipelineError, match="TF frame 'mocap/right_hand' never connects to world frame 'map'"):
        read_recording(
            path,
            TopicMap.from_dict({"world_frame": "map", "hand": {"topic": "/tf", "child_frame": "mocap/right_hand"}}),
        )
    with pytest.raises(PipelineError, match="the role \\[hand\\] is required"):
        TopicMap.from_dict({"ball": {"topic": "/b"}})
    bad = tmp_path / "bad.toml"
    bad.write_text("[hand\n")
    with pytest.raises(PipelineError, match="bad.toml: not valid TOML"):
        TopicMap.load(bad)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(PipelineError, match="cut.mcap: the file is truncated or corrupt"):
        read_recording(cut, MAP)
    # CLI: one line, non-zero exit, nothing written; --keep-going ingests the good file
    (tmp_path / "map.toml").write_text(mocap_recording.TOPIC_MAP)
    args = ["ingest", str(path), str(cut), "--map", str(tmp_path / "map.toml"), "--out", str(tmp_path / "o")]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 1 and "cut.mcap: the file is truncated" in res.output and not (tmp_path / "o").exists()
    res = CliRunner().invoke(cli, [*args, "--keep-going"])
    assert res.exit_code == 0 and (tmp_path / "o" / "positions" / "recording=s" / "part-0.parquet").is_file()
    assert "failed: " in res.output


@needs_shared
def test_external_tf_chain_through_static_frame(tmp_path):
    tm = TopicMap.from_dict(
        {"hand": {"topic": "/tf", "child_frame": "turtle1"}, "ball": {"topic": "/tf", "child_frame": "carrot"}}
    )
    rec = read_recording(EXTERNAL / "bags" / "rosbag.js" / "example-bz2.bag", tm)
    hand, carrot = rec.positions["hand"], rec.positions["ball"]
    assert len(hand["t_s"]) == len(carrot["t_s"]) == 1344
    # carrot is 1 m ahead of turtle1 along its heading (the static transform)
    d = np.linalg.norm(carrot["position"] - hand["position"], axis=1)
    assert np.allclose(d, 1.0, atol=1e-6)
    assert sum(a[4] for a in rec.accounting) == rec.messages_read == 8647


@needs_shared
def test_external_joint_states_and_zero_stamps():
    with pytest.raises(PipelineError, match="has type sensor_msgs/msg/JointState, which carries no position"):
        read_recording(
            EXTERNAL / "bags" / "robot_state_publisher" / "joint_states_indexed.bag",
            TopicMap.from_dict({"hand": {"topic": "joint_states"}}),
        )
    rec = read_recording(
        EXTERNAL / "bags" / "more-dmps" / "C-Shape-1_poses.bag",
        TopicMap.from_dict({"hand": {"topic": "/pose"}}),
    )
    assert rec.time_sources["hand"]["reason"] == "all header stamps are zero"
    assert len(rec.positions["hand"]["t_s"]) == 150


def test_ros1_bag_with_joint_states_and_release_events(tmp_path):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types

    def header(k):
        return T["std_msgs/msg/Header"](
            seq=k, stamp=T["builtin_interfaces/msg/Time"](sec=5, nanosec=k * 10**7), frame_id="world"
        )

    path = tmp_path / "robot.bag"
    with Writer(path) as w:
        cj = w.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=ts)
        ch = w.add_connection("/ee", "geometry_msgs/msg/PointStamped", typestore=ts)
        cr = w.add_connection("/release", "std_msgs/msg/Header", typestore=ts)
        for k in range(10):
            names = [f"joint_{i}" for i in range(1, 8)]
            js = T["sensor_msgs/msg/JointState"](
                header=header(k), name=names, position=np.arange(7.0) * k, velocity=np.ones(7), effort=np.zeros(0)
            )
            t = 5 * 10**9 + k * 10**7
            w.write(cj, t, ts.serialize_ros1(js, "sensor_msgs/msg/JointState"))
            pt = T["geometry_msgs/msg/PointStamped"](
                header=header(k), point=T["geometry_msgs/msg/Point"](x=k, y=0, z=0)
            )
            w.write(ch, t, ts.serialize_ros1(pt, "geometry_msgs/msg/PointStamped"))
        w.write(cr, 5 * 10**9 + 5 * 10**7, ts.serialize_ros1(header(5), "std_msgs/msg/Header"))
    tm = TopicMap.from_dict(
        {"hand": {"topic": "/ee"}, "joints": {"topic": "/joint_states"}, "release": {"topic": "/release"}}
    )
    rec = read_recording(path, tm)
    assert rec.messages_used == rec.messages_read == 21
    assert rec.joints["names"][0] == [f"joint_{i}" for i in range(1, 8)]
    assert rec.joints["position"][3] == pytest.approx(list(np.arange(7.0) * 3))
    assert rec.events == [("release", pytest.approx(5.05), "/release", "std_msgs/msg/Header")]


def test_topic_map_round_trip(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text(mocap_recording.TOPIC_MAP)
    tm = TopicMap.load(p)
    assert tm.roles["ball"].child_frame == "mocap/ball" and tm.world_frame == "world"
    assert TopicMap.from_dict(json.loads(json.dumps(tm.to_dict()))) == tm


def test_unseen_layout_vicon_style_rosbag2_mcap_at_120hz(tmp_path):
    """Other topic names and types (PoseStamped per subject, PointStamped basket in another frame),
    another rate, written by rosbags' own ROS 2 writer with MCAP storage; only a topic map is needed."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    goals = ThrowScenario().area_grid(1.0)[[3, 11]]
    s = simulate_session(goals, options=SessionOptions(rate_hz=120.0, gaps=1), seed=5)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types

    def header(t, frame):
        ns = round(t * 1e9) + 2_000_000_000
        return T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame
        )

    def pose(t, p):
        quat = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
        body = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](*map(float, p)), orientation=quat)
        return T["geometry_msgs/msg/PoseStamped"](header=header(t, "map"), pose=body)

    bag = tmp_path / "vicon_bag"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        ch = w.add_connection("/vicon/right_hand/right_hand", "geometry_msgs/msg/PoseStamped", typestore=ts)
        cb = w.add_connection("/vicon/ball/ball", "geometry_msgs/msg/PoseStamped", typestore=ts)
        ck = w.add_connection("/basket", "geometry_msgs/msg/PointStamped", typestore=ts)
        for t, hp, bp in zip(s.t, s.hand, s.ball, strict=True):
            log = round(t * 1e9) + 2_000_000_000 + 3_000_000
            if np.isfinite(hp[0]):
                w.write(ch, log, ts.serialize_cdr(pose(t, hp), "geometry_msgs/msg/PoseStamped"))
            if np.isfinite(bp[0]):
                w.write(cb, log, ts.serialize_cdr(pose(t, bp), "geometry_msgs/msg/PoseStamped"))
        for t, p in zip(s.basket_t, s.basket, strict=True):
            msg = T["geometry_msgs/msg/PointStamped"](
                header=header(t, "map"), point=T["geometry_msgs/msg/Point"](*map(float, p))
            )
            w.write(ck, round(t * 1e9) + 2_000_000_000, ts.serialize_cdr(msg, "geometry_msgs/msg/PointStamped"))
    tm = TopicMap.from_dict(
        {"world_frame": "map", "hand": {"topic": "/vicon/right_hand/right_hand"}, "ball": {"topic": "/vicon/ball/ball"},
         "target": {"topic": "/basket"}}
    )  # fmt: skip
    rec = read_recording(bag, tm)
    assert rec.format == "rosbag2" and rec.messages_used == rec.messages_read
    seen = np.isfinite(s.hand[:, 0])
    assert np.allclose(rec.positions["hand"]["position"], s.hand[seen], atol=1e-12)
    assert np.allclose(rec.positions["hand"]["t_s"], 2.0 + s.t[seen], atol=1e-6)
    assert len([g for g in rec.gaps if g[0] == "hand"]) == 2
