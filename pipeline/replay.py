"""``pipeline replay``: any stage's output as a 3-D scene with time series, written as a Rerun ``.rrd``.

Inputs, recognised by :func:`pipeline.io.artifacts.detect`:

- a raw recording (MCAP, ROS 1 bag, ROS 2 bag folder) with its topic map, or an ingested folder:
  the tracked hand, ball and basket (and a robot's joint log) on the recording's own time; with
  ``throws`` (a demonstrations folder written by ``pipeline segment``), the throws it holds, where
  segmentation found them;
- a demonstrations folder (Cartesian or joint space) or a library folder: one entity per example,
  each on the time since its own start;
- a synthesized MCAP: the synthesized hand path, release, predicted flight, goal and, for a joint
  space library, the arm.

Replay only reads what the stages wrote; it never runs one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from numpy.typing import NDArray

from pipeline.core.ballistics import DRAG_FREE, FlightModel
from pipeline.core.fit import state_at
from pipeline.core.kinematics import DEFAULT_EE, Arm
from pipeline.domain.demonstrations import Demonstrations
from pipeline.domain.library import Library
from pipeline.domain.space import MovementSpace
from pipeline.errors import PipelineError
from pipeline.io.artifacts import ArtifactError, detect, is_rerun_recording
from pipeline.io.atomic import check_output
from pipeline.io.rerun_log import Scene, Throw, write_scene
from pipeline.io.tables import read_dataset
from pipeline.io.topic_map import TopicMap
from pipeline.io.tracks import read_recording

FLIGHT_RATE_HZ = 200.0
Track = tuple[NDArray[np.float64], NDArray[np.float64]]


class ReplayError(PipelineError, ValueError):
    """An input that cannot be replayed."""


def ball_flight(
    t_r: float,
    p: NDArray[np.float64],
    v: NDArray[np.float64],
    height: float | None,
    max_s: float = 3.0,
    model: FlightModel = DRAG_FREE,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The flight ``(t (k,), p (k, 3))`` under ``model`` from release time ``t_r`` until it descends through
    ``height`` (or for ``max_s`` s when there is no height or it never gets there)."""
    sampled = model.sampled(p, v, height, FLIGHT_RATE_HZ) if height is not None else None
    if sampled is None:
        dt = np.arange(0.0, max_s, 1.0 / FLIGHT_RATE_HZ)
        return t_r + dt, model.positions(p, v, dt)[0]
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
    model: FlightModel = DRAG_FREE,
) -> Throw:
    goal = None if goal_xy is None else np.array([goal_xy[0], goal_xy[1], height if height is not None else 0.0])
    th = Throw(name, t, hand, np.linalg.norm(vel, axis=1), goal, joint_names=joint_names, joints=joints, arm=arm)
    if t_r is not None and np.isfinite(t_r):
        p, v = state_at(t, hand, vel, t_r)
        th.release = (float(t_r), p, v)
        th.flight = ball_flight(float(t_r), p, v, height, model=model)
    return th


def _goal_xy(names: list[str], goals: NDArray[np.float64]) -> NDArray[np.float64] | None:
    if {"basket_x", "basket_y"} <= set(names):
        return goals[:, [names.index("basket_x"), names.index("basket_y")]]
    return goals[:, :2] if goals.shape[1] >= 2 else None


def _examples(
    space: MovementSpace,
    ids: tuple[str, ...] | list[str],
    fits: list[tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]],
    goals: NDArray[np.float64] | None,
    height: float | None,
    release: NDArray[np.float64],
    joint_names: list[str],
    model: FlightModel = DRAG_FREE,
) -> list[Throw]:
    """One throw per example from its samples ``(t, p, v)`` in its own space."""
    arm = space.arm() if space.is_joint else None
    throws = []
    for i, (eid, (t, p, v)) in enumerate(zip(ids, fits, strict=True)):
        g = None if goals is None else goals[i]
        if arm is None:
            throws.append(_throw(eid, t, p, v, g, height, float(release[i]), model=model))
            continue
        hand, hv = space.hand(p, v)
        throws.append(
            _throw(eid, t, hand, hv, g, height, float(release[i]), joint_names, p, arm.chain_points(p), model)
        )
    return throws


def scene_from_demonstrations(path: Path) -> Scene:
    demos = Demonstrations.read(path)
    fits = []
    for i in range(len(demos)):
        t, p = demos.times[i], demos.positions[i]
        v = demos.velocities[i] if demos.velocities is not None else np.gradient(p, t, axis=0)
        fits.append((t, p, v))
    goals = _goal_xy(demos.goal_names, demos.goals)
    throws = _examples(demos.space, demos.ids, fits, goals, demos.goal_height, demos.release_times,
                       demos.position_names, demos.flight.model)  # fmt: skip
    return Scene("demonstrations", str(path), {"examples": throws})


def scene_from_library(path: Path) -> Scene:
    lib = Library.load(path)
    m = lib.manifest
    fits = [lib.example_fit(i) for i in range(len(lib.ids))]
    goals = _goal_xy(list(m.goal_names), lib.goals)
    throws = _examples(m.space, lib.ids, fits, goals, m.goal_height, lib.release_times, list(m.position_names),
                       lib.flight)  # fmt: skip
    scene = Scene("library", str(path), {"examples": throws})
    scene.notes.append(f"{len(lib.knots) - 12} common interior knots; examples are the library's spline fits")
    return scene


def _read_mcap(path: Path) -> dict[str, list[tuple[int, Any]]]:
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
    return msgs


def scene_from_synthesized(path: Path) -> Scene:
    msgs = _read_mcap(path)
    if "/synthesized/hand" not in msgs:
        raise ReplayError(f"{path}: no /synthesized/hand topic; a raw recording needs --map TOPIC_MAP")
    sec = lambda rows: np.array([lt * 1e-9 for lt, _ in rows])  # noqa: E731  (stamps: time since the start)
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
        k = int(np.argmin(np.abs(t - lt * 1e-9)))
        th.release = (lt * 1e-9, np.array(xyz(m.point)), vel[k])
    if "/synthesized/ball" in msgs:
        th.flight = (sec(msgs["/synthesized/ball"]), np.array([xyz(m.point) for _, m in msgs["/synthesized/ball"]]))
    if "/synthesized/joint_states" in msgs:
        js = msgs["/synthesized/joint_states"]
        th.joint_names = list(js[0][1].name)
        th.joints = np.array([list(m.position) for _, m in js])
        if "/robot_description" in msgs and "/tf_static" in msgs:
            arm = _arm_from_tf(msgs["/robot_description"][0][1].data, msgs["/tf_static"][0][1])
            th.arm = arm.chain_points(th.joints)
    return Scene("synthesized", str(path), {"synthesized": [th]})


def _arm_from_tf(urdf: str, static: Any) -> Arm:
    """The arm of a synthesized MCAP: its URDF, mounted where ``/tf_static`` puts its root link."""
    from scipy.spatial.transform import Rotation

    tr = static.transforms[0].transform
    r = Rotation.from_quat([tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w]).as_matrix()
    base = [tr.translation.x, tr.translation.y, tr.translation.z]
    yaw = float(np.arctan2(r[1, 0], r[0, 0]))
    return Arm.from_text(urdf, DEFAULT_EE, base, yaw, inverted=bool(r[2, 2] < 0), where="/robot_description")


Recording = tuple[dict[str, Track], tuple[list[str], NDArray[np.float64], NDArray[np.float64]] | None]


def _recording_group(rid: str, tracks: dict[str, Track], joints: Any, scene: Scene) -> list[Throw] | None:
    if "hand" not in tracks:
        scene.notes.append(f"{rid}: no hand track")
        return None
    t, hand = tracks["hand"]
    speed = np.linalg.norm(np.gradient(hand, t, axis=0), axis=1) if len(t) > 1 else np.zeros(len(t))
    whole = Throw("recording", t, hand, speed, ball=tracks.get("ball"))
    if joints is not None:  # a robot's own joint log: plotted on the recording's time
        names, jt, q = joints
        if q.ndim == 2 and q.shape[1] == len(names):
            whole.joint_names, whole.joints, whole.joint_t = names, q, jt
    if "target" in tracks:
        whole.goal = tracks["target"][1][-1]
    return [whole]


def _ingested_recordings(path: Path) -> dict[str, Recording]:
    """Tracks and joint log per recording of an ingested folder."""
    tabs = read_dataset(path, "ingested")
    pos, joints = tabs["positions"].to_pandas(), tabs["joints"].to_pandas()
    out: dict[str, Recording] = {}
    for rid in tabs["recordings"].column("recording_id").to_pylist():
        tracks: dict[str, Track] = {}
        for role in ("hand", "ball", "target"):
            sel = (pos["recording_id"] == rid) & (pos["role"] == role)
            if sel.any():
                p = np.asarray(pos["position"][sel].tolist(), dtype=np.float64).reshape(-1, 3)
                tracks[role] = (np.asarray(pos["t_s"][sel], dtype=np.float64), p)
        js = joints[joints["recording_id"] == rid]
        log = None
        if len(js):
            q = np.array(js["position"].tolist(), dtype=np.float64)
            log = ([str(n) for n in js["names"].iloc[0]], np.asarray(js["t_s"], dtype=np.float64), q)
        out[str(rid)] = (tracks, log)
    return out


def _recording_tracks(path: Path, topic_map: Path) -> dict[str, Recording]:
    rec = read_recording(path, TopicMap.load(topic_map))
    tracks = {role: (np.asarray(c["t_s"]), np.asarray(c["position"])) for role, c in rec.positions.items()}
    log = None
    if rec.joints:
        j = rec.joints
        log = ([str(n) for n in j["names"][0]], np.asarray(j["t_s"]), np.array(j["position"], dtype=np.float64))
    return {rec.recording_id: (tracks, log)}


def _segmented(throws_dir: Path) -> dict[str, list[Throw]]:
    """The throws of a segmented demonstrations folder per recording, on the recordings' time."""
    demos = Demonstrations.read(throws_dir)
    seg: pa.Table = read_dataset(throws_dir, "segmentation")["throws"]
    rows = seg.to_pydict()
    index = {eid: k for k, eid in enumerate(demos.ids)}
    goals = _goal_xy(demos.goal_names, demos.goals)
    out: dict[str, list[Throw]] = {}
    for eid, rid, start in zip(rows["example_id"], rows["recording_id"], rows["start_s"], strict=True):
        i = index[eid]
        t, p = demos.times[i] + start, demos.positions[i]
        v = demos.velocities[i] if demos.velocities is not None else np.gradient(p, t, axis=0)
        g = None if goals is None else goals[i]
        name = f"throw{len(out.get(rid, [])):02d}"
        th = _throw(name, t, p, v, g, demos.goal_height, demos.release_times[i] + start, model=demos.flight.model)
        out.setdefault(rid, []).append(th)
    return out


def scene_of_recordings(recs: dict[str, Recording], source: str, throws_dir: Path | None) -> Scene:
    scene = Scene("recording", source)
    segmented = _segmented(throws_dir) if throws_dir is not None else {}
    if throws_dir is None:
        scene.notes.append("throws not shown: give --throws DEMOS (the output of `pipeline segment`)")
    for rid, (tracks, log) in recs.items():
        group = _recording_group(rid, tracks, log, scene)
        if group is not None:
            scene.groups[rid] = group + segmented.get(rid, [])
    if segmented and not set(segmented) & set(recs):
        scene.notes.append(f"{throws_dir} holds throws of other recordings only: {', '.join(sorted(segmented))}")
    return scene


def load_scene(path: Path, topic_map: Path | None = None, throws: Path | None = None) -> Scene:
    """The scene of any stage's output at ``path`` (see the module docstring)."""
    path = Path(path)
    try:
        kind = detect(path)
    except ArtifactError as exc:
        raise ReplayError(str(exc)) from None
    if kind == "report":
        raise ReplayError(f"{path}: a report folder; open its index.html in a browser")
    if kind == "library":
        return scene_from_library(path)
    if kind == "demonstrations":
        return scene_from_demonstrations(path)
    if kind == "ingested":
        return scene_of_recordings(_ingested_recordings(path), str(path), throws)
    if kind == "synthesized" and topic_map is None:
        return scene_from_synthesized(path)
    if topic_map is None:
        raise ReplayError(f"{path}: a raw recording needs --map TOPIC_MAP")
    return scene_of_recordings(_recording_tracks(path, topic_map), str(path), throws)


def run(
    path: Path,
    out: Path | None,
    topic_map: Path | None = None,
    spawn: bool = False,
    throws: Path | None = None,
    force: bool = False,
) -> Scene:
    """Write the scene of ``path`` to ``out`` (``.rrd``), or show it in a viewer (``spawn``)."""
    if out is not None and not spawn:
        check_output(out, "Rerun recording", [p for p in (path, topic_map, throws) if p is not None], force,
                     is_rerun_recording)  # fmt: skip
    scene = load_scene(path, topic_map, throws)
    write_scene(scene, None if spawn else out, spawn=spawn)
    return scene
