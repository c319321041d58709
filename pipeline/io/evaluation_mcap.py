"""``evaluation.mcap``: leave-one-out fold after fold, for replay in Foxglove (topics in
``schemas/evaluation_mcap.json``).

Each fold holds out one recorded throw and synthesizes a throw for its goal from the other examples. The
file shows both on one timeline: the recorded hand path, ball as tracked and release, and the synthesized
hand path, predicted flight, release and landing. The fold's landing error is a plot value, a marker and
a text label. In joint space both arms are TF trees, ``recorded/`` and ``synthesized/``. The fold table
is a metadata record and a Parquet attachment.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

import pipeline.io.cdr as cdr
import pipeline.io.mcap_writer as mw
from pipeline.io.synthesized_mcap import FRAME_ID, ArmTrack, ThrowFile

__all__ = ["FOLD_GAP_S", "Fold", "RecordedThrow", "write_evaluation"]

FOLD_GAP_S = 0.5
"""Time between one fold's last message and the next fold's first, s."""


@dataclass(frozen=True)
class RecordedThrow:
    """The held-out throw as recorded: hand ``(n, 3)`` in world (m) at ``t (n,)`` s from its start; the
    release at ``release_t`` s, position ``release (3,)``; the ball as tracked after the release, at
    ``ball_t (k,)`` s after it, ``ball (k, 3)`` m (None where the folder keeps none); its arm in joint space."""

    t: NDArray[np.float64]
    hand: NDArray[np.float64]
    release_t: float | None = None
    release: NDArray[np.float64] | None = None
    ball_t: NDArray[np.float64] | None = None
    ball: NDArray[np.float64] | None = None
    arm: ArmTrack | None = None


@dataclass(frozen=True)
class Fold:
    """One leave-one-out fold: the recorded throw and the one synthesized for its goal (a
    :class:`ThrowFile` stamped from the fold's start, None if the goal was refused), the fold's row of the
    report's table (JSON values), and its landing error (m, NaN where none)."""

    example_id: str
    goal: NDArray[np.float64]
    start_ns: int
    recorded: RecordedThrow
    synthesized: ThrowFile | None
    landing: NDArray[np.float64] | None
    landing_error_m: float
    row: dict[str, Any]

    @property
    def end_ns(self) -> int:
        """The fold's last stamp."""
        ends = [self.start_ns + round(float(self.recorded.t[-1]) * 1e9)]
        r = self.recorded
        if r.ball_t is not None and r.release_t is not None and len(r.ball_t):
            ends.append(self.start_ns + round((r.release_t + float(r.ball_t[-1])) * 1e9))
        s = self.synthesized
        if s is not None:
            ends.append(int(s.ns[-1]))
            if s.flight_ns is not None and len(s.flight_ns):
                ends.append(int(s.flight_ns[-1]))
        return max(ends)


def fold_starts(spans_s: list[float]) -> list[int]:
    """Start stamps (ns) of folds lasting ``spans_s`` each, one after the other with :data:`FOLD_GAP_S`."""
    starts, t = [], 0
    for span in spans_s:
        starts.append(t)
        t += round((span + FOLD_GAP_S) * 1e9)
    return starts


def _label(k: int, n: int, fold: Fold) -> str:
    err = fold.landing_error_m
    what = "refused" if fold.synthesized is None else (f"{err * 100:.2f} cm" if np.isfinite(err) else "no landing")
    return f"fold {k + 1}/{n}: {fold.example_id}, landing error {what}"


def _markers(T: Any, t_ns: int, k: int, n: int, fold: Fold) -> Any:
    """The fold's scene: basket, both hand paths, the tracked ball, the predicted flight, the landing and a
    label, each with a fixed namespace and id so that the next fold's replace them."""
    head = mw.header(t_ns, FRAME_ID)
    no_bytes = np.zeros(0, np.uint8)

    def marker(ns: str, kind: int, pts: NDArray[np.float64], scale: tuple[float, float, float],
               color: tuple[float, float, float, float], text: str = "") -> Any:  # fmt: skip
        pts = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
        strip = kind in (cdr.LINE_STRIP, 8)  # line strip, points
        at = pts.mean(axis=0) if strip else pts[0]
        pose = T["geometry_msgs/msg/Pose"](
            position=mw.point(at if not strip else np.zeros(3)),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        )
        return T["visualization_msgs/msg/Marker"](
            header=head, ns=ns, id=0, type=kind, action=0, pose=pose,
            scale=T["geometry_msgs/msg/Vector3"](x=scale[0], y=scale[1], z=scale[2]),
            color=T["std_msgs/msg/ColorRGBA"](r=color[0], g=color[1], b=color[2], a=color[3]),
            lifetime=mw.duration(0), frame_locked=False,
            points=[mw.point(p) for p in pts] if strip else [], colors=[], texture_resource="",
            texture=T["sensor_msgs/msg/CompressedImage"](header=mw.header(0, ""), format="", data=no_bytes),
            uv_coordinates=[], text=text, mesh_resource="",
            mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=no_bytes),
            mesh_use_embedded_materials=False,
        )  # fmt: skip

    empty = np.zeros((1, 3))
    ms = [
        marker("basket", cdr.CYLINDER, fold.goal[None], (0.3, 0.3, 0.02), (0.2, 0.6, 1.0, 0.8)),
        marker("recorded/hand_path", cdr.LINE_STRIP, fold.recorded.hand, (0.012, 0.0, 0.0), (0.2, 0.4, 1.0, 1.0)),
    ]
    r, s = fold.recorded, fold.synthesized
    ball = r.ball if r.ball is not None and len(r.ball) > 1 else empty
    ms.append(marker("recorded/ball", cdr.LINE_STRIP, ball, (0.008, 0.0, 0.0), (0.2, 0.8, 0.3, 1.0)))
    ms.append(marker("synthesized/hand_path", cdr.LINE_STRIP, s.hand if s is not None else empty, (0.012, 0.0, 0.0),
                     (1.0, 0.5, 0.1, 1.0)))  # fmt: skip
    flight = s.flight if s is not None and s.flight is not None and len(s.flight) > 1 else empty
    ms.append(marker("synthesized/flight", cdr.LINE_STRIP, flight, (0.008, 0.0, 0.0), (0.95, 0.85, 0.2, 1.0)))
    land = np.array([*fold.landing, fold.goal[2]]) if fold.landing is not None else fold.goal
    ms.append(marker("synthesized/landing", cdr.SPHERE, land[None], (0.05, 0.05, 0.05), (1.0, 0.1, 0.1, 1.0)))
    ms.append(marker("label", 9, (fold.goal + np.array([0.0, 0.0, 0.4]))[None], (0.0, 0.0, 0.12),
                     (1.0, 1.0, 1.0, 1.0), _label(k, n, fold)))  # fmt: skip
    return T["visualization_msgs/msg/MarkerArray"](markers=ms)


def _arm_tf(
    w: mw.Ros2McapWriter, arm: ArmTrack, ns: NDArray[np.int64], prefix: str, static_ch: int, tf_ch: int
) -> None:
    """One arm as a TF tree whose frames carry ``prefix``: the base once on ``/tf_static``, the links per sample."""
    T = mw.typestore().types

    def tr(stamp: int, parent: str, child: str, t: NDArray[np.float64], q: NDArray[np.float64]) -> Any:
        rot = T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))
        return T["geometry_msgs/msg/TransformStamped"](
            header=mw.header(stamp, parent), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](translation=mw.vector3(t), rotation=rot),
        )  # fmt: skip

    base = tr(int(ns[0]), FRAME_ID, prefix + arm.root, arm.base, arm.base_q)
    w.write(static_ch, T["tf2_msgs/msg/TFMessage"](transforms=[base]), int(ns[0]))
    for k in range(len(ns)):
        trs = [tr(int(ns[k]), prefix + p, prefix + c, arm.link_t[k, j], arm.link_q[k, j])
               for j, (p, c) in enumerate(arm.links)]  # fmt: skip
        w.write(tf_ch, T["tf2_msgs/msg/TFMessage"](transforms=trs), int(ns[k]))


def write_evaluation(
    path: Path, folds: list[Fold], metadata: dict[str, str], table: bytes, atomic: bool = True
) -> Path:
    """Write the folds to ``path`` fold after fold (each from its ``start_ns``), with the ``evaluation``
    metadata record (``metadata`` and every fold's row) and the fold table (``table``, Parquet bytes) as
    the attachment ``loo.parquet``."""
    T = mw.typestore().types
    with mw.Ros2McapWriter(path, atomic) as w:
        ch = {
            "fold": w.channel("/evaluation/fold", "std_msgs/msg/String"),
            "error": w.channel("/evaluation/landing_error_m", "std_msgs/msg/Float64"),
            "markers": w.channel("/evaluation/markers", "visualization_msgs/msg/MarkerArray"),
            "goal": w.channel("/evaluation/goal", "geometry_msgs/msg/PointStamped"),
            "rec_hand": w.channel("/evaluation/recorded/hand", "geometry_msgs/msg/PoseStamped"),
            "rec_release": w.channel("/evaluation/recorded/release", "geometry_msgs/msg/PointStamped"),
            "rec_ball": w.channel("/evaluation/recorded/ball", "geometry_msgs/msg/PointStamped"),
            "syn_hand": w.channel("/evaluation/synthesized/hand", "geometry_msgs/msg/PoseStamped"),
            "syn_release": w.channel("/evaluation/synthesized/release", "geometry_msgs/msg/PointStamped"),
            "syn_ball": w.channel("/evaluation/synthesized/ball", "geometry_msgs/msg/PointStamped"),
            "syn_landing": w.channel("/evaluation/synthesized/landing", "geometry_msgs/msg/PointStamped"),
        }
        arms = any(f.recorded.arm is not None or (f.synthesized is not None and f.synthesized.arm is not None)
                   for f in folds)  # fmt: skip
        if arms:
            ch["static"] = w.channel("/tf_static", "tf2_msgs/msg/TFMessage")
            ch["tf"] = w.channel("/tf", "tf2_msgs/msg/TFMessage")
            urdf = next(a.urdf for f in folds for a in (f.recorded.arm, f.synthesized.arm if f.synthesized else None)
                        if a is not None)  # fmt: skip
            w.attachment("robot_description.urdf", "application/xml", urdf.encode(), 0)
        n = len(folds)
        for k, fold in enumerate(folds):
            t0 = fold.start_ns
            w.write(ch["fold"], T["std_msgs/msg/String"](data=json.dumps({"fold": k + 1, **fold.row})), t0)
            w.write(ch["error"], T["std_msgs/msg/Float64"](data=float(fold.landing_error_m)), t0)
            w.write(ch["markers"], _markers(T, t0, k, n, fold), t0)
            w.write(ch["goal"], mw.point_stamped(t0, FRAME_ID, fold.goal), t0)
            r = fold.recorded
            ns = t0 + np.round(r.t * 1e9).astype(np.int64)
            w.write_many(ch["rec_hand"], cdr.pose_stamped(ns, FRAME_ID, r.hand), ns)
            if r.release is not None and r.release_t is not None:
                tr_ns = t0 + round(r.release_t * 1e9)
                w.write(ch["rec_release"], mw.point_stamped(tr_ns, FRAME_ID, r.release), tr_ns)
                if r.ball is not None and r.ball_t is not None and len(r.ball_t):
                    b_ns = tr_ns + np.round(r.ball_t * 1e9).astype(np.int64)
                    w.write_many(ch["rec_ball"], cdr.point_stamped(b_ns, FRAME_ID, r.ball), b_ns)
            if r.arm is not None:
                _arm_tf(w, r.arm, ns, "recorded/", ch["static"], ch["tf"])
            s = fold.synthesized
            if s is None:
                continue
            w.write_many(ch["syn_hand"], cdr.pose_stamped(s.ns, FRAME_ID, s.hand), s.ns)
            if s.release is not None and s.release_ns is not None:
                w.write(ch["syn_release"], mw.point_stamped(s.release_ns, FRAME_ID, s.release), s.release_ns)
            if s.flight is not None and s.flight_ns is not None:
                w.write_many(ch["syn_ball"], cdr.point_stamped(s.flight_ns, FRAME_ID, s.flight), s.flight_ns)
            if fold.landing is not None:
                end = int(s.flight_ns[-1]) if s.flight_ns is not None and len(s.flight_ns) else int(s.ns[-1])
                w.write(
                    ch["syn_landing"], mw.point_stamped(end, FRAME_ID, np.array([*fold.landing, fold.goal[2]])), end
                )
            if s.arm is not None:
                _arm_tf(w, s.arm, s.ns, "synthesized/", ch["static"], ch["tf"])
        w.metadata("evaluation", {**metadata, "folds": json.dumps([f.row for f in folds])})
        w.attachment("loo.parquet", "application/vnd.apache.parquet", table, 0)
    return Path(path)
