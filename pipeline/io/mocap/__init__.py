"""Motion-capture exports: skeletons (ASF/AMC, BVH) and marker trajectories (C3D, TRC, Motive/Nexus CSV).

One module per format family behind one :class:`~pipeline.io.mocap.take.Reader` protocol; each gives a
:class:`MocapTake`: named points (skeleton segments or markers) at the file's rate, in metres and the
file's axes (:func:`to_rep103` turns them), NaN where a sample is invalid, with an account of what no
point carries and notes on how the reader decided. The rules are in ``pipeline/io/FORMATS.md``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.core.transforms import MAX_DISTANCE_M, valid_position
from pipeline.io.mocap.asf_amc import read as read_amc
from pipeline.io.mocap.bvh import read as read_bvh
from pipeline.io.mocap.c3d import read as read_c3d
from pipeline.io.mocap.csv import read as read_csv
from pipeline.io.mocap.take import MocapError, MocapTake, Reader, ReadOptions, check_rate, plausibility, to_rep103
from pipeline.io.mocap.trc import read as read_trc

__all__ = [
    "MOCAP_SUFFIXES",
    "READERS",
    "RECORDING_SUFFIXES",
    "MocapError",
    "MocapTake",
    "ReadOptions",
    "Reader",
    "detect_mocap",
    "read_mocap",
    "to_rep103",
]

MOCAP_SUFFIXES = {".amc": "asf/amc", ".bvh": "bvh", ".c3d": "c3d", ".csv": "csv", ".trc": "trc"}
RECORDING_SUFFIXES = (".mcap", ".bag", ".c3d", ".bvh", ".amc", ".csv", ".trc")
"""What a folder is searched for; each file found is then read by what it holds (:func:`detect_mocap`)."""
READERS: dict[str, Reader] = {"asf/amc": read_amc, "bvh": read_bvh, "c3d": read_c3d, "trc": read_trc,
                              "csv": read_csv}  # fmt: skip
"""The reader of each format :func:`detect_mocap` names."""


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
        take = READERS[kind](path, text_or_bytes, ReadOptions(rate_hz, scale, max_residual))
        if hinted is not None and hinted != kind:
            take.notes.append(f"named {path.suffix} but holds a {kind} file: read as {kind}")
        check_rate(path, take.rate_hz)
        far = 0
        for xyz in take.points.values():
            bad = ~valid_position(xyz) & np.all(np.isfinite(xyz), axis=1)
            xyz[bad] = np.nan
            far += int(bad.sum())
        if far:
            take.notes.append(f"{far} samples beyond {MAX_DISTANCE_M:g} m of the origin made invalid (damaged values)")
        take.notes += plausibility(take)
        return take
    except MocapError:
        raise
    except (ValueError, IndexError, KeyError, TypeError, OverflowError, ZeroDivisionError) as exc:
        # what a damaged file makes numpy, scipy or pandas raise where no check above names it
        raise MocapError(
            f"{path}: malformed {kind} file ({type(exc).__name__}: {str(exc).splitlines()[0][:80]})"
        ) from None
