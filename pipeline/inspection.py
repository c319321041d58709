"""``pipeline inspect``: what is inside a recording, for this job (topics, rates, stamps, TF frames)."""

from __future__ import annotations

import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.io.mocap import MOCAP_SUFFIXES, MocapError, detect_mocap, read_mocap
from pipeline.io.ros.recording import Recording, RecordingError, scan, stamp_ns

TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")


@dataclass
class _TopicStats:
    msgtype: str
    encoding: str
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    stamps: dict[str, list[int]] = field(default_factory=dict)  # per TF child frame ("" otherwise)
    skipped: Counter[str] = field(default_factory=Counter)
    joints: dict[str, list[float]] = field(default_factory=dict)  # JointState: name -> [min, max] position

    def add_time(self, t: int) -> None:
        self.first_ns = t if self.first_ns is None else min(self.first_ns, t)
        self.last_ns = t if self.last_ns is None else max(self.last_ns, t)


def _is_urdf(text: object) -> bool:
    return isinstance(text, str) and "<robot" in text[:2000]


def _transform_of(tr: Any) -> dict[str, list[float]]:
    t, r = tr.transform.translation, tr.transform.rotation
    return {"translation": [float(t.x), float(t.y), float(t.z)], "rotation": [float(r.x), float(r.y), float(r.z),
                                                                                float(r.w)]}  # fmt: skip


def _joint_ranges(out: dict[str, list[float]], msg: Any) -> None:
    """Widen each joint's [min, max] position by one JointState message (of at most 1000 joints: a wider
    one names no robot's)."""
    names = getattr(msg, "name", [])
    if len(names) > 1000:
        return
    pos = np.asarray(getattr(msg, "position", []), dtype=np.float64)
    for name, v in zip(names, pos.tolist(), strict=False):
        if v == v:  # not NaN
            lo_hi = out.setdefault(str(name), [v, v])
            if v < lo_hi[0]:
                lo_hi[0] = v
            elif v > lo_hi[1]:
                lo_hi[1] = v


def _header_stamp(msg: Any) -> int | None:
    header = getattr(msg, "header", None)
    if header is None and isinstance(msg, dict):
        header = msg.get("header")
    if header is None:
        return None
    stamp = header.get("stamp") if isinstance(header, dict) else getattr(header, "stamp", None)
    if stamp is None:
        return None
    try:
        return stamp_ns(stamp)
    except RecordingError:
        return None


def _stamp_problems(stamps: dict[str, list[int]]) -> dict[str, int]:
    """Zero, non-monotonic and duplicate header stamps, counted per stream (TF: per child frame)."""
    out = {"zero": 0, "non_monotonic": 0, "duplicate": 0}
    for series in stamps.values():
        s = np.asarray(series, dtype=np.int64)
        d = np.diff(s)
        out["zero"] += int(np.sum(s == 0))
        out["non_monotonic"] += int(np.sum(d < 0))
        out["duplicate"] += int(np.sum(d == 0))
    return out


def inspect_file(path: Path, decode: bool = True) -> dict[str, Any]:
    """Summary of one recording; a file that cannot be opened gives ``{"path", "error"}``."""
    if Path(path).is_file() and (detect_mocap(Path(path)) or Path(path).suffix.lower() in MOCAP_SUFFIXES):
        return inspect_take(Path(path))
    try:
        rec = Recording(path)
    except RecordingError as exc:
        return {"path": str(path), "error": str(exc)}
    stats: dict[str, _TopicStats] = {}
    frames: Counter[tuple[str, str, str]] = Counter()
    static: dict[tuple[str, str, str], dict[str, list[float]]] = {}
    urdf: tuple[str, str] | None = None
    total = 0
    try:
        for m in rec.messages(decode=decode):
            total += 1
            st = stats.setdefault(m.topic, _TopicStats(m.msgtype, m.encoding))
            st.count += 1
            st.add_time(m.log_ns)
            if m.msg is None:
                st.skipped[m.skip_reason or "not decoded"] += 1
                continue
            if m.msgtype in TF_TYPES:
                for tr in m.msg.transforms:
                    key = (m.topic, tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/"))
                    frames[key] += 1
                    if m.topic.endswith("tf_static") and key not in static:
                        static[key] = _transform_of(tr)
                    stamp = _header_stamp(tr)
                    if stamp is not None:
                        st.stamps.setdefault(tr.child_frame_id.lstrip("/"), []).append(stamp)
            elif m.msgtype.endswith("JointState"):
                _joint_ranges(st.joints, m.msg)
                stamp = _header_stamp(m.msg)
                if stamp is not None:
                    st.stamps.setdefault("", []).append(stamp)
            elif m.msgtype == "std_msgs/msg/String" and urdf is None and _is_urdf(getattr(m.msg, "data", "")):
                urdf = (m.topic, str(m.msg.data))
            else:
                stamp = _header_stamp(m.msg)
                if stamp is not None:
                    st.stamps.setdefault("", []).append(stamp)
    except RecordingError as exc:
        return {"path": str(path), "format": rec.format, "error": str(exc)}
    starts = [s.first_ns for s in stats.values() if s.first_ns is not None]
    ends = [s.last_ns for s in stats.values() if s.last_ns is not None]
    topics = []
    for name, st in sorted(stats.items()):
        span = ((st.last_ns or 0) - (st.first_ns or 0)) / 1e9
        entry: dict[str, Any] = {
            "topic": name,
            "type": st.msgtype,
            "encoding": st.encoding,
            "count": st.count,
            "rate_hz": (st.count - 1) / span if span > 0 else 0.0,
            "start_s": (st.first_ns or 0) / 1e9,
            "end_s": (st.last_ns or 0) / 1e9,
            "decoded": st.count - sum(st.skipped.values()),
        }
        if st.skipped:
            entry["undecodable"] = dict(st.skipped)
        if st.stamps:
            entry["stamp_problems"] = _stamp_problems(st.stamps)
        if st.joints:
            entry["joint_ranges"] = {k: v for k, v in st.joints.items()}
        topics.append(entry)
    out: dict[str, Any] = {
        "path": str(path),
        "format": rec.format,
        "messages": total,
        "start_s": min(starts) / 1e9 if starts else None,
        "end_s": max(ends) / 1e9 if ends else None,
        "topics": topics,
        "tf_frames": [{"topic": t, "parent": p, "child": c, "count": n} for (t, p, c), n in sorted(frames.items())],
        "tf_static": [{"parent": p, "child": c, **v} for (_, p, c), v in sorted(static.items())],
    }
    if urdf is not None:
        out["robot_description"] = {"topic": urdf[0], "bytes": len(urdf[1].encode()), "text": urdf[1]}
    if rec.truncated:
        out["truncated"] = rec.truncated
    return out


def inspect_take(path: Path) -> dict[str, Any]:
    """Summary of a motion-capture export: format, rate, frames, duration, units, up axis, and per
    marker or segment its valid samples; what no point carries (analog channels) as skipped."""
    try:
        take = read_mocap(path)
    except MocapError as exc:
        return {"path": str(path), "error": str(exc)}
    n = len(take.t_s)
    points = [
        {"name": name, "kind": take.kind, "count": n, "valid": int(np.all(np.isfinite(xyz), axis=1).sum())}
        for name, xyz in take.points.items()
    ]
    return {
        "path": str(path),
        "format": take.format,
        "rate_hz": take.rate_hz,
        "rate_note": take.rate_note,
        "frames": n,
        "duration_s": float(take.t_s[-1]) if n else 0.0,
        "units": take.units,
        "up": take.up,
        "points": points,
        "skipped": [{"name": r[0], "kind": r[1], "reason": r[3], "count": r[4]} for r in take.skipped],
        "notes": list(take.notes),
    }


_SPLIT = re.compile(r"[^0-9A-Za-z]+|(?<=[a-z0-9])(?=[A-Z])|(?<=[A-Z])(?=[A-Z][a-z])")
PIG_HAND = {"WRA": "wrist marker A", "WRB": "wrist marker B", "HND": "hand marker", "FIN": "finger marker",
            "WRI": "wrist", "WRT": "wrist", "WR": "wrist"}  # fmt: skip
"""Plug-in Gait (Vicon) and similar marker codes of the hand, after the side letter."""
HAND_WORDS = {"hand": 0, "wrist": 1, "palm": 0, "fist": 0, "ee": 0, "eef": 0, "tool": 0, "tool0": 0, "tcp": 0,
              "gripper": 0, "effector": 0, "flange": 1}  # fmt: skip
"""Whole words that name a hand (or a robot's end effector), with a rank: the hand before the wrist."""
NOT_HAND = {"foot", "feet", "heel", "toe", "toes", "ankle", "knee", "leg", "hip", "hips", "thigh", "shin",
            "tibia", "femur", "pelvis", "head", "neck", "spine", "chest", "shoulder", "elbow", "wheel",
            "wheelchair"}  # fmt: skip
FINGER_WORDS = {"index", "thumb", "middle", "ring", "pinky", "little", "finger", "fingers"}
ROLE_WORDS_TOKENS = {"ball": {"ball"}, "target": {"basket", "target", "goal", "hoop", "bin"}}


def tokens(name: str) -> list[str]:
    """Lower-case words of a name: split at separators and case changes, a subject prefix (``Subject:``)
    included (``mixamorig:RightHandIndex2`` -> mixamorig, right, hand, index, 2)."""
    return [t.lower() for t in _SPLIT.split(name) if t]


def hand_pick(name: str) -> tuple[tuple[int, int, int, str], str] | None:
    """Whether ``name`` names a hand or wrist of the thrower, as a sort key (right side first, then the hand
    before the wrist before a finger) and the reason in words; None for anything else (a foot never)."""
    words = tokens(name.split(":")[-1]) or tokens(name)
    if not words or any(w in NOT_HAND for w in words):
        return None
    side = 1
    if {"right", "r", "rt"} & set(words) or any(w.startswith("right") for w in words):
        side = 0
    elif {"left", "l", "lt"} & set(words) or any(w.startswith("left") for w in words):
        side = 2
    for w in words:  # Plug-in Gait codes: RWRA, LFIN, ...; CMU's rwrist, rhand
        if len(w) >= 3 and w[0] in "rl" and w[1:].upper() in PIG_HAND:
            what = PIG_HAND[w[1:].upper()]
            kind = 2 if w.endswith("fin") else (0 if w.endswith("hnd") else 1)
            return ((0 if w[0] == "r" else 2), kind, 0, name), f"{'right' if w[0] == 'r' else 'left'} {what}"
        if w[0] in "rl" and w[1:] in HAND_WORDS and w[1:] in ("hand", "wrist"):
            return (
                (0 if w[0] == "r" else 2),
                HAND_WORDS[w[1:]],
                0,
                name,
            ), f"{'right' if w[0] == 'r' else 'left'} {w[1:]}"
    found = [w for w in words if w in HAND_WORDS]
    if not found:
        return None
    finger = int(any(w.rstrip("0123456789") in FINGER_WORDS for w in words))
    side_word = ("right", "", "left")[side]
    what = " ".join(x for x in (side_word, found[0], "(a finger of it)" if finger else "") if x)
    return (side, HAND_WORDS[found[0]] + 3 * finger, finger, name), what


def _role_pick(role: str, name: str) -> tuple[tuple[int, int, int, str], str] | None:
    if role == "hand":
        return hand_pick(name)
    words = set(tokens(name))
    hit = words & ROLE_WORDS_TOKENS[role]
    return ((0, 0, 0, name), f"named {sorted(hit)[0]}") if hit else None


def _best(role: str, names: list[str], taken: set[str]) -> tuple[str, str] | None:
    """The name ``role`` should map to among ``names`` (none taken yet), with why; None if none fits."""
    picks = [(p[0], n, p[1]) for n in names if n not in taken and (p := _role_pick(role, n)) is not None]
    if not picks:
        return None
    _, name, why = min(picks)
    return name, why


def _suggest_take_map(summary: dict[str, Any]) -> str:
    """A starting map for a motion-capture export: a role for the point whose name says what it is
    (the right side first), every other point as a commented alternative."""
    kind = summary["points"][0]["kind"] if summary["points"] else "marker"
    names = [p["name"] for p in summary["points"]]
    lines = [
        "# Map proposed by `pipeline inspect --write-map` for a motion-capture export: check each role.",
        f'up = "{summary["up"]}"   # the file\'s up axis, turned into z (REP 103)',
        f"# scale = 1.0   # metres per file unit, to override the file's own units ({summary['units']})",
    ]
    if summary["format"] == "asf/amc":
        lines.append("# rate = 120   # frames per second: AMC files store none, 120 (CMU's) is assumed")
    lines.append("")
    taken: set[str] = set()
    for role in ROLES:
        best = _best(role, names, taken)
        if best is not None:
            taken.add(best[0])
            lines += [f"[{role}]   # {best[1]}", f'{kind} = "{best[0]}"', ""]
    if not any(ln.startswith("[hand]") for ln in lines):
        lines.append(f"# [hand] is required: name the {kind} on the throwing hand (or markers = [...], their mean)")
    rest = [p for p in summary["points"] if p["name"] not in taken]
    if rest:
        lines.append(f"# Other {kind}s in this file (role: hand, ball or target):")
    for p in rest:
        lines += [f'# [ROLE]  {kind} = "{p["name"]}"   # {p["valid"]} of {p["count"]} samples valid']
    return "\n".join(lines) + "\n"


POSITION_TYPES = ("PoseStamped", "PointStamped", "TransformStamped", "Vector3Stamped", "PoseWithCovarianceStamped",
                  "Odometry")  # fmt: skip
ROLES = ("hand", "ball", "target")


def urdf_links(text: str) -> tuple[list[str], dict[str, str], str | None]:
    """A URDF's links, each child link's parent (through its joint) and the root link; ([], {}, None) if
    the text is no URDF. Expat refuses entity definitions that expand past its limits."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(text)
    except (ET.ParseError, ValueError):
        return [], {}, None
    links = [str(e.get("name")) for e in root.findall("link") if e.get("name")]
    parent = {}
    for j in root.findall("joint"):
        c, p = j.find("child"), j.find("parent")
        if c is not None and p is not None and c.get("link") and p.get("link"):
            parent[str(c.get("link"))] = str(p.get("link"))
    roots = [n for n in links if n not in parent]
    return links, parent, roots[0] if len(roots) == 1 else None


def _ee_link(links: list[str], parent: dict[str, str]) -> tuple[str, str]:
    """The link that holds the ball: the hand, tool or gripper link by its name (not a finger), else the
    deepest leaf of the tree; with why."""
    best = _best("hand", links, set())
    if best is not None and "finger" not in best[1]:
        return best[0], f"the URDF's {best[1]} link"

    def depth(n: str) -> int:
        d = 0
        while n in parent and d < len(links):
            n, d = parent[n], d + 1
        return d

    leaves = [n for n in links if n not in set(parent.values())]
    deepest = max(leaves or links, key=lambda n: (depth(n), n))
    return deepest, "the deepest leaf link of the URDF"


def _robot_lines(summary: dict[str, Any], urdf_name: str, world: str) -> list[str]:
    """``[robot]`` from the URDF on a topic and the base's static transform in ``world``."""
    desc = summary["robot_description"]
    links, parent, root = urdf_links(desc["text"])
    if not links or root is None:
        return [f"# {desc['topic']} holds no URDF with one root link: give [robot] urdf and ee_frame by hand", ""]
    ee, why = _ee_link(links, parent)
    lines = [
        "# A robot's own log: the hand is the forward kinematics of the joints ([hand] not needed)",
        f"[robot]   # its URDF from {desc['topic']} ({desc['bytes']} bytes), written beside this map",
        f'urdf = "{urdf_name}"',
        f'ee_frame = "{ee}"   # {why}; check it holds the ball',
    ]
    tf = next((t for t in summary.get("tf_static", []) if t["child"] == root and t["parent"] == world), None)
    if tf is None:
        lines += [f"# base = [0.0, 0.0, 0.0]   # no /tf_static {world} -> {root}: where the base sits, m", ""]
        return lines
    x, y, z, w = tf["rotation"]
    yaw = float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
    down = 1 - 2 * (x * x + y * y) < 0  # the base's z axis points down: a ceiling mount
    lines += [
        "base = [" + ", ".join(f"{v:.6g}" for v in tf["translation"]) + f"]   # /tf_static {world} -> {root}, m",
        f"yaw = {yaw:.9g}   # rad, about z",
        f"inverted = {str(down).lower()}",
        "",
    ]
    return lines


GRIPPER_WORDS = ("finger", "gripper", "jaw", "claw")


def _gripper_lines(summary: dict[str, Any]) -> list[str]:
    """A ``[release]`` at the opening of the first gripper or finger joint that opens during the recording
    (the others as comments)."""
    out: list[str] = []
    for t in summary.get("topics", []):
        for name, (lo, hi) in t.get("joint_ranges", {}).items():
            if any(w in name.lower() for w in GRIPPER_WORDS) and hi - lo > 1e-3:
                why = f"moves over {hi - lo:.4g} (from {lo:.4g} to {hi:.4g}) during the recording"
                if not out:
                    out += [
                        f"[release]   # {t['topic']}: {name} {why}: its opening is the release",
                        f'joint = "{name}"',
                    ]
                else:
                    out.append(f'# or joint = "{name}"   # {why}')
    return [*out, ""] if out else []


def _sources(summary: dict[str, Any]) -> list[dict[str, Any]]:
    """Every usable position source of a file: TF child frames and position topics, with type, rate, count."""
    out = []
    span = max((summary.get("end_s") or 0) - (summary.get("start_s") or 0), 1e-9)
    for f in summary.get("tf_frames", []):
        if not f["topic"].endswith("tf_static"):
            out.append({"topic": f["topic"], "child": f["child"], "type": "TF", "count": f["count"],
                        "rate_hz": (f["count"] - 1) / span})  # fmt: skip
    for t in summary.get("topics", []):
        if t["type"].rsplit("/", 1)[-1] in POSITION_TYPES:
            out.append({"topic": t["topic"], "child": None, "type": t["type"], "count": t["count"],
                        "rate_hz": t["rate_hz"]})  # fmt: skip
    return out


def _role_lines(role: str, src: dict[str, Any], active: bool) -> list[str]:
    c = "" if active else "# "
    lines = [f"{c}[{role}]", f'{c}topic = "{src["topic"]}"']
    if src["child"] is not None:
        lines.append(f'{c}child_frame = "{src["child"]}"')
    return lines


PROPOSED = (
    "# Map proposed by `pipeline inspect --write-map`",
    "# Topic map proposed by `pipeline inspect --write-map`",
)


def is_proposed_map(path: Path) -> bool:
    """Whether ``path`` is a map that ``--write-map`` wrote (its first line says so), so may be replaced."""
    try:
        with open(path, "rb") as f:
            head = f.read(200).decode("utf-8", errors="replace")
    except OSError:
        return False
    return head.startswith(PROPOSED)


def suggest_map(summary: dict[str, Any], urdf_name: str | None = None) -> str:
    """A starting topic map (TOML) from one file's summary: a role for every source whose topic or frame
    name says what it is, and every other usable topic and TF child frame (type, rate, count) as
    commented alternatives for the user to uncomment. For a robot's own log with its URDF on a topic
    (``/robot_description``), written beside the map as ``urdf_name``: its ``[robot]``, the base from
    ``/tf_static``, the hand frame from the URDF's links."""
    if "points" in summary:
        return _suggest_take_map(summary)
    frames = summary.get("tf_frames", [])
    roots = sorted({f["parent"] for f in frames} - {f["child"] for f in frames})
    lines = [
        "# Topic map proposed by `pipeline inspect --write-map`: check each role, uncomment what fits.",
        f'world_frame = "{roots[0] if roots else "world"}"',
        '# time = "log"   # read log (receive) times instead of header stamps, for every role',
        "",
    ]
    sources = _sources(summary)
    taken: set[int] = set()
    names = [str(s["child"] or s["topic"]) for s in sources]
    for role in ROLES:
        best = _best(role, names, {names[i] for i in taken})
        if best is not None:
            k = names.index(best[0])
            taken.add(k)
            lines += [f"# {role}: {best[1]}", *_role_lines(role, sources[k], True), ""]
    if not any(ln == "[hand]" for ln in lines):
        lines.append("# [hand] is required: uncomment the source that tracks the throwing hand")
    rest = [s for i, s in enumerate(sources) if i not in taken]
    if rest:
        lines.append("# Other position sources in this file (role: hand, ball or target):")
    for s in rest:
        what = f"{s['type']}, {s['rate_hz']:.0f} Hz, {s['count']} messages"
        lines += [f"# -- {s['child'] or s['topic']} ({what})", *_role_lines("ROLE", s, False), ""]
    for t in summary.get("topics", []):
        if t["type"].endswith("JointState"):
            head = "[joints]" if "[joints]" not in lines else "# [joints]"
            info = f"JointState, {t['rate_hz']:.0f} Hz, {t['count']} messages"
            lines += [f"# -- {t['topic']} ({info})", head, f'topic = "{t["topic"]}"', ""]
    if "[joints]" in lines and urdf_name is not None and "robot_description" in summary:
        lines += _robot_lines(summary, urdf_name, roots[0] if roots else "world")
    elif "[joints]" in lines:
        lines += [
            "# A robot's own log: with its [robot] the hand is the joints' forward kinematics ([hand] not needed)",
            "# [robot]",
            '# urdf = "arm.urdf"          # relative to this map',
            '# ee_frame = "tool0"         # the frame that holds the ball',
            "# base = [0.0, 0.0, 0.0]     # where the base sits in world_frame, m",
            "# yaw = 0.0                  # its heading about z, rad",
            "",
        ]
    lines += _gripper_lines(summary)
    return "\n".join(lines) + "\n"


def format_text(summary: dict[str, Any]) -> str:
    """A human-readable listing like ``mcap info`` / ``rosbag info``."""
    if "points" in summary:
        lines = [
            f"{summary['path']}",
            f"  format {summary['format']}, {summary['frames']} frames at {summary['rate_hz']:g} Hz "
            f"({summary['rate_note']}) over {summary['duration_s']:.3f} s; {summary['units']}; up {summary['up']}",
        ]
        for p in summary["points"]:
            bad = p["count"] - p["valid"]
            lines.append(f"  {p['kind']} {p['name']:32s} {p['valid']:8d} valid" + (f"  invalid {bad}" if bad else ""))
        for k in summary["skipped"]:
            lines.append(f"  {k['kind']} {k['name']:32s} {k['count']:8d} samples skipped: {k['reason']}")
        lines += [f"  note: {note}" for note in summary.get("notes", [])]
        return "\n".join(lines)
    if "topics" not in summary:
        return f"ERROR {summary.get('error')}"
    dur = (summary["end_s"] or 0) - (summary["start_s"] or 0)
    lines = [
        f"{summary['path']}",
        f"  format {summary['format']}, {summary['messages']} messages over {dur:.3f} s"
        + (f"  [TRUNCATED: {summary['truncated']}]" if summary.get("truncated") else ""),
    ]
    for t in summary["topics"]:
        probs = t.get("stamp_problems", {})
        flag = ", ".join(f"{k} {v}" for k, v in probs.items() if v)
        bad = t["count"] - t["decoded"]
        lines.append(
            f"  {t['topic'] or '<unknown channel>':32s} {t['type'] or '?':36s} {t['count']:8d} msgs "
            f"{t['rate_hz']:8.2f} Hz" + (f"  undecodable {bad}" if bad else "") + (f"  stamps: {flag}" if flag else "")
        )
    for f in summary.get("tf_frames", []):
        lines.append(f"  tf {f['topic']}: {f['parent']} -> {f['child']} ({f['count']})")
    return "\n".join(lines)


def collect(paths: list[Path]) -> tuple[list[Path], list[tuple[Path, str]]]:
    """Files to inspect: the given files, bag folders, and what a reader here reads inside other folders;
    and the files of those folders it skipped, with why (:func:`pipeline.io.ros.recording.scan`)."""
    return scan(paths)
