"""The MCAP writer on its own, read back with the real mcap and rosbags readers."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from pipeline.io import mcap_writer as mw
from pipeline.io.atomic import atomic_dir, write_text_atomic


def test_messages_metadata_and_attachments_round_trip(tmp_path):
    path = tmp_path / "x.mcap"
    with mw.Ros2McapWriter(path) as w:
        ch = w.channel("/p", "geometry_msgs/msg/PointStamped")
        assert w.channel("/p", "geometry_msgs/msg/PointStamped") == ch
        for k in range(3):
            w.write(ch, mw.point_stamped(k * 1000, "world", np.array([k, 2.0 * k, 3.0])), k * 1000)
        w.metadata("m", {"a": "1"})
        w.attachment("note.txt", "text/plain", b"hello", 5)
        with pytest.raises(mw.McapOutputError, match="/p already carries"):
            w.channel("/p", "geometry_msgs/msg/PoseStamped")
    with open(path, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        assert r.get_header().profile == "ros2"
        rows = [(m.log_time, m.sequence, d.point.y, d.header.frame_id) for _, _, m, d in r.iter_decoded_messages()]
        assert rows == [(0, 0, 0.0, "world"), (1000, 1, 2.0, "world"), (2000, 2, 4.0, "world")]
        assert {m.name: m.metadata for m in r.iter_metadata()} == {"m": {"a": "1"}}
        assert [a.data for a in r.iter_attachments()] == [b"hello"]
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:
        assert sum(1 for _ in reader.messages()) == 3


def test_a_failed_write_leaves_no_file_and_keeps_the_old_one(tmp_path):
    path = tmp_path / "x.mcap"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError), mw.Ros2McapWriter(path) as w:
        w.channel("/p", "geometry_msgs/msg/PointStamped")
        raise RuntimeError("boom")
    assert path.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["x.mcap"]


def test_inside_a_temporary_folder_a_file_is_written_at_its_name_and_removed_on_failure(tmp_path):
    """``atomic=False`` (files of a folder swapped in whole): no temporary name, nothing left on failure."""
    with pytest.raises(RuntimeError), mw.Ros2McapWriter(tmp_path / "y.mcap", atomic=False) as w:
        w.write(w.channel("/p", "geometry_msgs/msg/PointStamped"), mw.point_stamped(0, "w", np.zeros(3)), 0)
        assert sorted(p.name for p in tmp_path.iterdir()) == ["y.mcap"]
        raise RuntimeError("boom")
    assert not any(tmp_path.iterdir())
    with mw.Ros2McapWriter(tmp_path / "z.mcap", atomic=False) as w:
        w.write(w.channel("/p", "geometry_msgs/msg/PointStamped"), mw.point_stamped(0, "w", np.zeros(3)), 0)
    with open(tmp_path / "z.mcap", "rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages()) == 1


def test_atomic_helpers(tmp_path):
    write_text_atomic(tmp_path / "a.txt", "one")
    assert (tmp_path / "a.txt").read_text() == "one"
    with pytest.raises(ValueError), atomic_dir(tmp_path / "d") as tmp:
        (tmp / "f").write_text("x")
        raise ValueError
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


@pytest.mark.parametrize("sizes", [[100, 100, 100], [37, 5000, 1], [2000]])
def test_bulk_message_records_are_byte_identical_to_add_message(tmp_path, sizes):
    """write_many fills mcap's chunks in blocks: the same chunks, indexes and statistics as one
    add_message per message, across chunk boundaries (1 MiB chunks; payloads of several sizes)."""
    from pipeline.io import cdr

    files = []
    for bulk in (True, False):
        rng = np.random.default_rng(len(sizes))
        path = tmp_path / f"{bulk}.mcap"
        with mw.Ros2McapWriter(path) as w:
            a = w.channel("/a", "geometry_msgs/msg/PoseStamped")
            b = w.channel("/b", "geometry_msgs/msg/PointStamped")
            t0 = 0
            for n in sizes:
                ns = t0 + np.arange(n, dtype=np.int64) * 2_000_000
                p = rng.normal(size=(n, 3))
                w.write_many(a, cdr.pose_stamped(ns, "world" * (1 + n % 3), p), ns, bulk=bulk)
                w.write_many(b, cdr.point_stamped(ns[::-1], "w", p), ns[::-1], bulk=bulk)
                w.write(b, mw.point_stamped(int(ns[0]), "w", p[0]), int(ns[0]))  # add_message on a bulk channel
                w.write_many(b, cdr.point_stamped(ns[:8], "w", p[:8]), ns[:8], bulk=bulk)  # and bulk after it
                w.write_many(a, cdr.pose_stamped(ns[:3], "w", p[:3]), ns[:3], bulk=bulk)  # a few: add_message
                t0 = int(ns[-1]) + 1
        files.append(path.read_bytes())
    assert files[0] == files[1]
    with open(tmp_path / "True.mcap", "rb") as f:
        reader = make_reader(f)
        count = 2 * sum(sizes) + sum(1 + min(n, 8) + min(n, 3) for n in sizes)
        assert reader.get_summary().statistics.message_count == count
        assert sum(1 for _ in reader.iter_messages()) == count


def test_bundled_schema_texts_are_rosbags_own():
    """``schemas/ros2msg.json`` holds, for each type, the text rosbags generates for ROS 2 Humble (so that a
    writer needs no type store); a type not listed there is generated, and both kinds land in the file."""
    from pipeline.schema import load_schema

    known = load_schema("ros2msg")["definitions"]
    assert {"geometry_msgs/msg/PoseStamped", "visualization_msgs/msg/MarkerArray"} <= set(known)
    for msgtype, text in known.items():
        assert text == mw.typestore().generate_msgdef(msgtype, ros_version=2)[0], msgtype
        assert mw._definition(msgtype) == text.encode()
    assert "geometry_msgs/msg/Accel" not in known
    assert (
        mw._definition("geometry_msgs/msg/Accel")
        == mw.typestore().generate_msgdef("geometry_msgs/msg/Accel", ros_version=2)[0].encode()
    )
