"""``pipeline replay``: any stage's output as a 3-D scene with time series, written as a Rerun ``.rrd``.

Inputs, recognised by what they are:

- a raw recording (MCAP, ROS 1 bag, ROS 2 bag folder) with its topic map, or an ingested folder:
  the tracked hand, ball and basket on the recording's own time, and the throws segmentation finds;
- a demonstrations folder (Cartesian or joint space) or a library folder: one entity per example,
  each on the time since its own start;
- a synthesized MCAP: the synthesized hand path, release, predicted flight, goal and, for a joint
  space library, the arm.

A :class:`Scene` is plain arrays (``world`` frame, m, s, rad); :mod:`pipeline.io.rerun_log` writes it.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.core import ballistics
from pipeline.core.fit import state_at
from pipeline.errors import PipelineError

FLIGHT_RATE_HZ = 200.0


class ReplayError(PipelineError, ValueError):
    """An input that cannot be replayed."""


@dataclass
class Throw:
    """One movement of a scene.

    Attributes:
        name: entity name (unique within its group).
        t: ``(n,)`` s on the ``time`` timeline. hand: ``(n, 3)`` m. speed: ``(n,)`` m/s.
        goal: ``(3,)`` basket opening centre (z = its height), or None.
        release: ``(t_r, p (3,), v (3,))`` or None. flight: ``(t (k,), p (k, 3))`` of the ball after release.
        ball: observed ball ``(t (k,), p (k, 3))`` or None.
        joint_names, joints: ``(n, nq)`` rad (at ``joint_t`` if given, else at ``t``), or None.
        arm: ``(n, L, 3)`` polyline of the arm, or None.
    """

    name: str
    t: NDArray[np.float64]
    hand: NDArray[np.float64]
    speed: NDArray[np.float64]
    goal: NDArray[np.float64] | None = None
    release: tuple[float, NDArray[np.float64], NDArray[np.float64]] | None = None
    flight: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
    ball: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
    joint_names: list[str] | None = None
    joints: NDArray[np.float64] | None = None
    arm: NDArray[np.float64] | None = None
    joint_t: NDArray[np.float64] | None = None
    """Times of ``joints`` when they are not sampled with the hand (a robot's own log)."""


@dataclass
class Scene:
    kind: str
    source: str
    groups: dict[str, list[Throw]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def throws(self) -> list[Throw]:
        return [th for g in self.groups.values() for th in g]


def ball_flight(
    t_r: float, p: NDArray[np.float64], v: NDArray[np.float64], height: float | None, max_s: float = 3.0
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Ballistic flight ``(t (k,), p (k, 3))`` from release time ``t_r`` until it descends through
    ``height`` (or for ``max_s`` s when there is no height or it never gets there)."""
    sampled = ballistics.sampled_flight(p, v, height, FLIGHT_RATE_HZ) if height is not None else None
    if sampled is None:
        dt = np.arange(0.0, max_s, 1.0 / FLIGHT_RATE_HZ)
        return t_r + dt, ballistics.flight(p, v, dt)[0]
    return t_r + sampled[0], sampled[1]


def _throw(
    name: str,
    t: NDArray[np.float64],
    hand: NDArray[np.float64],
    vel: NDArray[np.float64],
    goal_xy: NDArray[np.float64] | None,
    height: float | None,
    t_r: float | None,
    joint_names: list[str] | None = None,
    joints: NDArray[np.float64] | None = None,
    arm: NDArray[np.float64] | None = None,
) -> Throw:
    goal = None if goal_xy is None else np.array([goal_xy[0], goal_xy[1], height if height is not None else 0.0])
    th = Throw(name, t, hand, np.linalg.norm(vel, axis=1), goal, joint_names=joint_names, joints=joints, arm=arm)
    if t_r is not None and np.isfinite(t_r):
        p, v = state_at(t, hand, vel, t_r)
        th.release = (float(t_r), p, v)
        th.flight = ball_flight(float(t_r), p, v, height)
    return th


def _goal_xy(names: list[str], goals: NDArray[np.float64]) -> NDArray[np.float64] | None:
    if {"basket_x", "basket_y"} <= set(names):
        return goals[:, [names.index("basket_x"), names.index("basket_y")]]
    return goals[:, :2] if goals.shape[1] >= 2 else None


def _arm_from_robot(robot: dict[str, Any]) -> Any:
    from pipeline.core.kinematics import Arm

    if "urdf_text" in robot:
        return Arm.from_text(
            robot["urdf_text"], robot["ee_frame"], robot["base"], robot["yaw"], inverted=robot["inverted"]
        )
    return Arm.load(Path(robot["urdf"]), robot["ee_frame"], robot["base"], robot["yaw"], inverted=robot["inverted"])


def scene_from_demonstrations(path: Path) -> Scene:
    from pipeline.demonstrations import Demonstrations

    demos = Demonstrations.read(path)
    scene = Scene("demonstrations", str(path))
    goals = _goal_xy(demos.goal_names, demos.goals)
    arm = _arm_from_robot(demos.robot) if demos.space == "joint" and demos.robot is not None else None
    if demos.space == "joint" and arm is None:
        raise ReplayError(f"{path}: joint-space demonstrations without their robot cannot be drawn")
    throws = []
    for i, eid in enumerate(demos.ids):
        t, p = demos.times[i], demos.positions[i]
        v = demos.velocities[i] if demos.velocities is not None else np.gradient(p, t, axis=0)
        if arm is not None:
            hand, hv, chain = arm.fk(p), arm.hand_velocity(p, v), arm.chain_points(p)
            th = _throw(
                eid,
                t,
                hand,
                hv,
                None if goals is None else goals[i],
                demos.goal_height,
                demos.release_times[i],
                demos.position_names,
                p,
                chain,
            )
        else:
            th = _throw(eid, t, p, v, None if goals is None else goals[i], demos.goal_height, demos.release_times[i])
        throws.append(th)
    scene.groups["examples"] = throws
    return scene


def scene_from_library(path: Path) -> Scene:
    from pipeline.build import Library

    lib = Library.load(path)
    scene = Scene("library", str(path))
    goals = _goal_xy(list(lib.manifest["goal_names"]), lib.goals)
    height = lib.manifest["goal_height_m"]
    arm = _arm_from_robot(lib.manifest["robot"]) if lib.manifest["space"] == "joint" else None
    throws = []
    for i, eid in enumerate(lib.ids):
        t, p, v = lib.example_fit(i)
        g = None if goals is None else goals[i]
        if arm is not None:
            throws.append(
                _throw(
                    eid,
                    t,
                    arm.fk(p),
                    arm.hand_velocity(p, v),
                    g,
                    height,
                    float(lib.release_times[i]),
                    list(lib.manifest["position_names"]),
                    p,
                    arm.chain_points(p),
                )
            )
        else:
            throws.append(_throw(eid, t, p, v, g, height, float(lib.release_times[i])))
    scene.groups["examples"] = throws
    scene.notes.append(f"{len(lib.knots) - 12} common interior knots; examples are the library's spline fits")
    return scene


def scene_from_synthesized(path: Path) -> Scene:
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    msgs: dict[str, list[tuple[int, Any]]] = {}
    try:
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _, ch, m, dec in reader.iter_decoded_messages():
                msgs.setdefault(ch.topic, []).append((m.log_time, dec))
    except (McapError, OSError, ValueError) as exc:
        raise ReplayError(f"{path}: not a readable MCAP ({exc})") from exc
    if "/synthesized/hand" not in msgs:
        raise ReplayError(f"{path}: no /synthesized/hand topic; a raw recording needs --map TOPIC_MAP")
    t0 = 0  # synthesized stamps are the time since the movement start
    sec = lambda rows: np.array([(lt - t0) * 1e-9 for lt, _ in rows])  # noqa: E731
    xyz = lambda m: [m.x, m.y, m.z]  # noqa: E731
    t = sec(msgs["/synthesized/hand"])
    hand = np.array([xyz(m.pose.position) for _, m in msgs["/synthesized/hand"]])
    vel = np.array([xyz(m.twist.linear) for _, m in msgs.get("/synthesized/hand_velocity", [])])
    if vel.shape != hand.shape:
        vel = np.gradient(hand, t, axis=0)
    goal = np.array(xyz(msgs["/goal"][0][1].point)) if "/goal" in msgs else None
    th = Throw(path.stem, t, hand, np.linalg.norm(vel, axis=1), goal)
    if "/synthesized/release" in msgs:
        lt, m = msgs["/synthesized/release"][0]
        t_r = (lt - t0) * 1e-9
        k = int(np.argmin(np.abs(t - t_r)))
        th.release = (t_r, np.array(xyz(m.point)), vel[k])
    if "/synthesized/ball" in msgs:
        th.flight = (sec(msgs["/synthesized/ball"]), np.array([xyz(m.point) for _, m in msgs["/synthesized/ball"]]))
    if "/synthesized/joint_states" in msgs:
        js = msgs["/synthesized/joint_states"]
        th.joint_names = list(js[0][1].name)
        th.joints = np.array([list(m.position) for _, m in js])
        if "/robot_description" in msgs and "/tf_static" in msgs:
            th.arm = _arm_from_tf(msgs["/robot_description"][0][1].data, msgs["/tf_static"][0][1]).chain_points(
                th.joints
            )
    scene = Scene("synthesized", str(path), {"synthesized": [th]})
    return scene


def _arm_from_tf(urdf: str, static: Any) -> Any:
    """The arm of a synthesized MCAP: its URDF, mounted where ``/tf_static`` puts its root link."""
    from scipy.spatial.transform import Rotation

    from pipeline.core.kinematics import DEFAULT_EE, Arm

    tr = static.transforms[0].transform
    r = Rotation.from_quat([tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w]).as_matrix()
    inverted = bool(r[2, 2] < 0)
    yaw = float(np.arctan2(r[1, 0], r[0, 0]))
    base = [tr.translation.x, tr.translation.y, tr.translation.z]
    return Arm.from_text(urdf, DEFAULT_EE, base, yaw, inverted=inverted, where="/robot_description")


def scene_from_ingested(path: Path, source: str | None = None) -> Scene:
    from pipeline.io.tables import read_dataset
    from pipeline.segment import SegmentError, segment

    tabs = read_dataset(path, "ingested")
    pos = tabs["positions"].to_pandas()
    joints = tabs["joints"].to_pandas()
    scene = Scene("recording", source or str(path))
    try:
        demos, report = segment(path)
        by_rec: dict[str, list[Any]] = {}
        for th in report.throws:
            by_rec.setdefault(th.recording, []).append(th)
        height = demos.goal_height
    except SegmentError as exc:
        by_rec, height = {}, None
        scene.notes.append(f"no throws segmented: {exc}")
    for rid in tabs["recordings"].column("recording_id").to_pylist():
        tracks: dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
        for role in ("hand", "ball", "target"):
            sel = (pos["recording_id"] == rid) & (pos["role"] == role)
            if sel.any():
                tracks[role] = (
                    np.asarray(pos["t_s"][sel], dtype=np.float64),
                    np.asarray(pos["position"][sel].tolist(), dtype=np.float64).reshape(-1, 3),
                )
        if "hand" not in tracks:
            scene.notes.append(f"{rid}: no hand track")
            continue
        t, hand = tracks["hand"]
        speed = np.linalg.norm(np.gradient(hand, t, axis=0), axis=1) if len(t) > 1 else np.zeros(len(t))
        whole = Throw("recording", t, hand, speed, ball=tracks.get("ball"))
        js = joints[joints["recording_id"] == rid]
        if len(js):  # a robot's own joint log: plotted on the recording's time
            names = [str(n) for n in js["names"].iloc[0]]
            q = np.array(js["position"].tolist(), dtype=np.float64)
            if q.ndim == 2 and q.shape[1] == len(names):
                whole.joint_names, whole.joints, whole.joint_t = names, q, np.asarray(js["t_s"], dtype=np.float64)
        if "target" in tracks:
            whole.goal = tracks["target"][1][-1]
        throws = [whole]
        for k, seg_th in enumerate(by_rec.get(rid, [])):
            tt = seg_th.t + seg_th.start
            throws.append(
                _throw(f"throw{k:02d}", tt, seg_th.position, seg_th.velocity, seg_th.goal, height, seg_th.release)
            )
        scene.groups[str(rid)] = throws
    return scene


def scene_from_recording(path: Path, topic_map: Path) -> Scene:
    from pipeline.ingest import TopicMap
    from pipeline.ingest import run as ingest_run

    tm = TopicMap.load(topic_map)
    with tempfile.TemporaryDirectory(prefix="replay-") as tmp:
        ingest_run([path], tm, Path(tmp) / "ingested")
        return scene_from_ingested(Path(tmp) / "ingested", str(path))


def load_scene(path: Path, topic_map: Path | None = None) -> Scene:
    """The scene of any stage's output at ``path`` (see the module docstring)."""
    path = Path(path)
    if not path.exists():
        raise ReplayError(f"{path}: no such file or folder")
    if path.is_dir():
        if (path / "manifest.json").is_file():
            return scene_from_library(path)
        if (path / "samples.parquet").is_file():
            return scene_from_demonstrations(path)
        if (path / "recordings.parquet").is_file():
            return scene_from_ingested(path)
        if (path / "metadata.yaml").is_file():
            if topic_map is None:
                raise ReplayError(f"{path}: a raw recording needs --map TOPIC_MAP")
            return scene_from_recording(path, topic_map)
        raise ReplayError(f"{path}: not a recording, ingested, demonstrations or library folder")
    if path.suffix == ".mcap" and topic_map is None:
        return scene_from_synthesized(path)
    if path.suffix in (".mcap", ".bag", ".db3"):
        if topic_map is None:
            raise ReplayError(f"{path}: a raw recording needs --map TOPIC_MAP")
        return scene_from_recording(path, topic_map)
    raise ReplayError(f"{path}: not a recording (.mcap, .bag) or a pipeline folder")


def run(path: Path, out: Path | None, topic_map: Path | None = None, spawn: bool = False) -> Scene:
    from pipeline.io.rerun_log import write_scene

    scene = load_scene(path, topic_map)
    write_scene(scene, out, spawn=spawn)
    return scene
