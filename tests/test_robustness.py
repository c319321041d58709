"""Every bad input named in the reliability issue ends in a one-line error naming the file (or the right
result), never a traceback, and leaves nothing half-written."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.cli import cli
from pipeline.errors import PipelineError
from pipeline.io import mocap_recording
from pipeline.io.topic_map import TopicMap

from .conftest import REPO

SIM = REPO / "recordings" / "sim"


def _run(*args):
    res = CliRunner().invoke(cli, [str(a) for a in args])
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    assert "Traceback" not in res.output and "internal error" not in res.output, res.output
    return res


def _one_line_error(res, name: str) -> str:
    assert res.exit_code in (1, 2), res.output
    lines = [ln for ln in res.output.strip().splitlines() if ln.startswith("Error")]
    assert len(lines) == 1 and name in lines[0], res.output
    return lines[0]


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """A small recording: 2 throws at 100 Hz, hand and ball on /tf, the mocap frame on /tf_static."""
    from pipeline.core.session import SessionOptions, simulate_session
    from pipeline.core.throw_design import ThrowScenario

    return simulate_session(ThrowScenario().area_grid(1.0)[:2], options=SessionOptions(rate_hz=100.0, gaps=0))


def _mcap_with(path: Path, session, edit) -> Path:
    """The session as an MCAP, with ``edit(kind, stamp, payload) -> payload`` applied to every frame."""
    frames = mocap_recording._frames

    def edited(*args, **kwargs):
        for log_ns, stamp, kind, payload in frames(*args, **kwargs):
            yield log_ns, stamp, kind, edit(kind, stamp, payload)

    mocap_recording._frames = edited
    try:
        return mocap_recording.write_mcap(session, path)
    finally:
        mocap_recording._frames = frames


def test_nan_hand_positions_are_skipped_with_the_reason(tmp_path, session):
    def nan_hand(kind, stamp, payload):
        if kind == "tf" and (stamp // 10_000_000) % 7 == 0:
            return [(c, np.full(3, np.nan) if c.endswith("right_hand") else p) for c, p in payload]
        return payload

    rec = _mcap_with(tmp_path / "nan.mcap", session, nan_hand)
    res = _run("ingest", rec, "--map", SIM / "topic_map.toml", "--out", tmp_path / "ing")
    assert res.exit_code == 0, res.output
    import pandas as pd

    pos = pd.read_parquet(tmp_path / "ing" / "positions")
    assert np.all(np.isfinite(np.stack(pos.position.to_numpy())))
    acc = pd.read_parquet(tmp_path / "ing" / "accounting")
    assert acc.reason.str.contains("not finite").any()
    assert _run("segment", tmp_path / "ing", "--out", tmp_path / "demos").exit_code == 0


def test_a_zero_quaternion_in_tf_static_is_refused_not_taken_for_identity(tmp_path, session):
    def zero_static(kind, stamp, payload):
        return (payload[0], np.zeros(4)) if kind == "static" else payload

    rec = _mcap_with(tmp_path / "zero.mcap", session, zero_static)
    res = _run("ingest", rec, "--map", SIM / "topic_map.toml", "--out", tmp_path / "ing")
    msg = _one_line_error(res, "zero.mcap")
    assert "no usable transform" in msg and "norm 0" in msg and not (tmp_path / "ing").exists()


def test_a_clock_that_jumps_back_is_refused_with_the_hint(tmp_path, session):
    half = (session.t[0] + session.t[-1]) / 2
    rec = mocap_recording.write_mcap(session, tmp_path / "ok.mcap")
    from pipeline.io.tracks import TrackError, read_recording

    tm = TopicMap.load(SIM / "topic_map.toml")
    assert read_recording(rec, tm).messages_used > 0
    # shift the header stamps of the second half back by 100 s: two time bases
    orig = mocap_recording._frames

    def shifted(*args, **kwargs):
        for log_ns, stamp, kind, payload in orig(*args, **kwargs):
            late = stamp > mocap_recording.EPOCH_NS + half * 1e9
            yield log_ns, stamp - (100 * 10**9 if late else 0), kind, payload

    mocap_recording._frames = shifted
    try:
        bad = mocap_recording.write_mcap(session, tmp_path / "jump.mcap")
    finally:
        mocap_recording._frames = orig
    with pytest.raises(TrackError, match=r"jumps back by 99\.\d+ s .*\(time = \"log\""):
        read_recording(bad, tm)


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (lambda m: {**m, "timing": {}}, "missing manifest key(s) timing.kind"),
        (lambda m: {**m, "frame": {}}, "missing manifest key(s) frame.kind"),
        (lambda m: {**m, "sample_rate_hz": 0}, "sample_rate_hz' is 0, more than 0 expected"),
        (lambda m: {**m, "sample_rate_hz": 1e9}, "at most 100000 expected"),
        (lambda m: {**m, "fit": {**m["fit"], "kernel_neighbors": "3"}}, "'fit.kernel_neighbors' should be integer"),
        (lambda m: {**m, "knots": [0.0, 2.0]}, "n_basis"),
    ],
)
def test_manifests_with_wrong_nested_keys_are_refused(tmp_path, library_dir, edit, expected):
    lib = tmp_path / "lib"
    shutil.copytree(library_dir, lib)
    m = json.loads((lib / "manifest.json").read_text())
    (lib / "manifest.json").write_text(json.dumps(edit(m)))
    res = _run("synthesize", lib, "--goal", "3,1", "--out", tmp_path / "t.mcap")
    assert expected in _one_line_error(res, "manifest.json") and not (tmp_path / "t.mcap").exists()


def test_bytes_that_are_not_utf8_in_a_map_or_manifest(tmp_path, library_dir):
    (tmp_path / "map.toml").write_bytes(b'[hand]\ntopic = "\xff\xfe"\n')
    res = _run("ingest", SIM / "session_00.mcap", "--map", tmp_path / "map.toml", "--out", tmp_path / "i")
    assert "not UTF-8" in _one_line_error(res, "map.toml")
    lib = tmp_path / "lib"
    shutil.copytree(library_dir, lib)
    (lib / "manifest.json").write_bytes(b"\xff" + (lib / "manifest.json").read_bytes())
    res = _run("synthesize", lib, "--goal", "3,1", "--out", tmp_path / "t.mcap")
    assert "not UTF-8" in _one_line_error(res, "manifest.json")


def test_topic_maps_with_wrong_values(tmp_path):
    (tmp_path / "map.toml").write_text('[hand]\ntopic = "/tf"\nchild_frame = 7\n')
    res = _run("ingest", SIM / "session_00.mcap", "--map", tmp_path / "map.toml", "--out", tmp_path / "i")
    assert "child_frame must be a frame name" in _one_line_error(res, "map.toml")
    (tmp_path / "map.toml").write_text(
        '[hand]\ntopic = "/tf"\nchild_frame = "mocap/right_hand"\n[joints]\ntopic = "/tf"\n'
    )
    res = _run("ingest", SIM / "session_00.mcap", "--map", tmp_path / "map.toml", "--out", tmp_path / "i")
    assert "role joints has type tf2_msgs/msg/TFMessage, not JointState" in _one_line_error(res, "session_00.mcap")


def test_small_sets_and_read_only_folders(tmp_path, demos_1m):
    demos_1m.subset([0, 1]).write(tmp_path / "two")
    res = _run("report", tmp_path / "two", "--loo", "off", "--out", tmp_path / "rep")
    assert res.exit_code == 0, res.output
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        res = _run("replay", tmp_path / "two", "--out", ro / "x.rrd")
        if res.exit_code != 0:  # root may write anyway
            _one_line_error(res, "ro")
    finally:
        ro.chmod(0o755)


MAP_KEYS = st.sampled_from(["world_frame", "hand", "ball", "target", "joints", "release", "other"])
VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=8), inner, max_size=3),
    max_leaves=6,
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(MAP_KEYS, VALUES | st.fixed_dictionaries({"topic": VALUES, "child_frame": VALUES}), max_size=4))
def test_topic_map_parser_takes_any_document(doc):
    try:
        tm = TopicMap.from_dict(doc)
    except PipelineError as exc:
        assert str(exc) and "\n" not in str(exc)
    else:
        assert "hand" in tm.roles and TopicMap.from_dict(tm.to_dict()) == tm


@pytest.fixture(scope="module")
def manifest_doc(tmp_path_factory, library_05m):
    out = tmp_path_factory.mktemp("m") / "lib"
    library_05m.save(out)
    return json.loads((out / "manifest.json").read_text())


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(key=st.sampled_from(["degree", "knots", "n_basis", "space", "goal_names", "frame", "fit", "timing",
                            "sample_rate_hz", "source", "n_examples", "robot", "default_method", "goal_height_m"]),
       value=VALUES)  # fmt: skip
def test_manifest_parser_takes_any_value(manifest_doc, key, value):
    from pipeline.domain.manifest import Manifest

    doc = {**manifest_doc, key: value}
    try:
        Manifest.from_dict(doc, Path("."), "manifest.json")
    except PipelineError as exc:
        assert str(exc).startswith("manifest.json") and "\n" not in str(exc)


C3D_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "external" / "mocap-exports" / "c3d"


@pytest.mark.skipif(not C3D_DIR.is_dir(), reason="../shared/data/external/mocap-exports/c3d absent")
def test_c3d_files_that_crash_ezc3d_are_refused_with_a_reason(tmp_path):
    """One byte of a parameter section: POINT:LABELS with 0 dimensions, or ANALOG:LABELS turned into a group
    record, ended the process (exit 139) inside ezc3d; now a one-line error, exit 1."""
    import subprocess
    import sys

    vicon = bytearray((C3D_DIR / "ezc3d_Vicon.c3d").read_bytes())
    at = vicon.find(b"LABELS") + 6 + 2 + 1  # name, link, type: the number of dimensions
    vicon[at] = 0
    qualisys = bytearray((C3D_DIR / "ezc3d_Qualisys.c3d").read_bytes())
    analog = qualisys.find(b"\x06\x02LABELS")  # ANALOG:LABELS (group 2)
    qualisys[analog + 1] = 179  # its id made negative: a group
    for name, data, why in (
        ("dims.c3d", vicon, "POINT:LABELS is no list of names (0 dimensions)"),
        ("group.c3d", qualisys, "not a readable C3D file"),
    ):
        path = tmp_path / name
        path.write_bytes(bytes(data))
        res = subprocess.run([sys.executable, "-m", "pipeline.cli", "inspect", str(path)], capture_output=True,
                             text=True, timeout=120, cwd=tmp_path)  # fmt: skip
        assert res.returncode == 1 and why in res.stderr, (res.returncode, res.stderr[-300:])
        assert "Traceback" not in res.stderr


def test_inputs_that_asked_for_unbounded_time_or_memory(tmp_path):
    """Each of these ran without end, grew past gigabytes or hit Python's recursion limit; now one line."""
    from pipeline.io.joint_limits import JointLimitsError, read_joint_limits
    from pipeline.io.topic_map import TopicMapError
    from pipeline.synthesize import read_goals

    with pytest.raises(TopicMapError, match=r"/dev/zero: larger than 1024 KiB: not a topic map"):
        TopicMap.load(Path("/dev/zero"))
    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 10_000 + "]" * 10_000 + "\n")
    with pytest.raises(TopicMapError, match="nested too deeply to be a topic map"):
        TopicMap.load(deep)
    limits = tmp_path / "limits.yaml"
    limits.write_text("joint_limits: " + "[" * 10_000 + "]" * 10_000 + "\n")
    with pytest.raises(JointLimitsError, match="nested too deeply|not a YAML file"):
        read_joint_limits(limits, ["j1"])
    bom = tmp_path / "goals.csv"
    bom.write_bytes("\ufeff3.1,1.25\n3.2,1.25\n".encode())
    assert read_goals(bom, 2).goals.tolist() == [[3.1, 1.25], [3.2, 1.25]]  # the first goal is not lost
    many = tmp_path / "many.csv"
    many.write_bytes(b"1,2\n" * 4_000_001)
    with pytest.raises(PipelineError, match="more than 2000000 goals could fill it"):
        read_goals(many, 2)


def test_an_asf_hierarchy_with_a_cycle_is_refused(tmp_path):
    from pipeline.io.mocap import MocapError, read_mocap

    bone = "begin\n id {i}\n name {n}\n direction 0 1 0\n length 1\n axis 0 0 0 XYZ\n dof rx ry rz\nend\n"
    asf = (":version 1.10\n:name s\n:units\n  length 0.45\n  angle deg\n:root\n  order TX TY TZ RX RY RZ\n"
           ":bonedata\n" + bone.format(i=1, n="a") + bone.format(i=2, n="b") +
           ":hierarchy\n begin\n  root a\n  a b\n  b a\n end\n")  # fmt: skip
    (tmp_path / "s.asf").write_text(asf)
    (tmp_path / "s_01.amc").write_text(":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 0 0 0 0\na 0 0 0\nb 0 0 0\n")
    with pytest.raises(MocapError, match=r"s\.asf: the hierarchy reaches bone a twice \(a cycle or two parents\)"):
        read_mocap(tmp_path / "s_01.amc")


def test_the_working_directory_is_never_an_output_even_with_force(tmp_path, monkeypatch):
    (tmp_path / "thesis.txt").write_text("mine")
    monkeypatch.chdir(tmp_path)
    for out in (".", str(tmp_path), str(tmp_path.parent)):
        res = CliRunner().invoke(cli, ["simulate", "--grid", "1.0", "--out", out, "--force"])
        assert res.exit_code == 1 and "working directory" in res.output, res.output
    assert (tmp_path / "thesis.txt").read_text() == "mine"
    res = CliRunner().invoke(cli, ["simulate", "--grid", "1.0", "--out", "sub"])  # below it: fine
    assert res.exit_code == 0, res.output


def test_many_channels_of_one_type_parse_their_schema_once(tmp_path, monkeypatch):
    """50,000 channels sharing one schema took 47 s to inspect (rosbags parses a definition per
    connection, and so did our decoders per channel): the schema is now parsed once, whatever reads it."""
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    import pipeline.io.ros.recording as recording
    from pipeline.inspection import inspect_file
    from pipeline.io.tracks import read_recording

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T, kind = ts.types, "geometry_msgs/msg/PointStamped"
    stamp = T["builtin_interfaces/msg/Time"](sec=1, nanosec=0)
    msg = T[kind](
        header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="world"),
        point=T["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=3.0),
    )
    data = bytes(ts.serialize_cdr(msg, kind))
    path = tmp_path / "chans.mcap"
    n = recording.MAX_ROSBAGS_CHANNELS + 500
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2")
        sid = w.register_schema(kind, "ros2msg", ts.generate_msgdef(kind, ros_version=2)[0].encode())
        for k in range(n):
            w.add_message(
                w.register_channel(f"/t{k}", "cdr", sid), log_time=10**9 + k, data=data, publish_time=10**9 + k
            )
        w.finish()
    calls = []
    real = recording._mcap_decoder
    monkeypatch.setattr(recording, "_mcap_decoder", lambda ch, schema: calls.append(ch.id) or real(ch, schema))
    summary = inspect_file(path)
    assert len(summary["topics"]) == n and len(calls) == 1
    calls.clear()
    rec = read_recording(path, TopicMap.from_dict({"world_frame": "world", "hand": {"topic": "/t7"}}))
    assert rec.messages_read == n and rec.messages_used == 1 and len(calls) == 1
