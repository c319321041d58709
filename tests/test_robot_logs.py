"""A robot's own joint log → joint-space demonstrations → library → synthesis, with no retargeting; and the
mocap exports `simulate` writes (C3D, CSV) read back through ingest and segment."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from pipeline.cli import cli
from pipeline.core.ballistics import landing_error
from pipeline.core.session import SessionOptions
from pipeline.domain.library import Library
from pipeline.domain.synthesis import synthesize_many
from pipeline.ingest import IngestError
from pipeline.ingest import run as ingest_run
from pipeline.io import mcap_writer as mw
from pipeline.io.tables import read_table
from pipeline.io.topic_map import TopicMap, TopicMapError
from pipeline.segment import SegmentOptions, compare_truth, segment
from pipeline.simulate import simulate_recordings, simulate_robot_recordings

ROBOT_OPTS = SessionOptions(noise_m=0.0, gaps=0)


@pytest.fixture(scope="module")
def robot_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("robot")
    simulate_robot_recordings(1.0, out / "rec", throws_per_file=8, options=ROBOT_OPTS)
    return out


@pytest.fixture(scope="module")
def robot_library(robot_set: Path) -> Path:
    rec = robot_set / "rec"
    ingest_run(sorted(rec.glob("*.mcap")), TopicMap.load(rec / "topic_map.toml"), robot_set / "ing")
    demos, _ = segment(robot_set / "ing")
    Library.build(demos).save(robot_set / "lib")
    return robot_set / "lib"


def _raw(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    from mcap.reader import make_reader

    out: dict[str, list[tuple[int, bytes]]] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            out.setdefault(channel.topic, []).append((message.log_time, message.data))
    return out


def test_synthesized_joints_go_to_a_controller(robot_library, tmp_path):
    """JointTrajectory decodes with the standard ROS 2 definitions and equals the joint states; the
    FollowJointTrajectory YAML carries the same points; markers and the release time decode too."""
    import yaml
    from rosbags.typesys import Stores, get_typestore

    std = get_typestore(Stores.ROS2_HUMBLE)  # the standard definitions, not the file's own schemas
    out, goal_yaml = tmp_path / "t.mcap", tmp_path / "goal.yaml"
    args = ["synthesize", str(robot_library), "--goal", "3.1,1.25", "--out", str(out), "--trajectory-out",
            str(goal_yaml), "--start-time", "1700000000.5"]  # fmt: skip
    res = CliRunner().invoke(cli, args)  # the designed throws exceed the arm's limits: refused, nothing written
    assert res.exit_code == 1 and "exceeds the arm's limits: joint_" in res.output and not out.exists(), res.output
    res = CliRunner().invoke(cli, [*args, "--allow-over-limits"])
    assert res.exit_code == 0, res.output
    raw = _raw(out)
    ((t0, data),) = raw["/synthesized/joint_trajectory"]
    traj = std.deserialize_cdr(data, "trajectory_msgs/msg/JointTrajectory")
    states = [std.deserialize_cdr(d, "sensor_msgs/msg/JointState") for _, d in raw["/synthesized/joint_states"]]
    start = 1_700_000_000_500_000_000  # exact to the nanosecond
    assert t0 == raw["/synthesized/joint_states"][0][0] and start <= t0 < start + 2_000_000  # the first sample
    assert list(traj.joint_names) == list(states[0].name) and len(traj.points) == len(states)
    for p, js, (lt, _) in zip(traj.points, states, raw["/synthesized/joint_states"], strict=True):
        assert np.allclose(p.positions, js.position) and np.allclose(p.velocities, js.velocity)
        assert p.time_from_start.sec * 10**9 + p.time_from_start.nanosec == lt - t0
    acc = np.array([p.accelerations for p in traj.points])
    dt = np.diff([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in traj.points])
    vel = np.array([p.velocities for p in traj.points])
    assert np.allclose(np.diff(vel, axis=0) / dt[:, None], 0.5 * (acc[1:] + acc[:-1]), atol=0.05 * np.abs(acc).max())
    doc = yaml.safe_load(goal_yaml.read_text())
    pts = doc["trajectory"]["points"]  # the controller's rate (100 Hz), from 0 to T: the same movement
    assert doc["trajectory"]["joint_names"] == list(traj.joint_names) and 0 < len(pts) < len(traj.points)
    assert pts[0]["time_from_start"] == {"sec": 0, "nanosec": 0}
    assert np.allclose(pts[0]["positions"], traj.points[0].positions, atol=0.01)  # 2 ms apart at most
    ((_, mk),) = raw["/markers"]
    markers = std.deserialize_cdr(mk, "visualization_msgs/msg/MarkerArray").markers
    assert [m.ns for m in markers] == ["basket", "hand_path", "release", "flight"]
    assert markers[0].type == 3 and markers[1].type == 4 and len(markers[1].points) == len(states)
    ((lt, rt),) = raw["/synthesized/release_time"]
    when = std.deserialize_cdr(rt, "builtin_interfaces/msg/Time")
    assert when.sec * 10**9 + when.nanosec == lt and lt > t0
    # a Cartesian library's file follows the hand on /tf; the YAML needs joints
    res = CliRunner().invoke(cli, ["synthesize", str(robot_library), "--goals", str(goal_yaml), "--trajectory-out",
                                   str(tmp_path / "x.yaml"), "--out", str(tmp_path / "d")])  # fmt: skip
    assert res.exit_code == 2 and "--trajectory-out goes with --goal" in res.output


@pytest.mark.slow
def test_joint_log_to_a_joint_space_library_that_throws_within_a_centimetre(robot_set, tmp_path):
    rec = robot_set / "rec"
    done, _ = ingest_run(sorted(rec.glob("*.mcap")), TopicMap.load(rec / "topic_map.toml"), tmp_path / "ing")
    assert (tmp_path / "ing" / "robot.json").is_file() and all(r.joint_samples for r in done)
    topics = set(read_table(tmp_path / "ing", "ingested", "accounting").column("topic").to_pylist())
    assert topics == {"/joint_states", "/ball/position", "/basket/position", "/gripper/open"}
    demos, report = segment(tmp_path / "ing")
    c = compare_truth(demos, rec / "truth.json")
    assert c["found"] == c["true"] == 15 and np.max(np.abs(c["release_error_s"])) < 1 / 500
    assert np.max(c["goal_error_m"]) < 0.005 and {th.release_method for th in report.throws} == {"event"}
    assert demos.space.is_joint and demos.position_names[0] == "joint_1" and demos.positions[0].shape[1] == 7
    lib = Library.build(demos)  # joint space straight from the log: no retargeting
    assert lib.manifest.space.is_joint and lib.manifest.space.robot.urdf_text.startswith("<")
    rng = np.random.default_rng(1)
    goals = np.column_stack([rng.uniform(1.5, 4.9, 40), rng.uniform(0.3, 1.9, 40)])
    batch = synthesize_many(lib, goals, max_miss=np.inf, allow_over_limits=True)
    # the synthesized joints through the URDF's forward kinematics and Jacobian (batch.release)
    err = landing_error(*batch.release, goals, demos.goal_height)
    assert np.all(np.isfinite(err)) and np.mean(err) < 0.01, np.mean(err)  # measured 0.84 cm
    # the map's choice of smoothing matters: the mocap default (0.1 s) would bend the joints' hand path
    smooth, _ = segment(tmp_path / "ing", SegmentOptions(joint_smooth_s=0.1))
    worse = synthesize_many(Library.build(smooth), goals, max_miss=np.inf, allow_over_limits=True)
    assert np.mean(landing_error(*worse.release, goals, demos.goal_height)) > np.mean(err)


CONTROLLER_STATE = """std_msgs/Header header
string[] joint_names
trajectory_msgs/JointTrajectoryPoint desired
trajectory_msgs/JointTrajectoryPoint actual
trajectory_msgs/JointTrajectoryPoint error
"""


def test_controller_state_desired_joints_and_map_errors(robot_set, tmp_path):
    from rosbags.typesys import get_types_from_msg

    mw.typestore().register(get_types_from_msg(CONTROLLER_STATE, "control_msgs/msg/JointTrajectoryControllerState"))
    T = mw.typestore().types
    names = [f"joint_{k}" for k in range(1, 8)]
    path = tmp_path / "ctrl.mcap"

    def point(q: np.ndarray) -> object:
        z = np.zeros(0)
        return T["trajectory_msgs/msg/JointTrajectoryPoint"](
            positions=q, velocities=np.zeros(7), accelerations=z, effort=z,
            time_from_start=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
        )  # fmt: skip

    with mw.Ros2McapWriter(path) as w:
        ch = w.channel("/arm_controller/controller_state", "control_msgs/msg/JointTrajectoryControllerState")
        for k in range(20):
            desired, actual = np.full(7, 0.01 * k), np.full(7, 0.01 * k - 0.002)
            msg = T["control_msgs/msg/JointTrajectoryControllerState"](
                header=mw.header(10**9 + k * 10**7, ""), joint_names=names, desired=point(desired),
                actual=point(actual), error=point(desired - actual),
            )  # fmt: skip
            w.write(ch, msg, 10**9 + k * 10**7)
    urdf = robot_set / "rec" / "arm7.urdf"
    doc = {"joints": {"topic": "/arm_controller/controller_state"},
           "robot": {"urdf": str(urdf), "ee_frame": "hand"}}  # fmt: skip
    ingest_run([path], TopicMap.from_dict(doc), tmp_path / "ing")
    joints = read_table(tmp_path / "ing", "ingested", "joints").column("position").to_pylist()
    assert np.allclose(joints[5], 0.05)  # the desired joints, not the actual ones
    # a robot whose joints the log does not name, a URDF that is not there, a [robot] without [joints]
    doc["robot"] = {"urdf": str(urdf), "ee_frame": "hand"}
    (tmp_path / "other.urdf").write_text(urdf.read_text().replace('"joint_7"', '"wrist_roll"'))
    doc["robot"]["urdf"] = str(tmp_path / "other.urdf")
    with pytest.raises(IngestError, match=r"ctrl\.mcap: the joint states lack joint\(s\) wrist_roll of other\.urdf"):
        ingest_run([path], TopicMap.from_dict(doc), tmp_path / "ing2")
    assert not (tmp_path / "ing2").exists()
    doc["robot"]["urdf"] = str(tmp_path / "absent.urdf")
    with pytest.raises(IngestError, match=r"absent\.urdf: cannot read the URDF"):
        ingest_run([path], TopicMap.from_dict(doc), tmp_path / "ing3")
    with pytest.raises(TopicMapError, match=r"a \[robot\] needs the \[joints\]"):
        TopicMap.from_dict({"hand": {"topic": "/h"}, "robot": {"urdf": "a.urdf", "ee_frame": "hand"}})
    with pytest.raises(TopicMapError, match=r"or, for a robot's own log, \[joints\] with a \[robot\]"):
        TopicMap.from_dict({"joints": {"topic": "/joint_states"}})


def test_robot_map_urdf_is_relative_to_the_map_and_inspect_proposes_it(robot_set, tmp_path):
    rec = robot_set / "rec"
    m = TopicMap.load(rec / "topic_map.toml")
    assert m.robot is not None and m.robot.urdf == rec / "arm7.urdf" and m.robot.inverted
    res = CliRunner().invoke(cli, ["inspect", str(rec / "session_00.mcap"), "--write-map", str(tmp_path / "m.toml")])
    assert res.exit_code == 0, res.output
    text = (tmp_path / "m.toml").read_text()
    assert (
        '[joints]\ntopic = "/joint_states"' in text
        and "# [robot]" in text
        and '[ball]\ntopic = "/ball/position"' in text
    )


@pytest.mark.parametrize("fmt", ["c3d", "csv"])
def test_simulated_exports_read_back(tmp_path, fmt):
    opts = SessionOptions(rate_hz=100.0, noise_m=0.001, misses=(2,), ball_down="lie")
    paths = simulate_recordings(1.0, tmp_path / "rec", 8, opts, (fmt,))
    assert [p.suffix for p in paths] == [f".{fmt}"] * 2
    ingest_run(paths, TopicMap.load(tmp_path / "rec" / "topic_map.toml"), tmp_path / "ing")
    demos, _ = segment(tmp_path / "ing")
    c = compare_truth(demos, tmp_path / "rec" / "truth.json")
    assert c["found"] == c["true"] == 15 and np.max(np.abs(c["release_error_s"])) < 1 / 100
    assert np.max(c["goal_error_m"]) < 0.005 and demos.outcomes.count("relabeled") == 2


def test_exports_and_ros_logs_are_not_mixed(tmp_path):
    from pipeline.simulate import SimulateError

    with pytest.raises(SimulateError, match="choose mcap and/or bag, or one of c3d, csv"):
        simulate_recordings(1.0, tmp_path / "rec", 8, SessionOptions(), ("mcap", "c3d"))
    assert not (tmp_path / "rec").exists()


def test_write_map_proposes_the_robot_from_its_own_log(tmp_path):
    """A ROS 2 arm's log as it logs itself: /joint_states with two finger joints, /robot_description (the
    URDF text) and /tf_static world -> base_link (a ceiling mount turned 90 deg): --write-map proposes the
    [robot] from them, writes the URDF beside the map, and the map ingests."""
    from click.testing import CliRunner
    from scipy.spatial.transform import Rotation

    from pipeline.cli import cli
    from pipeline.core.kinematics import DEFAULT_URDF
    from pipeline.io import mcap_writer as mw

    T = mw.typestore().types
    urdf = DEFAULT_URDF.read_text()
    names = [f"joint_{k}" for k in range(1, 8)]
    base, yaw = np.array([-0.5, 0.1, 1.56]), 1.2
    quat = (Rotation.from_euler("z", yaw) * Rotation.from_euler("x", np.pi)).as_quat()  # x y z w
    path = tmp_path / "arm.mcap"
    t0 = 1_700_000_000_000_000_000
    with mw.Ros2McapWriter(path) as w:
        ch_desc = w.channel("/robot_description", "std_msgs/msg/String")
        ch_static = w.channel("/tf_static", "tf2_msgs/msg/TFMessage")
        ch_js = w.channel("/joint_states", "sensor_msgs/msg/JointState")
        w.write(ch_desc, T["std_msgs/msg/String"](data=urdf), t0)
        tr = T["geometry_msgs/msg/TransformStamped"](
            header=mw.header(t0, "world"), child_frame_id="base_link",
            transform=T["geometry_msgs/msg/Transform"](
                translation=mw.vector3(base),
                rotation=T["geometry_msgs/msg/Quaternion"](x=quat[0], y=quat[1], z=quat[2], w=quat[3]),
            ),
        )  # fmt: skip
        w.write(ch_static, T["tf2_msgs/msg/TFMessage"](transforms=[tr]), t0)
        for k in range(200):  # 0.4 s at 500 Hz; the fingers open half-way through
            t = t0 + k * 2_000_000
            q = np.r_[0.3 * np.sin(np.linspace(0, 1, 7) + k / 100), [0.04 * (k > 100)] * 2]
            msg = T["sensor_msgs/msg/JointState"](
                header=mw.header(t, ""), name=[*names, "finger_joint_left", "finger_joint_right"], position=q,
                velocity=np.zeros(9), effort=np.zeros(0),
            )  # fmt: skip
            w.write(ch_js, msg, t)
    res = CliRunner().invoke(cli, ["inspect", str(path), "--write-map", str(tmp_path / "map.toml")])
    assert res.exit_code == 0, res.output
    text = (tmp_path / "map.toml").read_text()
    assert (tmp_path / "map.urdf").read_text() == urdf and 'urdf = "map.urdf"' in text
    assert 'ee_frame = "hand"' in text  # by its name, among the URDF's links
    assert "base = [-0.5, 0.1, 1.56]" in text and "inverted = true" in text
    assert f"yaw = {yaw:.9g}" in text or f"yaw = {yaw:.8g}" in text
    assert "[release]   # /joint_states: finger_joint_left moves over 0.04" in text
    assert 'joint = "finger_joint_left"' in text and '# or joint = "finger_joint_right"' in text
    res = CliRunner().invoke(
        cli, ["ingest", str(path), "--map", str(tmp_path / "map.toml"), "--out", str(tmp_path / "i")]
    )
    assert res.exit_code == 0, res.output
    import pyarrow.parquet as pq

    events = pq.read_table(tmp_path / "i" / "events").to_pydict()
    # the fingers open between samples 100 and 101 (2 ms apart): the release is at the first open sample
    assert events["t_s"] == [pytest.approx(t0 / 1e9 + 101 * 0.002, abs=1e-6)]
    assert events["msgtype"] == ["sensor_msgs/msg/JointState: finger_joint_left opening"]
    js = CliRunner().invoke(cli, ["inspect", str(path), "--json"])
    assert '"bytes"' in js.output and "<robot" not in js.output  # the URDF's size, not its text


def test_a_release_joint_needs_the_joint_log():
    from pipeline.io.topic_map import TopicMap, TopicMapError

    m = TopicMap.from_dict({"hand": {"topic": "/tf"}, "joints": {"topic": "/js"}, "release": {"joint": "finger"}})
    assert m.roles["release"].joint == "finger" and TopicMap.from_dict(m.to_dict()).roles["release"].joint == "finger"
    with pytest.raises(TopicMapError, match=r"\[release\] joint needs the \[joints\] topic that logs it"):
        TopicMap.from_dict({"hand": {"topic": "/tf"}, "release": {"joint": "finger"}})
    with pytest.raises(TopicMapError, match=r'\[release\] joint = "finger_joint" names one joint of \[joints\], alone'):
        TopicMap.from_dict(
            {"hand": {"topic": "/tf"}, "joints": {"topic": "/js"}, "release": {"joint": "f", "topic": "/x"}}
        )


def test_a_joint_log_wider_than_any_robot_is_skipped_with_the_reason(tmp_path):
    """10^4 joints per JointState took gigabytes in the bulk decoder; such messages are now skipped and
    counted with the reason, and the error says so."""
    from click.testing import CliRunner

    from pipeline.cli import cli
    from pipeline.core.kinematics import DEFAULT_URDF
    from pipeline.io import mcap_writer as mw

    T = mw.typestore().types
    names = [f"j{k}" for k in range(10_000)]
    path = tmp_path / "wide.mcap"
    with mw.Ros2McapWriter(path) as w:
        ch = w.channel("/joint_states", "sensor_msgs/msg/JointState")
        for k in range(5):
            t = 1_700_000_000_000_000_000 + k * 2_000_000
            w.write(ch, T["sensor_msgs/msg/JointState"](header=mw.header(t, ""), name=names, position=np.zeros(10_000),
                                                         velocity=np.zeros(0), effort=np.zeros(0)), t)  # fmt: skip
    m = tmp_path / "map.toml"
    m.write_text(f'[joints]\ntopic = "/joint_states"\n[robot]\nurdf = "{DEFAULT_URDF}"\nee_frame = "hand"\n')
    res = CliRunner().invoke(cli, ["ingest", str(path), "--map", str(m), "--out", str(tmp_path / "i")])
    assert res.exit_code == 1
    assert "5 skipped: more than 1000 joints in one message (no robot has)" in res.output


def test_the_hand_off_to_a_controller_runs_as_the_readme_says(robot_library, tmp_path):
    """The YAML of a throw was 193-224 KB, over Linux's 128 KiB for one argument, and the JointTrajectory was
    stamped when the file was written. Now: under 64 KB at 100 Hz with the interpolation error stated and
    checked, stamp zero in the YAML and the MCAP, fixed joints once on /tf_static, and the README's
    `ros2 action send_goal` line runs through bash with a stub ros2 that parses its YAML argument."""
    import os
    import re
    import stat
    import subprocess
    import sys

    import yaml
    from rosbags.typesys import Stores, get_typestore
    from scipy.interpolate import BPoly

    from .conftest import REPO

    std = get_typestore(Stores.ROS2_HUMBLE)
    out, goal_yaml = tmp_path / "t.mcap", tmp_path / "goal.yaml"
    args = ["synthesize", str(robot_library), "--goal", "3.1,1.25", "--out", str(out), "--trajectory-out",
            str(goal_yaml), "--allow-over-limits", "--start-time", "0"]  # fmt: skip
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 0, res.output
    text = goal_yaml.read_text()
    assert len(text.encode()) < 64_000
    stated = float(re.search(r"within ([0-9.e+-]+) rad of the synthesized movement", text).group(1))
    doc = yaml.safe_load(text)
    traj = doc["trajectory"]
    assert traj["header"]["stamp"] == {"sec": 0, "nanosec": 0}
    t = np.array([p["time_from_start"]["sec"] + p["time_from_start"]["nanosec"] * 1e-9 for p in traj["points"]])
    assert np.allclose(np.diff(t)[1:-1], 0.01, atol=1e-6)  # 100 Hz between the first and last points
    # a controller's quintic interpolation between the points, against the MCAP's joint states at 500 Hz
    raw = _raw(out)
    states = [std.deserialize_cdr(d, "sensor_msgs/msg/JointState") for _, d in raw["/synthesized/joint_states"]]
    ts = np.array([lt for lt, _ in raw["/synthesized/joint_states"]], dtype=np.float64) * 1e-9  # from 0
    ok = ts <= t[-1]
    for j in range(len(traj["joint_names"])):
        cols = [[p[k][j] for p in traj["points"]] for k in ("positions", "velocities", "accelerations")]
        poly = BPoly.from_derivatives(t, np.column_stack(cols))
        err = np.abs(poly(ts[ok]) - np.array([s.position[j] for s in states])[ok]).max()
        assert err <= stated * 1.5 + 1e-8, (j, err, stated)  # 1e-8: the YAML's 9 significant digits
    ((_, data),) = raw["/synthesized/joint_trajectory"]
    jt = std.deserialize_cdr(data, "trajectory_msgs/msg/JointTrajectory")
    assert jt.header.stamp.sec == 0 and jt.header.stamp.nanosec == 0
    static = [std.deserialize_cdr(d, "tf2_msgs/msg/TFMessage") for _, d in raw["/tf_static"]]
    fixed = {tr.child_frame_id for m in static for tr in m.transforms}
    moving = {
        tr.child_frame_id for _, d in raw["/tf"] for tr in std.deserialize_cdr(d, "tf2_msgs/msg/TFMessage").transforms
    }
    assert {"flange", "hand"} <= fixed and not fixed & moving and "link_7" in moving
    # the README's line, as a user pastes it, with a stub ros2 on the PATH
    line = next(ln for ln in (REPO / "README.md").read_text().splitlines() if ln.startswith("ros2 action send_goal"))
    stub = tmp_path / "bin" / "ros2"
    stub.parent.mkdir()
    stub.write_text(f"""#!{sys.executable}
import sys, yaml
verb, sub, name, kind, goal = sys.argv[1:]
assert (verb, sub, kind) == ("action", "send_goal", "control_msgs/action/FollowJointTrajectory"), sys.argv
doc = yaml.safe_load(goal)
pts = doc["trajectory"]["points"]
assert doc["trajectory"]["header"]["stamp"] == {{"sec": 0, "nanosec": 0}}
assert all(len(p["positions"]) == len(doc["trajectory"]["joint_names"]) for p in pts)
print(f"Goal accepted: {{name}} {{len(pts)}} points")
""")
    stub.chmod(stub.stat().st_mode | stat.S_IEXEC)
    env = {**os.environ, "PATH": f"{stub.parent}{os.pathsep}{os.environ['PATH']}"}
    run = subprocess.run(["bash", "-c", line.replace("FILE.yaml", str(goal_yaml))], capture_output=True, text=True,
                         env=env, timeout=60)  # fmt: skip
    assert run.returncode == 0, run.stderr[-500:]
    assert f"Goal accepted: /joint_trajectory_controller/follow_joint_trajectory {len(t)} points" in run.stdout


def test_the_api_writes_what_synthesize_writes(robot_library, tmp_path):
    import pipeline as pl

    lib = pl.Library.load(robot_library)
    movement = pl.synthesize_many(lib, [3.1, 1.25], allow_over_limits=True).movement(0)
    mcap, goal = (
        pl.write_movement_mcap(movement, tmp_path / "t.mcap"),
        pl.write_trajectory_goal(movement, tmp_path / "t.yaml"),
    )
    assert "/synthesized/joint_trajectory" in _raw(mcap) and goal.read_text().startswith("# FollowJointTrajectory goal")
    msg = pl.joint_trajectory(movement, 50.0)
    assert msg.header.stamp.sec == msg.header.stamp.nanosec == 0 and len(msg.points) == len(
        __import__("yaml").safe_load(pl.synthesize.trajectory_yaml(movement, 50.0))["trajectory"]["points"]
    )
    mine = tmp_path / "notes.yaml"
    mine.write_text("mine: true\n")
    with pytest.raises(pl.PipelineError, match="notes.yaml"):
        pl.write_trajectory_goal(movement, mine)
    with pytest.raises(pl.PipelineError, match="must end in .mcap"):
        pl.write_movement_mcap(movement, tmp_path / "t.txt")
    assert mine.read_text() == "mine: true\n"
    pl.write_trajectory_goal(movement, goal, rate_hz=20.0)  # its own earlier output: replaced
    assert "at 20 Hz" in goal.read_text()
