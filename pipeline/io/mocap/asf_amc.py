"""ASF/AMC (Acclaim): an AMC motion on the ASF skeleton beside it (``FORMATS.md``)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from scipy.spatial.transform import Rotation

from pipeline.io.mocap.take import (
    INCH,
    MAX_SEGMENTS,
    MocapError,
    MocapTake,
    ReadOptions,
    check_point_samples,
    floats,
    text_of,
)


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
                    length_unit = float(floats(path, w[1:2], "the length unit")[0])
                elif len(w) >= 2 and w[0] == "angle":
                    degrees = w[1].lower().startswith("deg")
        elif key == "root":
            for line in body.splitlines():
                w = line.split()
                if w and w[0] == "order":
                    root_order = [x.lower() for x in w[1:]]
        elif key == "bonedata":
            blocks = re.findall(r"begin(.*?)end", body, flags=re.S)
            if len(blocks) > MAX_SEGMENTS:
                raise MocapError(f"{path}: :bonedata has {len(blocks)} bones, more than {MAX_SEGMENTS}")
            for block in blocks:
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
    from scipy.spatial.transform import Rotation  # here: 0.4 s that a recording of another format need not pay

    fields: dict[str, list[str]] = {}
    for line in block.splitlines():
        w = line.split()
        if w and w[0] in ("name", "direction", "length", "axis", "dof"):
            fields[w[0]] = w[1:]
    if "name" not in fields or "direction" not in fields or "length" not in fields:
        raise MocapError(f"{path}: a bone lacks its name, direction or length")
    name = fields["name"][0]
    direction = floats(path, fields["direction"][:3], f"the direction of bone {name}")
    norm = float(np.linalg.norm(direction))
    length = float(floats(path, fields["length"][:1], f"the length of bone {name}")[0])
    ax = fields.get("axis", ["0", "0", "0", "XYZ"])
    order = ax[3].lower() if len(ax) > 3 else "xyz"
    if sorted(order) != ["x", "y", "z"]:
        raise MocapError(f"{path}: bone {name} has axis order {ax[3]!r}")
    axis = Rotation.from_euler(order, floats(path, ax[:3], f"the axis of bone {name}"), degrees=degrees)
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
        flat = floats(path, [v for r in rows for v in r], f"the values of bone {bone}")
        out[bone] = flat.reshape(frames, widths[bone])
    return out


def read(path: Path, data: bytes, options: ReadOptions) -> MocapTake:
    """An AMC motion on its ASF skeleton: every segment's distal end (and ``root``), in metres."""
    from scipy.spatial.transform import Rotation  # here: 0.4 s that a recording of another format need not pay

    rate_hz, scale = options.rate_hz, options.scale
    asf = _asf_for(path)
    try:
        asf_text = text_of(asf, asf.read_bytes())
    except OSError as exc:
        raise MocapError(f"{asf}: cannot be read ({exc.strerror})") from None
    bones, children, unit, degrees, root_order = _parse_asf(asf, asf_text)
    widths = {b.name: len(b.dof) for b in bones.values() if b.dof} | {"root": len(root_order)}
    motion = _parse_amc(path, text_of(path, data), widths)
    n = len(motion["root"])
    check_point_samples(path, n, len(bones) + 1)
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
            if child in rot:  # reached twice: a bone under two parents, or a cycle
                raise MocapError(f"{asf}: the hierarchy reaches bone {child} twice (a cycle or two parents)")
            b = bones[child]
            if b.dof:
                local = Rotation.from_euler("".join(d[1] for d in b.dof), motion[child], degrees=degrees)
                rot[child] = rot[parent] * b.axis * local * b.axis.inv()
            else:  # no motion of its own: its axis turns and turns back
                rot[child] = rot[parent]
            pos[child] = pos[parent] + b.length * m * rot[child].apply(b.direction)
            stack.append(child)
    how = f"ASF length unit {unit:g} = 1/{unit:g} inch" if scale is None else f"scale {scale:g} m per unit (the map's)"
    rate = rate_hz or 120.0
    note = "the map's rate" if rate_hz else "AMC files store no frame rate: 120 Hz assumed (CMU's); set rate in the map"
    return MocapTake(str(path), "asf/amc", rate, np.arange(n) / rate, pos, "segment", how, "y", note,
                     metres_per_unit=m)  # fmt: skip
