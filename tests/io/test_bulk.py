"""Bulk reading and decoding agree with the message-by-message path, on files written by the real writers
(``rosbags``' ROS 1 writer, ``mcap``'s writer with ``rosbags``' CDR) in layouts the simulator does not
write: frame names and transform counts that change mid-topic, big-endian CDR, small compressed
chunks, several connections, equal log times, joint states, release events and unmapped topics."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from pipeline.errors import PipelineError
from pipeline.io.ros import bulk, fastmsg
from pipeline.io.ros.recording import Recording, detect_format
from pipeline.io.topic_map import TopicMap
from pipeline.io.tracks import _Pass, read_recording

from ..conftest import SHARED

ROS2 = get_typestore(Stores.ROS2_HUMBLE)
ROS1 = get_typestore(Stores.ROS1_NOETIC)
ROS1.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms\n", "tf2_msgs/msg/TFMessage"))

MAP = TopicMap.from_dict(
    {
        "world_frame": "world",
        "hand": {"topic": "/hand_pose"},
        "ball": {"topic": "/tf", "child_frame": "mocap/ball"},
        "target": {"topic": "/basket"},
        "joints": {"topic": "/joint_states"},
        "release": {"topic": "/release"},
    }
)
TYPES = {
    "/tf": "tf2_msgs/msg/TFMessage",
    "/tf_static": "tf2_msgs/msg/TFMessage",
    "/hand_pose": "geometry_msgs/msg/PoseStamped",
    "/basket": "geometry_msgs/msg/PointStamped",
    "/joint_states": "sensor_msgs/msg/JointState",
    "/release": "std_msgs/msg/Header",
    "/chatter": "std_msgs/msg/String",
}


def _messages(store, n=300):
    """``(topic, log_ns, message)`` of a 2 s take at 150 Hz with the irregularities named above."""
    T = store.types
    ros1 = store is ROS1

    def header(k, frame, ns):
        stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        return (
            T["std_msgs/msg/Header"](seq=k, stamp=stamp, frame_id=frame)
            if ros1
            else T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)
        )

    def tr(k, parent, child, ns, p, q=(0.0, 0.0, 0.0, 1.0)):
        return T["geometry_msgs/msg/TransformStamped"](
            header=header(k, parent, ns),
            child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](*map(float, p)),
                rotation=T["geometry_msgs/msg/Quaternion"](*map(float, q)),
            ),
        )

    out = [("/tf_static", 10**9, T["tf2_msgs/msg/TFMessage"](transforms=[tr(0, "world", "mocap", 10**9, (0.5, 0, 0))]))]
    for k in range(n):
        ns = 10**9 + 5_000_000 + k * 6_666_667
        log = ns + 2_000_000 if k % 17 else out[-1][1]  # some log times equal to the previous message's
        ball = (0.1 * k, 0.0, 1.0 + 0.01 * k)
        transforms = [tr(k, "mocap", "mocap/ball", ns, ball)]
        if k % 3:  # a second transform in two messages of three: another layout on the same topic
            transforms.append(tr(k, "world", "mocap/right_hand", ns, (0.2, 0.1, 1.4)))
        if 100 <= k < 110:  # the ball's parent written with a leading slash: other names, same frame
            transforms[0] = tr(k, "/mocap", "mocap/ball", ns, ball)
        out.append(("/tf", log, T["tf2_msgs/msg/TFMessage"](transforms=transforms)))
        frame = "mocap" if k < 200 else "world"  # the hand's frame changes: another length
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](0.3, 0.01 * k, 1.2),
            orientation=T["geometry_msgs/msg/Quaternion"](0.0, 0.0, 0.6, 0.8),
        )
        out.append(("/hand_pose", log + 1, T["geometry_msgs/msg/PoseStamped"](header=header(k, frame, ns), pose=pose)))
        if k % 10 == 0:
            pt = T["geometry_msgs/msg/Point"](3.0, 1.0, 0.0)
            out.append(
                ("/basket", log + 2, T["geometry_msgs/msg/PointStamped"](header=header(k, "world", ns), point=pt))
            )
            names = [f"joint_{i}" for i in range(1, 8)]
            js = T["sensor_msgs/msg/JointState"](
                header=header(k, "", ns), name=names, position=np.full(7, 0.01 * k), velocity=np.zeros(7),
                effort=np.zeros(0),
            )  # fmt: skip
            out.append(("/joint_states", log + 3, js))
            out.append(("/chatter", log + 4, T["std_msgs/msg/String"](data=f"k={k}")))
    out.append(("/release", 10**9 + 150 * 6_666_667, header(0, "world", 10**9 + 150 * 6_666_667)))
    return out


def _write_bag(path, compression):
    from rosbags.rosbag1 import Writer

    w = Writer(path)
    if compression:
        w.set_compression(getattr(Writer.CompressionFormat, compression))
    w.chunk_threshold = 8192  # many chunks
    with w:
        conns = {t: w.add_connection(t, mt, typestore=ROS1) for t, mt in TYPES.items()}
        for topic, log, msg in _messages(ROS1):
            w.write(conns[topic], log, ROS1.serialize_ros1(msg, TYPES[topic]))


def _write_mcap(path, compression):
    from mcap.writer import CompressionType, Writer

    with open(path, "wb") as f:
        w = Writer(f, chunk_size=4096, compression=getattr(CompressionType, compression))
        w.start(profile="ros2")
        chans = {}
        for topic, mt in TYPES.items():
            schema = w.register_schema(mt, "ros2msg", ROS2.generate_msgdef(mt, ros_version=2)[0].encode())
            chans[topic] = w.register_channel(topic, "cdr", schema)
        for seq, (topic, log, msg) in enumerate(_messages(ROS2)):
            big = topic == "/basket"  # big-endian CDR on one topic
            data = bytes(ROS2.serialize_cdr(msg, TYPES[topic], little_endian=not big))
            w.add_message(chans[topic], log_time=log, data=data, publish_time=log, sequence=seq)
        w.finish()


def _same(a, b, where=""):
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        assert np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True), where
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for x, y in zip(a, b, strict=True):
            _same(x, y, where + "[]")
    else:
        assert a == b or (a != a and b != b), (where, a, b)


def _check_bulk_equals_per_message(path, topic_map):
    block = bulk.read_raw(path, detect_format(path))
    assert block is not None, "the bulk reader refused an intact file"
    fast = read_recording(path, topic_map)
    slow = read_recording(path, topic_map, bulk_read=False)
    assert fast.messages_read == slow.messages_read == len(block.channel)
    for f in dataclasses.fields(slow):
        _same(getattr(slow, f.name), getattr(fast, f.name), f.name)
    return fast


@pytest.mark.parametrize("compression", [None, "LZ4", "BZ2"])
def test_ros1_bag_bulk_equals_per_message(tmp_path, compression):
    path = tmp_path / "take.bag"
    _write_bag(path, compression)
    rec = _check_bulk_equals_per_message(path, MAP)
    assert rec.messages_read == len(_messages(ROS1))
    assert len(rec.positions["hand"]["t_s"]) == 300 and rec.joints is not None and rec.events


@pytest.mark.parametrize("compression", ["ZSTD", "LZ4", "NONE"])
def test_mcap_bulk_equals_per_message(tmp_path, compression):
    path = tmp_path / "take.mcap"
    _write_mcap(path, compression)
    rec = _check_bulk_equals_per_message(path, MAP)
    assert rec.messages_read == len(_messages(ROS2))
    assert len(rec.positions["target"]["t_s"]) == 30


def test_shipped_recordings_bulk_equals_per_message():
    from pathlib import Path

    sim = Path(__file__).resolve().parents[2] / "recordings"
    tm = TopicMap.load(sim / "sim" / "topic_map.toml")
    for path in (sim / "sim" / "session_00.mcap", sim / "sim" / "session_00.bag"):
        _check_bulk_equals_per_message(path, tm)
    _check_bulk_equals_per_message(sim / "robot" / "session_00.mcap", TopicMap.load(sim / "robot" / "topic_map.toml"))


@pytest.mark.skipif(not (SHARED / "data" / "external").is_dir(), reason="../shared/data/external is not present")
def test_external_bags_bulk_equals_per_message():
    """Third-party files: whatever the bulk reader accepts reads the same as message by message."""
    files = sorted(p for p in (SHARED / "data" / "external").rglob("*") if p.suffix in (".bag", ".mcap"))
    assert files
    tm = TopicMap.from_dict({"hand": {"topic": "/tf", "child_frame": "nonexistent"}})
    read = 0
    for path in files:
        block = bulk.read_raw(path, detect_format(path))
        if block is None:
            continue
        fast, slow = _Pass(path, tm), _Pass(path, tm)
        fast.take_block(block)
        for i, m in enumerate(Recording(path).messages()):
            slow.take(i, m)
        assert fast.acc.rows(set()) == slow.acc.rows(set()), path
        assert fast.log_ns == slow.log_ns, path
        assert fast.tf.frames() == slow.tf.frames(), path
        for frame in slow.tf.frames():  # the same transforms, however decoded
            for x, y in zip(fast.tf.edges[frame].sorted(), slow.tf.edges[frame].sorted(), strict=True):
                assert np.array_equal(x, y), (path, frame)
        read += 1
    assert read, "the bulk reader accepted none of the third-party files"


def _rows_from(store, msgs, topic):
    enc = "cdr" if store is ROS2 else "ros1"
    ser = store.serialize_cdr if store is ROS2 else store.serialize_ros1
    return enc, [bytes(ser(m, TYPES[topic])) for t, _, m in msgs if t == topic]


@pytest.mark.parametrize("store", [ROS2, ROS1], ids=["cdr", "ros1"])
@pytest.mark.parametrize("topic", ["/tf", "/hand_pose"])
def test_decode_group_matches_the_per_message_decoder(store, topic):
    enc, payloads = _rows_from(store, _messages(store), topic)
    buf = np.frombuffer(b"".join(payloads), dtype=np.uint8)
    length = np.asarray([len(p) for p in payloads])
    start = np.concatenate([[0], np.cumsum(length)[:-1]])
    groups, rest = bulk.decode_group(enc, TYPES[topic], buf, start, length)
    assert len(groups) >= 2  # the topic changes layout
    seen = np.zeros(len(payloads), dtype=bool)
    for d in groups:
        for r_pos, row in enumerate(d.rows):
            want = fastmsg.decode(enc, TYPES[topic], payloads[row])
            got = [
                (
                    parent,
                    child,
                    int(d.stamp_ns[j][r_pos]),
                    tuple(d.values[j][r_pos, :3]),
                    tuple(d.values[j][r_pos, 3:]) or None,
                )
                for j, (parent, child) in enumerate(d.layout.names)
            ]
            assert got == want
            seen[row] = True
    assert not seen[rest].any() and (seen | np.isin(np.arange(len(payloads)), rest)).all()


def test_damaged_or_unindexed_files_are_left_to_the_per_message_reader(tmp_path):
    path = tmp_path / "take.mcap"
    _write_mcap(path, "ZSTD")
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    assert bulk.read_raw(cut, "mcap") is None
    flipped = bytearray(data)
    flipped[len(data) // 3] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(flipped))
    assert bulk.read_raw(bad, "mcap") is None  # a chunk's CRC no longer matches
    bag = tmp_path / "take.bag"
    _write_bag(bag, None)
    raw = bag.read_bytes()
    (tmp_path / "cut.bag").write_bytes(raw[: len(raw) - 200])
    assert bulk.read_raw(tmp_path / "cut.bag", "ros1") is None


@pytest.mark.parametrize("store", [ROS2, ROS1], ids=["cdr", "ros1"])
def test_joint_states_decode_in_bulk_as_rosbags_reads_them(store):
    from pipeline.io.ros.messages import joint_state

    msgs = [m for t, _, m in _messages(store) if t == "/joint_states"]
    T = store.types
    odd = T["sensor_msgs/msg/JointState"](  # velocities missing: positions only, as the per-message reader says
        header=msgs[0].header, name=list(msgs[0].name), position=np.arange(7.0), velocity=np.zeros(0),
        effort=np.zeros(0),
    )  # fmt: skip
    msgs.append(odd)
    enc = "cdr" if store is ROS2 else "ros1"
    ser = store.serialize_cdr if store is ROS2 else store.serialize_ros1
    payloads = [bytes(ser(m, TYPES["/joint_states"])) for m in msgs]
    buf = np.frombuffer(b"".join(payloads), dtype=np.uint8)
    length = np.asarray([len(p) for p in payloads])
    start = np.concatenate([[0], np.cumsum(length)[:-1]])
    groups, rest = bulk.decode_joint_group(enc, buf, start, length)
    assert rest.size == 0 and len(groups) == 2
    for g in groups:
        for k, row in enumerate(g.rows):
            stamp, names, pos, vel = joint_state(msgs[row])
            assert (int(g.stamp_ns[k]), list(g.layout.names), g.position[k].tolist()) == (stamp, names, pos)
            assert (None if g.velocity is None else g.velocity[k].tolist()) == vel


def test_recordings_too_large_for_memory_are_streamed(tmp_path, monkeypatch):
    path = tmp_path / "take.mcap"
    _write_mcap(path, "ZSTD")
    assert bulk.read_raw(path, "mcap") is not None
    monkeypatch.setattr(bulk, "BULK_MAX_BYTES", path.stat().st_size + 1)  # the file fits, its payloads do not
    assert bulk.read_raw(path, "mcap") is None
    rec = read_recording(path, MAP)  # read message by message instead
    assert rec.messages_read == len(_messages(ROS2))


def test_a_bag_whose_index_disagrees_with_its_chunks_reads_as_rosbags_reads_it(tmp_path):
    """rosbags reads by the index and stops where it disagrees with the chunk; the bulk read must not
    accept what it would refuse."""
    from rosbags.rosbag1 import Reader

    path = tmp_path / "take.bag"
    _write_bag(path, None)
    with Reader(path) as r:
        chunk = r.chunks[r.chunk_infos[0].pos]
        index_at = chunk.datapos + chunk.datasize
    raw = bytearray(path.read_bytes())
    header_len = int.from_bytes(raw[index_at : index_at + 4], "little")
    first_entry = index_at + 4 + header_len + 4
    raw[first_entry + 4] ^= 0x01  # the first indexed message's time, 1 ns off
    bad = tmp_path / "bad.bag"
    bad.write_bytes(bytes(raw))
    assert bulk.read_raw(bad, "ros1") is None
    outcomes = []
    for bulk_read in (True, False):
        try:
            rec = read_recording(bad, MAP, keep_partial=True, bulk_read=bulk_read)
            outcomes.append((rec.messages_read, rec.cut))
        except PipelineError as exc:
            outcomes.append(str(exc))
    assert outcomes[0] == outcomes[1]
