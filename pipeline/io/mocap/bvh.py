"""BVH: the hierarchy's forward kinematics, position channels replacing OFFSETs (``FORMATS.md``)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from pipeline.io.mocap.take import (
    MAX_SEGMENTS,
    MocapError,
    MocapTake,
    ReadOptions,
    check_point_samples,
    check_rate,
    floats,
    text_of,
)

BVH_CHANNELS = {f"{a}{kind}" for a in "XYZ" for kind in ("position", "rotation")}


def read(path: Path, data: bytes, options: ReadOptions) -> MocapTake:
    """A BVH skeleton and motion: every joint's origin and every end site (``<joint>_end``).

    By the format (and bvhio, Blender, MotionBuilder): a joint's origin is its OFFSET from its parent in
    the parent's rotated frame, except that position channels, where a joint has them, replace the
    OFFSET's coordinates; rotation channels apply in the order they are listed."""
    from scipy.spatial.transform import Rotation  # here: 0.4 s that a recording of another format need not pay

    scale = options.scale
    text = text_of(path, data)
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
            if tok in ("ROOT", "JOINT", "End") and len(joints) == MAX_SEGMENTS:
                raise MocapError(f"{path}: the HIERARCHY has more than {MAX_SEGMENTS} joints and end sites")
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
                joints[stack[-1]][2][:] = floats(path, tokens[i + 1 : i + 4], "an OFFSET")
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
    except MocapError:
        raise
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
    check_rate(path, 1.0 / dt)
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
    check_point_samples(path, len(values), len(joints))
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
        local = Rotation.from_euler(order, np.column_stack(angles), degrees=True) if order else None
        if parent < 0:
            pos[name] = trans * m
            rot.append(local if local is not None else Rotation.identity(n))
        else:
            pname = joints[parent][0]
            pos[name] = pos[pname] + rot[parent].apply(trans * m)
            rot.append(rot[parent] * local if local is not None else rot[parent])  # no channels: its parent's
    if not np.all(np.isfinite(values)):
        raise MocapError(f"{path}: a frame holds values that are not finite")
    how = "BVH offsets in cm" if scale is None else f"scale {scale:g} m per unit (the map's)"
    return MocapTake(str(path), "bvh", 1.0 / dt, np.arange(n, dtype=np.float64) * dt, pos, "segment", how, "y",
                     metres_per_unit=m)  # fmt: skip
