"""``pipeline segment``: throws, release times, goals and outcomes from ingested continuous recordings.

Writes the demonstrations tables of ``schemas/demonstrations.json`` (one example per throw, traced
back to its recording and time span) and ``report.md`` (throws found, candidates rejected and why,
release method, gaps inside throws, relabeled misses).
"""

from __future__ import annotations

import dataclasses
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from numpy.typing import NDArray

from pipeline.core import segmentation as seg
from pipeline.core.ballistics import DRAG_FREE, FlightModel
from pipeline.core.fit import state_at
from pipeline.core.flight_fit import fit_drag
from pipeline.domain.demonstrations import Demonstrations, RecordedTimes
from pipeline.domain.flight import BallFlight
from pipeline.domain.space import MovementSpace, RobotSpec, SpaceError
from pipeline.errors import PipelineError
from pipeline.io.atomic import check_output, fill_dir
from pipeline.io.executor import Executor, TaskFailure, executor_of
from pipeline.io.tables import check_kind, make_table, read_dataset, read_table
from pipeline.io.uri import UriError, is_uri, published


class SegmentError(PipelineError, ValueError):
    """Ingested data that cannot be segmented."""


NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e-?\d+)?")


def summarize_reasons(reasons: list[str], most: int = 3) -> str:
    """The commonest reasons of a list, each with its count and, where its numbers vary, their range:
    ``12 x peak hand speed 0.21-1.32 m/s < 1.5 (not a throw; --min-peak-speed)``."""
    groups: dict[str, list[list[str]]] = {}
    for r in reasons:
        groups.setdefault(NUMBER.sub("#", r), []).append(NUMBER.findall(r))
    out = []
    for key, numbers in sorted(groups.items(), key=lambda kv: -len(kv[1]))[:most]:
        parts = key.split("#")
        text = parts[0]
        for k, part in enumerate(parts[1:]):
            column = [float(ns[k]) for ns in numbers if k < len(ns)]
            lo, hi = min(column), max(column)
            shown = [ns[k] for ns in numbers if k < len(ns)]
            text += (shown[0] if lo == hi else f"{lo:g}-{hi:g}") + part
        out.append(f"{len(numbers)} x {text}")
    return "; ".join(out)


class NoThrowsError(SegmentError):
    """No throw found: the report (every candidate with its reason) is kept for ``report.md``."""

    def __init__(self, report: SegmentReport, n_recordings: int) -> None:
        text = summarize_reasons([r[3] for r in report.rejected]) or "no movement of the hand"
        super().__init__(
            f"no throw found in {n_recordings} recording(s): {len(report.rejected)} candidate(s) rejected ({text})"
        )
        self.report = report


def read_goals_table(path: Path) -> Any:
    """A goals table (CSV or Parquet) checked for its columns: ``recording_id`` with ``throw`` or
    ``start_s``/``end_s``, ``basket_x``, ``basket_y`` (m) and optionally ``basket_height_m``."""
    import pandas as pd

    try:
        df = pd.read_parquet(path) if Path(path).suffix == ".parquet" else pd.read_csv(path)
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise SegmentError(f"{path}: not a readable goals table ({type(exc).__name__})") from None
    has_index = "throw" in df.columns
    has_window = {"start_s", "end_s"} <= set(df.columns)
    needed = {"recording_id", "basket_x", "basket_y"}
    if not needed <= set(df.columns) or not (has_index or has_window):
        raise SegmentError(
            f"{path}: a goals table needs recording_id, basket_x, basket_y and either throw or start_s, end_s; "
            f"it has {', '.join(map(str, df.columns))}"
        )
    cols = ["basket_x", "basket_y"] + [c for c in ("throw", "start_s", "end_s", "basket_height_m") if c in df]
    values = df[cols].apply(pd.to_numeric, errors="coerce")
    if not np.all(np.isfinite(values[["basket_x", "basket_y"]].to_numpy())):
        raise SegmentError(f"{path}: basket_x and basket_y must be numbers (m) on every row")
    df = df.assign(**{c: values[c] for c in cols}, recording_id=df["recording_id"].astype(str))
    return df


def table_goal(goals: Any, rid: str, index: int, release: float) -> tuple[NDArray[np.float64], float | None] | None:
    """The goal (x, y) and height of throw ``index`` of recording ``rid`` (released at ``release`` s)."""
    rows = goals[goals["recording_id"] == rid]
    if "throw" in rows:
        hit = rows[rows["throw"] == index]
    else:
        hit = rows[(rows["start_s"] <= release) & (rows["end_s"] >= release)]
    if hit.empty:
        return None
    row = hit.iloc[0]
    h = row.get("basket_height_m")
    return np.array([row["basket_x"], row["basket_y"]], dtype=np.float64), (
        None if h is None or not np.isfinite(h) else float(h)
    )


@dataclass(frozen=True)
class SegmentOptions:
    """Attributes (SI units):
    v_on, v_off: hand speed (m/s) that starts a movement / below which the hand is at rest.
    min_rest_s: how long the speed must stay below ``v_off`` to end a movement.
    min_peak_speed: slower movements are not throws (walking, adjustments), m/s.
    min_duration_s: shorter movements are not throws.
    margin_s: rest kept on each side of a throw.
    smooth_s: Savitzky–Golay window for the examples' hand positions and velocities.
    detect_smooth_s: longer window for the speed that finds movements (rest must read as rest).
    joint_smooth_s: Savitzky–Golay window for a robot's own joint log (encoders are precise: a long
        window would only bend the hand path that the joints' forward kinematics makes).
    max_gap_s: longest occlusion gap bridged inside a throw; longer ones reject the throw.
    release_distance: ball-hand distance (m) that marks "the ball has left", before refinement.
    basket_height: basket-opening height (m) when no target is tracked.
    hit_radius: a throw landing within this distance (m) of the goal is a hit.
    target_jump: the target may not move more than this (m) during a throw.
    relabel_misses: keep a miss with the point where it landed as its goal (else keep or drop).
    only_hits: drop misses.
    base_xy: the thrower's vertical axis (x, y), m; default: estimated from the throw directions.
    goals_table: CSV or Parquet of goals by recording and throw index (``recording_id``, ``throw``) or by
        time window (``recording_id``, ``start_s``, ``end_s``), with ``basket_x``, ``basket_y`` and
        optionally ``basket_height_m``: for recordings that track neither basket nor ball.
    drag: the ball's quadratic drag constant, 1/m; None: fitted to the tracked ball flights.
    """

    v_on: float = 0.5
    v_off: float = 0.1
    min_rest_s: float = 0.15
    min_peak_speed: float = 1.5
    min_duration_s: float = 0.25
    margin_s: float = 0.05
    smooth_s: float = 0.1
    detect_smooth_s: float = 0.1
    joint_smooth_s: float = 0.01
    max_gap_s: float = 0.15
    release_distance: float = 0.02
    basket_height: float | None = None
    hit_radius: float = 0.15
    target_jump: float = 0.02
    relabel_misses: bool = True
    only_hits: bool = False
    base_xy: tuple[float, float] | None = None
    goals_table: Path | None = None
    drag: float | None = None


@dataclass
class _Throw:
    recording: str
    source: str
    t: NDArray[np.float64]
    position: NDArray[np.float64]
    velocity: NDArray[np.float64]
    start: float
    end: float
    release: float
    release_method: str
    goal: NDArray[np.float64]
    height: float
    outcome: str
    miss: float
    release_state: tuple[NDArray[np.float64], NDArray[np.float64]] | None
    notes: list[str] = field(default_factory=list)
    joints: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
    """A robot's own log: the joints and their velocities at ``t`` (rad, rad/s)."""
    flight: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
    """The ball's free flight: times after the release ``(k,)`` s and positions ``(k, 3)`` m."""
    flight_rms: tuple[float, float] = (np.nan, np.nan)
    """Residual RMS of that flight about the set's flight model and about a drag-free one, m."""


def _flight_columns(ids: list[str], throws: list[_Throw]) -> dict[str, Any]:
    """The tracked ball of every throw's free flight, one row per sample (``seg_flights.parquet``)."""
    flights = [(eid, t.flight) for eid, t in zip(ids, throws, strict=True) if t.flight is not None]
    n = [len(f[0]) for _, f in flights]
    t_s = np.concatenate([f[0] for _, f in flights]) if flights else np.zeros(0)
    pos = np.concatenate([f[1] for _, f in flights]) if flights else np.zeros((0, 3))
    return {"example_id": [eid for (eid, _), k in zip(flights, n, strict=True) for _ in range(k)], "t_s": t_s,
            "x_m": pos[:, 0], "y_m": pos[:, 1], "z_m": pos[:, 2]}  # fmt: skip


@dataclass
class SegmentReport:
    throws: list[_Throw] = field(default_factory=list)
    rejected: list[tuple[str, float, float, str]] = field(default_factory=list)
    gaps: list[tuple[str, float, float]] = field(default_factory=list)
    pivot: tuple[float, float] | None = None
    pivot_rms: float | None = None
    recordings: list[dict[str, Any]] = field(default_factory=list)
    flight: BallFlight = field(default_factory=BallFlight)

    def tables(self, ids: list[str]) -> dict[str, pa.Table]:
        """The tables of ``schemas/segmentation.json``; ``ids`` are the example ids of ``throws``."""
        recs = self.recordings
        for r in recs:
            r["throws"] = sum(th.recording == r["recording_id"] for th in self.throws)
            r["rejected"] = sum(x[0] == r["recording_id"] for x in self.rejected)
        cols = ["recording_id", "source", "duration_s", "hand_samples", "hand_rate_hz", "messages_read",
                "messages_used", "throws", "rejected"]  # fmt: skip
        meta = {"pivot": None if self.pivot is None else list(self.pivot), "pivot_rms_m": self.pivot_rms}
        th = self.throws
        return {
            "recordings": make_table("segmentation", "recordings", {c: [r[c] for r in recs] for c in cols}, meta),
            "throws": make_table(
                "segmentation",
                "throws",
                {
                    "example_id": ids,
                    "recording_id": [t.recording for t in th],
                    "start_s": [t.start for t in th],
                    "end_s": [t.end for t in th],
                    "release_s": [t.release for t in th],
                    "release_method": [t.release_method for t in th],
                    "outcome": [t.outcome for t in th],
                    "notes": [list(t.notes) for t in th],
                    "flight_samples": [0 if t.flight is None else len(t.flight[0]) for t in th],
                    "flight_rms_m": [_num(t.flight_rms[0]) for t in th],
                    "flight_rms_drag_free_m": [_num(t.flight_rms[1]) for t in th],
                },
                {"ball_flight": self.flight.to_dict()},
            ),
            "flights": make_table("segmentation", "flights", _flight_columns(ids, th)),
            "rejected": make_table(
                "segmentation",
                "rejected",
                {
                    k: [r[i] for r in self.rejected]
                    for i, k in enumerate(["recording_id", "start_s", "end_s", "reason"])
                },
            ),
            "gaps": make_table(
                "segmentation",
                "gaps",
                {k: [g[i] for g in self.gaps] for i, k in enumerate(["recording_id", "start_s", "end_s"])},
            ),
        }

    def _flight_lines(self) -> list[str]:
        return _flight_table(self.throws, self.flight)

    def markdown(self, options: SegmentOptions) -> str:
        lines = ["# Segmentation report", ""]
        methods: dict[str, int] = {}
        for th in self.throws:
            methods[th.release_method] = methods.get(th.release_method, 0) + 1
        lines.append(f"- throws found: {len(self.throws)}; candidates rejected: {len(self.rejected)}")
        lines.append(f"- release method: {', '.join(f'{k} {v}' for k, v in sorted(methods.items())) or 'none'}")
        relabeled = [th for th in self.throws if th.outcome == "relabeled"]
        lines.append(f"- misses relabeled with where they landed: {len(relabeled)}")
        if self.pivot is not None:
            how = "given" if options.base_xy else f"estimated from throw directions, RMS {self.pivot_rms:.3f} m"
            lines.append(f"- thrower's vertical axis: ({self.pivot[0]:.3f}, {self.pivot[1]:.3f}) m ({how})")
        lines.append(f"- ball flight: {self.flight.describe()}")
        lines += ["", "| recording | start (s) | end (s) | release (s) | method | goal (m) | outcome | miss (m) |"]
        lines.append("|---|---|---|---|---|---|---|---|")
        for th in self.throws:
            lines.append(
                f"| {th.recording} | {th.start:.3f} | {th.end:.3f} | {th.release:.4f} | {th.release_method} | "
                f"({th.goal[0]:.3f}, {th.goal[1]:.3f}) | {th.outcome} | "
                + (f"{th.miss:.3f}" if np.isfinite(th.miss) else "-")
                + " |"
            )
        lines += self._flight_lines()
        if self.rejected:
            lines += [
                "",
                "## Rejected candidates",
                "",
                "| recording | start (s) | end (s) | reason |",
                "|---|---|---|---|",
            ]
            lines += [f"| {r} | {a:.3f} | {b:.3f} | {why} |" for r, a, b, why in self.rejected]
        if self.gaps:
            lines += [
                "",
                "## Occlusion gaps bridged inside throws",
                "",
                "| recording | from (s) | to (s) |",
                "|---|---|---|",
            ]
            lines += [f"| {r} | {a:.3f} | {b:.3f} |" for r, a, b in self.gaps]
        return "\n".join(lines) + "\n"


def _flight_table(throws: list[_Throw], flight: BallFlight) -> list[str]:
    """The check of the flight model: every tracked flight's residual about it and about a drag-free one."""
    rows = [th for th in throws if th.flight is not None]
    if not rows:
        return []
    lines = ["", "## Ball flight", "", f"Model: {flight.describe()}.", ""]
    if flight.source in ("fitted", "not significant"):
        lines.append(
            "Each tracked free flight is fitted with its own release state and the one drag constant; a flight "
            "far worse than the others (a rim, a bounce) does not inform the constant (`used` no)."
        )
        lines.append("")
    lines += ["| recording | release (s) | samples | flight (s) | RMS, model (mm) | RMS, drag-free (mm) |",
              "|---|---|---|---|---|---|"]  # fmt: skip
    for th in rows:
        t = th.flight[0]  # type: ignore[index]
        rms, free = th.flight_rms
        lines.append(
            f"| {th.recording} | {th.release:.4f} | {len(t)} | {t[-1]:.3f} | "
            + (f"{rms * 1000:.2f} | {free * 1000:.2f} |" if np.isfinite(rms) else "- | - |")
        )
    return lines


def _num(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


def read_robot(ingested: Path) -> RobotSpec | None:
    """The robot of an ingested robot joint log (``robot.json``), or None."""
    path = Path(ingested) / "robot.json"
    if not path.is_file():
        return None
    try:
        return RobotSpec.from_dict(json.loads(path.read_text(encoding="utf-8")), str(path))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError) as exc:
        raise SegmentError(f"{path}: not a robot description ({str(exc)[:60]})") from None
    except SpaceError as exc:
        raise SegmentError(str(exc)) from None


def _joint_track(joints: Any, rid: str, names: list[str]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Times ``(n,)`` and the arm's joints ``(n, J)`` (in ``names`` order) of one recording's joint states."""
    sel = joints[joints["recording_id"] == rid]
    t = np.asarray(sel["t_s"], dtype=np.float64)
    rows = sel["names"].tolist()
    pos = sel["position"].tolist()
    if not rows:
        return t, np.zeros((0, len(names)))
    first = list(rows[0])
    if all(list(r) == first for r in rows):  # the usual case: one fixed order, one strided copy
        idx = [first.index(n) for n in names]
        q = np.asarray([list(p) for p in pos], dtype=np.float64)[:, idx]
    else:
        q = np.asarray([[list(p)[list(r).index(n)] for n in names] for r, p in zip(rows, pos, strict=True)])
    keep = np.concatenate([[True], np.diff(t) > 0]) & np.all(np.isfinite(q), axis=1)
    return t[keep], q[keep]


def _track(pos: Any, rid: str, role: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    sel = (pos["recording_id"] == rid) & (pos["role"] == role)
    t = pos["t_s"][sel]
    p = np.asarray(pos["position"][sel].tolist(), dtype=np.float64).reshape(-1, 3)
    return np.asarray(t, dtype=np.float64), p


def segment_recording(
    rid: str,
    source: str,
    hand: tuple[NDArray[np.float64], NDArray[np.float64]],
    ball: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
    target: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
    events: NDArray[np.float64],
    options: SegmentOptions,
    report: SegmentReport,
    goals: Any = None,
    model: FlightModel = DRAG_FREE,
) -> list[_Throw]:
    """Throws of one recording (``goals``: the goals table, a pandas DataFrame, or None), the ball flying
    by ``model``."""
    th_t, th_p = hand
    if len(th_t) < 10:
        span = (float(th_t[0]), float(th_t[-1])) if len(th_t) else (0.0, 0.0)
        report.rejected.append((rid, *span, f"the hand has {len(th_t)} samples; nothing to segment"))
        return []
    ps, vs = seg.smooth_track(th_t, th_p, options.smooth_s)
    speed = np.linalg.norm(seg.smooth_track(th_t, th_p, options.detect_smooth_s)[1], axis=1)
    dt = seg.nominal_period(th_t)
    found: list[_Throw] = []
    n_candidates = 0  # throws that reach the goal stage, in time order: the goals table's index
    floor = seg.rest_floor(speed, options.v_off)
    for i0, i1 in seg.movements(th_t, speed, options.v_on, options.v_off, options.min_rest_s):
        a, b = float(th_t[i0]), float(th_t[i1])
        start, end = a - options.margin_s, b + options.margin_s
        inside = (th_t >= start) & (th_t <= end)
        tt = th_t[inside]
        gaps = np.nonzero(np.diff(tt) > 1.5 * dt)[0]
        j0, j1 = seg.extent_above(speed, i0, i1, floor)  # rest to rest at this track's own noise floor
        lasts = (float(th_t[j1] - th_t[j0]), floor)
        why = _not_a_throw(float(speed[i0 : i1 + 1].max()), a, b, tt, gaps, options, lasts)
        if why:
            report.rejected.append((rid, a, b, why))
            continue
        try:
            release, method, state = _release(th_t, ps, th_p, speed, i0, i1, ball, events, options, model)
        except SegmentError as exc:
            report.rejected.append((rid, a, b, str(exc)))
            continue
        if any(tt[g] < release < tt[g + 1] for g in gaps):
            report.rejected.append((rid, a, b, "an occlusion gap hides the release"))
            continue
        if state is None:  # no ball flight: the ball leaves with the hand's own state
            state = state_at(th_t, ps, vs, release)
        try:
            given = table_goal(goals, rid, n_candidates, release) if goals is not None else None
            n_candidates += 1
            notes: list[str] = []
            goal, height, outcome, miss, flight = _goal(
                a, b, release, state, ball, target, options, given, notes, model
            )
        except SegmentError as exc:
            report.rejected.append((rid, a, b, str(exc)))
            continue
        if outcome in ("miss", "relabeled") and options.only_hits:
            report.rejected.append((rid, a, b, f"missed the basket by {miss:.3f} m (--only-hits)"))
            continue
        report.gaps += [(rid, float(tt[g]), float(tt[g + 1])) for g in gaps]
        found.append(
            _Throw(
                rid,
                source,
                tt - start,
                ps[inside],
                vs[inside],
                start,
                end,
                release,
                method,
                goal,
                height,
                outcome,
                miss,
                state,
                notes,
                flight=flight,
            )
        )
    return found


def _not_a_throw(
    peak: float,
    a: float,
    b: float,
    tt: NDArray[np.float64],
    gaps: NDArray[np.intp],
    options: SegmentOptions,
    lasts: tuple[float, float] | None = None,
) -> str:
    """Why the movement ``[a, b]`` s with peak speed ``peak`` m/s and gaps after samples ``gaps`` of ``tt``
    is no throw to keep ("" when it may be one). ``lasts``: how long the hand moves above the track's own
    noise floor, and that floor (m/s): the duration a throw is judged by (the ``v_off`` hysteresis starts a
    slow, precise start late)."""
    if peak < options.min_peak_speed:
        return f"peak hand speed {peak:.2f} m/s < {options.min_peak_speed} (not a throw; --min-peak-speed)"
    duration, floor = lasts if lasts is not None else (b - a, options.v_off)
    if duration < options.min_duration_s:
        return (
            f"lasts {duration:.3f} s above the track's rest speed {floor:.3g} m/s < {options.min_duration_s} s "
            "(--min-duration)"
        )
    long_gap = next((g for g in gaps if tt[g + 1] - tt[g] > options.max_gap_s), None)
    if long_gap is not None:
        gl = tt[long_gap + 1] - tt[long_gap]
        return f"occlusion gap of {gl * 1000:.0f} ms (max {options.max_gap_s * 1000:.0f} ms; --max-gap)"
    return ""


def _release(
    t: NDArray[np.float64],
    ps: NDArray[np.float64],
    hand_raw: NDArray[np.float64],
    speed: NDArray[np.float64],
    i0: int,
    i1: int,
    ball: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
    events: NDArray[np.float64],
    options: SegmentOptions,
    model: FlightModel = DRAG_FREE,
) -> tuple[float, str, tuple[NDArray[np.float64], NDArray[np.float64]] | None]:
    a, b = t[i0], t[i1]
    ev = events[(events >= a) & (events <= b)]
    if ev.size:
        return float(ev[0]), "event", None
    if ball is not None and len(ball[0]):
        tb, pb = ball
        sel = (tb >= a) & (tb <= b + 1.0)
        if sel.sum() >= 12:
            hand_at = np.column_stack([np.interp(tb[sel], t, ps[:, d]) for d in range(3)])
            dist = np.linalg.norm(pb[sel] - hand_at, axis=1)
            away = dist > options.release_distance
            # "for good": the first sample after which the ball stays away from the hand
            stays = np.flip(np.logical_and.accumulate(np.flip(away)))
            if stays.any():
                t_cross = float(tb[sel][np.argmax(stays)])
                try:
                    rel = seg.fit_release(t, hand_raw, tb, pb, t_cross, model=model)
                except ValueError as exc:
                    raise SegmentError(f"release: {exc}") from exc
                return rel.time, "ball", (rel.position, rel.velocity)
    k = i0 + int(np.argmax(speed[i0 : i1 + 1]))
    tr = float(t[k])
    if 0 < k < len(t) - 1:
        y0, y1, y2 = speed[k - 1], speed[k], speed[k + 1]
        den = y0 - 2 * y1 + y2
        if den < 0:
            tr += float(0.5 * (y0 - y2) / den * (t[k + 1] - t[k - 1]) / 2)
    return tr, "peak_speed (estimate)", None


def _goal(
    a: float,
    b: float,
    release: float,
    state: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
    ball: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
    target: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
    options: SegmentOptions,
    given: tuple[NDArray[np.float64], float | None] | None = None,
    notes: list[str] | None = None,
    model: FlightModel = DRAG_FREE,
) -> tuple[NDArray[np.float64], float, str, float, tuple[NDArray[np.float64], NDArray[np.float64]] | None]:
    """Goal, basket height, outcome, miss distance and the ball's free flight (times after the release and
    positions) of the throw ``[a, b]`` released at ``release``."""
    notes = [] if notes is None else notes
    goal = None
    height = options.basket_height
    if given is not None:
        goal, height = given[0], given[1] if given[1] is not None else height
    elif target is not None and len(target[0]):
        tt, tp = target
        sel = (tt >= a) & (tt <= b)
        if not sel.any():
            sel = np.zeros(len(tt), dtype=bool)
            sel[int(np.argmin(np.abs(tt - 0.5 * (a + b))))] = True
        span = float(np.max(np.ptp(tp[sel], axis=0))) if sel.sum() > 1 else 0.0
        if span > options.target_jump:
            raise SegmentError(f"the target moved {span:.3f} m during the throw (max {options.target_jump})")
        med = np.median(tp[sel], axis=0)
        goal, height = med[:2], float(med[2]) if options.basket_height is None else options.basket_height
    landing = None
    observed = False
    flight = None
    if state is not None and height is not None:
        idx = np.zeros(0, dtype=np.int64)
        if ball is not None:
            tb, pb = ball
            idx = np.nonzero((tb > release + 0.01) & (tb < release + 3.0))[0]
            if idx.size >= 6:
                cut = np.nonzero(np.diff(tb[idx]) > 0.05)[0]
                idx = idx[: cut[0] + 1] if cut.size else idx
                free = seg.free_flight(tb[idx], pb[idx], release, model=model)  # not the bounce or where it lies
                # the last samples before a contact are within the tolerance but no longer free (measured)
                idx = idx[: free - CONTACT_GUARD if free < idx.size else free]
        if idx.size >= 6:
            p0, v0, rms = seg.fit_flight(tb[idx], pb[idx], release, model)
            landing = model.landing_point(p0, v0, height)[0]
            observed = True
            flight = (tb[idx] - release, pb[idx])
            notes.append(f"ball flight: {idx.size} free-flight samples, fit RMS {rms * 1000:.1f} mm")
        else:  # no flight observed: the ball flies from the hand's release state
            landing = model.landing_point(state[0], state[1], height)[0]
    if goal is None:
        if landing is None or not np.all(np.isfinite(landing)):
            if height is None:
                why = "the release state needs a basket height (--basket-height, or --goals-table)"
            else:
                why = (f"the ball released from the hand's state never descends through the basket height "
                       f"{height:g} m (check --basket-height, or give --goals-table)")  # fmt: skip
            raise SegmentError(f"no target is tracked and no goal given; {why}")
        return landing, float(height), "unobserved target", float("nan"), flight  # type: ignore[arg-type]
    if not observed or landing is None or not np.all(np.isfinite(landing)):  # hits and misses need the ball
        return goal, float(height), "unobserved", float("nan"), flight  # type: ignore[arg-type]
    miss = float(np.linalg.norm(landing - goal))
    if miss <= options.hit_radius:
        return goal, float(height), "hit", miss, flight  # type: ignore[arg-type]
    if options.relabel_misses:
        return landing, float(height), "relabeled", miss, flight  # type: ignore[arg-type]
    return goal, float(height), "miss", miss, flight  # type: ignore[arg-type]


CONTACT_GUARD = 2
"""Samples dropped before the end of a ball flight that ends in contact (a basket, the floor): they may
already be slowed by it while still within the free-flight tolerance, and would read as drag."""
MAX_PASSES = 3
"""Segmentation passes at most: drag-free first, then with the drag fitted to the previous pass's flights
(the free flights are cut by the model, so a better model finds longer flights) until it settles."""


@dataclass(frozen=True)
class _Inputs:
    """What segmentation reads from an ingested folder, once for every pass."""

    recs: Any
    pos: Any
    events: Any
    robot: RobotSpec | None
    joints: Any
    goals: Any


def _read_inputs(ingested: Path, options: SegmentOptions, rows: bool = True) -> _Inputs:
    """What segmenting the folder needs; without ``rows`` only its recordings table (the tasks of an
    executor read their own recording's rows)."""
    goals = read_goals_table(options.goals_table) if options.goals_table is not None else None
    robot = read_robot(ingested)
    if not rows:
        check_kind(Path(ingested), "ingested")
        recs = read_table(ingested, "ingested", "recordings")
        assert recs is not None  # not optional
        return _Inputs(recs.to_pandas(), None, None, robot, None, goals)
    tabs = read_dataset(ingested, "ingested")
    joints = tabs["joints"].to_pandas() if robot is not None else None
    return _Inputs(tabs["recordings"].to_pandas(), tabs["positions"].to_pandas(), tabs["events"].to_pandas(), robot,
                   joints, goals)  # fmt: skip


def _segment_rid(
    rec: tuple[str, str, int, int], data: _Inputs, options: SegmentOptions, model: FlightModel
) -> tuple[dict[str, Any], list[_Throw], SegmentReport]:
    """The throws of one recording ``rec = (id, source, messages read, used)`` of ``data``, with its row of
    the recordings table and what it rejected (in a report of its own)."""
    rid, source, n_read, n_used = rec
    arm = data.robot.arm() if data.robot is not None else None
    report = SegmentReport()
    jt = None
    if arm is not None:  # a robot's own log: the hand is the forward kinematics of its joints
        jt = _joint_track(data.joints, rid, arm.joint_names)
        hand = (jt[0], arm.fk(jt[1]) if len(jt[0]) else np.zeros((0, 3)))
    else:
        hand = _track(data.pos, rid, "hand")
    dt = np.diff(hand[0])
    entry = {
        "recording_id": str(rid),
        "source": str(source),
        "duration_s": float(hand[0][-1] - hand[0][0]) if len(hand[0]) else 0.0,
        "hand_samples": len(hand[0]),
        "hand_rate_hz": float(1.0 / np.median(dt)) if len(dt) and np.median(dt) > 0 else 0.0,
        "messages_read": int(n_read),
        "messages_used": int(n_used),
    }
    ball = _track(data.pos, rid, "ball")
    target = _track(data.pos, rid, "target")
    ev = data.events
    events = np.asarray(ev["t_s"][(ev["recording_id"] == rid) & (ev["role"] == "release")], dtype=np.float64)
    found = segment_recording(rid, source, hand, ball if len(ball[0]) else None, target if len(target[0]) else None,
                              events, options, report, data.goals, model)  # fmt: skip
    if jt is not None and found:
        qs, qds = seg.smooth_track(jt[0], jt[1], options.joint_smooth_s)
        for th in found:
            inside = (jt[0] >= th.start) & (jt[0] <= th.end)
            th.joints = (qs[inside], qds[inside])
    return entry, found, report


@dataclass(frozen=True)
class _TaskShared:
    ingested: str
    options: SegmentOptions
    model: FlightModel
    robot: RobotSpec | None
    goals: Any


def segment_one(
    rec: tuple[str, str, int, int], shared: _TaskShared
) -> tuple[dict[str, Any], list[_Throw], SegmentReport]:
    """One task: :func:`_segment_rid` of one recording, reading only its partitions of the ingested folder."""
    folder, rid = Path(shared.ingested), rec[0]

    def rows(table: str) -> Any:
        return read_table(folder, "ingested", table, [rid]).to_pandas()  # type: ignore[union-attr]

    data = _Inputs(None, rows("positions"), rows("events"), shared.robot,
                   rows("joints") if shared.robot is not None else None, shared.goals)  # fmt: skip
    return _segment_rid(rec, data, shared.options, shared.model)


def _segment_pass(
    data: _Inputs,
    options: SegmentOptions,
    model: FlightModel,
    executor: Executor | None = None,
    ingested: Path | None = None,
) -> tuple[list[_Throw], SegmentReport]:
    """Every recording's throws, the ball flying by ``model``: here, or one task per recording on
    ``executor`` (each reading its own partitions of the folder ``ingested``); the same throws."""
    recs = data.recs
    jobs = list(zip(recs["recording_id"], recs["source"], recs["messages_read"].tolist(),
                    recs["messages_used"].tolist(), strict=True))  # fmt: skip
    if executor is None or ingested is None:
        results = {i: _segment_rid(job, data, options, model) for i, job in enumerate(jobs)}  # rows read here
    else:
        shared = _TaskShared(str(ingested), options, model, data.robot, data.goals)
        results = {}
        for i, result in executor.run(segment_one, jobs, shared, seconds_per_job=0.02):
            if isinstance(result, TaskFailure):
                raise SegmentError(f"{ingested}: recording {jobs[i][0]}: {result.reason}")
            results[i] = result
    report = SegmentReport()
    throws: list[_Throw] = []
    for i in range(len(jobs)):  # in the recordings' order, however the tasks finished
        entry, found, part = results[i]
        report.recordings.append(entry)
        report.rejected += part.rejected
        report.gaps += part.gaps
        throws += found
    report.throws = throws
    return throws, report


def flight_model(throws: list[_Throw], drag: float | None = None) -> BallFlight:
    """The flight model of ``throws``: ``drag`` if given, else one drag constant fitted to their tracked
    free flights (drag-free where it is not significant, or where no flight is tracked). Sets each
    throw's ``flight_rms``."""
    if drag is not None:
        return BallFlight(FlightModel(drag), "given")
    have = [th for th in throws if th.flight is not None and len(th.flight[0]) >= 6]
    if not have:
        return BallFlight(DRAG_FREE, "no ball tracked")
    fit = fit_drag([th.flight for th in have])  # type: ignore[misc]
    for th, rms, free in zip(have, fit.rms, fit.rms_drag_free, strict=True):
        th.flight_rms = (float(rms), float(free))
    used = fit.used
    model, source = (FlightModel(fit.drag), "fitted") if fit.significant else (DRAG_FREE, "not significant")
    return BallFlight(
        model,
        source,
        estimate=fit.drag,
        sigma=fit.sigma,
        flights=int(used.sum()),
        samples=int(fit.samples[used].sum()),
        rms_m=float(np.median(fit.rms[used])),
        rms_drag_free_m=float(np.median(fit.rms_drag_free[used])),
    )


def segment(
    ingested: Path, options: SegmentOptions = SegmentOptions(), executor: Executor | None = None
) -> tuple[Demonstrations, SegmentReport]:
    """Throws of every recording of an ingested folder, as demonstrations, with the ball's flight model;
    ``executor``: where the recordings are segmented, one task each (default: here); the same result."""
    data = _read_inputs(ingested, options, rows=executor is None)
    model = FlightModel(options.drag) if options.drag is not None else DRAG_FREE
    throws, report = _segment_pass(data, options, model, executor, ingested)
    flight = flight_model(throws, options.drag)
    for _ in range(MAX_PASSES - 1):
        if flight.source != "fitted" or flight.model == model:
            break
        model = flight.model
        throws, report = _segment_pass(data, options, model, executor, ingested)
        again = flight_model(throws)
        settled = abs(again.model.drag - flight.model.drag) <= again.sigma
        flight = again
        if settled:
            break
    report.flight = flight
    if not throws:
        raise NoThrowsError(report, len(data.recs))
    pivot = options.base_xy
    if pivot is None:
        pts = [th.release_state for th in throws if th.release_state is not None]
        if len(pts) >= 2:
            est, rms = seg.estimate_pivot(np.array([p[0][:2] for p in pts]), np.array([p[1][:2] for p in pts]))
            pivot, report.pivot_rms = (float(est[0]), float(est[1])), rms
    report.pivot = pivot
    heights = [th.height for th in throws]
    space = {}
    robot, arm = data.robot, data.robot.arm() if data.robot is not None else None
    if robot is not None and arm is not None:
        space = {"space": MovementSpace(robot), "position_names": list(arm.joint_names),
                 "position_units": ["rad"] * len(arm.joint_names)}  # fmt: skip
    demos = Demonstrations(
        ids=[f"{th.recording}_throw{k:02d}" for k, th in enumerate(throws)],
        sources=[f"{th.source}#t={th.start:.3f}..{th.end:.3f}" for th in throws],
        goals=np.array([th.goal for th in throws]),
        durations=np.array([th.end - th.start for th in throws]),
        release_times=np.array([th.release - th.start for th in throws]),
        outcomes=[th.outcome for th in throws],
        miss_distances=np.array([th.miss for th in throws]),
        times=[th.t for th in throws],
        positions=[th.joints[0] if th.joints is not None else th.position for th in throws],
        velocities=[th.joints[1] if th.joints is not None else th.velocity for th in throws],
        goal_names=["basket_x", "basket_y"],
        goal_units=["m", "m"],
        goal_height=float(np.median(heights)),
        base_xy=pivot,
        flight=flight,
        **space,  # type: ignore[arg-type]
    )
    return demos, report


def run(
    ingested: Path,
    out: Path | str,
    options: SegmentOptions,
    force: bool = False,
    executor: str = "local",
    workers: int | None = None,
    ray_address: str | None = None,
) -> tuple[Demonstrations, SegmentReport]:
    """Segment the ingested folder ``ingested`` and write the demonstrations (and ``report.md``) to ``out``
    (a path, or a URI the folder is uploaded to when complete: :mod:`pipeline.io.uri`): one task per
    recording on ``executor`` (``local`` with ``workers`` processes, by default this one alone, or
    ``ray``); the same folder."""
    if is_uri(out):
        try:
            with published(str(out), "demonstrations", force) as local:
                return run(ingested, local, options, False, executor, workers, ray_address)
        except UriError as exc:
            raise SegmentError(str(exc)) from None
        except SegmentError as exc:  # its report.md was written locally, not uploaded
            raise SegmentError(str(exc).split("; every candidate")[0] + f" (nothing was written to {out})") from None
    out = Path(out)
    check_output(out, "demonstrations", [ingested, *([options.goals_table] if options.goals_table else [])], force)
    try:
        with executor_of(executor, workers, ray_address) as runner:
            demos, report = segment(ingested, options, runner)
    except NoThrowsError as exc:  # the report still says why every candidate was rejected
        text = exc.report.markdown(options)

        def fill(tmp: Path) -> None:
            (tmp / "report.md").write_text(text)

        fill_dir(out, fill, "demonstrations")
        raise SegmentError(f"{ingested}: {exc}; every candidate with its reason is in {out / 'report.md'}") from None
    th = report.throws
    recorded = RecordedTimes([t.recording for t in th], [t.start for t in th], [t.release for t in th],
                             [t.end for t in th], [t.release_method for t in th])  # fmt: skip
    demos.write(out, extra={"report.md": report.markdown(options)}, also={"segmentation": report.tables(demos.ids)},
                overwrite=force, recorded=recorded, sources=[Path(ingested)],
                options={"segment": dataclasses.asdict(options)})  # fmt: skip
    return demos, report


def compare_truth(demos: Demonstrations, truth_path: Path) -> dict[str, Any]:
    """Errors against ``truth.json`` of simulated recordings: counts, release-time and goal errors.

    Each example is matched to the true throw of its own recording with the nearest release time.
    """
    truth = {r["recording"]: r["throws"] for r in json.loads(Path(truth_path).read_text())}
    rel_err, goal_err, matched = [], [], set()
    for i, src in enumerate(demos.sources):
        rid = demos.ids[i].rsplit("_throw", 1)[0]
        name = rid.rsplit(".", 1)[0] if rid not in truth else rid
        start = float(src.split("#t=")[1].split("..")[0])
        rel = start + demos.release_times[i]
        true = truth[name]
        k = int(np.argmin([abs(t["release_s"] - rel) for t in true]))
        matched.add((rid, k))
        t = true[k]
        rel_err.append(rel - t["release_s"])
        goal_err.append(float(np.linalg.norm(demos.goals[i] - np.asarray(t["goal"] if t["hit"] else t["landing"]))))
    return {
        "found": len(demos),
        "matched": len(matched),
        "true": sum(len(v) for v in truth.values()),
        "release_error_s": rel_err,
        "goal_error_m": goal_err,
    }
