"""Marker-trajectory CSV exports: OptiTrack Motive and Vicon Nexus (``FORMATS.md``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from pipeline.io.mocap.take import MocapError, MocapTake, ReadOptions, check_times, text_of


def read(path: Path, data: bytes, options: ReadOptions) -> MocapTake:
    """A marker-trajectory CSV export: OptiTrack Motive (header rows with ``Frame,Time (Seconds)``, marker
    names on a ``Name`` row, ``X,Y,Z`` columns, length units in the first row) or Vicon Nexus
    (``Trajectories`` / rate / marker row / ``Frame,Sub Frame,X,Y,Z,...`` / units row, mm)."""
    import pandas as pd

    scale = options.scale
    text = text_of(path, data)
    lines = text.splitlines()
    if not lines:
        raise MocapError(f"{path}: empty")
    if lines[0].startswith("Format Version") or "Take Name" in lines[0]:
        return _motive(path, lines, scale, pd)
    starts = [k for k, ln in enumerate(lines) if ln.strip().strip(",").lower() == "trajectories"]
    if starts and (starts[0] == 0 or lines[0].strip().strip(",").lower() == "devices"):
        return _nexus(path, lines[starts[0] :], scale, pd, skipped_rows=starts[0])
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


def _table(path: Path, body: list[str], pd: object) -> NDArray[np.float64]:
    """The numbers of the data rows ``(frames, columns)``, NaN where a cell is empty or not a number: the
    rows split by the csv module (quotes honoured) and converted at once (a DataFrame of 10^5 marker
    columns took 30 s to build, and a per-column conversion as long again)."""
    import csv

    rows = [r for r in csv.reader(ln for ln in body if ln.strip())]
    width = max((len(r) for r in rows), default=0)
    if not rows or width == 0:
        raise MocapError(f"{path}: no frames")
    short = [k for k, r in enumerate(rows) if len(r) < width]  # a trailing cell left out: padded, empty
    for k in short:
        rows[k] = rows[k] + [""] * (width - len(rows[k]))
    cells = np.array(rows, dtype=object)
    flat = pd.to_numeric(cells.ravel(), errors="coerce")  # type: ignore[attr-defined]
    return np.asarray(flat, dtype=np.float64).reshape(len(rows), width)


def _motive(path: Path, lines: list[str], scale: float | None, pd: object) -> MocapTake:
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
    values = _table(path, lines[header + 1 :], pd)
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
        given = np.isfinite(t_col)
        rel = t_col[given] - t_col[given][0] - t[given] if given.any() else np.zeros(0)
        off = float(np.max(np.abs(rel))) if rel.size else 0.0
        if off > 1.5e-3:  # more than the column's rounding: the file disagrees with itself
            raise MocapError(
                f"{path}: the Time column is {off * 1000:.1f} ms away from Frame / Export Frame Rate ({rate:g} Hz)"
            )
        rate_note = (
            f"Export Frame Rate; times are Frame / {rate:g} Hz (the Time column, rounded, agrees to "
            f"{off * 1000:.2f} ms" + (f"; {int((~given).sum())} of its values are not numbers)" if not given.all()
                                      else ")")
        )  # fmt: skip
    else:
        t = t_col - t_col[0]
        rate = 1.0 / float(np.median(np.diff(t)))
        why = "the Frame column holds values that are not numbers" if np.isfinite(rate) else "no Export Frame Rate"
        rate_note = f"{why}: from the Time column (Motive rounds it to the millisecond)"
        notes.append(rate_note)
    check_times(path, t, "Frame / Time")
    if empty:
        notes.append("the export holds frames but no marker or rigid-body columns (export them from Motive)")
    points = {name: values[:, c] * m for name, c in cols.items()}
    how = f"Length Units {units}" if scale is None else f"scale {scale:g} m per unit (the map's)"
    return MocapTake(str(path), "csv", rate, t, points, "marker", how, "y", rate_note, notes=notes, metres_per_unit=m)


def _nexus(path: Path, lines: list[str], scale: float | None, pd: object, skipped_rows: int = 0) -> MocapTake:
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
    values = _table(path, body, pd)
    units = next((u.strip() for u in units_row if u.strip()), "mm")
    factor = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}.get(units)
    if scale is None and factor is None:
        raise MocapError(f"{path}: units {units!r}; give scale (metres per unit) in the map")
    m = scale if scale is not None else float(factor)  # type: ignore[arg-type]
    frames = values[:, 0]
    check_times(path, frames, "Frame")
    points = {name: values[:, c] * m for name, c in cols.items()}
    how = f"units {units}" if scale is None else f"scale {scale:g} m per unit (the map's)"
    skipped = [("Devices", "csv section", "skipped", "analog device rows carry no positions", skipped_rows)]
    return MocapTake(str(path), "csv", rate, (frames - frames[0]) / rate, points, "marker", how, "z",
                     skipped=skipped if skipped_rows else [], metres_per_unit=m)  # fmt: skip
