"""A replay :class:`Scene` (plain arrays) written as a Rerun recording (``.rrd``) or streamed to a viewer.

Entities (``world`` is REP 103: metres, z up; one timeline ``time`` in seconds):

- ``world/<group>/<throw>/path``      the hand path (static line strip)
- ``world/<group>/<throw>/hand``      the hand position over time
- ``world/<group>/<throw>/goal``      the basket (static point and rim circle)
- ``world/<group>/<throw>/release``   the release point (at the release time) and its velocity arrow
- ``world/<group>/<throw>/flight``    the ball's flight after release (static line strip)
- ``world/<group>/<throw>/ball``      the ball over time (the flight, or the tracked ball)
- ``world/<group>/<throw>/arm``       the arm as a polyline of its joints over time (joint space)
- ``plots/hand_speed/<group>/<throw>``   hand speed, m/s
- ``plots/joints/<group>/<throw>/<joint>``  joint angles, rad
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from numpy.typing import NDArray

from pipeline.io.atomic import atomic_file

__all__ = ["Scene", "Throw", "write_scene"]

APP_ID = "pipeline"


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
        joint_t: times of ``joints`` when they are not sampled with the hand (a robot's own log).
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


@dataclass
class Scene:
    """Movements in groups (one entity each) with notes for the description panel."""

    kind: str
    source: str
    groups: dict[str, list[Throw]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def throws(self) -> list[Throw]:
        return [th for g in self.groups.values() for th in g]


BASKET_RADIUS_M = 0.15


def _name(text: str) -> str:
    """An entity-path part: anything but letters, digits, '-' and '_' becomes '_'."""
    return re.sub(r"[^A-Za-z0-9_\-]", "_", text) or "_"


def _time(t: NDArray[np.float64]) -> list[rr.TimeColumn]:
    return [rr.TimeColumn("time", duration=np.asarray(t, dtype=np.float64))]


def _circle(centre: NDArray[np.float64], radius: float, n: int = 48) -> NDArray[np.float64]:
    a = np.linspace(0.0, 2 * np.pi, n + 1)
    return centre + radius * np.column_stack([np.cos(a), np.sin(a), np.zeros_like(a)])


def _log_throw(rec: rr.RecordingStream, group: str, th: Throw) -> None:
    base = f"world/{_name(group)}/{_name(th.name)}"
    rec.log(f"{base}/path", rr.LineStrips3D([th.hand], radii=0.004), static=True)
    rec.send_columns(f"{base}/hand", indexes=_time(th.t), columns=rr.Points3D.columns(positions=th.hand))
    rec.log(f"{base}/hand", rr.Points3D.from_fields(radii=0.03, colors=[230, 120, 30]), static=True)
    plot = f"plots/hand_speed/{_name(group)}/{_name(th.name)}"
    rec.send_columns(plot, indexes=_time(th.t), columns=rr.Scalars.columns(scalars=th.speed))
    if th.goal is not None:
        rec.log(f"{base}/goal", rr.Points3D([th.goal], radii=0.03, colors=[40, 160, 60]), static=True)
        rec.log(
            f"{base}/goal/rim", rr.LineStrips3D([_circle(th.goal, BASKET_RADIUS_M)], colors=[40, 160, 60]), static=True
        )
    if th.release is not None:
        t_r, p, v = th.release
        rec.set_time("time", duration=t_r)
        rec.log(f"{base}/release", rr.Points3D([p], radii=0.04, colors=[220, 40, 40]))
        rec.log(f"{base}/release/velocity", rr.Arrows3D(origins=[p], vectors=[0.1 * v], colors=[220, 40, 40]))
        rec.reset_time()
    if th.flight is not None:
        rec.log(f"{base}/flight", rr.LineStrips3D([th.flight[1]], radii=0.003, colors=[60, 90, 220]), static=True)
    ball = th.flight if th.flight is not None else th.ball
    if ball is not None and len(ball[0]):
        rec.send_columns(f"{base}/ball", indexes=_time(ball[0]), columns=rr.Points3D.columns(positions=ball[1]))
        rec.log(f"{base}/ball", rr.Points3D.from_fields(radii=0.035, colors=[60, 90, 220]), static=True)
    if th.arm is not None:
        rec.send_columns(f"{base}/arm", indexes=_time(th.t), columns=rr.LineStrips3D.columns(strips=list(th.arm)))
        rec.log(f"{base}/arm", rr.LineStrips3D.from_fields(radii=0.02, colors=[150, 150, 160]), static=True)
    if th.joints is not None and th.joint_names is not None:
        for j, name in enumerate(th.joint_names):
            rec.send_columns(
                f"plots/joints/{_name(group)}/{_name(th.name)}/{_name(name)}",
                indexes=_time(th.t if th.joint_t is None else th.joint_t),
                columns=rr.Scalars.columns(scalars=th.joints[:, j]),
            )


def blueprint(scene: Scene) -> rrb.Blueprint:
    """A 3-D view of ``world`` beside the hand-speed plot (and joint angles when there are joints)."""
    plots: list[rrb.View] = [rrb.TimeSeriesView(origin="plots/hand_speed", name="hand speed (m/s)")]
    if any(th.joints is not None for th in scene.throws):
        plots.append(rrb.TimeSeriesView(origin="plots/joints", name="joint angles (rad)"))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="world (z up, m)"),
            rrb.Vertical(*plots, rrb.TextDocumentView(origin="description", name="what this is")),
            column_shares=[3, 2],
        ),
        collapse_panels=False,
    )


def write_scene(scene: Scene, out: Path | None, spawn: bool = False) -> Path | None:
    """Write ``scene`` to ``out`` (atomically: a temporary name renamed at the end) or spawn a viewer."""
    rec = rr.RecordingStream(APP_ID)
    if spawn or out is None:
        rec.spawn()
        _log_scene(rec, scene)
        rec.disconnect()
        return None
    with atomic_file(Path(out)) as tmp:
        rec.save(str(tmp))
        try:
            _log_scene(rec, scene)
        finally:
            rec.disconnect()
    return Path(out)


def _log_scene(rec: rr.RecordingStream, scene: Scene) -> None:
    rec.send_blueprint(blueprint(scene))
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log(
        "world/origin",
        rr.Arrows3D(origins=[[0, 0, 0]] * 3, vectors=np.eye(3) * 0.3, colors=[[220, 0, 0], [0, 200, 0], [0, 0, 220]]),
        static=True,
    )
    rec.log("description", rr.TextDocument(_describe(scene), media_type=rr.MediaType.MARKDOWN), static=True)
    for group, throws in scene.groups.items():
        for th in throws:
            _log_throw(rec, group, th)
    rec.flush()


def _describe(scene: Scene) -> str:
    lines = [f"# {scene.kind}: `{scene.source}`", ""]
    lines += [f"- {g}: {len(t)} movement(s)" for g, t in scene.groups.items()]
    lines += [f"- {n}" for n in scene.notes]
    return "\n".join(lines)
