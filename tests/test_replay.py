"""`pipeline replay`: .rrd files written by the real rerun-sdk, read back with its RrdReader."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from click.testing import CliRunner

from pipeline.cli import cli
from pipeline.replay import ReplayError, load_scene, run

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]


def read_rrd(path: Path) -> dict[str, list[pa.RecordBatch]]:
    from rerun.chunk import RrdReader

    out: dict[str, list[pa.RecordBatch]] = {}
    for chunk in RrdReader(str(path)).stream().to_chunks():
        out.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return out


def check_entities(ents: dict[str, list[pa.RecordBatch]]) -> None:
    """Every entity written is one of schemas/replay.json, with that archetype's components."""
    import re

    from pipeline.schema import load_schema

    spec = [
        (re.compile("^/" + re.sub(r"<[^>]+>", "[^/]+", e["path"]) + "$"), e) for e in load_schema("replay")["entities"]
    ]
    for path, batches in ents.items():
        if path.startswith("/__"):
            continue
        match = [e for rx, e in spec if rx.match(path)]
        assert match, f"{path} is not in schemas/replay.json"
        comps = {n.split(":")[0] for b in batches for n in b.schema.names if ":" in n and not n.startswith("rerun.")}
        assert comps <= {match[0]["archetype"], "RecordingInfo"}, (path, comps)
        temporal = any("time" in b.schema.names for b in batches)
        assert temporal == match[0]["temporal"], path


def timed(batches: list[pa.RecordBatch], component: str) -> tuple[np.ndarray, list]:
    """Seconds on the ``time`` timeline and the values of ``component`` over the temporal rows."""
    t, vals = [], []
    for b in batches:
        if "time" not in b.schema.names or component not in b.schema.names:
            continue
        t += [v.value / 1e9 for v in b.column("time")]
        vals += b.column(component).to_pylist()
    order = np.argsort(t)
    return np.asarray(t)[order], [vals[i] for i in order]


@pytest.fixture(scope="module")
def synthesized(tmp_path_factory, library_05m):
    from pipeline.domain.synthesis import synthesize
    from pipeline.synthesize import write_mcap

    d = tmp_path_factory.mktemp("syn")
    movement = synthesize(library_05m, [[3.1, 1.25]])[0]
    return write_mcap(movement, d / "throw.mcap", "lib"), movement


def test_rrd_of_a_synthesized_throw_holds_path_release_and_flight_at_the_right_times(tmp_path, synthesized):
    from mcap.reader import make_reader

    path, movement = synthesized
    with open(path, "rb") as f:
        meta = next(m for m in make_reader(f).iter_metadata() if m.name == "synthesis").metadata
    run(path, tmp_path / "s.rrd")
    ents = read_rrd(tmp_path / "s.rrd")
    check_entities(ents)
    base = "/world/synthesized/throw"
    t, hand = timed(ents[f"{base}/hand"], "Points3D:positions")
    n = len(movement.sample_times(float(movement.library.manifest.sample_rate_hz)))
    assert (
        len(t) == n
        and t[0] == pytest.approx(movement.sample_times(500.0)[0], abs=1e-9)
        and t[-1] == pytest.approx(movement.duration, abs=2e-3)
    )
    p, _ = movement.state(t)
    assert np.allclose(np.array([h[0] for h in hand]), p, atol=1e-5)  # float32 in Rerun
    tr, rel = timed(ents[f"{base}/release"], "Points3D:positions")
    assert tr == pytest.approx([float(meta["release_time_s"])], abs=1e-9)
    assert np.allclose(rel[0][0], json.loads(meta["release_position"]), atol=1e-5)
    tb, ball = timed(ents[f"{base}/ball"], "Points3D:positions")
    assert tb[0] == pytest.approx(tr[0], abs=1e-6)
    end = np.array(ball[-1][0])
    height = movement.library.manifest.goal_height
    assert end[2] == pytest.approx(height, abs=0.03)
    assert np.hypot(*(end[:2] - np.array([3.1, 1.25]))) < 0.03
    assert "/plots/hand_speed/synthesized/throw" in ents and f"{base}/goal" in ents


def test_rrd_of_joint_space_demonstrations_has_the_arm_and_joint_plots(tmp_path, demos_1m):
    from pipeline.domain.retargeting import retarget

    joint, _, _ = retarget(demos_1m)
    joint.write(tmp_path / "j")
    scene = run(tmp_path / "j", tmp_path / "j.rrd")
    assert scene.kind == "demonstrations" and len(scene.throws) == len(joint)
    ents = read_rrd(tmp_path / "j.rrd")
    check_entities(ents)
    for i, eid in enumerate(joint.ids):
        name = eid.replace(".", "_")
        t, arm = timed(ents[f"/world/examples/{name}/arm"], "LineStrips3D:strips")
        assert len(t) == len(joint.times[i]) and len(arm[0][0]) == 9  # base, 7 joints, hand
        for j in range(1, 8):
            tj, q = timed(ents[f"/plots/joints/examples/{name}/joint_{j}"], "Scalars:scalars")
            assert len(tj) == len(joint.times[i])
            assert np.allclose(np.concatenate(q), joint.positions[i][:, j - 1], atol=1e-5)
        assert f"/world/examples/{name}/release" in ents and f"/world/examples/{name}/flight" in ents


def test_rrd_of_a_raw_recording_and_a_library(tmp_path, library_dir):
    from pipeline.ingest import run as ingest_run
    from pipeline.io.topic_map import TopicMap
    from pipeline.segment import SegmentOptions
    from pipeline.segment import run as segment_run

    rec = REPO / "recordings" / "sim" / "session_00.mcap"
    topic_map = REPO / "recordings" / "sim" / "topic_map.toml"
    truth = json.loads((REPO / "recordings" / "sim" / "truth.json").read_text())
    n_true = len(next(r for r in truth if r["recording"] == "session_00")["throws"])
    ingest_run([rec], TopicMap.load(topic_map), tmp_path / "ing")
    segment_run(tmp_path / "ing", tmp_path / "demos", SegmentOptions())
    scene = run(rec, tmp_path / "r.rrd", topic_map, throws=tmp_path / "demos")
    (group,) = scene.groups
    assert len(scene.groups[group]) == 1 + n_true  # the whole recording and each throw
    ents = read_rrd(tmp_path / "r.rrd")
    check_entities(ents)
    t, _ = timed(ents[f"/world/{group}/recording/hand"], "Points3D:positions")
    assert len(t) == len(scene.groups[group][0].t) and t[0] >= 0
    assert sum(f"/world/{group}/throw" in e and e.endswith("/release") for e in ents) == n_true
    lib = run(library_dir, tmp_path / "l.rrd")
    assert lib.kind == "library" and len(lib.throws) == 45
    assert sum(e.endswith("/path") for e in read_rrd(tmp_path / "l.rrd")) == 45


def test_bad_inputs(tmp_path):
    with pytest.raises(ReplayError, match="no such file or folder"):
        load_scene(tmp_path / "nope")
    rec = REPO / "recordings" / "sim" / "session_00.mcap"
    with pytest.raises(ReplayError, match="session_00.mcap: a raw recording needs --map"):
        load_scene(rec)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ReplayError, match="not a recording, ingested, demonstrations, library or report folder"):
        load_scene(tmp_path / "empty")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap")
    with pytest.raises(ReplayError, match="bad.mcap: a raw recording needs --map"):
        load_scene(bad)
    res = CliRunner().invoke(cli, ["replay", str(rec), "--out", str(tmp_path / "x.txt")])
    assert res.exit_code == 2 and "should end in .rrd" in res.output
    res = CliRunner().invoke(cli, ["replay", str(rec), "--out", str(tmp_path / "x.rrd")])
    assert res.exit_code == 1 and "needs --map" in res.output and not (tmp_path / "x.rrd").exists()
    assert not list(tmp_path.glob(".*partial*"))


def test_rrd_of_a_robot_log_plots_its_joint_states(tmp_path):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    path = tmp_path / "robot.bag"
    names = [f"joint_{i}" for i in range(1, 8)]
    with Writer(path) as w:
        cj = w.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=ts)
        ch = w.add_connection("/ee", "geometry_msgs/msg/PointStamped", typestore=ts)
        for k in range(50):
            t = 5 * 10**9 + k * 10**7
            hdr = T["std_msgs/msg/Header"](
                seq=k, stamp=T["builtin_interfaces/msg/Time"](sec=5, nanosec=k * 10**7), frame_id="world"
            )
            js = T["sensor_msgs/msg/JointState"](
                header=hdr, name=names, position=np.full(7, 0.01 * k), velocity=np.ones(7), effort=np.zeros(0)
            )
            w.write(cj, t, ts.serialize_ros1(js, "sensor_msgs/msg/JointState"))
            pt = T["geometry_msgs/msg/PointStamped"](
                header=hdr, point=T["geometry_msgs/msg/Point"](x=0.01 * k, y=0, z=1)
            )
            w.write(ch, t, ts.serialize_ros1(pt, "geometry_msgs/msg/PointStamped"))
    (tmp_path / "map.toml").write_text('[hand]\ntopic = "/ee"\n[joints]\ntopic = "/joint_states"\n')
    scene = run(path, tmp_path / "r.rrd", tmp_path / "map.toml")
    assert scene.kind == "recording" and any("throws not shown: give --throws DEMOS" in n for n in scene.notes)
    ents = read_rrd(tmp_path / "r.rrd")
    (group,) = scene.groups
    t, q = timed(ents[f"/plots/joints/{group}/recording/joint_3"], "Scalars:scalars")
    assert (
        len(t) == 50 and t[1] - t[0] == pytest.approx(0.01) and np.concatenate(q) == pytest.approx(0.01 * np.arange(50))
    )
    t, _ = timed(ents[f"/world/{group}/recording/hand"], "Points3D:positions")
    assert len(t) == 50


def test_rerun_verifies_the_recording(tmp_path, synthesized):
    """Rerun's own checker (`rerun rrd verify`, no viewer, no network) accepts what we write."""
    import os
    import shutil
    import subprocess
    import sys

    exe = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    if exe is None:
        pytest.skip("the rerun command of rerun-sdk is not installed")
    run(synthesized[0], tmp_path / "s.rrd")
    res = subprocess.run(
        [exe, "rrd", "verify", str(tmp_path / "s.rrd")],
        capture_output=True,
        text=True,
        env={**os.environ, "CI": "true"},
        timeout=120,
        check=False,
    )
    assert res.returncode == 0 and "verified without error" in res.stdout + res.stderr, res.stderr[-500:]
