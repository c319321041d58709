"""``pipeline synthesize``: movements for new goals from a library, written as MCAP (or as one table).

The synthesis is :mod:`pipeline.domain.synthesis`; this stage reads goals, writes one MCAP file per
goal (topics in ``schemas/synthesized.json``) and, for a goals file, the index table of
``schemas/synthesis_index.json`` saying which file holds which goal and why a goal was refused.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from numpy.typing import NDArray

from pipeline.core import ballistics
from pipeline.core.kinematics import Arm
from pipeline.domain.library import Library
from pipeline.domain.synthesis import Batch, SynthesisError, SynthesizedMovement, synthesize_many
from pipeline.io import cdr
from pipeline.io import mcap_writer as mw
from pipeline.io.artifacts import TRAJECTORY_GOAL_HEAD, is_synthesized_mcap, is_table_of, is_trajectory_goal
from pipeline.io.atomic import check_output, write_text_atomic
from pipeline.io.tables import make_table, write_atomic_dir, write_table_atomic
from pipeline.progress import Progress, no_progress

FRAME_ID = "world"
HAND_FRAME = "synthesized_hand"
INDEX = "synthesis_index"


def _goal_height(library: Library) -> float:
    m = library.manifest
    if not m.space.is_joint and len(m.position_names) != 3:
        raise SynthesisError(
            f"{m.source_name}: MCAP output needs a Cartesian (x, y, z) or a joint-space library, this one has "
            f"{len(m.position_names)} dimensions"
        )
    return float(m.goal_height) if m.goal_height is not None else 0.0


def write_mcap(
    movement: SynthesizedMovement, path: Path, library_name: str, start_ns: int = 0, atomic: bool = True
) -> Path:
    """Write one synthesized movement as an MCAP file (topics in ``schemas/synthesized.json``), its
    stamps (= log times) from ``start_ns`` (ns since the epoch); ``atomic=False`` inside a temporary
    folder that is swapped in whole (:class:`~pipeline.io.mcap_writer.Ros2McapWriter`).

    For a joint-space library the hand topics are forward kinematics of the synthesized joints, which
    are written too: ``/synthesized/joint_states`` and the same points as one
    ``trajectory_msgs/JointTrajectory`` a controller takes, with the arm's link transforms on ``/tf``
    and its URDF as an attachment and on ``/robot_description``. Cartesian files carry the hand on
    ``/tf``. The basket, the release, the hand path and the predicted flight are ``/markers``.
    """
    lib = movement.library
    height = _goal_height(lib)
    rate = lib.manifest.sample_rate_hz
    t = movement.sample_times(rate)
    ns = start_ns + np.round(t * 1e9).astype(np.int64)
    q, qd = movement.state(t)
    pos, vel = lib.manifest.space.hand(q, qd)
    arm = lib.manifest.space.arm() if lib.manifest.space.is_joint else None
    goal3 = np.array([*movement.goal_xy(), height])
    meta: dict[str, str] = {
        "goal": json.dumps(movement.goal.tolist()),
        "goal_names": json.dumps(list(lib.manifest.goal_names)),
        "method": movement.method,
        "library": library_name,
        "duration_s": repr(movement.duration),
        "release_time_s": repr(movement.release_time),
        "start_time_ns": str(start_ns),
        "extrapolated": str(movement.extrapolated).lower(),
        "timing_aim": lib.manifest.timing.aim,
        **({"over_limits": movement.over_limits or "none"} if lib.manifest.space.is_joint else {}),
        "contributors": json.dumps([{"example_id": i, "weight": w} for i, w in movement.contributors]),
    }
    flight = None
    with mw.Ros2McapWriter(path, atomic) as w:
        ch_goal = w.channel("/goal", "geometry_msgs/msg/PointStamped")
        w.write_many(ch_goal, cdr.point_stamped(ns[:1], FRAME_ID, goal3[None]), ns[:1])
        ch_hand = w.channel("/synthesized/hand", "geometry_msgs/msg/PoseStamped")
        ch_vel = w.channel("/synthesized/hand_velocity", "geometry_msgs/msg/TwistStamped")
        w.write_many(ch_hand, cdr.pose_stamped(ns, FRAME_ID, pos), ns)  # one encoding pass per topic
        w.write_many(ch_vel, cdr.twist_stamped(ns, FRAME_ID, vel), ns)
        if arm is not None:
            qdd = movement.acceleration(t)
            _write_arm(w, arm, q, qd, ns)
            _write_trajectory(w, arm.joint_names, ns, q, qd, qdd)
        else:
            _write_hand_tf(w, pos, ns)
        p_r = None
        if movement.release_time is not None:
            p_r, v_r = movement.hand_release()
            t_r_ns = start_ns + int(np.round(movement.release_time * 1e9))
            t_r = np.array([t_r_ns], dtype=np.int64)
            ch_rel = w.channel("/synthesized/release", "geometry_msgs/msg/PointStamped")
            w.write_many(ch_rel, cdr.point_stamped(t_r, FRAME_ID, p_r[None]), t_r)
            ch_rt = w.channel("/synthesized/release_time", "builtin_interfaces/msg/Time")
            w.write_many(ch_rt, cdr.time(t_r), t_r)
            landing = lib.landing(p_r[None], v_r[None])[0]
            sampled = ballistics.sampled_flight(p_r, v_r, height, rate)
            if sampled is not None:
                ft, flight = sampled
                ch_ball = w.channel("/synthesized/ball", "geometry_msgs/msg/PointStamped")
                tk = t_r_ns + np.round(ft * 1e9).astype(np.int64)
                w.write_many(ch_ball, cdr.point_stamped(tk, FRAME_ID, flight), tk)
            meta["release_position"] = json.dumps(p_r.tolist())
            meta["release_velocity"] = json.dumps(v_r.tolist())
            meta["predicted_landing"] = json.dumps(landing.tolist())
            meta["predicted_error_m"] = repr(float(np.linalg.norm(landing - goal3[:2])))
        ch_mk = w.channel("/markers", "visualization_msgs/msg/MarkerArray")
        w.write_many(ch_mk, [mw.scene_markers(int(ns[0]), FRAME_ID, goal3, pos, p_r, flight)], ns[:1])
        w.metadata("synthesis", meta)
    return path


def _write_trajectory(
    w: mw.Ros2McapWriter,
    names: list[str],
    ns: NDArray[np.int64],
    q: NDArray[np.float64],
    qd: NDArray[np.float64],
    qdd: NDArray[np.float64],
) -> None:
    """The joints as one ``trajectory_msgs/JointTrajectory`` (what ``joint_trajectory_controller`` takes):
    the points of ``/synthesized/joint_states`` (stamps ``ns``), with accelerations and ``time_from_start``
    from the first, stamped at the first."""
    ch = w.channel("/synthesized/joint_trajectory", "trajectory_msgs/msg/JointTrajectory")
    w.write(ch, mw.joint_trajectory(int(ns[0]), names, ns - ns[0], q, qd, qdd), int(ns[0]))


def _write_hand_tf(w: mw.Ros2McapWriter, pos: NDArray[np.float64], ns: NDArray[np.int64]) -> None:
    """The hand as a TF frame (``world -> synthesized_hand``), so that 3-D panels follow it."""
    ch = w.channel("/tf", "tf2_msgs/msg/TFMessage")
    w.write_many(ch, cdr.tf_message(ns, FRAME_ID, HAND_FRAME, pos), ns)


def trajectory_yaml(movement: SynthesizedMovement) -> str:
    """A ``control_msgs/action/FollowJointTrajectory`` goal as ``ros2 action send_goal`` reads it: the
    synthesized joints at the library's rate, positions, velocities, accelerations, time_from_start."""
    import yaml

    lib = movement.library
    if not lib.manifest.space.is_joint:
        raise SynthesisError(f"{lib.manifest.source_name}: --trajectory-out needs a joint-space library")
    t = movement.sample_times(lib.manifest.sample_rate_hz)
    q, qd = movement.state(t)
    qdd = movement.acceleration(t)
    stamps = np.round(t * 1e9).astype(np.int64)
    ns = stamps - stamps[0]  # as /synthesized/joint_trajectory counts them
    points = [
        {
            "positions": [float(v) for v in q[k]],
            "velocities": [float(v) for v in qd[k]],
            "accelerations": [float(v) for v in qdd[k]],
            "time_from_start": {"sec": int(ns[k] // 1_000_000_000), "nanosec": int(ns[k] % 1_000_000_000)},
        }
        for k in range(len(t))
    ]
    doc = {"trajectory": {"joint_names": list(lib.manifest.space.arm().joint_names), "points": points}}
    head = (
        f"{TRAJECTORY_GOAL_HEAD} for {movement.describe()}\n"
        f"# release (open the gripper) at {movement.release_time} s from the start\n"
        "# ros2 action send_goal /joint_trajectory_controller/follow_joint_trajectory "
        'control_msgs/action/FollowJointTrajectory "$(cat FILE.yaml)"\n'
    )
    return head + yaml.safe_dump(doc, default_flow_style=None, sort_keys=False)


def _write_arm(
    w: mw.Ros2McapWriter, arm: Arm, q: NDArray[np.float64], qd: NDArray[np.float64], ns: NDArray[np.int64]
) -> None:
    """Joint states, the arm's TF tree (``world -> base_link`` static, links from forward kinematics) and its URDF."""
    T = mw.typestore().types
    w.attachment("robot_description.urdf", "application/xml", arm.urdf.encode(), int(ns[0]))
    ch_desc = w.channel("/robot_description", "std_msgs/msg/String")
    w.write(ch_desc, T["std_msgs/msg/String"](data=arm.urdf), int(ns[0]))
    rot = arm._rot()
    qw = _quat_of(rot)
    root = arm.model.frames[1].name if len(arm.model.frames) > 1 else "base_link"
    ch_static = w.channel("/tf_static", "tf2_msgs/msg/TFMessage")
    w.write(ch_static, T["tf2_msgs/msg/TFMessage"](transforms=[_transform(int(ns[0]), FRAME_ID, root, arm.base, qw)]),
            int(ns[0]))  # fmt: skip
    ch_js = w.channel("/synthesized/joint_states", "sensor_msgs/msg/JointState")
    ch_tf = w.channel("/tf", "tf2_msgs/msg/TFMessage")
    names = arm.joint_names
    for k in range(len(ns)):
        js = T["sensor_msgs/msg/JointState"](
            header=mw.header(int(ns[k]), ""), name=names, position=q[k].astype(np.float64),
            velocity=qd[k].astype(np.float64), effort=np.zeros(0),
        )  # fmt: skip
        w.write(ch_js, js, int(ns[k]))
        trs = [_transform(int(ns[k]), parent, child, tr, qu) for parent, child, tr, qu in arm.link_poses(q[k])]
        w.write(ch_tf, T["tf2_msgs/msg/TFMessage"](transforms=trs), int(ns[k]))


def _transform(stamp: int, parent: str, child: str, t: NDArray[np.float64], q: NDArray[np.float64]) -> Any:
    T = mw.typestore().types
    rot = T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))
    tr = T["geometry_msgs/msg/Transform"](translation=mw.vector3(t), rotation=rot)
    return T["geometry_msgs/msg/TransformStamped"](header=mw.header(stamp, parent), child_frame_id=child, transform=tr)


def _quat_of(rot: NDArray[np.float64]) -> NDArray[np.float64]:
    import pinocchio as pin

    quat = pin.Quaternion(rot)
    return np.array([quat.x, quat.y, quat.z, quat.w])


def parse_goal(text: str, dims: int) -> NDArray[np.float64]:
    """``"3.1,1.25"`` -> array; the number of values must match the library's goal dimensions."""
    try:
        values = np.array([float(v) for v in text.split(",")])
    except ValueError as exc:
        raise SynthesisError(f"goal '{text}' is not a comma-separated list of numbers") from exc
    if values.size != dims:
        raise SynthesisError(f"goal '{text}' has {values.size} values, the library's goals have {dims}")
    if not np.all(np.isfinite(values)):
        raise SynthesisError(f"goal '{text}': coordinates must be finite numbers")
    return values


@dataclass(frozen=True)
class GoalsFile:
    """The goals of a text file: ``goals (g, m)`` (NaN rows where a line is not a goal), the ``lines``
    they are on, and ``errors`` (``""`` for a good line)."""

    goals: NDArray[np.float64]
    lines: tuple[int, ...]
    errors: tuple[str, ...]


MAX_GOALS = 10_000_000
CHUNK = 20_000
"""Goals synthesized at a time by :func:`run_many` (bounds memory to some hundred MB)."""


def read_goals(path: Path, dims: int) -> GoalsFile:
    """Goals from a CSV/whitespace text file, one goal per line (``#`` comments and a header line allowed);
    a line that is not a goal is kept as an error, so that every other goal can still be synthesized."""
    try:
        text = Path(path).read_bytes().decode("utf-8")
    except OSError as exc:
        raise SynthesisError(f"{path}: cannot read goals ({exc.strerror})") from exc
    except UnicodeDecodeError:
        raise SynthesisError(f"{path}: not UTF-8 text") from None
    rows: list[list[float]] = []
    lines: list[int] = []
    errors: list[str] = []
    for no, line in enumerate(text.splitlines(), 1):
        body = line.split("#", 1)[0].strip()
        if not body:
            continue
        parts = body.replace(",", " ").split()
        try:
            row = [float(p) for p in parts]
        except ValueError:
            if not rows and no == 1:
                continue  # a header line
            rows.append([np.nan] * dims)
            lines.append(no)
            errors.append(f"{path}:{no}: not a list of numbers")
            continue
        ok = len(row) == dims and all(np.isfinite(row))
        rows.append(row if ok else [np.nan] * dims)
        lines.append(no)
        errors.append("" if ok else f"{path}:{no}: {len(row)} finite values expected {dims}" if len(row) != dims
                      else f"{path}:{no}: coordinates must be finite numbers")  # fmt: skip
        if len(rows) > MAX_GOALS:
            raise SynthesisError(f"{path}: more than {MAX_GOALS} goals")
    if not rows:
        raise SynthesisError(f"{path}: no goals in the file")
    return GoalsFile(np.array(rows, dtype=np.float64).reshape(-1, dims), tuple(lines), tuple(errors))


@dataclass(frozen=True)
class BatchResult:
    """What a goals file gave: how many goals, the index table, the refused or invalid lines, MCAPs written."""

    n_goals: int
    index: pa.Table
    refused: tuple[str, ...]
    written: int


def index_table(
    batch: Batch, goals: GoalsFile, files: list[str | None], library_path: Path
) -> tuple[pa.Table, tuple[str, ...]]:
    """The table of ``schemas/synthesis_index.json`` and a line per refused or invalid goal."""
    status = np.where(batch.ok, "ok", "refused")
    reasons = list(batch.reasons)
    for k, err in enumerate(goals.errors):
        if err:
            status[k], reasons[k] = "invalid", err
    p, v = batch.release
    land, err_m = batch.landing, batch.landing_error

    def vec(a: NDArray[np.float64]) -> list[list[float] | None]:
        return [row.tolist() if np.all(np.isfinite(row)) else None for row in a]

    def num(a: NDArray[np.float64]) -> list[float | None]:
        return [float(x) if np.isfinite(x) else None for x in a]

    cols = {
        "file": files,
        "line": list(goals.lines),
        "goal": goals.goals.tolist(),
        "status": status.tolist(),
        "reason": reasons,
        "duration_s": num(batch.durations),
        "release_time_s": num(batch.release_times),
        "release_position": vec(p),
        "release_velocity": vec(v),
        "predicted_landing": vec(land),
        "landing_error_m": num(err_m),
    }
    meta = {"library": str(library_path), "method": batch.method}
    table = make_table(INDEX, "index", cols, meta)
    refused = tuple(f"line {ln}: {r}" if st == "refused" else r
                    for ln, r, st in zip(goals.lines, reasons, status, strict=True) if st != "ok")  # fmt: skip
    return table, refused


def index_csv(table: pa.Table, goal_names: tuple[str, ...]) -> str:
    """``index.parquet`` as CSV, with every vector column split into one column per component (nulls empty)."""
    import csv
    import io

    split = {"goal": [f"goal_{n}" for n in goal_names], "release_position": ["release_x_m", "release_y_m",
             "release_z_m"], "release_velocity": ["release_vx_m_s", "release_vy_m_s", "release_vz_m_s"],
             "predicted_landing": ["landing_x_m", "landing_y_m"]}  # fmt: skip
    header: list[str] = []
    columns: list[list[Any]] = []
    for name in table.column_names:
        values = table.column(name).to_pylist()
        if name in split:
            for k, part in enumerate(split[name]):
                header.append(part)
                columns.append([None if v is None else v[k] for v in values])
        else:
            header.append(name)
            columns.append(values)
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(zip(*columns, strict=True))
    return text.getvalue()


def parse_start_time(text: str) -> int:
    """``--start-time``: ``now``, or seconds since the epoch (``0``: stamps from zero) -> ns."""
    import decimal
    import time

    if text.strip().lower() == "now":
        return time.time_ns()
    try:
        value = decimal.Decimal(text.strip())  # exact: a float has no nanoseconds left at 1.7e9 s
    except decimal.InvalidOperation:
        raise SynthesisError(f"start time '{text}' is neither 'now' nor seconds since the epoch") from None
    if not (value.is_finite() and 0 <= value < 4_000_000_000):
        raise SynthesisError(f"start time {text} s is not between 0 and 4e9 s since the epoch")
    return int(value * 1_000_000_000)


def run_one(
    library_path: Path,
    goal: NDArray[np.float64],
    out: Path,
    method: str | None,
    force: bool = False,
    max_miss: float | None = None,
    start_ns: int = 0,
    trajectory_out: Path | None = None,
    allow_over_limits: bool = False,
) -> SynthesizedMovement:
    """Synthesize one goal and write it to ``out`` (an error if the goal is refused), and with
    ``trajectory_out`` the joints as a FollowJointTrajectory goal (YAML)."""
    check_output(out, "synthesized MCAP", [library_path], force, is_synthesized_mcap)
    if trajectory_out is not None:
        check_output(trajectory_out, "trajectory goal", [library_path], force, is_trajectory_goal)
    library = Library.load(library_path)
    if trajectory_out is not None and not library.manifest.space.is_joint:
        raise SynthesisError(f"{library_path}: --trajectory-out needs a joint-space library (retarget, or a robot log)")
    batch = synthesize_many(library, goal[None], method, max_miss, allow_over_limits)
    movement = batch.movement(0)
    write_mcap(movement, out, str(library_path), start_ns)
    if trajectory_out is not None:
        write_text_atomic(trajectory_out, trajectory_yaml(movement))
    return movement


def run_many(
    library_path: Path,
    goals_path: Path,
    out: Path | None,
    method: str | None,
    table_out: Path | None = None,
    progress: Progress = no_progress,
    force: bool = False,
    max_miss: float | None = None,
    start_ns: int = 0,
    allow_over_limits: bool = False,
) -> BatchResult:
    """Synthesize every goal of a goals file: one MCAP per good goal plus ``index.parquet`` and ``index.csv``
    in folder ``out`` (written whole, then swapped in), and/or only the index table at ``table_out``."""
    if out is not None:
        check_output(out, "synthesized", [library_path, goals_path], force)
    if table_out is not None:
        check_output(table_out, "synthesis index", [library_path, goals_path], force, is_table_of(INDEX))
    library = Library.load(library_path)
    goals = read_goals(goals_path, len(library.manifest.goal_names))
    parts: list[pa.Table] = []
    refused: list[str] = []
    written = 0

    def chunks(tmp: Path | None) -> None:
        nonlocal written
        n = len(goals.goals)
        ticks = iter(progress(range(n), "synthesize", n))
        for lo in range(0, n, CHUNK):  # bounded memory: the movements of one chunk at a time
            sub = GoalsFile(goals.goals[lo : lo + CHUNK], goals.lines[lo : lo + CHUNK], goals.errors[lo : lo + CHUNK])
            batch = synthesize_many(library, sub.goals, method, max_miss, allow_over_limits)
            files: list[str | None] = [None] * len(batch)
            for k in range(len(batch)):
                next(ticks, None)
                if tmp is None or not batch.ok[k]:
                    continue
                name = f"throw_{lo + k:05d}.mcap"
                write_mcap(batch.movement(k), tmp / name, str(library_path), start_ns, atomic=False)
                files[k] = name
                written += 1
            table, bad = index_table(batch, sub, files, library_path)
            parts.append(table)
            refused.extend(bad)

    if out is not None:

        def fill(tmp: Path) -> None:
            chunks(tmp)
            table = pa.concat_tables(parts)
            write_table_atomic(table, tmp / "index.parquet", INDEX, "index")
            (tmp / "index.csv").write_text(index_csv(table, library.manifest.goal_names))

        write_atomic_dir(out, fill, "synthesized")
    else:
        chunks(None)
    table = pa.concat_tables(parts)
    if table_out is not None:
        write_table_atomic(table, table_out, INDEX, "index")
    return BatchResult(len(goals.goals), table, tuple(refused), written)
