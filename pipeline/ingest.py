"""``pipeline ingest``: recordings (MCAP, ROS 1 bags, ROS 2 bags) -> canonical Parquet (``schemas/ingested.json``).

A topic map names, per role, the topic (and TF child frame) to read. Positions are resolved into
the map's ``world_frame`` through the TF tree (``/tf`` and ``/tf_static``); every message read is
either used or counted as skipped with its reason; gaps in the samples are reported, not filled.
"""

from __future__ import annotations

import hashlib
import json
import os
import tomllib
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from numpy.typing import NDArray

from pipeline.core import transforms as tf
from pipeline.errors import PipelineError
from pipeline.io import fastmsg
from pipeline.io.recordings import Recording, RecordingError, stamp_ns
from pipeline.io.tables import make_table, write_dataset

SCHEMA = "ingested"
ROLES = ("hand", "ball", "target", "joints", "release")
POSITION_ROLES = ("hand", "ball", "target")
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
POSITION_TYPES = (
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PointStamped",
    "geometry_msgs/msg/TransformStamped",
    "geometry_msgs/msg/Vector3Stamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "nav_msgs/msg/Odometry",
)


class IngestError(PipelineError, ValueError):
    """A recording or topic map that cannot be ingested."""


@dataclass(frozen=True)
class RoleSpec:
    role: str
    topic: str
    child_frame: str | None = None
    time: str | None = None  # "header" (default) or "log"


@dataclass(frozen=True)
class TopicMap:
    world_frame: str
    roles: dict[str, RoleSpec]

    @staticmethod
    def load(path: Path) -> TopicMap:
        """Read and check a TOML topic map; errors name the file."""
        try:
            doc = tomllib.loads(Path(path).read_text())
        except FileNotFoundError:
            raise IngestError(f"{path}: topic map not found") from None
        except tomllib.TOMLDecodeError as exc:
            raise IngestError(f"{path}: not valid TOML ({exc})") from exc
        return TopicMap.from_dict(doc, str(path))

    @staticmethod
    def from_dict(doc: dict[str, Any], where: str = "topic map") -> TopicMap:
        world = doc.get("world_frame", "world")
        if not isinstance(world, str) or not world:
            raise IngestError(f"{where}: world_frame must be a frame name")
        unknown = [k for k in doc if k not in (*ROLES, "world_frame")]
        if unknown:
            raise IngestError(f"{where}: unknown key(s) {', '.join(unknown)}; roles are {', '.join(ROLES)}")
        roles = {}
        for role in ROLES:
            if role not in doc:
                continue
            spec = doc[role]
            if not isinstance(spec, dict) or not isinstance(spec.get("topic"), str):
                raise IngestError(f'{where}: [{role}] needs topic = "/some/topic"')
            extra = set(spec) - {"topic", "child_frame", "time"}
            if extra:
                raise IngestError(f"{where}: [{role}] has unknown key(s) {', '.join(sorted(extra))}")
            time = spec.get("time")
            if time not in (None, "header", "log"):
                raise IngestError(f'{where}: [{role}] time must be "header" or "log", got {time!r}')
            child = spec.get("child_frame")
            roles[role] = RoleSpec(role, spec["topic"], child.lstrip("/") if child else None, time)
        if "hand" not in roles:
            raise IngestError(f"{where}: the role [hand] is required")
        return TopicMap(world.lstrip("/"), roles)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"world_frame": self.world_frame}
        for r in self.roles.values():
            out[r.role] = {k: v for k, v in (("topic", r.topic), ("child_frame", r.child_frame), ("time", r.time)) if v}
        return out


def _get(obj: Any, name: str) -> Any:
    return obj[name] if isinstance(obj, dict) else getattr(obj, name)


def _xyz(v: Any) -> tuple[float, float, float]:
    return float(_get(v, "x")), float(_get(v, "y")), float(_get(v, "z"))


def _xyzw(v: Any) -> tuple[float, float, float, float]:
    return float(_get(v, "x")), float(_get(v, "y")), float(_get(v, "z")), float(_get(v, "w"))


def _position_of(msgtype: str, msg: Any) -> tuple[str, tuple[float, ...], tuple[float, ...] | None]:
    """``(frame_id, xyz, xyzw or None)`` of a position message."""
    frame = str(_get(_get(msg, "header"), "frame_id")).lstrip("/")
    name = msgtype.rsplit("/", 1)[-1]
    if name == "PoseStamped":
        pose = _get(msg, "pose")
        return frame, _xyz(_get(pose, "position")), _xyzw(_get(pose, "orientation"))
    if name in ("PoseWithCovarianceStamped", "Odometry"):
        pose = _get(_get(msg, "pose"), "pose")
        return frame, _xyz(_get(pose, "position")), _xyzw(_get(pose, "orientation"))
    if name == "PointStamped":
        return frame, _xyz(_get(msg, "point")), None
    if name == "Vector3Stamped":
        return frame, _xyz(_get(msg, "vector")), None
    if name == "TransformStamped":
        tr = _get(msg, "transform")
        return frame, _xyz(_get(tr, "translation")), _xyzw(_get(tr, "rotation"))
    raise IngestError(f"unsupported position type {msgtype}")


def _tf_records(msg: Any) -> list[fastmsg.Record]:
    """``(parent, child, stamp_ns, xyz, xyzw)`` of every transform in a decoded TF message."""
    out: list[fastmsg.Record] = []
    for tr in _get(msg, "transforms"):
        header, tt = _get(tr, "header"), _get(tr, "transform")
        out.append(
            (
                str(_get(header, "frame_id")),
                str(_get(tr, "child_frame_id")),
                stamp_ns(_get(header, "stamp")),
                _xyz(_get(tt, "translation")),
                _xyzw(_get(tt, "rotation")),
            )
        )
    return out


@dataclass
class _Edge:
    parent: str
    static: bool
    times: list[int] = field(default_factory=list)
    t: list[tuple[float, ...]] = field(default_factory=list)
    q: list[tuple[float, ...]] = field(default_factory=list)
    msg_index: list[int] = field(default_factory=list)
    _arrays: Any = field(default=None, repr=False)

    def arrays(self) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
        """Sorted samples as arrays; built once, after the reading pass (several roles share edges)."""
        if self._arrays is None:
            self._arrays = self._build()
        return self._arrays

    def _build(self) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
        times = np.asarray(self.times, dtype=np.int64)
        order = np.argsort(times, kind="stable")
        return (
            times[order],
            np.asarray(self.t, dtype=np.float64).reshape(-1, 3)[order],
            tf.normalize(np.asarray(self.q, dtype=np.float64).reshape(-1, 4)[order]),
            np.asarray(self.msg_index, dtype=np.int64)[order],
        )


@dataclass
class IngestedRecording:
    """What one recording contributed (arrays per role; see ``schemas/ingested.json``)."""

    recording_id: str
    source: str
    sha256: str
    format: str
    messages_read: int
    messages_used: int
    start_ns: int | None
    end_ns: int | None
    world_frame: str
    time_sources: dict[str, dict[str, str]]
    positions: dict[str, dict[str, Any]]
    joints: dict[str, Any] | None
    events: list[tuple[str, float, str, str]]
    accounting: list[tuple[str, str, str, str, int]]
    gaps: list[tuple[str, float, float, int]]


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    files = [path] if path.is_file() else sorted(p for p in path.iterdir() if p.is_file())
    for f in files:
        with open(f, "rb") as fh:
            while block := fh.read(1 << 20):
                h.update(block)
    return h.hexdigest()


def ingest_file(path: Path, topic_map: TopicMap, recording_id: str | None = None) -> IngestedRecording:
    """Read one recording in a single streaming pass and resolve its roles into ``world_frame``."""
    path = Path(path)
    try:
        rec = Recording(path)
    except RecordingError as exc:
        raise IngestError(str(exc)) from exc
    role_topics: dict[str, list[RoleSpec]] = {}
    for spec in topic_map.roles.values():
        role_topics.setdefault(spec.topic, []).append(spec)
    outcome: list[str] = []  # per message: "used:<role>" or "skip:<reason>"
    topic_of: list[tuple[str, str]] = []
    log_times: list[int] = []
    edges: dict[str, _Edge] = {}
    raw_pos: dict[str, list[tuple[int, int, int, str, tuple[float, ...], tuple[float, ...] | None]]] = {}
    joints: list[tuple[int, int, int, list[str], list[float], list[float] | None]] = []
    events: list[tuple[int, int, int, str, str]] = []
    seen_topics: dict[str, str] = {}
    try:
        for i, m in enumerate(rec.messages()):
            topic_of.append((m.topic, m.msgtype))
            log_times.append(m.log_ns)
            if m.topic not in seen_topics:
                seen_topics[m.topic] = m.msgtype
            specs = role_topics.get(m.topic, [])
            is_tf = m.msgtype in TF_TYPES
            if not is_tf and not specs:
                outcome.append("skip:topic not in the topic map")
                continue
            fast = fastmsg.decode(m.encoding, m.msgtype, m.data) if m.data is not None else None
            if fast is None and m.msg is None:
                outcome.append(f"skip:undecodable ({m.skip_reason})")
                continue
            if is_tf:
                for parent, child, st, xyz, quat in fast if fast is not None else _tf_records(m.msg):
                    if child[:1] == "/" or parent[:1] == "/":
                        child, parent = child.lstrip("/"), parent.lstrip("/")
                    edge = edges.get(child)
                    if edge is None:
                        edge = edges[child] = _Edge(parent, m.topic.endswith("tf_static"))
                    elif edge.parent != parent:
                        raise IngestError(f"{path}: TF frame '{child}' has two parents, '{edge.parent}' and '{parent}'")
                    edge.times.append(st)
                    edge.t.append(xyz)
                    edge.q.append(quat if quat is not None else (0.0, 0.0, 0.0, 1.0))
                    edge.msg_index.append(i)
                outcome.append("tf")
                continue
            spec = specs[0]
            if spec.role == "release":
                header = getattr(m.msg, "header", None) if not isinstance(m.msg, dict) else m.msg.get("header")
                st = stamp_ns(_get(header, "stamp")) if header is not None else 0
                events.append((i, st, m.log_ns, m.topic, m.msgtype))
                outcome.append("used:release")
            elif spec.role == "joints":
                if not m.msgtype.endswith("JointState"):
                    raise IngestError(f"{path}: topic {m.topic} of role joints has type {m.msgtype}, not JointState")
                names = [str(n) for n in _get(m.msg, "name")]
                pos = [float(v) for v in _get(m.msg, "position")]
                vel_raw = list(_get(m.msg, "velocity"))
                vel = [float(v) for v in vel_raw] if len(vel_raw) == len(pos) else None
                st = stamp_ns(_get(_get(m.msg, "header"), "stamp"))
                joints.append((i, st, m.log_ns, names, pos, vel))
                outcome.append("used:joints")
            else:
                if m.msgtype not in POSITION_TYPES:
                    raise IngestError(
                        f"{path}: topic {m.topic} of role {spec.role} has type {m.msgtype}, which carries no "
                        f"position (accepted: {', '.join(t.rsplit('/', 1)[-1] for t in POSITION_TYPES)}, TFMessage)"
                    )
                if fast is not None:
                    frame, _, st, xyz, quat = fast[0]
                    frame = frame.lstrip("/")
                else:
                    frame, xyz, quat = _position_of(m.msgtype, m.msg)
                    st = stamp_ns(_get(_get(m.msg, "header"), "stamp"))
                raw_pos.setdefault(spec.role, []).append((i, st, m.log_ns, frame, xyz, quat))
                outcome.append(f"used:{spec.role}")
    except RecordingError as exc:
        raise IngestError(str(exc)) from exc
    if rec.truncated:
        raise IngestError(f"{path}: the file is truncated or corrupt ({rec.truncated})")
    for topic, specs in role_topics.items():
        if topic not in seen_topics:
            have = ", ".join(sorted(seen_topics)) or "none"
            raise IngestError(f"{path}: topic {topic} of role {specs[0].role} is not in the file (topics: {have})")

    used_tf: set[int] = set()
    world = topic_map.world_frame

    def chain(
        frame: str, at: NDArray[np.int64], child: str | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        """World <- frame at stamps ``at`` (``child``: the frame below it, for messages); marks TF used."""
        t = np.zeros((len(at), 3))
        q = np.tile([0.0, 0.0, 0.0, 1.0], (len(at), 1))
        valid = np.ones(len(at), dtype=bool)
        seen = [child, frame] if child else [frame]
        while frame != world:
            if frame not in edges:
                raise IngestError(
                    f"{path}: TF frame '{seen[0]}' never connects to world frame '{world}' "
                    f"(its chain {' -> '.join(seen)} ends at '{frame}')"
                )
            e = edges[frame]
            times, et, eq, idx = e.arrays()
            if e.static:
                pt, pq, ok = et[-1:].repeat(len(at), 0), eq[-1:].repeat(len(at), 0), np.ones(len(at), bool)
                used_tf.add(int(idx[-1]))
            else:
                pt, pq, ok = tf.interpolate(times, et, eq, at)
                used_tf.update(int(v) for v in np.unique(idx[np.clip(np.searchsorted(times, at), 0, len(idx) - 1)]))
            t, q = tf.compose(pt, pq, t, q)
            valid &= ok
            frame = e.parent
            if frame in seen:
                raise IngestError(f"{path}: TF tree has a cycle through '{frame}'")
            seen.append(frame)
        return t, q, valid

    positions: dict[str, dict[str, Any]] = {}
    time_sources: dict[str, dict[str, str]] = {}
    dropped: dict[int, str] = {}
    for role in POSITION_ROLES:
        rspec = topic_map.roles.get(role)
        if rspec is None:
            continue
        if rspec.topic in edges_topics(seen_topics):
            rchild = rspec.child_frame
            if rchild is None:
                raise IngestError(f"{path}: role {role} reads TF topic {rspec.topic} but names no child_frame")
            if rchild not in edges:
                frames = ", ".join(sorted(edges)) or "none"
                raise IngestError(
                    f"{path}: TF child frame '{rchild}' of role {role} is not in the file (frames: {frames})"
                )
            stamps, et, eq, msg_idx = edges[rchild].arrays()
            if edges[rchild].static:
                # A static frame moves with its nearest moving ancestor: sample it at that one's stamps.
                used_tf.update(int(v) for v in msg_idx)
                anc = edges[rchild].parent
                while anc in edges and edges[anc].static:
                    anc = edges[anc].parent
                if anc in edges:
                    stamps, _, _, msg_idx = edges[anc].arrays()
                    et, eq = np.repeat(et[-1:], len(stamps), 0), np.repeat(eq[-1:], len(stamps), 0)
            pt, pq, ok = chain(edges[rchild].parent, stamps, rchild)
            wt, wq_tf = tf.compose(pt, pq, et, eq)
            wq: NDArray[np.float64] | None = wq_tf
            log = np.asarray(log_times, dtype=np.int64)[msg_idx]
            used_tf.update(int(v) for v in msg_idx[ok])
        else:
            rows = raw_pos.get(role, [])
            msg_idx = np.asarray([r[0] for r in rows], dtype=np.int64)
            stamps = np.asarray([r[1] for r in rows], dtype=np.int64)
            log = np.asarray([r[2] for r in rows], dtype=np.int64)
            pxyz = np.asarray([r[4] for r in rows], dtype=np.float64).reshape(-1, 3)
            has_q = bool(rows) and rows[0][5] is not None
            pquat = np.asarray([r[5] for r in rows], dtype=np.float64).reshape(-1, 4) if has_q else None
            wt = pxyz.copy()
            wq = tf.normalize(pquat) if pquat is not None else None
            ok = np.ones(len(rows), dtype=bool)
            for pframe in sorted({r[3] for r in rows}):
                if pframe in ("", world):
                    continue
                sel = np.asarray([r[3] == pframe for r in rows])
                ct, cq, cok = chain(pframe, stamps[sel])
                wt[sel] = ct + tf.rotate(cq, pxyz[sel])
                if wq is not None:
                    wq[sel] = tf.normalize(tf.quat_multiply(cq, wq[sel]))
                ok[sel] &= cok
        for k in msg_idx[~ok]:
            dropped[int(k)] = "TF chain to the world frame not available at the stamp"
        source, reason = rspec.time or "header", "asked for" if rspec.time else "default"
        if source == "header" and len(stamps) and np.all(stamps == 0):
            source, reason = "log", "all header stamps are zero"
        t_ns = (log if source == "log" else stamps)[ok]
        order = np.argsort(t_ns, kind="stable")
        keep_idx = msg_idx[ok][order]
        t_sorted = t_ns[order]
        dup = np.zeros(len(t_sorted), dtype=bool)
        dup[1:] = np.diff(t_sorted) == 0
        for k in keep_idx[dup]:
            dropped[int(k)] = f"duplicate {source} time stamp for role {role}"
        sel = order[~dup]
        positions[role] = {
            "t_s": t_sorted[~dup] / 1e9,
            "stamp_ns": stamps[ok][sel],
            "log_ns": log[ok][sel],
            "position": np.asarray(wt)[ok][sel],
            "orientation": None if wq is None else np.asarray(wq)[ok][sel],
        }
        time_sources[role] = {"source": source, "reason": reason}

    joint_table = None
    if joints:
        jst = np.asarray([j[1] for j in joints], dtype=np.int64)
        lg = np.asarray([j[2] for j in joints], dtype=np.int64)
        spec = topic_map.roles["joints"]
        source, reason = spec.time or "header", "asked for" if spec.time else "default"
        if source == "header" and np.all(jst == 0):
            source, reason = "log", "all header stamps are zero"
        t_ns = lg if source == "log" else jst
        order = np.argsort(t_ns, kind="stable")
        joint_table = {
            "t_s": (t_ns[order] / 1e9).tolist(),
            "stamp_ns": jst[order].tolist(),
            "log_ns": lg[order].tolist(),
            "names": [joints[k][3] for k in order],
            "position": [joints[k][4] for k in order],
            "velocity": [joints[k][5] for k in order],
        }
        time_sources["joints"] = {"source": source, "reason": reason}
    event_rows = []
    if events:
        spec = topic_map.roles["release"]
        est = np.asarray([e[1] for e in events], dtype=np.int64)
        use_log = spec.time == "log" or bool(np.all(est == 0))
        time_sources["release"] = {
            "source": "log" if use_log else "header",
            "reason": "asked for" if spec.time else ("all header stamps are zero" if use_log else "default"),
        }
        event_rows = [("release", (e[2] if use_log else e[1]) / 1e9, e[3], e[4]) for e in events]

    # Final accounting: every message read is used or skipped with a reason.
    counts: Counter[tuple[str, str, str, str]] = Counter()
    for i, out in enumerate(outcome):
        topic, msgtype = topic_of[i]
        if i in dropped:
            counts[(topic, msgtype, "skipped", dropped[i])] += 1
        elif out == "tf":
            if i in used_tf:
                counts[(topic, msgtype, "used", "tf")] += 1
            else:
                counts[(topic, msgtype, "skipped", "TF transforms of frames no role needs")] += 1
        elif out.startswith("used:"):
            counts[(topic, msgtype, "used", out[5:])] += 1
        else:
            counts[(topic, msgtype, "skipped", out[5:])] += 1
    used = sum(n for (_, _, o, _), n in counts.items() if o == "used")
    gaps = [g for role, cols in positions.items() for g in find_gaps(role, cols["t_s"])]
    return IngestedRecording(
        recording_id=recording_id or path.stem,
        source=str(path),
        sha256=sha256_of(path),
        format=rec.format,
        messages_read=len(outcome),
        messages_used=used,
        start_ns=int(min(log_times)) if log_times else None,
        end_ns=int(max(log_times)) if log_times else None,
        world_frame=world,
        time_sources=time_sources,
        positions=positions,
        joints=joint_table,
        events=event_rows,
        accounting=[(t, mt, o, r, n) for (t, mt, o, r), n in sorted(counts.items())],
        gaps=gaps,
    )


def edges_topics(seen: dict[str, str]) -> set[str]:
    return {t for t, mt in seen.items() if mt in TF_TYPES}


def find_gaps(role: str, t_s: NDArray[np.float64], factor: float = 1.5) -> list[tuple[str, float, float, int]]:
    """Gaps longer than ``factor`` nominal (median) sample periods: ``(role, start_s, end_s, missing)``."""
    if len(t_s) < 3:
        return []
    dt = np.diff(t_s)
    nominal = float(np.median(dt))
    if nominal <= 0:
        return []
    idx = np.nonzero(dt > factor * nominal)[0]
    return [(role, float(t_s[i]), float(t_s[i + 1]), round(float(dt[i]) / nominal) - 1) for i in idx]


def _lists(a: NDArray[np.float64] | None, n: int, width: int) -> pa.Array:
    if a is None:
        return pa.nulls(n, pa.list_(pa.float64()))
    return pa.FixedSizeListArray.from_arrays(np.ascontiguousarray(a, dtype=np.float64).ravel(), width).cast(
        pa.list_(pa.float64())
    )


def write_ingested(out: Path, recs: list[IngestedRecording]) -> Path:
    """Write the tables of ``schemas/ingested.json`` for ``recs`` into folder ``out`` (atomically)."""
    recordings = make_table(
        SCHEMA,
        "recordings",
        {
            "recording_id": [r.recording_id for r in recs],
            "source": [r.source for r in recs],
            "sha256": [r.sha256 for r in recs],
            "format": [r.format for r in recs],
            "messages_read": [r.messages_read for r in recs],
            "messages_used": [r.messages_used for r in recs],
            "start_s": [None if r.start_ns is None else r.start_ns / 1e9 for r in recs],
            "end_s": [None if r.end_ns is None else r.end_ns / 1e9 for r in recs],
            "world_frame": [r.world_frame for r in recs],
            "time_sources": [json.dumps(r.time_sources) for r in recs],
        },
    )
    pos_parts = []
    for r in recs:
        for role, cols in r.positions.items():
            n = len(cols["t_s"])
            pos_parts.append(
                make_table(
                    SCHEMA,
                    "positions",
                    {
                        "recording_id": [r.recording_id] * n,
                        "role": [role] * n,
                        "t_s": cols["t_s"],
                        "stamp_ns": cols["stamp_ns"],
                        "log_ns": cols["log_ns"],
                        "position": _lists(cols["position"], n, 3),
                        "orientation": _lists(cols["orientation"], n, 4),
                    },
                )
            )
    empty_pos: dict[str, list[Any]] = {c: [] for c in ("recording_id", "role", "t_s", "stamp_ns", "log_ns")}
    empty_pos |= {"position": [], "orientation": []}
    positions = pa.concat_tables(pos_parts) if pos_parts else make_table(SCHEMA, "positions", empty_pos)
    jcols: dict[str, list[Any]] = {k: [] for k in ("recording_id", "t_s", "stamp_ns", "log_ns", "names", "position",
                                                   "velocity")}  # fmt: skip
    for r in recs:
        if r.joints:
            jcols["recording_id"] += [r.recording_id] * len(r.joints["t_s"])
            for k in ("t_s", "stamp_ns", "log_ns", "names", "position", "velocity"):
                jcols[k] += r.joints[k]
    ev = [(r.recording_id, *e) for r in recs for e in r.events]
    acc = [(r.recording_id, *a) for r in recs for a in r.accounting]
    gaps = [(r.recording_id, *g) for r in recs for g in r.gaps]

    def columns_of(rows: list[tuple[Any, ...]], names: list[str]) -> dict[str, list[Any]]:
        return {n: [row[i] for row in rows] for i, n in enumerate(names)}

    tables = {
        "recordings": recordings,
        "positions": positions,
        "joints": make_table(SCHEMA, "joints", jcols),
        "events": make_table(SCHEMA, "events", columns_of(ev, ["recording_id", "role", "t_s", "topic", "msgtype"])),
        "accounting": make_table(
            SCHEMA, "accounting", columns_of(acc, ["recording_id", "topic", "msgtype", "outcome", "reason", "count"])
        ),
        "gaps": make_table(SCHEMA, "gaps", columns_of(gaps, ["recording_id", "role", "start_s", "end_s", "missing"])),
    }
    report = ingest_report(recs)
    return write_dataset(out, SCHEMA, tables, {"report.md": report})


def ingest_report(recs: list[IngestedRecording]) -> str:
    """Markdown: per recording, messages read/used/skipped by reason, time sources, gaps."""
    lines = ["# Ingest report", ""]
    for r in recs:
        lines += [
            f"## {r.recording_id}",
            "",
            f"- source: `{r.source}` ({r.format}, sha256 {r.sha256[:16]}…)",
            f"- messages read {r.messages_read}, used {r.messages_used}, skipped {r.messages_read - r.messages_used}",
        ]
        for role, ts in r.time_sources.items():
            n = len(r.positions[role]["t_s"]) if role in r.positions else None
            count = f", {n} samples" if n is not None else ""
            lines.append(f"- {role}: time from {ts['source']} stamps ({ts['reason']}){count}")
        role_gaps = Counter(g[0] for g in r.gaps)
        for role, n in sorted(role_gaps.items()):
            missing = sum(g[3] for g in r.gaps if g[0] == role)
            lines.append(f"- {role}: {n} gap(s), {missing} sample(s) missing at the nominal rate (kept as gaps)")
        lines += ["", "| topic | type | outcome | reason | messages |", "|---|---|---|---|---|"]
        lines += [f"| {t} | {mt} | {o} | {why} | {n} |" for t, mt, o, why, n in r.accounting]
        lines.append("")
    return "\n".join(lines)


def collect_inputs(inputs: list[Path]) -> list[Path]:
    """Recordings among the inputs: files, ROS 2 bag folders, and the recordings inside other folders."""
    out: list[Path] = []
    for p in inputs:
        if p.is_dir() and not (p / "metadata.yaml").is_file():
            found = sorted(q for q in p.rglob("*") if q.is_file() and q.suffix in (".mcap", ".bag"))
            found += sorted(q.parent for q in p.rglob("metadata.yaml"))
            if not found:
                raise IngestError(f"{p}: no recordings (.mcap, .bag or ROS 2 bag folders) inside")
            out += found
        else:
            out.append(p)
    return out


def _unique_ids(paths: list[Path]) -> list[str]:
    """File stems, or whole names where stems collide (``a.mcap`` beside ``a.bag``), made unique."""
    stems = Counter(p.stem for p in paths)
    ids: list[str] = []
    for p in paths:
        base = p.stem if stems[p.stem] == 1 else p.name
        name, k = base, 1
        while name in ids:
            k += 1
            name = f"{base}_{k}"
        ids.append(name)
    return ids


def _work(args: tuple[Path, dict[str, Any], str]) -> IngestedRecording | str:
    path, map_dict, rid = args
    try:
        return ingest_file(path, TopicMap.from_dict(map_dict), rid)
    except PipelineError as exc:
        return str(exc)


def run(
    inputs: list[Path],
    topic_map: TopicMap,
    out: Path,
    keep_going: bool = False,
    workers: int | None = None,
    progress: Callable[[Any, str, int], Any] | None = None,
) -> tuple[list[IngestedRecording], list[str]]:
    """Ingest every recording (in parallel across cores) and write one folder; returns (done, errors)."""
    paths = collect_inputs(inputs)
    ids = _unique_ids(paths)
    jobs = [(p, topic_map.to_dict(), rid) for p, rid in zip(paths, ids, strict=True)]
    n = workers or min(len(jobs), os.cpu_count() or 1)
    if n > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=n) as pool:
            it = pool.map(_work, jobs)
            results = list(progress(it, "ingest", len(jobs)) if progress else it)
    else:
        results = [_work(j) for j in (progress(jobs, "ingest", len(jobs)) if progress else jobs)]
    errors = [r for r in results if isinstance(r, str)]
    done = [r for r in results if not isinstance(r, str)]
    if errors and not keep_going:
        raise IngestError(errors[0] + (f" (and {len(errors) - 1} more failed)" if len(errors) > 1 else ""))
    if not done:
        raise IngestError(f"no recording could be ingested: {errors[0] if errors else 'no inputs'}")
    write_ingested(out, done)
    return done, errors
