"""C3D marker trajectories through ezc3d, SGI/MIPS files through the ``c3d`` package (``FORMATS.md``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from pipeline.io.mocap.take import INCH, MocapError, MocapTake, ReadOptions, check_rate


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
    scale: float = -1.0
    """POINT:SCALE: negative for float data, else the factor of 16-bit integers to the file's units."""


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
        float(np.asarray(params["SCALE"]["value"]).ravel()[0]) if "SCALE" in params else -1.0,
    )


class NativeCrash(Exception):
    """ezc3d ended its process (a damaged file it trusts): said, instead of ending ours."""


def _isolated(path: Path) -> _C3dData:
    """:func:`_c3d_ezc3d` in a forked child, so that a file that crashes ezc3d (it trusts the sizes and
    links of a parameter section that :func:`check_parameters` cannot all foresee) is refused with a
    reason instead of ending this process."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("fork")) as pool:
        try:
            return pool.submit(_c3d_ezc3d, path).result()
        except BrokenProcessPool:
            raise NativeCrash("ezc3d crashed reading it: its parameter section or data is damaged") from None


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
                    np.transpose(data[:, :, :3], (2, 1, 0)), data[:, :, 3].T, pf, a_labels, a_samples,
                    float(reader.point_scale))  # fmt: skip


def _text(values: list[str]) -> tuple[list[str], bool]:
    """C3D strings as text: ezc3d hands bytes that are not UTF-8 over as surrogate escapes, which no writer
    can encode; such bytes are read as Latin-1 (C3D predates UTF-8, and many systems wrote it). True if any
    string needed it."""
    out, legacy = [], False
    for v in values:
        raw = v.encode("utf-8", "surrogateescape") if isinstance(v, str) else bytes(v)
        try:
            out.append(raw.decode("utf-8"))
        except UnicodeDecodeError:
            out.append(raw.decode("latin-1"))
            legacy = True
    return out, legacy


def _processor(data: bytes) -> int:
    """The parameter section's processor type: 84 Intel, 85 DEC, 86 SGI/MIPS (0 if unreadable)."""
    at = max(0, data[0] - 1) * 512 + 3 if data else len(data)
    return data[at] if at < len(data) else 0


PROCESSORS = {84: "Intel", 85: "DEC", 86: "SGI/MIPS"}
TYPE_BYTES = {-1: 1, 1: 1, 2: 2, 4: 4}
"""C3D parameter types: char, byte, 16-bit integer, float."""


def check_parameters(path: Path, data: bytes, proc: int) -> None:
    """Walk the parameter section record by record and refuse, naming the parameter, any record whose
    name, dimensions, data or link to the next record reach past the section (or the file)."""
    if len(data) < 512 or data[1] != 0x50:
        raise MocapError(f"{path}: not a C3D file (no parameter-section key in its header)")
    start = max(0, data[0] - 1) * 512
    if start + 4 > len(data):
        raise MocapError(f"{path}: its header points to a parameter section past the end of the file")
    end = min(len(data), start + max(1, data[start + 2]) * 512)
    order = ">" if proc == 86 else "<"
    pos, group = start + 4, "?"
    groups: dict[int, str] = {}
    members: list[tuple[int, str]] = []

    def finish() -> None:  # every parameter in a group the section declares, each group once
        for gid, pname in members:
            if gid not in groups:
                raise MocapError(f"{path}: the parameter section is damaged: {pname} is in no group (id {gid})")

    for _ in range(100_000):
        if pos + 2 > end:
            return finish()
        nchars = int.from_bytes(data[pos : pos + 1], "little", signed=True)
        ident = int.from_bytes(data[pos + 1 : pos + 2], "little", signed=True)
        if nchars == 0 or ident == 0:
            return finish()
        name_end = pos + 2 + abs(nchars)
        name = data[pos + 2 : name_end].decode("latin-1").strip()
        if name_end + 2 > end or not name.isprintable():
            raise MocapError(f"{path}: the parameter section is damaged: record {name!r} runs past its end")
        link = int.from_bytes(data[name_end : name_end + 2], "big" if order == ">" else "little", signed=True)
        if ident < 0:
            group = name
            if -ident in groups or name in groups.values():
                raise MocapError(f"{path}: the parameter section is damaged: group {name!r} (id {-ident}) twice")
            groups[-ident] = name
            desc = name_end + 2
            if desc + 1 > end or desc + 1 + data[desc] > end:
                raise MocapError(f"{path}: the parameter section is damaged: group {name!r} runs past its end")
        else:
            members.append((ident, name))
            head = name_end + 2
            if head + 2 > end:
                raise MocapError(f"{path}: the parameter section is damaged at {group}:{name}")
            kind = int.from_bytes(data[head : head + 1], "little", signed=True)
            ndims = data[head + 1]
            if kind not in TYPE_BYTES or ndims > 7 or head + 2 + ndims > end:
                raise MocapError(f"{path}: the parameter section is damaged: {group}:{name} has type {kind}, "
                                 f"{ndims} dimensions")  # fmt: skip
            dims = list(data[head + 2 : head + 2 + ndims])
            listed = name.upper().startswith(("LABELS", "DESCRIPTIONS", "UNITS"))
            if group.upper() in ("POINT", "ANALOG") and listed and kind == -1 and ndims not in (1, 2):
                raise MocapError(f"{path}: the parameter section is damaged: {group}:{name} is no list of names "
                                 f"({ndims} dimensions)")  # fmt: skip
            size = TYPE_BYTES[kind] * int(np.prod(dims, dtype=np.int64))
            if head + 2 + ndims + size > end:
                raise MocapError(
                    f"{path}: the parameter section is damaged: {group}:{name}'s dimensions {dims} ask for "
                    f"{size} bytes past the section's end"
                )
        if link == 0:
            return finish()
        nxt = name_end + link
        if nxt <= pos or nxt > end:
            raise MocapError(f"{path}: the parameter section is damaged: the record after {group}:{name} is not in it")
        pos = nxt


def read(path: Path, data: bytes, options: ReadOptions) -> MocapTake:
    """C3D marker trajectories (``ezc3d``; SGI/MIPS files, which ezc3d cannot read, through the ``c3d``
    package): the first POINT:USED labels (LABELS, then LABELS2, ...), the rate, POINT:UNITS to metres;
    samples with a negative residual (the C3D mark of an invalid point) become NaN; analog channels are
    counted. Rules in ``pipeline/io/FORMATS.md``."""
    scale, max_residual = options.scale, options.max_residual
    proc = _processor(data)  # the file's bytes, read once by the caller
    check_parameters(path, data, proc)  # ezc3d trusts the section's sizes: a damaged one crashes it
    try:
        c = _c3d_package(path) if proc == 86 else _isolated(path)
    except NativeCrash as exc:
        raise MocapError(f"{path}: not a readable C3D file ({exc})") from None
    except Exception as exc:  # either backend raises plain RuntimeError/IOError/struct.error for damaged files
        kind = PROCESSORS.get(proc, f"unknown processor type {proc}")
        raise MocapError(
            f"{path}: not a readable C3D file ({kind} number format; "
            f"{str(exc).splitlines()[0][:80] if str(exc) else type(exc).__name__})"
        ) from None
    notes: list[str] = []
    c.labels, legacy = _text(c.labels)
    c.units, legacy_units = _text(c.units)
    c.analog_labels, legacy_analog = _text(c.analog_labels)
    if legacy or legacy_units or legacy_analog:
        notes.append("some labels are not UTF-8: read as Latin-1")
    if not (np.isfinite(c.scale) and c.scale != 0):
        raise MocapError(f"{path}: POINT:SCALE is {c.scale!r}, not a scale (its positions would all be invalid)")
    n_points, n = c.xyz.shape[1], c.xyz.shape[2]
    units = c.units[0].replace("\x00", "").strip().lower() if c.units else "mm"
    factor = {"mm": 1e-3, "cm": 1e-2, "m": 1.0, "in": INCH}.get(units)
    if scale is None and factor is None:
        raise MocapError(f"{path}: POINT:UNITS is {units!r}; give scale (metres per unit) in the map")
    m = float(scale if scale is not None else factor)  # type: ignore[arg-type]
    if not (np.isfinite(c.rate) and c.rate > 0):
        raise MocapError(f"{path}: POINT:RATE is {c.rate!r}, not a positive number of frames per second")
    check_rate(path, c.rate)
    labels = [s.replace("\x00", "").strip() for s in c.labels[:n_points]]
    if len(c.labels) > n_points:
        notes.append(
            f"POINT:LABELS lists {len(c.labels)} names for {n_points} points (POINT:USED): the first are labels"
        )
    if len(labels) < n_points:
        notes.append(f"{n_points - len(labels)} points without a label are named POINT{len(labels) + 1}...")
        labels += [f"POINT{k + 1}" for k in range(len(labels), n_points)]
    labels, dup = _distinct(labels)
    if n_points == 0:
        notes.append("an analog-only C3D: no marker positions (its analog channels are counted as skipped)")
    if dup:
        notes.append("duplicate labels kept as distinct markers: " + ", ".join(dup))
    declared = _c3d_declared_frames(data, proc)
    if declared is not None and declared != n:
        if not _whole_frames(data, proc, n):
            raise MocapError(f"{path}: {n} frames of the {declared} its header declares (the file is cut)")
        notes.append(f"the header declares {declared} frames; the data holds {n} whole frames, which are read")
    points = {}
    for k, label in enumerate(labels):
        xyz = c.xyz[:, k, :].T * m
        res = c.residual[k]
        bad = (res < 0) | ~np.all(np.isfinite(xyz), axis=1)
        if max_residual is not None:
            bad |= res > max_residual
        xyz[bad] = np.nan
        points[label] = xyz
    skipped = [(name.strip(), "c3d analog", "skipped", "analog channels carry no positions", c.analog_samples)
               for name in c.analog_labels] if c.analog_samples else []  # fmt: skip
    how = (
        (f"POINT:UNITS {units}" if c.units else "no POINT:UNITS: mm assumed")
        if scale is None
        else f"scale {scale:g} m per unit (the map's)"
    )
    if proc == 86:
        notes.append("SGI/MIPS number format, read with the c3d package")
    return MocapTake(str(path), "c3d", c.rate, np.arange(n) / c.rate, points, "marker", how, "z",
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


def _whole_frames(data: bytes, proc: int, n: int) -> bool:
    """Whether the data section holds exactly ``n`` whole frames (to the end of the file or of its last
    512-byte block): a header that declares other frames is then wrong, not the file cut."""
    import struct

    if len(data) < 20:
        return False
    size = len(data)
    order = ">" if proc == 86 else "<"
    points, analog = struct.unpack(order + "HH", data[2:6])
    data_block = struct.unpack(order + "H", data[16:18])[0]
    sign = (data[12] if proc == 86 else data[15 if proc == 84 else 13]) & 0x80  # the scale's sign bit
    frame = (4 * points + analog) * (4 if sign else 2)  # a negative scale: floats, else 16-bit integers
    held = size - (data_block - 1) * 512
    pad = held - n * frame  # zeros up to the end of the last 512-byte block, if the writer padded it
    return frame > 0 and (pad == 0 or (0 < pad < 512 and size % 512 == 0 and not any(data[size - pad :])))


def _c3d_declared_frames(data: bytes, proc: int) -> int | None:
    """Frames the C3D header declares (first and last frame, 16-bit words 4-5), in the byte order of the
    parameter section's processor type; None where they cannot say (more than 65535 frames)."""
    if len(data) < 12:
        return None
    first, last = np.frombuffer(data[6:10], dtype=">u2" if proc == 86 else "<u2")
    if last >= 65535 or last < first:
        return None
    return int(last) - int(first) + 1
