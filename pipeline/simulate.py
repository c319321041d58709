"""``pipeline simulate``: the paper's designed throwing demonstrations on a grid of basket positions,
as demonstrations tables or as the raw recordings a lab would make of them."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.core.kinematics import DEFAULT_LIMITS, DEFAULT_URDF
from pipeline.core.session import Session, SessionOptions, simulate_session
from pipeline.core.throw_design import ThrowScenario
from pipeline.domain.demonstrations import Demonstrations
from pipeline.domain.designed import simulate_grid
from pipeline.domain.retargeting import SHOULDER_HEIGHT_ABOVE_BASE, RetargetOptions, session_joints
from pipeline.domain.robot_design import (
    RobotDesign,
    area_goals,
    default_robot_design,
    line_goals,
    robot_demonstrations,
    search_release,
)
from pipeline.domain.space import RobotSpec
from pipeline.errors import PipelineError
from pipeline.io import mocap_export, mocap_recording, robot_recording
from pipeline.io.atomic import check_output
from pipeline.io.tables import write_atomic_dir

ROBOT_MARGIN_S = 0.5
"""A robot session's throw windows reach this far into the rests before and after each throw (s)."""


class SimulateError(PipelineError, ValueError):
    """Options a simulated recording cannot be made with."""


def run(spacing: float, out: Path, force: bool = False, scenario: ThrowScenario | None = None) -> Demonstrations:
    """Write the designed demonstrations of a grid of ``spacing`` m to ``out`` (``scenario``: the
    experiment's constants, the ball's drag among them)."""
    check_output(out, "demonstrations", (), force)
    demos = simulate_grid(spacing, scenario)
    demos.write(out, overwrite=force)
    return demos


def run_robot(
    out: Path,
    layout: str = "area",
    urdf: Path | None = None,
    limits: Path | None = None,
    force: bool = False,
) -> tuple[Demonstrations, RobotDesign, list[tuple[str, str]]]:
    """Joint-space demonstrations the arm can execute within its limits (the paper's robot experiment):
    ``layout`` ``line`` (the paper's five distances, scaled to the arm's reach) or ``area`` (5 x 5 goals
    in front of it). ``urdf``/``limits``: another arm (the shipped arm's release posture is searched for
    it). Returns the demonstrations, the design and the goals out of reach with why."""
    check_output(out, "demonstrations", [p for p in (urdf, limits) if p is not None], force)
    scenario = ThrowScenario()
    design = default_robot_design(scenario)
    if urdf is not None or limits is not None:
        s = design.spec
        spec = RobotSpec.from_urdf_file(
            urdf or DEFAULT_URDF, s.ee_frame, s.base, s.yaw, s.inverted, limits_file=limits or DEFAULT_LIMITS
        )
        design = replace(design, spec=spec)
        if urdf is not None:  # another arm: its own farthest-throwing release posture
            design = search_release(design, scenario.basket_height)
    height = scenario.basket_height
    if layout == "line":
        goals = line_goals(design, height)[0]
    elif layout == "area":
        goals = area_goals(design, height, 5, 5)
    else:
        raise SimulateError(f"unknown robot layout {layout!r}; choose line or area")
    demos, rejected = robot_demonstrations(design, goals, height, f"simulate:robot:{layout}")
    demos.write(out, overwrite=force)
    return demos, design, rejected


def simulate_recordings(
    spacing: float,
    out: Path,
    throws_per_file: int = 5,
    options: SessionOptions = SessionOptions(),
    formats: tuple[str, ...] = ("mcap", "bag"),
    seed: int = 0,
    scenario: ThrowScenario = ThrowScenario(),
    bag_files: int | None = None,
    force: bool = False,
) -> list[Path]:
    """Continuous recordings of the grid's throws (baskets in random order), ``throws_per_file`` per file.

    Writes ``session_NN.mcap`` and/or ``session_NN.bag`` (mocap on /tf), or as motion-capture software
    exports them ``session_NN.c3d`` (ezc3d) or ``session_NN.csv`` (Motive layout, y up), with
    ``topic_map.toml`` and ``truth.json`` (the true start, end and release time of every throw, its goal
    and where the ball landed) into ``out``. ``bag_files`` limits the ROS 1 bags to the first sessions.
    """
    exports = [f for f in formats if f in ("c3d", "csv")]
    unknown = set(formats) - {"mcap", "bag", "c3d", "csv"}
    if unknown or (exports and len(formats) > 1):
        raise SimulateError(f"formats {', '.join(formats)}: choose mcap and/or bag, or one of c3d, csv")
    check_output(out, "recordings", (), force)
    chunks = _sessions(scenario, spacing, throws_per_file, seed)

    def fill(tmp: Path) -> None:
        truth = []
        for k, chunk in enumerate(chunks):
            session = simulate_session(chunk, scenario, options, seed=seed + k)
            name = f"session_{k:02d}"
            if "mcap" in formats:
                mocap_recording.write_mcap(session, tmp / f"{name}.mcap", options.latency_ms, seed + k)
            if "bag" in formats and (bag_files is None or k < bag_files):
                mocap_recording.write_bag(session, tmp / f"{name}.bag", options.latency_ms, seed + k)
            if "c3d" in formats:
                mocap_export.write_c3d(session, tmp / f"{name}.c3d", options.rate_hz)
            if "csv" in formats:
                mocap_export.write_motive_csv(session, tmp / f"{name}.csv", options.rate_hz)
            truth.append(_truth(name, options, scenario, session, 0 if exports else mocap_recording.EPOCH_NS))
        if exports:
            up = "z" if exports[0] == "c3d" else "y"
            (tmp / "topic_map.toml").write_text(mocap_export.TOPIC_MAP.format(fmt=exports[0], up=up))
        else:
            (tmp / "topic_map.toml").write_text(mocap_recording.TOPIC_MAP)
        (tmp / "truth.json").write_text(json.dumps(truth, indent=2))

    write_atomic_dir(out, fill, "recordings")
    return sorted(p for p in out.iterdir() if p.suffix in (".mcap", ".bag", ".c3d", ".csv"))


def _sessions(scenario: ThrowScenario, spacing: float, throws_per_file: int, seed: int) -> list[NDArray[np.float64]]:
    """The grid's goals in a random order (``seed``), ``throws_per_file`` per session."""
    grid = scenario.area_grid(spacing)
    goals = grid[np.random.default_rng(seed).permutation(len(grid))]
    return [goals[i : i + throws_per_file] for i in range(0, len(goals), throws_per_file)]


def _truth(
    name: str, options: SessionOptions, scenario: ThrowScenario, session: Session, epoch_ns: int
) -> dict[str, Any]:
    """One recording's entry of ``truth.json``: every throw's true times (s, on the recording's clock),
    goal, basket height, landing and whether it hit."""
    epoch = epoch_ns / 1e9
    return {
        "recording": name,
        "epoch_s": epoch,
        "rate_hz": options.rate_hz,
        "drag_per_m": scenario.drag,
        "gravity_m_s2": scenario.gravity,
        "throws": [
            {
                "start_s": epoch + t.start_s,
                "end_s": epoch + t.end_s,
                "release_s": epoch + t.release_s,
                "goal": list(t.goal),
                "basket_height_m": scenario.basket_height,
                "landing": list(t.landing),
                "hit": t.hit,
            }
            for t in session.throws
        ],
    }


def simulate_robot_recordings(
    spacing: float,
    out: Path,
    throws_per_file: int = 5,
    options: SessionOptions = SessionOptions(noise_m=0.0, gaps=0),
    seed: int = 0,
    scenario: ThrowScenario = ThrowScenario(),
    force: bool = False,
) -> list[Path]:
    """Robot sessions of the grid's throws: the shipped arm (placed as ``retarget`` places it) executes
    each session's hand path (IK at the session rate), and logs its ``JointState``; the ball is tracked,
    the basket too, and the gripper opening is an event at each release. Writes ``session_NN.mcap``,
    the arm's URDF, ``topic_map.toml`` (with the ``[robot]``) and ``truth.json`` into ``out``."""
    check_output(out, "recordings", (), force)
    chunks = _sessions(scenario, spacing, throws_per_file, seed)
    opts = RetargetOptions()
    up = -1.0 if opts.inverted else 1.0
    base = (scenario.base_xy[0], scenario.base_xy[1], opts.shoulder_height - up * SHOULDER_HEIGHT_ABOVE_BASE)
    spec = RobotSpec.from_urdf_file(opts.urdf, opts.ee_frame, base, opts.yaw, opts.inverted, limits_file=DEFAULT_LIMITS)
    arm = spec.arm()
    rest_heading = opts.yaw - np.pi / 2

    def fill(tmp: Path) -> None:
        truth = []
        for k, chunk in enumerate(chunks):
            session = simulate_session(chunk, scenario, options, seed=seed + k)
            if np.any(~np.isfinite(session.hand)):
                raise SimulateError("a robot session needs a hand path without gaps (gaps=0)")
            windows = np.array([(th.start_s - ROBOT_MARGIN_S, th.end_s + ROBOT_MARGIN_S) for th in session.throws])
            q, _ = session_joints(spec, session.t, session.hand, windows, chunk, rest_heading)
            qd = np.gradient(q, session.t, axis=0)
            releases = np.array([th.release_s for th in session.throws])
            name = f"session_{k:02d}"
            robot_recording.write_robot_mcap(tmp / f"{name}.mcap", session.t, arm.joint_names, q, qd, session.ball,
                                             session.basket_t, session.basket, releases)  # fmt: skip
            truth.append(_truth(name, options, scenario, session, robot_recording.EPOCH_NS))
        (tmp / robot_recording.URDF_NAME).write_text(spec.urdf_text)
        (tmp / robot_recording.LIMITS_NAME).write_text(DEFAULT_LIMITS.read_text())
        (tmp / "topic_map.toml").write_text(
            robot_recording.TOPIC_MAP.format(
                ee_frame=spec.ee_frame, base=", ".join(f"{v:.6g}" for v in spec.base), yaw=f"{spec.yaw:.9g}",
                inverted=str(spec.inverted).lower(),
            )
        )  # fmt: skip
        (tmp / "truth.json").write_text(json.dumps(truth, indent=2))

    write_atomic_dir(out, fill, "recordings")
    return sorted(out.glob("*.mcap"))
