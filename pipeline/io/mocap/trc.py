"""OpenSim TRC marker files, tab- or comma-separated (``FORMATS.md``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.io.mocap.take import MocapError, MocapTake, ReadOptions, check_times, text_of


def read(path: Path, data: bytes, options: ReadOptions) -> MocapTake:
    """An OpenSim TRC marker file (tab- or comma-separated): ``PathFileType``; the keys ``DataRate ...
    Units`` and their values; ``Frame# Time name...``; ``X1 Y1 Z1 ...``; then one row per frame (an empty
    cell: the marker is missing). Y up, as OpenSim's; Units (mm, cm, m) to metres."""
    scale = options.scale
    lines = text_of(path, data).splitlines()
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
    check_times(path, t, "Time")
    notes = []
    if declared is not None and declared != len(values):
        notes.append(f"the header's NumFrames says {declared}; the file holds {len(values)} whole rows, which are read")
    points = {name: values[:, c] * m for name, c in cols.items()}
    how = f"Units {units}" if scale is None else f"scale {scale:g} m per unit (the map's)"
    return MocapTake(str(path), "trc", rate, t, points, "marker", how, "y", "DataRate", notes=notes, metres_per_unit=m)
