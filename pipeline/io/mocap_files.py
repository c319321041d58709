"""Motion-capture exports: skeletons (ASF/AMC, BVH) and marker trajectories (C3D, Motive/Nexus CSV).

Each reader gives a :class:`MocapTake`: named points (skeleton segments or markers) sampled at the
file's rate, already in metres and REP 103 axes (z up), with NaN where a sample is invalid (a marker
occluded, a residual flagged bad), and an account of everything in the file that no point carries.
Forward kinematics of the skeletons uses :mod:`scipy.spatial.transform`, vectorized over frames.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from pipeline.errors import PipelineError

__all__ = ["MOCAP_SUFFIXES", "RECORDING_SUFFIXES", "MocapError", "MocapTake", "read_mocap", "to_rep103"]

MOCAP_SUFFIXES = {".amc": "asf/amc", ".bvh": "bvh", ".c3d": "c3d", ".csv": "csv", ".trc": "trc"}
RECORDING_SUFFIXES = (".mcap", ".bag", ".c3d", ".bvh", ".amc", ".csv", ".trc")
"""What a folder is searched for; each file found is then read by what it holds (:func:`detect_mocap`)."""
INCH = 0.0254
BVH_CHANNELS = {f"{a}{kind}" for a in "XYZ" for kind in ("position", "rotation")}
UP_AXES = ("x", "y", "z")


class MocapError(PipelineError, ValueError):
    """A motion-capture file that cannot be read."""


@dataclass
class MocapTake:
    """One take of a motion-capture file.

    Attributes
    ----------
    source, format : str
        The file and its format (``asf/amc``, ``bvh``, ``c3d``, ``csv``).
    rate_hz : float
        Frame rate, Hz.
    t_s : ndarray, shape (n,)
        Frame times from the first frame, s.
    points : dict of str to ndarray, shape (n, 3)
        Segment or marker positions in the file's axes, metres (NaN where invalid).
    kind : str
        ``segment`` (skeletons: a segment's distal end, or a joint) or ``marker``.
    units : str
        What the file's lengths were and how they became metres.
    skipped : list of (name, kind, "skipped", reason, count)
        What the file holds that no point carries (analog channels, ...).
    """

    source: str
    format: str
    rate_hz: float
    t_s: NDArray[np.float64]
    points: dict[str, NDArray[np.float64]]
    kind: str
    units: str
    up: str = "y"
    rate_note: str = "from the file"
    skipped: list[tuple[str, str, str, str, int]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    """What the reader noticed and how it decided (a header that disagrees with the parameters, renamed
    duplicate labels, units that look wrong, ...): one line each, shown by inspect and in ingest's report."""
    metres_per_unit: float = 1.0
    """The scale the reader applied to the file's lengths (m per file unit)."""


def to_rep103(xyz: NDArray[np.float64], up: str) -> NDArray[np.float64]:
    """Positions ``(n, 3)`` with ``up`` (``x``, ``y`` or ``z``) turned into REP 103's z, by a cyclic
    permutation of the axes (a proper rotation: right-handed stays right-handed)."""
    order = {"z": [0, 1, 2], "y": [2, 0, 1], "x": [1, 2, 0]}[up]
    return np.asarray(xyz, dtype=np.float64)[..., order]


def detect_mocap(path: Path) -> str | None:
    """The motion-capture format a file holds, by its content (the suffix is only a hint): ``c3d`` (the
    parameter-section key 0x50 in the header), ``bvh`` (``HIERARCHY``), ``asf/amc`` (an AMC motion:
    ``:FULLY-SPECIFIED``/``:DEGREES``), ``asf`` (a skeleton alone), ``trc`` (``PathFileType``), ``csv``
    (a Motive or Nexus export); None for anything else (an MCAP file, a bag, other data)."""
    try:
        with open(path, "rb") as f:
            head = f.read(4096)
    except OSError:
        return None
    if len(head) >= 512 and head[1] == 0x50 and head[0] >= 2:
        return "c3d"
    text = head.lstrip(b"\xef\xbb\xbf \t\r\n").decode("latin-1")
    first = text.split("\n", 1)[0].strip()
    if text.startswith("HIERARCHY"):
        return "bvh"
    if text.startswith(("PathFileType", "PathFileType\t")):
        return "trc"
    if first.startswith("Format Version") or "Take Name" in first:
        return "csv"
    if first.strip(",").lower() in ("trajectories", "devices"):
        return "csv"
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if lines and lines[0].upper() in (":FULLY-SPECIFIED", ":DEGREES", ":RADIANS"):
        return "asf/amc"
    if any(ln.startswith((":version", ":bonedata", ":root")) for ln in lines[:20]):
        return "asf"
    return None


def read_mocap(
    path: Path, rate_hz: float | None = None, scale: float | None = None, max_residual: float | None = None
) -> MocapTake:
    """Read ``path`` by its content (:func:`detect_mocap`); ``rate_hz`` (AMC files store none) and ``scale``
    (file units to metres) override what the file says; C3D samples whose residual exceeds
    ``max_residual`` (the file's units) are gaps, like those it flags invalid."""
    path = Path(path)
    kind = detect_mocap(path)
    hinted = MOCAP_SUFFIXES.get(path.suffix.lower())
    if kind == "asf":
        raise MocapError(f"{path}: an ASF skeleton holds no motion; read the AMC file beside it")
    if kind is None:
        what = f"a {hinted} file" if hinted else "a motion-capture export"
        raise MocapError(f"{path}: not {what}: its content is none of C3D, BVH, ASF/AMC, TRC, Motive or Nexus CSV")
    try:
        text_or_bytes = path.read_bytes()
    except OSError as exc:
        raise MocapError(f"{path}: cannot be read ({exc.strerror})") from None
    try:
        if kind == "asf/amc":
            take = read_amc(path, text_or_bytes, rate_hz, scale)
        elif kind == "bvh":
            take = read_bvh(path, text_or_bytes, scale)
        elif kind == "c3d":
            take = read_c3d(path, scale, max_residual)
        elif kind == "trc":
            take = read_trc(path, text_or_bytes, scale)
        else:
            take = read_csv(path, text_or_bytes, scale)
        if hinted is not None and hinted != kind:
            take.notes.append(f"named {path.suffix} but holds a {kind} file: read as {kind}")
        _check_rate(path, take.rate_hz)
        take.notes += plausibility(take)
        return take
    except MocapError:
        raise
    except (ValueError, IndexError, KeyError, TypeError, OverflowError, ZeroDivisionError) as exc:
        # what a damaged file makes numpy, scipy or pandas raise where no check above names it
        raise MocapError(
            f"{path}: malformed {kind} file ({type(exc).__name__}: {str(exc).splitlines()[0][:80]})"
        ) from None


def _text(path: Path, data: bytes) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        try:
            return data.decode("latin-1")
        except UnicodeDecodeError:  # pragma: no cover - latin-1 decodes any bytes
            raise MocapError(f"{path}: not text") from None


def _floats(path: Path, words: list[str], what: str) -> NDArray[np.float64]:
    try:
        out = np.asarray([float(w) for w in words], dtype=np.float64)
    except ValueError:
        raise MocapError(f"{path}: {what} is not numbers: {' '.join(words)[:60]!r}") from None
    if not np.all(np.isfinite(out)):
        raise MocapError(f"{path}: {what} is not finite")
    return out


# ------------------------------------------------------------------------------------------ ASF/AMC


@dataclass
class _Bone:
    name: str
    direction: NDArray[np.float64]
    length: float
    axis: Rotation
    dof: tuple[str, ...]


def _asf_for(amc: Path) -> Path:
    """The skeleton of an AMC file: ``<subject>.asf`` beside ``<subject>_<trial>.amc`` (CMU's naming),
    else the only ``.asf`` in its folder."""
    subject = amc.parent / (amc.stem.split("_")[0] + ".asf")
    if subject.is_file():
        return subject
    found = sorted(amc.parent.glob("*.asf"))
    if len(found) == 1:
        return found[0]
    raise MocapError(
        f"{amc}: no skeleton: an AMC file needs its ASF beside it ({subject.name}, or the only .asf in the folder)"
    )


def _parse_asf(path: Path, text: str) -> tuple[dict[str, _Bone], dict[str, list[str]], float, bool, list[str]]:
    """Bones, children per bone, length unit (``:units length``), angles in degrees, root dof order."""
    sections = re.split(r"^\s*:", text, flags=re.M)
    bones: dict[str, _Bone] = {}
    children: dict[str, list[str]] = {"root": []}
    length_unit, degrees, root_order = 1.0, True, ["tx", "ty", "tz", "rx", "ry", "rz"]
    for sec in sections:
        head, _, body = sec.partition("\n")
        key = head.split()[0].lower() if head.split() else ""
        if key == "units":
            for line in body.splitlines():
                w = line.split()
                if len(w) >= 2 and w[0] == "length":
                    length_unit = float(_floats(path, w[1:2], "the length unit")[0])
                elif len(w) >= 2 and w[0] == "angle":
                    degrees = w[1].lower().startswith("deg")
        elif key == "root":
            for line in body.splitlines():
                w = line.split()
                if w and w[0] == "order":
                    root_order = [x.lower() for x in w[1:]]
        elif key == "bonedata":
            for block in re.findall(r"begin(.*?)end", body, flags=re.S):
                bones_b = _bone(path, block, degrees)
                bones[bones_b.name] = bones_b
        elif key == "hierarchy":
            for line in body.splitlines():
                w = line.split()
                if not w or w[0] in ("begin", "end"):
                    continue
                children.setdefault(w[0], []).extend(w[1:])
    if not bones:
        raise MocapError(f"{path}: no :bonedata (not an ASF skeleton)")
    if length_unit <= 0:
        raise MocapError(f"{path}: the length unit must be positive")
    return bones, children, length_unit, degrees, root_order


def _bone(path: Path, block: str, degrees: bool) -> _Bone:
    fields: dict[str, list[str]] = {}
    for line in block.splitlines():
        w = line.split()
        if w and w[0] in ("name", "direction", "length", "axis", "dof"):
            fields[w[0]] = w[1:]
    if "name" not in fields or "direction" not in fields or "length" not in fields:
        raise MocapError(f"{path}: a bone lacks its name, direction or length")
    name = fields["name"][0]
    direction = _floats(path, fields["direction"][:3], f"the direction of bone {name}")
    norm = float(np.linalg.norm(direction))
    length = float(_floats(path, fields["length"][:1], f"the length of bone {name}")[0])
    ax = fields.get("axis", ["0", "0", "0", "XYZ"])
    order = ax[3].lower() if len(ax) > 3 else "xyz"
    if sorted(order) != ["x", "y", "z"]:
        raise MocapError(f"{path}: bone {name} has axis order {ax[3]!r}")
    axis = Rotation.from_euler(order, _floats(path, ax[:3], f"the axis of bone {name}"), degrees=degrees)
    dof = tuple(d.lower() for d in fields.get("dof", []))
    bad = [d for d in dof if d not in ("rx", "ry", "rz")]
    if bad:
        raise MocapError(f"{path}: bone {name} has degrees of freedom {', '.join(bad)}; only rotations are read")
    return _Bone(name, direction / norm if norm > 0 else direction, length, axis, dof)


def _parse_amc(path: Path, text: str, widths: dict[str, int]) -> dict[str, NDArray[np.float64]]:
    """Per bone ``(n, dof)`` values; frames in file order, each needing every bone that has a dof."""
    values: dict[str, list[list[str]]] = {b: [] for b in widths}
    frames = 0
    for line in text.splitlines():
        w = line.split()
        if not w or w[0].startswith(("#", ":")):
            continue
        if len(w) == 1 and w[0].isdigit():
            frames += 1
            continue
        if frames == 0:
            raise MocapError(f"{path}: values before the first frame number")
        if w[0] in values:
            values[w[0]].append(w[1:])
    if frames == 0:
        raise MocapError(f"{path}: no frames")
    out = {}
    for bone, rows in values.items():
        if len(rows) != frames:
            raise MocapError(f"{path}: bone {bone} has values in {len(rows)} of {frames} frames (the file is cut?)")
        if any(len(r) != widths[bone] for r in rows):
            raise MocapError(f"{path}: bone {bone} needs {widths[bone]} values per frame")
        flat = _floats(path, [v for r in rows for v in r], f"the values of bone {bone}")
        out[bone] = flat.reshape(frames, widths[bone])
    return out


def read_amc(path: Path, data: bytes, rate_hz: float | None, scale: float | None) -> MocapTake:
    """An AMC motion on its ASF skeleton: every segment's distal end (and ``root``), in metres."""
    asf = _asf_for(path)
    try:
        asf_text = _text(asf, asf.read_bytes())
    except OSError as exc:
        raise MocapError(f"{asf}: cannot be read ({exc.strerror})") from None
    bones, children, unit, degrees, root_order = _parse_asf(asf, asf_text)
    widths = {b.name: len(b.dof) for b in bones.values() if b.dof} | {"root": len(root_order)}
    motion = _parse_amc(path, _text(path, data), widths)
    n = len(motion["root"])
    m = scale if scale is not None else INCH / unit  # CMU: "length 0.45" = 1/0.45 inch
    root = motion["root"]
    tcols = [root_order.index(a) for a in ("tx", "ty", "tz")]
    rcols = [i for i, a in enumerate(root_order) if a.startswith("r")]
    rot = {"root": Rotation.from_euler("".join(root_order[i][1] for i in rcols), root[:, rcols], degrees=degrees)}
    pos = {"root": root[:, tcols] * m}
    stack = ["root"]
    while stack:
        parent = stack.pop()
        for child in children.get(parent, []):
            if child not in bones:
                raise MocapError(f"{asf}: the hierarchy names bone {child}, which :bonedata lacks")
            b = bones[child]
            if b.dof:
                local = Rotation.from_euler("".join(d[1] for d in b.dof), motion[child], degrees=degrees)
            else:
                local = Rotation.identity(n)
            rot[child] = rot[parent] * b.axis * local * b.axis.inv()
            pos[child] = pos[parent] + b.length * m * rot[child].apply(b.direction)
            stack.append(child)
    how = f"ASF length unit {unit:g} = 1/{unit:g} inch" if scale is None else f"scale {scale:g} m per unit (the map's)"
    rate = rate_hz or 120.0
    note = "the map's rate" if rate_hz else "AMC files store no frame rate: 120 Hz assumed (CMU's); set rate in the map"
    return MocapTake(str(path), "asf/amc", rate, np.arange(n) / rate, pos, "segment", how, "y", note,
                     metres_per_unit=m)  # fmt: skip


# ------------------------------------------------------------------------------------------ BVH


def read_bvh(path: Path, data: bytes, scale: float | None) -> MocapTake:
    """A BVH skeleton and motion: every joint's origin and every end site (``<joint>_end``).

    By the format (and bvhio, Blender, MotionBuilder): a joint's origin is its OFFSET from its parent in
    the parent's rotated frame, except that position channels, where a joint has them, replace the
    OFFSET's coordinates; rotation channels apply in the order they are listed."""
    text = _text(path, data)
    head, sep, motion = text.partition("MOTION")
    if not sep or "HIERARCHY" not in head:
        raise MocapError(f"{path}: not a BVH file (HIERARCHY and MOTION sections)")
    tokens = head.split()
    joints: list[tuple[str, int, NDArray[np.float64], list[str]]] = []  # name, parent, offset, channels
    stack: list[int] = []
    i = tokens.index("HIERARCHY") + 1
    try:
        while i < len(tokens):
            tok = tokens[i]
            if tok in ("ROOT", "JOINT"):
                joints.append((tokens[i + 1], stack[-1] if stack else -1, np.zeros(3), []))
                i += 2
            elif tok == "End":
                joints.append((joints[stack[-1]][0] + "_end", stack[-1], np.zeros(3), []))
                i += 2
            elif tok == "{":
                stack.append(len(joints) - 1)
                i += 1
            elif tok == "}":
                stack.pop()
                i += 1
            elif tok == "OFFSET":
                joints[stack[-1]][2][:] = _floats(path, tokens[i + 1 : i + 4], "an OFFSET")
                i += 4
            elif tok == "CHANNELS":
                k = int(tokens[i + 1])
                channels = tokens[i + 2 : i + 2 + k]
                letters = [c[0] for c in channels if c[1:] == "rotation"]
                bad = any(c not in BVH_CHANNELS for c in channels) or len(set(letters)) != len(letters)
                if len(channels) != k or bad:
                    raise MocapError(f"{path}: joint {joints[stack[-1]][0]} has channels {' '.join(channels)[:60]!r}")
                joints[stack[-1]][3].extend(channels)
                i += 2 + k
            else:
                raise MocapError(f"{path}: unexpected {tok!r} in the HIERARCHY")
    except (IndexError, ValueError):
        raise MocapError(f"{path}: the HIERARCHY is cut or malformed") from None
    lines = motion.strip().splitlines()
    frames_m = re.search(r"Frames:\s*(\d+)", motion)
    dt_m = re.search(r"Frame Time:\s*([0-9.eE+-]+)", motion)
    if not joints or frames_m is None or dt_m is None:
        raise MocapError(f"{path}: the MOTION section lacks Frames: or Frame Time:")
    dt = float(dt_m.group(1))
    if not (np.isfinite(dt) and dt > 0):
        raise MocapError(f"{path}: Frame Time must be a positive number of seconds")
    rows = [ln for ln in lines if ln.strip() and not ln.startswith(("Frames", "Frame Time"))]
    width = sum(len(j[3]) for j in joints)
    declared = int(frames_m.group(1))
    try:
        values = np.array([[float(v) for v in r.split()] for r in rows], dtype=np.float64)
    except ValueError:
        raise MocapError(f"{path}: a frame holds something that is not a number") from None
    if values.ndim != 2 or values.shape[1] != width or len(values) == 0:
        raise MocapError(f"{path}: frames must hold {width} values each (the channels of the HIERARCHY)")
    if len(values) < declared:
        raise MocapError(f"{path}: {len(values)} frames of the {declared} declared (the file is cut)")
    m = scale if scale is not None else 0.01  # BVH exports (Motive, MotionBuilder, CMU conversions): cm
    n, col = len(values), 0
    rot: list[Rotation] = []
    pos: dict[str, NDArray[np.float64]] = {}
    for name, parent, offset, channels in joints:
        v = values[:, col : col + len(channels)]
        col += len(channels)
        trans = np.repeat(offset[None], n, axis=0)  # a joint's position channels replace its OFFSET
        angles, order = [], ""
        for k, ch in enumerate(channels):
            if ch.endswith("position"):
                trans[:, "XYZ".index(ch[0])] = v[:, k]
            elif ch.endswith("rotation"):
                angles.append(v[:, k])
                order += ch[0].upper()
        local = Rotation.from_euler(order, np.column_stack(angles), degrees=True) if order else Rotation.identity(n)
        if parent < 0:
            pos[name] = trans * m
            rot.append(local)
        else:
            pname = joints[parent][0]
            pos[name] = pos[pname] + rot[parent].apply(trans * m)
            rot.append(rot[parent] * local)
    if not np.all(np.isfinite(values)):
        raise MocapError(f"{path}: a frame holds values that are not finite")
    how = "BVH offsets in cm" if scale is None else f"scale {scale:g} m per unit (the map's)"
    return MocapTake(str(path), "bvh", 1.0 / dt, np.arange(n, dtype=np.float64) * dt, pos, "segment", how, "y",
                     metres_per_unit=m)  # fmt: skip


# ------------------------------------------------------------------------------------------ C3D


@dataclass
class _C3dData:
    """What either C3D backend gives: labels (all LABELS, LABELS2, ... names), POINT:RATE, POINT:UNITS,
    positions ``(3, points, frames)`` in the file's units, residuals ``(points, frames)``, POINT:FRAMES (None
    if absent), analog channel names and samples per channel."""

    labels: list[str]
    rate: float
    units: list[str]
    xyz: NDArray[np.float64]
    residual: NDArray[np.float64]
    param_frames: int | None
    analog_labels: list[str]
    analog_samples: int


def _c3d_ezc3d(path: Path) -> _C3dData:
    import ezc3d

    c = ezc3d.c3d(str(path))
    params = c["parameters"]["POINT"]
    labels = [str(v) for key in _label_keys(params) for v in params[key]["value"]]
    pts = np.asarray(c["data"]["points"], dtype=np.float64)  # (4, markers, frames)
    meta = c["data"].get("meta_points", {})
    residual = np.asarray(meta.get("residuals", np.zeros((1, pts.shape[1], pts.shape[2]))), dtype=np.float64)[0]
    frames = np.asarray(params["FRAMES"]["value"]).ravel() if "FRAMES" in params else np.zeros(0)
    analogs = np.asarray(c["data"].get("analogs", np.zeros((1, 0, 0))))
    a_labels = [str(v) for v in c["parameters"].get("ANALOG", {}).get("LABELS", {}).get("value", [])]
    return _C3dData(
        labels,
        float(np.asarray(params["RATE"]["value"]).ravel()[0]),
        [str(u) for u in params["UNITS"]["value"]] if "UNITS" in params else [],
        pts[:3],
        residual,
        int(frames[0]) if frames.size and np.isfinite(frames[0]) else None,
        a_labels + [f"analog {k}" for k in range(len(a_labels), analogs.shape[1])],
        int(analogs.shape[2]) if analogs.size else 0,
    )


def _label_keys(params: dict[str, object]) -> list[str]:
    """``LABELS``, then ``LABELS2``, ``LABELS3``, ... as the C3D format continues a list of more than 255."""
    keys = ["LABELS"] if "LABELS" in params else []
    k = 2
    while f"LABELS{k}" in params:
        keys.append(f"LABELS{k}")
        k += 1
    return keys


def _c3d_package(path: Path) -> _C3dData:
    """The same through the pure-Python ``c3d`` package, which reads SGI/MIPS (big-endian) files."""
    import warnings

    import c3d

    with open(path, "rb") as f, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "No analog data found in file."
        reader = c3d.Reader(f)
        labels = [str(v) for key in ("LABELS", *(f"LABELS{k}" for k in range(2, 100))) if reader.get(f"POINT:{key}")
                  for v in reader.get(f"POINT:{key}").string_array]  # fmt: skip
        units = reader.get("POINT:UNITS")
        frames_param = reader.get("POINT:FRAMES")
        rows = [points for _, points, _ in reader.read_frames(copy=True)]
        a_labels = [str(v) for v in (reader.analog_labels if reader.analog_used else [])]
        a_samples = len(rows) * int(reader.analog_per_frame) if reader.analog_used else 0
        rate = float(reader.point_rate)
    data = np.asarray(rows, dtype=np.float64).reshape(len(rows), -1, 5)  # (frames, markers, x y z residual cameras)
    pf = None
    if frames_param is not None:
        raw = frames_param.float_value if frames_param.bytes_per_element == 4 else frames_param.int16_value
        pf = int(raw) if np.isfinite(raw) else None
    return _C3dData(labels, rate, [units.string_value] if units is not None else [],
                    np.transpose(data[:, :, :3], (2, 1, 0)), data[:, :, 3].T, pf, a_labels, a_samples)  # fmt: skip


def _processor(path: Path) -> int:
    """The parameter section's processor type: 84 Intel, 85 DEC, 86 SGI/MIPS (0 if unreadable)."""
    with open(path, "rb") as f:
        head = f.read(2)
        if len(head) < 2:
            return 0
        f.seek(max(0, head[0] - 1) * 512)
        param = f.read(4)
    return param[3] if len(param) == 4 else 0


PROCESSORS = {84: "Intel", 85: "DEC", 86: "SGI/MIPS"}


def read_c3d(path: Path, scale: float | None, max_residual: float | None = None) -> MocapTake:
    """C3D marker trajectories (``ezc3d``; SGI/MIPS files, which ezc3d cannot read, through the ``c3d``
    package): the first POINT:USED labels (LABELS, then LABELS2, ...), the rate, POINT:UNITS to metres;
    samples with a negative residual (the C3D mark of an invalid point) become NaN; analog channels are
    counted. Rules in ``pipeline/io/FORMATS.md``."""
    proc = _processor(path)
    try:
        data = _c3d_package(path) if proc == 86 else _c3d_ezc3d(path)
    except Exception as exc:  # either backend raises plain RuntimeError/IOError/struct.error for damaged files
        kind = PROCESSORS.get(proc, f"unknown processor type {proc}")
        raise MocapError(
            f"{path}: not a readable C3D file ({kind} number format; "
            f"{str(exc).splitlines()[0][:80] if str(exc) else type(exc).__name__})"
        ) from None
    notes: list[str] = []
    n_points, n = data.xyz.shape[1], data.xyz.shape[2]
    units = data.units[0].replace("\x00", "").strip().lower() if data.units else "mm"
    factor = {"mm": 1e-3, "cm": 1e-2, "m": 1.0, "in": INCH}.get(units)
    if scale is None and factor is None:
        raise MocapError(f"{path}: POINT:UNITS is {units!r}; give scale (metres per unit) in the map")
    m = float(scale if scale is not None else factor)  # type: ignore[arg-type]
    if not (np.isfinite(data.rate) and data.rate > 0):
        raise MocapError(f"{path}: POINT:RATE is {data.rate!r}, not a positive number of frames per second")
    labels = [s.replace("\x00", "").strip() for s in data.labels[:n_points]]
    if len(data.labels) > n_points:
        notes.append(
            f"POINT:LABELS lists {len(data.labels)} names for {n_points} points (POINT:USED): the first are labels"
        )
    if len(labels) < n_points:
        notes.append(f"{n_points - len(labels)} points without a label are named POINT{len(labels) + 1}...")
        labels += [f"POINT{k + 1}" for k in range(len(labels), n_points)]
    labels, dup = _distinct(labels)
    if n_points == 0:
        notes.append("an analog-only C3D: no marker positions (its analog channels are counted as skipped)")
    if dup:
        notes.append("duplicate labels kept as distinct markers: " + ", ".join(dup))
    declared = _c3d_declared_frames(path)
    if declared is not None and declared != n:
        if not _whole_frames(path, proc, n):
            raise MocapError(f"{path}: {n} frames of the {declared} its header declares (the file is cut)")
        notes.append(f"the header declares {declared} frames; the data holds {n} whole frames, which are read")
    points = {}
    for k, label in enumerate(labels):
        xyz = data.xyz[:, k, :].T * m
        res = data.residual[k]
        bad = (res < 0) | ~np.all(np.isfinite(xyz), axis=1)
        if max_residual is not None:
            bad |= res > max_residual
        xyz[bad] = np.nan
        points[label] = xyz
    skipped = [(name.strip(), "c3d analog", "skipped", "analog channels carry no positions", data.analog_samples)
               for name in data.analog_labels] if data.analog_samples else []  # fmt: skip
    how = (
        (f"POINT:UNITS {units}" if data.units else "no POINT:UNITS: mm assumed")
        if scale is None
        else f"scale {scale:g} m per unit (the map's)"
    )
    if proc == 86:
        notes.append("SGI/MIPS number format, read with the c3d package")
    return MocapTake(str(path), "c3d", data.rate, np.arange(n) / data.rate, points, "marker", how, "z",
                     skipped=skipped, notes=notes, metres_per_unit=m)  # fmt: skip


def _distinct(labels: list[str]) -> tuple[list[str], list[str]]:
    """Labels made distinct: the second ``T8`` becomes ``T8#2`` (a relabelled marker keeps every column); and
    what was renamed, as ``T8 (2 columns)``."""
    seen: dict[str, int] = {}
    out = []
    for label in labels:
        seen[label] = seen.get(label, 0) + 1
        out.append(label if seen[label] == 1 else f"{label}#{seen[label]}")
    return out, [f"{k} ({v} columns)" for k, v in seen.items() if v > 1]


def _whole_frames(path: Path, proc: int, n: int) -> bool:
    """Whether the data section holds exactly ``n`` whole frames (to the end of the file or of its last
    512-byte block): a header that declares other frames is then wrong, not the file cut."""
    import struct

    with open(path, "rb") as f:
        head = f.read(20)
        f.seek(0, 2)
        size = f.tell()
        f.seek(max(0, size - 512))
        tail = f.read()
    if len(head) < 20:
        return False
    order = ">" if proc == 86 else "<"
    points, analog = struct.unpack(order + "HH", head[2:6])
    data_block = struct.unpack(order + "H", head[16:18])[0]
    sign = (head[12] if proc == 86 else head[15 if proc == 84 else 13]) & 0x80  # the scale's sign bit
    frame = (4 * points + analog) * (4 if sign else 2)  # a negative scale: floats, else 16-bit integers
    held = size - (data_block - 1) * 512
    pad = held - n * frame  # zeros up to the end of the last 512-byte block, if the writer padded it
    return frame > 0 and (pad == 0 or (0 < pad < 512 and size % 512 == 0 and not any(tail[-pad:])))


def _c3d_declared_frames(path: Path) -> int | None:
    """Frames the C3D header declares (first and last frame, 16-bit words 4-5), in the byte order its
    parameter section's processor type gives; None where they cannot say (more than 65535 frames)."""
    with open(path, "rb") as f:
        head = f.read(512)
        if len(head) < 12:
            return None
        f.seek(max(0, head[0] - 1) * 512)
        param = f.read(4)
    order = ">" if len(param) == 4 and param[3] == 86 else "<"  # 86: MIPS (big-endian); 84 Intel, 85 DEC
    first, last = np.frombuffer(head[6:10], dtype=f"{order}u2")
    if last >= 65535 or last < first:
        return None
    return int(last) - int(first) + 1


# ------------------------------------------------------------------------------------------ TRC


def read_trc(path: Path, data: bytes, scale: float | None) -> MocapTake:
    """An OpenSim TRC marker file (tab- or comma-separated): ``PathFileType``; the keys ``DataRate ...
    Units`` and their values; ``Frame# Time name...``; ``X1 Y1 Z1 ...``; then one row per frame (an empty
    cell: the marker is missing). Y up, as OpenSim's; Units (mm, cm, m) to metres."""
    lines = _text(path, data).splitlines()
    sep = "\t" if "\t" in lines[0] else ","
    rows = [ln.split(sep) for ln in lines]
    if len(rows) < 5:
        raise MocapError(f"{path}: a TRC file needs its 5 header lines")
    keys, vals = [k.strip() for k in rows[1]], [v.strip() for v in rows[2]]
    info = {k: v for k, v in zip(keys, vals, strict=False) if k}
    try:
        rate = float(info["DataRate"])
        declared = int(float(info.get("NumFrames", "nan"))) if info.get("NumFrames") else None
    except (KeyError, ValueError):
        raise MocapError(f"{path}: the TRC header lacks a DataRate (or its value is no number)") from None
    names = [n.strip() for n in rows[3]]
    cols: dict[str, list[int]] = {}
    for k in range(2, len(names), 3):
        if names[k]:
            cols[names[k]] = [k, k + 1, k + 2]
    if not cols:
        raise MocapError(f"{path}: the TRC header names no markers")
    numbered = [(i, r) for i, r in enumerate(rows[5:], 6) if any(c.strip() for c in r)]  # line numbers
    if numbered and not numbered[0][1][0].strip().lstrip("-").replace(".", "").isdigit():
        numbered = numbered[1:]  # an extra header line some writers add
    body = [r for _, r in numbered]
    width = 2 + 3 * len(cols)
    values = np.full((len(body), width), np.nan)
    for i, r in enumerate(body):
        cells = [c.strip() for c in r[:width]]
        try:
            values[i, : len(cells)] = [float(c) if c else np.nan for c in cells]
        except ValueError:
            raise MocapError(f"{path}: line {numbered[i][0]} holds something that is not a number") from None
    if not len(values):
        raise MocapError(f"{path}: no frames")
    short = [i for i, r in enumerate(body) if len(r) < width]
    if short:
        raise MocapError(f"{path}: line {numbered[short[0]][0]} is cut ({len(body[short[0]])} of {width} values)")
    units = info.get("Units", "mm").lower()
    factor = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}.get(units)
    if scale is None and factor is None:
        raise MocapError(f"{path}: Units {units!r}; give scale (metres per unit) in the map")
    m = scale if scale is not None else float(factor)  # type: ignore[arg-type]
    t = values[:, 1] - values[0, 1]
    _check_times(path, t, "Time")
    notes = []
    if declared is not None and declared != len(values):
        notes.append(f"the header's NumFrames says {declared}; the file holds {len(values)} whole rows, which are read")
    points = {name: values[:, c] * m for name, c in cols.items()}
    how = f"Units {units}" if scale is None else f"scale {scale:g} m per unit (the map's)"
    return MocapTake(str(path), "trc", rate, t, points, "marker", how, "y", "DataRate", notes=notes, metres_per_unit=m)


PERSON_M = (1.0, 2.3)
"""How tall a recorded person's skeleton stands (or its markers reach), m."""
MAX_SPEED_M_S = 50.0
"""Faster than any hand, ball or marker a throw moves (a baseball pitch is about 45 m/s)."""


def plausibility(take: MocapTake) -> list[str]:
    """Warnings, with the likely fix, where the metres a reader made look wrong: a skeleton or a marker set
    that stands far outside a person's height, or points that move faster than anything in a throw."""
    pts = [to_rep103(v, take.up) for v in take.points.values()]
    if not pts or not len(take.t_s):
        return []
    xyz = np.stack(pts, axis=1)  # (frames, points, 3)
    out = []
    with np.errstate(all="ignore"):
        z = xyz[:, :, 2]
        finite = np.isfinite(z)
        ok = finite.sum(axis=1) >= 3
        if ok.any() and len(pts) >= 5:
            zz = np.where(finite, z, np.nan)[ok]
            extent = float(np.median(np.nanmax(zz, axis=1) - np.nanmin(zz, axis=1)))
            if extent > 0 and not PERSON_M[0] / 2 <= extent <= PERSON_M[1] * 1.5:
                out.append(_units_warning(take, extent))
        if len(take.t_s) > 2:
            dt = np.diff(take.t_s)[:, None]
            speed = np.linalg.norm(np.diff(xyz, axis=0), axis=2) / dt
            fast = speed[np.isfinite(speed)]
            if fast.size and float(np.percentile(fast, 99)) > MAX_SPEED_M_S:
                out.append(
                    f"warning: points move at {np.percentile(fast, 99):.3g} m/s (99th percentile), faster than "
                    f"anything in a throw ({MAX_SPEED_M_S:g} m/s): the units ({take.units}) or the rate "
                    f"({take.rate_hz:g} Hz) may be wrong"
                )
    return out


def _units_warning(take: MocapTake, extent: float) -> str:
    """A person-sized figure is 1.7 m: the common unit whose scale gives the nearest, as the likely fix."""
    ratios = (
        [10.0**k for k in range(-4, 5)]
        + [INCH * 10.0**k for k in range(-2, 3)]
        + [10.0**k / INCH for k in range(-2, 3)]
    )
    best = min(ratios, key=lambda r: abs(np.log(extent * r / 1.7)))
    fix = take.metres_per_unit * best
    return (
        f"warning: the {'skeleton stands' if take.kind == 'segment' else 'markers stand'} {extent:.3g} m tall, not a "
        f"person's {PERSON_M[0]:g}-{PERSON_M[1]:g} m: the file's units may not be what was assumed ({take.units}); "
        f"scale = {fix:.6g} in the map (m per file unit) would make it {extent * best:.3g} m"
    )


def _check_rate(path: Path, rate: float) -> None:
    """A frame rate a motion-capture system records at: from 0.1 Hz to 100 kHz."""
    if not (np.isfinite(rate) and 0.1 <= rate <= 1e5):
        raise MocapError(f"{path}: a frame rate of {rate:g} Hz is no motion-capture rate (0.1 Hz to 100 kHz)")


# ------------------------------------------------------------------------------------------ CSV


def read_csv(path: Path, data: bytes, scale: float | None) -> MocapTake:
    """A marker-trajectory CSV export: OptiTrack Motive (header rows with ``Frame,Time (Seconds)``, marker
    names on a ``Name`` row, ``X,Y,Z`` columns, length units in the first row) or Vicon Nexus
    (``Trajectories`` / rate / marker row / ``Frame,Sub Frame,X,Y,Z,...`` / units row, mm)."""
    import io

    import pandas as pd

    text = _text(path, data)
    lines = text.splitlines()
    if not lines:
        raise MocapError(f"{path}: empty")
    if lines[0].startswith("Format Version") or "Take Name" in lines[0]:
        return _motive(path, lines, scale, pd, io)
    starts = [k for k, ln in enumerate(lines) if ln.strip().strip(",").lower() == "trajectories"]
    if starts and (starts[0] == 0 or lines[0].strip().strip(",").lower() == "devices"):
        return _nexus(path, lines[starts[0] :], scale, pd, io, skipped_rows=starts[0])
    raise MocapError(f"{path}: not a Motive or Nexus trajectory CSV (its first line names neither)")


def _xyz_columns(path: Path, names: list[str], axes: list[str], kinds: list[str] | None = None) -> dict[str, list[int]]:
    """Marker name -> its X, Y, Z column indices, from a marker row and an axis row (and, in Motive
    exports, the row that says which columns are ``Position``: a rigid body's rotation is not)."""
    cols: dict[str, list[int]] = {}
    current = ""
    for k, (name, axis) in enumerate(zip(names, axes, strict=False)):
        current = name.strip() or current
        if kinds is not None and (k >= len(kinds) or kinds[k].strip() != "Position"):
            continue
        if axis.strip().upper() in ("X", "Y", "Z") and current:
            cols.setdefault(current, []).append(k)
    bad = [n for n, c in cols.items() if len(c) != 3]
    if not cols or bad:
        raise MocapError(f"{path}: no X, Y, Z columns per marker" + (f" ({bad[0]})" if bad else ""))
    return cols


def _table(path: Path, body: list[str], pd: object, io: object) -> NDArray[np.float64]:
    frame = pd.read_csv(io.StringIO("\n".join(body)), header=None, skip_blank_lines=True)  # type: ignore[attr-defined]
    values = frame.apply(pd.to_numeric, errors="coerce").to_numpy(dtype=np.float64)  # type: ignore[attr-defined]
    if values.size == 0:
        raise MocapError(f"{path}: no frames")
    return values


def _motive(path: Path, lines: list[str], scale: float | None, pd: object, io: object) -> MocapTake:
    first = lines[0].split(",")
    info = {first[k].strip(): first[k + 1].strip() for k in range(0, len(first) - 1, 2)}
    header = next((k for k, ln in enumerate(lines) if ln.startswith("Frame,")), None)
    name_row = next((k for k, ln in enumerate(lines[:header]) if ln.rstrip(",") == ",Name" or ln.startswith(",Name,")),
                    None)  # fmt: skip
    if header is None or name_row is None:
        raise MocapError(f"{path}: a Motive export needs a Name row and a Frame,Time header row")
    names, axes = lines[name_row].split(","), lines[header].split(",")
    kinds = lines[header - 1].split(",") if header > 0 and lines[header - 1].startswith(",,") else None
    empty = not any(a.strip() for a in axes[2:])
    cols = {} if empty else _xyz_columns(path, names, axes, kinds)
    values = _table(path, lines[header + 1 :], pd, io)
    units = info.get("Length Units", "Meters").lower()
    factor = {"meters": 1.0, "centimeters": 1e-2, "millimeters": 1e-3}.get(units)
    if scale is None and factor is None:
        raise MocapError(f"{path}: Length Units {units!r}; give scale (metres per unit) in the map")
    m = scale if scale is not None else float(factor)  # type: ignore[arg-type]
    frame, t_col = values[:, 0], values[:, 1]
    try:
        rate = float(info.get("Export Frame Rate", "nan") or "nan")
    except ValueError:
        rate = float("nan")
    notes = []
    if np.isfinite(rate) and rate > 0 and np.all(np.isfinite(frame)):
        # Motive rounds its Time column to the millisecond: the frame number over the export rate is exact
        t = (frame - frame[0]) / rate
        off = float(np.max(np.abs((t_col - t_col[0]) - t))) if np.all(np.isfinite(t_col)) else 0.0
        if off > 1.5e-3:  # more than the column's rounding: the file disagrees with itself
            raise MocapError(
                f"{path}: the Time column is {off * 1000:.1f} ms away from Frame / Export Frame Rate ({rate:g} Hz)"
            )
        rate_note = (
            f"Export Frame Rate; times are Frame / {rate:g} Hz (the Time column, rounded, agrees to "
            f"{off * 1000:.2f} ms)"
        )
    else:
        t = t_col - t_col[0]
        rate = 1.0 / float(np.median(np.diff(t)))
        rate_note = "no Export Frame Rate: from the Time column (Motive rounds it to the millisecond)"
        notes.append(rate_note)
    _check_times(path, t, "Frame / Time")
    if empty:
        notes.append("the export holds frames but no marker or rigid-body columns (export them from Motive)")
    points = {name: values[:, c] * m for name, c in cols.items()}
    how = f"Length Units {units}" if scale is None else f"scale {scale:g} m per unit (the map's)"
    return MocapTake(str(path), "csv", rate, t, points, "marker", how, "y", rate_note, notes=notes, metres_per_unit=m)


def _check_times(path: Path, t: NDArray[np.float64], what: str) -> None:
    """Frame times must be finite and strictly increasing."""
    if not np.all(np.isfinite(t)):
        raise MocapError(f"{path}: the {what} column holds values that are not numbers")
    if len(t) > 1 and np.any(np.diff(t) <= 0):
        k = int(np.argmax(np.diff(t) <= 0))
        raise MocapError(f"{path}: times do not increase at row {k + 2} ({t[k]:.6g} then {t[k + 1]:.6g} s; {what})")


def _nexus(
    path: Path, lines: list[str], scale: float | None, pd: object, io: object, skipped_rows: int = 0
) -> MocapTake:
    try:
        rate = float(lines[1].split(",")[0])
        names, axes, units_row = lines[2].split(","), lines[3].split(","), lines[4].split(",")
    except (IndexError, ValueError):
        raise MocapError(f"{path}: a Nexus export needs the rate, marker, axis and units rows") from None
    if not (np.isfinite(rate) and rate > 0):
        raise MocapError(f"{path}: the frame rate must be positive")
    cols = _xyz_columns(path, names, axes)  # subject prefixes kept, as in the C3D (maps may leave them out)
    body = []
    for ln in lines[5:]:
        if not ln.strip():
            break  # the next section (e.g. Model Outputs) follows a blank line
        body.append(ln)
    values = _table(path, body, pd, io)
    units = next((u.strip() for u in units_row if u.strip()), "mm")
    factor = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}.get(units)
    if scale is None and factor is None:
        raise MocapError(f"{path}: units {units!r}; give scale (metres per unit) in the map")
    m = scale if scale is not None else float(factor)  # type: ignore[arg-type]
    frames = values[:, 0]
    _check_times(path, frames, "Frame")
    points = {name: values[:, c] * m for name, c in cols.items()}
    how = f"units {units}" if scale is None else f"scale {scale:g} m per unit (the map's)"
    skipped = [("Devices", "csv section", "skipped", "analog device rows carry no positions", skipped_rows)]
    return MocapTake(str(path), "csv", rate, (frames - frames[0]) / rate, points, "marker", how, "z",
                     skipped=skipped if skipped_rows else [], metres_per_unit=m)  # fmt: skip
