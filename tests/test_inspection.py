"""`pipeline inspect` on real third-party files (skipped without ../shared) and on files written here."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from pipeline.cli import cli
from pipeline.inspection import inspect_file, suggest_map

from .conftest import REPO, SHARED

EXTERNAL = SHARED / "data" / "external"
needs_shared = pytest.mark.skipif(not EXTERNAL.is_dir(), reason="../shared/data/external is not present")


@needs_shared
def test_conformance_message_counts_match_expected_records():
    files = sorted((EXTERNAL / "mcap-conformance").glob("*/*.mcap"))
    assert len(files) == 416
    for f in files:
        expected = json.loads(f.with_suffix(".json").read_text())["records"]
        n = sum(1 for r in expected if r["type"] == "Message")
        s = inspect_file(f)
        assert "error" not in s, f
        assert s["messages"] == n, f
        assert sum(t["count"] for t in s["topics"]) == n


@needs_shared
def test_bags_report_topics_with_counts_of_rosbags():
    from rosbags.highlevel import AnyReader

    bags = EXTERNAL / "bags"
    s = inspect_file(bags / "rosbag.js" / "example-lz4.bag")
    with AnyReader([bags / "rosbag.js" / "example-lz4.bag"]) as r:
        expected: dict[str, int] = {}
        for c in r.connections:
            expected[c.topic] = expected.get(c.topic, 0) + c.msgcount
    assert {t["topic"]: t["count"] for t in s["topics"]} == expected
    assert {(f["parent"], f["child"]) for f in s["tf_frames"]} == {
        ("world", "turtle1"),
        ("world", "turtle2"),
        ("turtle1", "carrot"),
    }
    tf = next(t for t in s["topics"] if t["topic"] == "/tf")
    assert tf["type"] == "tf/msg/tfMessage" and tf["rate_hz"] == pytest.approx(125, rel=0.01)
    # old bag with roslib/Header definitions
    old = inspect_file(bags / "robot_state_publisher" / "joint_states_indexed.bag")
    assert old["messages"] == 1598 and old["topics"][0]["decoded"] == 1598
    zero = inspect_file(bags / "more-dmps" / "C-Shape-1_poses.bag")
    assert zero["topics"][0]["stamp_problems"]["zero"] == 150


@needs_shared
def test_truncated_and_unindexed_files():
    web = EXTERNAL / "bags" / "rosbag-analyzer-web"
    cut = inspect_file(web / "test_sample_truncated.mcap")
    assert cut["messages"] == 14 and "truncated" in cut
    for name in ("test_truncated.bag", "test_unindexed.bag"):
        s = inspect_file(web / name)
        assert s["error"].endswith("Bag is not indexed, reindex before reading.")
    res = CliRunner().invoke(cli, ["inspect", str(web / "test_unindexed.bag")])
    assert res.exit_code == 1 and "test_unindexed.bag: Bag is not indexed" in res.output


def test_inspect_json_of_a_file_written_here(tmp_path: Path, library_05m):
    from pipeline.domain.synthesis import synthesize
    from pipeline.synthesize import write_mcap

    path = write_mcap(synthesize(library_05m, [[3.0, 1.0]])[0], tmp_path / "t.mcap", "lib")
    res = CliRunner().invoke(cli, ["inspect", "--json", str(path)])
    assert res.exit_code == 0
    doc = json.loads(res.output)
    f = doc["files"][0]
    assert set(f) >= {"path", "format", "messages", "start_s", "end_s", "topics"}
    topics = {t["topic"]: t for t in f["topics"]}
    assert topics["/synthesized/hand"]["rate_hz"] == pytest.approx(500, rel=1e-3)
    assert topics["/goal"]["count"] == 1 and topics["/goal"]["encoding"] == "cdr"
    assert all(set(t) >= {"topic", "type", "encoding", "count", "rate_hz"} for t in f["topics"])
    assert "[hand]" in suggest_map(f)


def test_not_a_recording(tmp_path: Path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"hello world, not mcap")
    s = inspect_file(p)
    assert "its first bytes are no such signature" in s["error"] and str(p) in s["error"]
    assert "hello" not in s["error"]  # never the file's own bytes


def test_write_map_then_ingest_with_it(tmp_path: Path):
    from pipeline.core.session import SessionOptions, simulate_session
    from pipeline.core.throw_design import ThrowScenario
    from pipeline.io import mocap_recording

    s = simulate_session(ThrowScenario().area_grid(1.0)[:2], options=SessionOptions(rate_hz=200.0))
    path = mocap_recording.write_mcap(s, tmp_path / "lab.mcap")
    res = CliRunner().invoke(cli, ["inspect", str(path), "--write-map", str(tmp_path / "map.toml")])
    assert res.exit_code == 0 and "mocap -> mocap/right_hand" in res.output
    text = (tmp_path / "map.toml").read_text()
    assert 'child_frame = "mocap/right_hand"' in text and 'child_frame = "mocap/ball"' in text
    assert 'world_frame = "world"' in text and 'topic = "/basket/position"' in text
    res = CliRunner().invoke(
        cli, ["ingest", str(path), "--map", str(tmp_path / "map.toml"), "--out", str(tmp_path / "o")]
    )
    assert res.exit_code == 0 and "0 skipped" in res.output


def test_write_map_proposes_every_usable_source_and_top_level_time(tmp_path: Path):
    import tomllib

    from pipeline.io.topic_map import TopicMap

    sim = Path(__file__).resolve().parents[1] / "recordings" / "sim"
    text = suggest_map(inspect_file(sim / "session_00.mcap"))
    tm = TopicMap.from_dict(tomllib.loads(text))
    assert tm.roles["hand"].child_frame == "mocap/right_hand" and tm.roles["target"].topic == "/basket/position"
    # names that say nothing: every source proposed as a commented alternative with its type, rate and count
    summary = {
        "start_s": 0.0,
        "end_s": 10.0,
        "topics": [
            {"topic": "/vrpn/obj7/pose", "type": "geometry_msgs/msg/PoseStamped", "count": 1001, "rate_hz": 100.0}
        ],
        "tf_frames": [{"topic": "/tf", "parent": "map", "child": "rb_3", "count": 1201}],
    }
    text = suggest_map(summary)
    assert "# -- /vrpn/obj7/pose (geometry_msgs/msg/PoseStamped, 100 Hz, 1001 messages)" in text
    assert '# child_frame = "rb_3"' in text and 'world_frame = "map"' in text
    uncommented = text.replace('# [ROLE]\n# topic = "/vrpn/obj7/pose"', '[hand]\ntopic = "/vrpn/obj7/pose"')
    assert TopicMap.from_dict(tomllib.loads(uncommented)).roles["hand"].topic == "/vrpn/obj7/pose"
    tm = TopicMap.from_dict({"time": "log", "hand": {"topic": "/h"}, "ball": {"topic": "/b", "time": "header"}})
    assert tm.roles["hand"].time == "log" and tm.roles["ball"].time == "header"


@pytest.mark.parametrize(
    ("names", "picked"),
    [
        (["LHEE", "RHEE", "LTOE", "LWRA", "RWRA", "RWRB", "RFIN", "LFIN"], "RWRA"),  # Plug-in Gait: never a heel
        (["Subject:LHEE", "Subject:RFIN", "Subject:RHND"], "Subject:RHND"),
        (["r heel", "r foot", "WheelchairFront", "WheelchairBack"], None),  # no hand at all: none proposed
        (
            ["mixamorig:RightHandIndex2", "mixamorig:LeftHand", "mixamorig:RightHand", "mixamorig:RightFoot"],
            "mixamorig:RightHand",
        ),
        (["Hand_L", "Hand_R", "Toes_R"], "Hand_R"),
        (["lwrist", "rwrist", "rfemur"], "rwrist"),  # CMU
        (["mocap/ball", "mocap/right_hand", "mocap/left_hand"], "mocap/right_hand"),
        (["base_link", "link7", "tool0"], "tool0"),  # a robot's end effector
    ],
)
def test_write_map_proposes_the_throwing_hand_never_a_foot(names, picked):
    from pipeline.inspection import _best

    best = _best("hand", names, set())
    assert (best[0] if best else None) == picked
    if best:
        assert best[1]  # the reason, written as a comment beside the role


@needs_shared
def test_a_folder_scan_reads_every_format_and_says_what_it_skipped(tmp_path):
    import shutil

    exports = EXTERNAL / "mocap-exports"
    for f in ("csv/motive_test_markers_enabled.csv", "csv/pyomeca_markers_nexus.csv", "trc/pyomeca_markers.trc",
              "asf-amc/zump_skeleton.asf"):  # fmt: skip
        shutil.copy(exports / f, tmp_path)
    (tmp_path / "goals.csv").write_text("recording_id,throw,basket_x,basket_y\nx,0,1,2\n")
    (tmp_path / "notes.txt").write_text("lab notes")
    res = CliRunner().invoke(cli, ["inspect", str(tmp_path)])
    assert res.exit_code == 0, res.output
    for name in ("motive_test_markers_enabled.csv", "pyomeca_markers_nexus.csv", "pyomeca_markers.trc"):
        assert f"{tmp_path / name}\n  format" in res.output
    assert f"skipped {tmp_path / 'goals.csv'}: a CSV that is no Motive or Nexus marker export" in res.output
    assert f"skipped {tmp_path / 'notes.txt'}: not a recording or motion-capture export" in res.output
    assert "an ASF skeleton: it is read with the AMC motion beside it" in res.output
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "notes.txt").write_text("lab notes")
    res = CliRunner().invoke(cli, ["inspect", str(empty)])
    assert res.exit_code == 1 and "nothing readable (1 file(s) skipped" in res.output


@needs_shared
def test_a_ros1_bag_under_another_name_is_read_by_what_it_holds(tmp_path):
    import shutil

    named = tmp_path / "session.mcap"
    shutil.copy(EXTERNAL / "bags" / "rosbag.js" / "example.bag", named)
    s = inspect_file(named)
    ref = inspect_file(EXTERNAL / "bags" / "rosbag.js" / "example.bag")
    assert "error" not in s and s["format"] == "ros1" and s["messages"] == ref["messages"] > 0


def test_write_map_never_replaces_an_input_or_a_users_file(tmp_path):
    import shutil

    rec = tmp_path / "rec.mcap"
    shutil.copy(REPO / "recordings" / "sim" / "session_00.mcap", rec)
    before = rec.read_bytes()
    res = CliRunner().invoke(cli, ["inspect", str(rec), "--write-map", str(rec)])
    assert res.exit_code == 1 and "is an input of this run" in res.output and rec.read_bytes() == before
    mine = tmp_path / "mine.toml"
    mine.write_text("# my own map\n")
    res = CliRunner().invoke(cli, ["inspect", str(rec), "--write-map", str(mine)])
    assert res.exit_code == 1 and "choose another --write-map" in res.output and mine.read_text() == "# my own map\n"
    ours = tmp_path / "map.toml"
    for _ in range(2):  # a map it proposed before may be proposed again
        assert CliRunner().invoke(cli, ["inspect", str(rec), "--write-map", str(ours)]).exit_code == 0
