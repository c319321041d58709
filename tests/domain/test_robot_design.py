"""Throws the shipped arm can execute: designed within its limits, synthesized within them (checked
independently, from the URDF and the limits file, on the written MCAP), landing at their goals."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from pipeline.cli import cli
from pipeline.core.ballistics import landing_error
from pipeline.core.kinematics import DEFAULT_LIMITS, DEFAULT_URDF
from pipeline.core.robot_throw import RobotThrowError, fastest_release, throw_profile
from pipeline.domain.library import Library
from pipeline.domain.robot_design import area_goals, default_robot_design, line_goals, robot_demonstrations
from pipeline.domain.synthesis import synthesize_many


def _independent_limits() -> tuple[np.ndarray, np.ndarray]:
    """Speed limits from the URDF's <limit velocity> and accelerations from the YAML, read here by hand."""
    joints = [j for j in ET.parse(DEFAULT_URDF).getroot().iter("joint") if j.get("type") == "revolute"]
    speed = np.array([float(j.find("limit").get("velocity")) for j in joints])
    doc = yaml.safe_load(DEFAULT_LIMITS.read_text())["joint_limits"]
    acc = np.array([doc[j.get("name")]["max_acceleration"] for j in joints])
    return speed, acc


def test_fastest_release_and_profile_against_their_definitions():
    jac = np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 2.0]])
    s, qd = fastest_release(jac, np.array([1.0, 0.0, 0.0]), np.array([1.0, 1.0, 1.0]))
    assert np.allclose(jac @ qd, [s, 0, 0]) and np.all(np.abs(qd) <= 1 + 1e-9) and s == pytest.approx(1.0)
    with pytest.raises(RobotThrowError):
        fastest_release(np.zeros((3, 3)), np.array([1.0, 0, 0]), np.ones(3))
    q_r, v = np.array([0.3, -0.2]), np.array([1.5, -0.75])
    t, q, qd, tr = throw_profile(q_r, v, 0.2, 1000.0)
    k = int(np.argmin(np.abs(t - tr)))
    assert t[k] == pytest.approx(tr) and np.allclose(q[k], q_r) and np.allclose(qd[k], v)
    assert np.allclose(qd[[0, -1]], 0) and np.allclose(np.gradient(q, t, axis=0), qd, atol=2e-3)
    acc = np.gradient(qd, t, axis=0)
    assert np.max(np.abs(acc)) == pytest.approx(1.5 * 1.5 / 0.2, rel=0.01)  # the stated peak, 1.5 |v| / T


@pytest.mark.slow
def test_robot_feasible_library_throws_within_limits(tmp_path):
    design = default_robot_design()
    height = 0.3
    assert 2.0 < design.max_speed < 4.0 and 1.5 < design.reach(height) < 2.5
    demos, rejected = robot_demonstrations(design, area_goals(design, height, 5, 5), height, "test")
    assert len(demos) == 25 and not rejected
    speed, acc = _independent_limits()
    for t, qd in zip(demos.times, demos.velocities, strict=True):  # the examples themselves
        assert np.all(np.abs(qd) <= speed + 1e-9)
        assert np.all(np.abs(np.gradient(qd, t, axis=0)) <= acc * 1.01)
    lib = Library.build(demos)
    lib.save(tmp_path / "lib")
    test = area_goals(design, height, 8, 8, near=0.62, far=0.95, half_angle_deg=24.0)
    batch = synthesize_many(lib, test, "constant")
    assert batch.ok.all() and not any(batch.over_limits), [r for r in batch.reasons if r][:1]
    err = landing_error(*batch.release, test, height)  # forward kinematics and Jacobian of the joints
    assert np.mean(err) < 0.01, np.mean(err)
    # every written trajectory, sampled from the MCAP, within every limit by an independent check
    goals = tmp_path / "goals.csv"
    goals.write_text("\n".join(f"{x},{y}" for x, y in test[::7]))
    res = CliRunner().invoke(
        cli, ["synthesize", str(tmp_path / "lib"), "--goals", str(goals), "--out", str(tmp_path / "t"),
              "--method", "constant", "--quiet"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_typestore

    std = get_typestore(Stores.ROS2_HUMBLE)
    files = sorted((tmp_path / "t").glob("*.mcap"))
    assert len(files) == len(test[::7])
    for path in files:
        with open(path, "rb") as f:
            msgs = [
                (m.log_time, m.data)
                for _, c, m in make_reader(f).iter_messages()
                if c.topic == "/synthesized/joint_states"
            ]
        t = np.array([lt for lt, _ in msgs]) * 1e-9
        q = np.array([std.deserialize_cdr(d, "sensor_msgs/msg/JointState").position for _, d in msgs])
        qd = np.gradient(q, t, axis=0)
        assert np.all(np.abs(qd) <= speed * 1.005), (path.name, np.max(np.abs(qd) / speed))
        assert np.all(np.abs(np.gradient(qd, t, axis=0)) <= acc * 1.02), path.name


def test_line_protocol_and_the_cli(tmp_path):
    design = default_robot_design()
    line, scale = line_goals(design, 0.3)
    assert len(line) == 5 and 0.5 < scale <= 1.0 and np.allclose(line[:, 1], design.spec.arm().base[1])
    res = CliRunner().invoke(cli, ["simulate", "--robot", "line", "--out", str(tmp_path / "d")])
    assert res.exit_code == 0 and "largest release speed 2.64 m/s" in res.output, res.output
    res = CliRunner().invoke(
        cli, ["build", str(tmp_path / "d"), "--out", str(tmp_path / "lib"), "--kernel-neighbors", "1"]
    )
    assert res.exit_code == 0 and "joint limits: 5 of 5 examples within every limit" in res.output, res.output
    g = f"{line[2, 0] + 0.03:.3f},{line[2, 1]:.3f}"
    res = CliRunner().invoke(cli, ["synthesize", str(tmp_path / "lib"), "--goal", g, "--method", "constant", "--out",
                                   str(tmp_path / "t.mcap"), "--trajectory-out", str(tmp_path / "t.yaml")])  # fmt: skip
    assert res.exit_code == 0 and "joint speed up to 0." in res.output, res.output  # within limits, not refused
    # an arm whose limits are half as fast refuses the same goal
    slow = yaml.safe_load(DEFAULT_LIMITS.read_text())
    for spec in slow["joint_limits"].values():
        spec["max_velocity"] /= 2
    (tmp_path / "slow.yaml").write_text(yaml.safe_dump(slow))
    res = CliRunner().invoke(cli, ["simulate", "--robot", "line", "--limits", str(tmp_path / "slow.yaml"), "--out",
                                   str(tmp_path / "slow")])  # fmt: skip
    assert res.exit_code == 0 and "largest release speed 1.32 m/s" in res.output, res.output


def test_reach_limits_are_refused_with_the_reason():
    design = default_robot_design()
    base = design.spec.arm().base
    far = np.array([[base[0] + 3.0, base[1]], [base[0] + 1.2, base[1]], [base[0] + 1.4, base[1]]])
    demos, rejected = robot_demonstrations(design, far, 0.3, "test")
    assert len(demos) == 2 and rejected and "more than the arm's 2.64 m/s" in rejected[0][1]
    assert Path(DEFAULT_URDF).is_file()
