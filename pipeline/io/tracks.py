"""Reading one recording into tracks: the roles of a topic map resolved into the world frame.

One streaming pass over the messages (:class:`~pipeline.io.ros.recording.Recording`) collects the TF
tree and the raw samples of every role; then each position role is resolved into ``world_frame``
through the :class:`~pipeline.core.tf_buffer.TfBuffer`, its time taken by one time-source policy
(:func:`choose_time`), and every message read is accounted for (:class:`Accounting`): used, or
skipped with its reason.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from pipeline.core import transforms as tf
from pipeline.core.tf_buffer import TfBuffer, TfError
from pipeline.errors import PipelineError
from pipeline.io.card import sha256_of
from pipeline.io.mocap import MOCAP_SUFFIXES, MocapError, MocapTake, detect_mocap, read_mocap, to_rep103
from pipeline.io.ros import bulk, fastmsg
from pipeline.io.ros.bulk import RawBlock
from pipeline.io.ros.messages import (
    JOINT_TYPES,
    POSITION_TYPES,
    TF_TYPES,
    header_stamp,
    joint_state,
    position_of,
    tf_records,
)
from pipeline.io.ros.recording import RawMessage, Recording, RecordingError
from pipeline.io.topic_map import POSITION_ROLES, RoleSpec, TopicMap

__all__ = ["Accounting", "IngestedRecording", "TrackError", "choose_time", "find_gaps", "read_recording"]


CHAIN_GAP = "TF chain to the world frame not available at the stamp"
POSITION_REFUSED = f"position not finite or beyond {tf.MAX_DISTANCE_M:g} m, or orientation not a unit quaternion"
TRANSFORM_REFUSED = f"transforms not finite or beyond {tf.MAX_DISTANCE_M:g} m, or not rotations (unit quaternions)"
MAX_JOINTS = 1000
"""Joints one JointState may name: a humanoid with hands has about a hundred."""
TOO_MANY_JOINTS = f"more than {MAX_JOINTS} joints in one message (no robot has)"


class TrackError(PipelineError, ValueError):
    """A recording whose roles cannot be read."""


class AccountRow(NamedTuple):
    """One line of a recording's accounting: every message (or motion-capture sample) read is used by a
    role or skipped with a reason, counted per source (a tuple, so that it unpacks and compares as one)."""

    source: str
    """The topic (a motion-capture export: the marker, segment or analog channel)."""
    kind: str
    """Its message type (or ``marker``, ``segment``, ``c3d analog``, ...)."""
    outcome: str
    """``used`` or ``skipped``."""
    reason: str
    """The role it was used for, or why it was skipped."""
    n: int
    """How many messages (samples)."""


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
    accounting: list[AccountRow]
    gaps: list[tuple[str, float, float, int]]
    cut: str | None = None
    """Where the file is cut short or damaged (its messages before that were read), or None."""


@dataclass
class Accounting:
    """Per message read: its topic and type, and what became of it (``used:<role>``, ``tf`` or
    ``skip:<reason>``); a message used at first can still be dropped later with a reason."""

    topics: list[tuple[str, str]] = field(default_factory=list)
    outcome: list[str] = field(default_factory=list)
    dropped: dict[int, str] = field(default_factory=dict)

    def add(self, topic: str, msgtype: str, outcome: str) -> None:
        self.topics.append((topic, msgtype))
        self.outcome.append(outcome)

    def drop(self, indices: NDArray[np.int64], reason: str) -> None:
        for k in indices:
            self.dropped[int(k)] = reason

    def rows(self, tf_used: set[int]) -> list[AccountRow]:
        """Every topic and outcome with its count, sorted."""
        out = np.asarray(self.outcome, dtype=object)
        is_tf = out == "tf"
        used = np.zeros(len(out), dtype=bool)
        used[np.fromiter(tf_used, dtype=np.int64, count=len(tf_used))] = True
        out[is_tf & used] = "used:tf"
        out[is_tf & ~used] = "skip:TF transforms of frames no role needs"
        for i, reason in self.dropped.items():
            out[i] = "skip:" + reason
        counts = Counter(zip(self.topics, out.tolist(), strict=True))
        # outcomes are "used:<role>" or "skip:<reason>" strings inside this pass: numpy arrays of them are
        # what the bulk decoders fill a block's worth of messages at once with
        return sorted(
            AccountRow(t, mt, "used" if o.startswith("used:") else "skipped", o[5:], n)
            for ((t, mt), o), n in counts.items()
        )


def choose_time(
    stamps: NDArray[np.int64], log: NDArray[np.int64], spec: RoleSpec
) -> tuple[NDArray[np.int64], str, str]:
    """The time of a role's samples, ns, with its source and why: header stamps unless the map asks for
    log times (``time = "log"``) or every stamp is zero."""
    source, reason = spec.time or "header", "asked for" if spec.time else "default"
    if source == "header" and len(stamps) and np.all(stamps == 0):
        source, reason = "log", "all header stamps are zero"
    return (log if source == "log" else stamps), source, reason


class _Pass:
    """The state of the streaming pass over one recording."""

    def __init__(self, path: Path, topic_map: TopicMap) -> None:
        self.path = path
        self.topic_map = topic_map
        self.by_topic: dict[str, list[RoleSpec]] = {}
        for spec in topic_map.roles.values():
            if spec.joint is None:  # a release by a joint's opening comes from the [joints] log
                self.by_topic.setdefault(spec.topic, []).append(spec)
        self.acc = Accounting()
        self.log_ns: list[int] = []
        self.tf = TfBuffer(topic_map.world_frame)
        self.raw: dict[str, list[tuple[int, int, int, str, tuple[float, ...], tuple[float, ...] | None]]] = {}
        self.raw_bulk: dict[str, list[tuple[Any, Any, str, Any, Any]]] = {}
        """Samples of position roles decoded in bulk: message indices, stamps, frame, positions, quaternions."""
        self.joints: list[tuple[int, int, int, list[str], list[float], list[float] | None]] = []
        self.events: list[tuple[int, int, int, str, str]] = []
        self.seen: dict[str, str] = {}

    def take(self, i: int, m: RawMessage) -> None:
        if not 0 <= m.log_ns < 2**63:  # a damaged record: no time this pipeline can place
            self.log_ns.append(0)
            self.acc.add(m.topic, m.msgtype, "skip:log time out of range")
            return
        self.log_ns.append(m.log_ns)
        self.acc.add(m.topic, m.msgtype, self._use(i, m))

    def _use(self, i: int, m: RawMessage) -> str:
        """Take message ``i`` into the pass; what became of it (``used:<role>``, ``tf`` or ``skip:<reason>``)."""
        self.seen.setdefault(m.topic, m.msgtype)
        specs = self.by_topic.get(m.topic, [])
        is_tf = m.msgtype in TF_TYPES
        if not is_tf and not specs:
            return "skip:topic not in the topic map"
        fast = fastmsg.decode(m.encoding, m.msgtype, m.data) if m.data is not None else None
        if fast is None and m.msg is None:
            return f"skip:undecodable ({m.skip_reason})"
        if is_tf:
            static = m.topic.endswith("tf_static")
            for parent, child, st, xyz, quat in fast if fast is not None else tf_records(m.msg):
                self.tf.add(parent, child, st, xyz, quat, static, i)
            return "tf"
        outcome = self._role_sample(i, m, specs[0], fast)
        return outcome if outcome.startswith("skip:") else f"used:{outcome}"

    def take_block(self, block: RawBlock) -> None:
        """Take every message of a bulk read: the fixed layouts of TF and position topics decoded at once
        (:func:`~pipeline.io.ros.bulk.decode_group`), every other message as :meth:`take` would."""
        n = len(block.channel)
        self.log_ns = block.log_ns.tolist()
        outcome = np.empty(n, dtype=object)
        by_channel = np.argsort(block.channel, kind="stable")  # each channel's messages, in message order
        bounds = np.searchsorted(block.channel[by_channel], np.arange(len(block.channels) + 1))
        present = [c for c in range(len(block.channels)) if bounds[c + 1] > bounds[c]]
        leftover: list[NDArray[np.int64]] = []
        for c in sorted(present, key=lambda c: by_channel[bounds[c]]):  # topics in the order they first appear
            topic, msgtype, encoding = block.channels[c]
            idx = by_channel[bounds[c] : bounds[c + 1]]
            self.seen.setdefault(topic, msgtype)
            specs = self.by_topic.get(topic, [])
            is_tf = msgtype in TF_TYPES
            if not is_tf and not specs:
                outcome[idx] = "skip:topic not in the topic map"
                continue
            role = None if is_tf else specs[0].role
            if role == "joints" and msgtype == bulk.JOINT_STATE:
                joint_groups, rest = bulk.decode_joint_group(encoding, block.buf, block.start[idx], block.length[idx])
                for dj in joint_groups:
                    rows = idx[dj.rows]
                    if len(dj.layout.names) > MAX_JOINTS:
                        outcome[rows] = f"skip:{TOO_MANY_JOINTS}"
                        continue
                    names = list(dj.layout.names)
                    vel = dj.velocity.tolist() if dj.velocity is not None else [None] * len(rows)
                    self.joints.extend(zip(rows.tolist(), dj.stamp_ns.tolist(), block.log_ns[rows].tolist(),
                                           [names] * len(rows), dj.position.tolist(), vel, strict=True))  # fmt: skip
                    outcome[rows] = "used:joints"
                leftover.append(idx[rest])
                continue
            if role in ("release", "joints") or (role is not None and msgtype not in POSITION_TYPES):
                leftover.append(idx)
                continue
            groups, rest = bulk.decode_group(encoding, msgtype, block.buf, block.start[idx], block.length[idx])
            for d in groups:
                rows = idx[d.rows]
                if role is None:
                    for j, (parent, child) in enumerate(d.layout.names):
                        v = d.values[j]
                        self.tf.add_many(
                            parent, child, d.stamp_ns[j], v[:, :3], v[:, 3:], topic.endswith("tf_static"), rows
                        )
                    outcome[rows] = "tf"
                else:
                    v = d.values[0]
                    quat = v[:, 3:] if v.shape[1] == 7 else None
                    self.raw_bulk.setdefault(role, []).append(
                        (rows, d.stamp_ns[0], d.layout.names[0][0].lstrip("/"), v[:, :3], quat)
                    )
                    outcome[rows] = f"used:{role}"
            leftover.append(idx[rest])
        pairs = [(t, mt) for t, mt, _ in block.channels]
        self.acc.topics = [pairs[c] for c in block.channel.tolist()]
        self.acc.outcome = outcome.tolist()
        for i in np.sort(np.concatenate(leftover)) if leftover else []:
            c = int(block.channel[i])
            topic, msgtype, encoding = block.channels[c]
            fn, why = block.decoders[c]
            m = RawMessage(topic, msgtype, encoding, int(block.log_ns[i]), block.payload(int(i)), fn, why)
            self.acc.outcome[int(i)] = self._use(int(i), m)

    def _role_sample(self, i: int, m: RawMessage, spec: RoleSpec, fast: list[fastmsg.Record] | None) -> str:
        if spec.role == "release":
            self.events.append((i, header_stamp(m.msg), m.log_ns, m.topic, m.msgtype))
        elif spec.role == "joints":
            if m.msgtype not in JOINT_TYPES:
                raise TrackError(
                    f"{self.path}: topic {m.topic} of role joints has type {m.msgtype}, not JointState or "
                    "JointTrajectoryControllerState"
                )
            try:
                st, names, pos, vel = joint_state(m.msg, m.msgtype)
            except (AttributeError, KeyError, TypeError, ValueError) as exc:
                return f"skip:malformed joint message ({str(exc)[:60]})"
            if len(names) != len(pos):
                return "skip:joint names and positions of different lengths"
            if len(names) > MAX_JOINTS:
                return f"skip:{TOO_MANY_JOINTS}"
            self.joints.append((i, st, m.log_ns, names, pos, vel))
        else:
            if m.msgtype not in POSITION_TYPES:
                raise TrackError(
                    f"{self.path}: topic {m.topic} of role {spec.role} has type {m.msgtype}, which carries no "
                    f"position (accepted: {', '.join(t.rsplit('/', 1)[-1] for t in POSITION_TYPES)}, TFMessage)"
                )
            frame, _, st, xyz, quat = fast[0] if fast is not None else position_of(m.msgtype, m.msg)
            self.raw.setdefault(spec.role, []).append((i, st, m.log_ns, frame.lstrip("/"), xyz, quat))
        return spec.role

    def check_topics(self) -> None:
        for topic, specs in self.by_topic.items():
            if topic not in self.seen:
                have = ", ".join(sorted(self.seen)) or "none"
                raise TrackError(
                    f"{self.path}: topic {topic} of role {specs[0].role} is not in the file (topics: {have})"
                )
            if any(s.role == "joints" for s in specs) and self.seen[topic] in TF_TYPES:
                raise TrackError(
                    f"{self.path}: topic {topic} of role joints has type {self.seen[topic]}, not JointState"
                )

    # ------------------------------------------------------------------------------------ resolving

    def role_in_world(
        self, spec: RoleSpec
    ) -> tuple[
        NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], NDArray[np.float64] | None, NDArray[np.bool_]
    ]:
        """Message indices, stamps, world positions, world orientations (or None) and validity of a role;
        the samples it cannot use are counted as skipped with the reason."""
        if self.seen.get(spec.topic) in TF_TYPES:
            if spec.child_frame is None:
                raise TrackError(f"{self.path}: role {spec.role} reads TF topic {spec.topic} but names no child_frame")
            if spec.child_frame not in self.tf:
                frames = ", ".join(self.tf.frames()) or "none"
                raise TrackError(
                    f"{self.path}: TF child frame '{spec.child_frame}' of role {spec.role} is not in the file "
                    f"(frames: {frames})"
                )
            stamps, tt, tq, idx, ok = self.tf.track(spec.child_frame)
            self.acc.drop(idx[~ok], CHAIN_GAP)
            return idx, stamps, tt, tq, ok
        idx, stamps, frame_of, pxyz, raw_q = self._role_samples(spec.role)
        wq = tf.normalize(raw_q) if raw_q is not None else None
        wt = pxyz.copy()
        good = tf.valid_position(pxyz) & (tf.valid_rotation(raw_q) if raw_q is not None else True)
        self.acc.drop(idx[~good], POSITION_REFUSED)
        ok = good.copy()
        for pframe in sorted(set(frame_of.tolist())):
            if pframe in ("", self.tf.world):
                continue
            sel = (frame_of == pframe) & good
            if not sel.any():
                continue
            ct, cq, cok = self.tf.chain(pframe, stamps[sel])
            wt[sel] = ct + tf.rotate(cq, pxyz[sel])
            if wq is not None:
                wq[sel] = tf.normalize(tf.quat_multiply(cq, wq[sel]))
            ok[sel] &= cok
        self.acc.drop(idx[good & ~ok], CHAIN_GAP)
        return idx, stamps, wt, wq, ok

    def _role_samples(
        self, role: str
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[Any], NDArray[np.float64], NDArray[np.float64] | None]:
        """The raw samples of a position role, read one by one or in bulk, in message order: indices,
        stamps, frame names, positions ``(k, 3)`` and quaternions ``(k, 4)`` (None: the type has none)."""
        rows = self.raw.get(role, [])
        blocks = self.raw_bulk.get(role, [])

        def column(r: int, b: int, dtype: Any, width: int = 0) -> Any:
            """Field ``r`` of the one-by-one samples, then field ``b`` of the bulk blocks."""
            one = np.asarray([row[r] for row in rows], dtype=dtype)
            return np.concatenate([one.reshape(-1, width) if width else one, *(blk[b] for blk in blocks)])

        idx, stamps, pxyz = column(0, 0, np.int64), column(1, 1, np.int64), column(4, 3, np.float64, 3)
        frames = np.concatenate([np.asarray([r[3] for r in rows], dtype=object),
                                 *(np.full(len(b[0]), b[2], dtype=object) for b in blocks)])  # fmt: skip
        has_q = (bool(rows) and rows[0][5] is not None) or (bool(blocks) and blocks[0][4] is not None)
        # one topic per role, so one message type: all samples have a quaternion, or none has
        raw_q = column(5, 4, np.float64, 4) if has_q else None
        order = np.argsort(idx, kind="stable")
        return idx[order], stamps[order], frames[order], pxyz[order], None if raw_q is None else raw_q[order]

    def positions(self, spec: RoleSpec) -> tuple[dict[str, Any], dict[str, str]]:
        """The samples of a position role in world, sorted by time, duplicates dropped; and its time source."""
        idx, stamps, wt, wq, ok = self.role_in_world(spec)
        log = np.asarray(self.log_ns, dtype=np.int64)[idx]
        t_ns, source, reason = choose_time(stamps, log, spec)
        self._check_clock(spec, idx[ok], t_ns[ok], source)
        t_ok = t_ns[ok]
        order = np.argsort(t_ok, kind="stable")
        t_sorted = t_ok[order]
        dup = np.zeros(len(t_sorted), dtype=bool)
        dup[1:] = np.diff(t_sorted) == 0
        self.acc.drop(idx[ok][order][dup], f"duplicate {source} time stamp for role {spec.role}")
        sel = order[~dup]
        cols = {
            "t_s": t_sorted[~dup] / 1e9,
            "stamp_ns": stamps[ok][sel],
            "log_ns": log[ok][sel],
            "position": np.asarray(wt)[ok][sel],
            "orientation": None if wq is None else np.asarray(wq)[ok][sel],
        }
        return cols, {"source": source, "reason": reason}

    def _check_clock(self, spec: RoleSpec, idx: NDArray[np.int64], t_ns: NDArray[np.int64], source: str) -> None:
        """Refuse a role whose clock jumps back (two time bases mixed in one file); small reorderings
        (messages delivered out of order) are sorted."""
        if len(t_ns) < 3:
            return
        in_order = t_ns[np.argsort(idx, kind="stable")].astype(np.float64) / 1e9
        steps = np.diff(in_order)
        nominal = float(np.median(steps[steps > 0])) if np.any(steps > 0) else 0.0
        back = np.nonzero(steps < -max(0.5, 50 * nominal))[0]
        if back.size:
            k = int(back[0])
            raise TrackError(
                f"{self.path}: the {source} time of role {spec.role} jumps back by {-steps[k]:.3f} s at its sample "
                f"{k + 1}: two time bases in one file; split the recording there"
                + (', or read log times (time = "log" in the topic map)' if source == "header" else "")
            )

    def joint_table(self) -> tuple[dict[str, Any], dict[str, str]] | None:
        if not self.joints:
            return None
        self.joints.sort(key=lambda j: j[0])  # message order, however they were decoded
        st = np.asarray([j[1] for j in self.joints], dtype=np.int64)
        lg = np.asarray([j[2] for j in self.joints], dtype=np.int64)
        t_ns, source, reason = choose_time(st, lg, self.topic_map.roles["joints"])
        order = np.argsort(t_ns, kind="stable")
        cols = {
            "t_s": (t_ns[order] / 1e9).tolist(),
            "stamp_ns": st[order].tolist(),
            "log_ns": lg[order].tolist(),
            "names": [self.joints[k][3] for k in order],
            "position": [self.joints[k][4] for k in order],
            "velocity": [self.joints[k][5] for k in order],
        }
        return cols, {"source": source, "reason": reason}

    def event_rows(self) -> tuple[list[tuple[str, float, str, str]], dict[str, str] | None]:
        if not self.events:
            return [], None
        st = np.asarray([e[1] for e in self.events], dtype=np.int64)
        lg = np.asarray([e[2] for e in self.events], dtype=np.int64)
        t_ns, source, reason = choose_time(st, lg, self.topic_map.roles["release"])
        rows = [("release", int(t) / 1e9, e[3], e[4]) for t, e in zip(t_ns, self.events, strict=True)]
        return rows, {"source": source, "reason": reason}


def joint_openings(joints: dict[str, Any], name: str, topic: str, path: Path) -> list[tuple[str, float, str, str]]:
    """Release events where the gripper joint ``name`` opens: where it crosses half-way from the value it
    holds the ball at (its first) to the farthest it gets, going away from it."""
    t = np.asarray(joints["t_s"], dtype=np.float64)
    rows = [list(n) for n in joints["names"]]
    if not rows or not all(name in r for r in rows):
        known = ", ".join(rows[0][:12]) if rows else "none"
        raise TrackError(f"{path}: [release] joint {name!r} is not in every message of {topic} ({known})")
    q = np.array([float(p[r.index(name)]) for r, p in zip(rows, joints["position"], strict=True)])
    if q.size < 2 or not np.all(np.isfinite(q)):
        return []
    far = q[np.argmax(np.abs(q - q[0]))]
    mid = 0.5 * (q[0] + far)
    side = np.sign((q - mid) * (far - q[0]))  # +1 opened, -1 closed (holding)
    opens = np.nonzero((side[:-1] < 0) & (side[1:] >= 0))[0] + 1
    return [("release", float(t[k]), topic, f"sensor_msgs/msg/JointState: {name} opening") for k in opens]


def read_recording(
    path: Path, topic_map: TopicMap, recording_id: str | None = None, keep_partial: bool = False, bulk_read: bool = True
) -> IngestedRecording:
    """Read one recording in a single pass and resolve its roles into ``world_frame``.

    An intact, indexed MCAP file or ROS 1 bag is read in bulk (:mod:`pipeline.io.ros.bulk`; ``bulk_read=False``
    reads it message by message, as any other file, with the same result).

    A file cut short or damaged is refused, or with ``keep_partial`` read up to the damage (``cut``).
    Motion-capture exports (by content, or a mocap suffix: ``.c3d``, ``.bvh``, ``.amc``, ``.csv``, ``.trc``) go to
    :func:`read_take`."""
    path = Path(path)
    if path.is_file() and (detect_mocap(path) is not None or path.suffix.lower() in MOCAP_SUFFIXES):
        return read_take(path, topic_map, recording_id)
    if topic_map.is_mocap:
        raise TrackError(
            f"{path}: the topic map names markers or segments (a motion-capture export), but this is a ROS "
            "recording; map its roles to topics"
        )
    try:
        rec = Recording(path)
        state = _Pass(path, topic_map)
        block = bulk.read_raw(path, rec.format) if bulk_read else None
        if block is not None:
            state.take_block(block)
        else:
            for i, m in enumerate(rec.messages()):
                state.take(i, m)
    except (RecordingError, TfError) as exc:
        raise TrackError(str(exc) if str(exc).startswith(str(path)) else f"{path}: {exc}") from exc
    if rec.truncated and not keep_partial:
        raise TrackError(f"{path}: the file is truncated or corrupt ({rec.truncated}); --keep-going reads up to there")
    state.check_topics()
    positions: dict[str, dict[str, Any]] = {}
    time_sources: dict[str, dict[str, str]] = {}
    try:
        for role in POSITION_ROLES:
            if role in topic_map.roles:
                positions[role], time_sources[role] = state.positions(topic_map.roles[role])
    except TfError as exc:
        raise TrackError(f"{path}: {exc}") from exc
    joints = state.joint_table()
    if joints is not None:
        time_sources["joints"] = joints[1]
    events, ev_time = state.event_rows()
    release = topic_map.roles.get("release")
    if release is not None and release.joint is not None and joints is not None:
        events, ev_time = joint_openings(joints[0], release.joint, topic_map.roles["joints"].topic, path), joints[1]
    if ev_time is not None:
        time_sources["release"] = ev_time
    state.acc.drop(state.tf.refused(), TRANSFORM_REFUSED)
    accounting = state.acc.rows(state.tf.used)
    log = [t for t in state.log_ns if t > 0]
    return IngestedRecording(
        recording_id=recording_id or path.stem,
        source=str(path),
        sha256=sha256_of(path),
        format=rec.format,
        messages_read=len(state.acc.outcome),
        messages_used=sum(n for (_, _, o, _, n) in accounting if o == "used"),
        start_ns=int(min(log)) if log else None,
        end_ns=int(max(log)) if log else None,
        world_frame=topic_map.world_frame,
        time_sources=time_sources,
        positions=positions,
        joints=None if joints is None else joints[0],
        events=events,
        accounting=accounting,
        gaps=[g for role, cols in positions.items() for g in find_gaps(role, cols["t_s"])],
        cut=rec.truncated,
    )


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


def read_take(path: Path, topic_map: TopicMap, recording_id: str | None = None) -> IngestedRecording:
    """One motion-capture export: each position role is its segment, its marker, or the mean of its
    markers (a rigid body; invalid where any of them is), in REP 103 axes and metres; every sample of
    every point in the file is accounted for."""
    if not topic_map.is_mocap:
        raise TrackError(
            f'{path}: a motion-capture export: map its roles to markers or segments ([hand] segment = "rwrist" '
            'or marker = "RWRA"; `pipeline inspect --write-map` proposes them)'
        )
    try:
        take = read_mocap(path, topic_map.rate_hz, topic_map.scale, topic_map.max_residual)
    except MocapError as exc:
        raise TrackError(str(exc)) from exc
    up = topic_map.up or take.up
    n = len(take.t_s)
    t_ns = np.round(take.t_s * 1e9).astype(np.int64)
    positions: dict[str, dict[str, Any]] = {}
    time_sources: dict[str, dict[str, str]] = {}
    used: dict[str, tuple[str, NDArray[np.bool_]]] = {}
    for role in POSITION_ROLES:
        spec = topic_map.roles.get(role)
        if spec is None:
            continue
        names = [_point_name(take, p, role, path) for p in spec.points]
        xyz = np.mean([take.points[p] for p in names], axis=0)  # NaN where any marker is
        ok = np.all(np.isfinite(xyz), axis=1)
        for p in names:
            used[p] = (role, ok)
        positions[role] = {
            "t_s": take.t_s[ok],
            "stamp_ns": t_ns[ok],
            "log_ns": t_ns[ok],
            "position": to_rep103(xyz[ok], up),
            "orientation": None,
        }
        reason = "; ".join([f"{take.rate_hz:g} Hz ({take.rate_note})", take.units, *take.notes])
        time_sources[role] = {"source": "frames", "reason": reason}
    rows = _take_accounting(take, used)
    return IngestedRecording(
        recording_id=recording_id or path.stem,
        source=str(path),
        sha256=sha256_of(path),
        format=take.format,
        messages_read=sum(r[4] for r in rows),
        messages_used=sum(r[4] for r in rows if r[2] == "used"),
        start_ns=int(t_ns[0]) if n else None,
        end_ns=int(t_ns[-1]) if n else None,
        world_frame=topic_map.world_frame,
        time_sources=time_sources,
        positions=positions,
        joints=None,
        events=[],
        accounting=rows,
        gaps=[g for role, cols in positions.items() for g in find_gaps(role, cols["t_s"])],
    )


def _point_name(take: MocapTake, name: str, role: str, path: Path) -> str:
    """The file's name for ``name``: itself, or the one point whose name after a ``Subject:`` prefix is it."""
    if name in take.points:
        return name
    hits = [p for p in take.points if p.rsplit(":", 1)[-1] == name]
    if len(hits) == 1:
        return hits[0]
    known = ", ".join(sorted(take.points)[:12]) + (", ..." if len(take.points) > 12 else "")
    why = "which the file lacks" if not hits else f"which matches {len(hits)} (give the prefix)"
    raise TrackError(f"{path}: role {role} names {take.kind} {name!r}, {why} ({known})")


def _take_accounting(take: MocapTake, used: dict[str, tuple[str, NDArray[np.bool_]]]) -> list[AccountRow]:
    """Every point of a take (used by a role, or skipped: invalid samples, no role) and what else it holds."""
    rows: list[AccountRow] = []
    for name, xyz in take.points.items():
        valid = np.all(np.isfinite(xyz), axis=1)
        if name not in used:
            rows.append(AccountRow(name, take.kind, "skipped", f"no role maps to this {take.kind}", len(xyz)))
            continue
        role, ok = used[name]
        rows.append(AccountRow(name, take.kind, "used", role, int(ok.sum())))
        if np.any(~valid):
            rows.append(
                AccountRow(name, take.kind, "skipped", "invalid sample (occluded or flagged by the system)",
                           int((~valid).sum()))
            )  # fmt: skip
        if np.any(valid & ~ok):
            rows.append(
                AccountRow(name, take.kind, "skipped", f"another marker of role {role} is invalid there",
                           int((valid & ~ok).sum()))
            )  # fmt: skip
    rows += [AccountRow(*r) for r in take.skipped]
    return sorted(rows)
