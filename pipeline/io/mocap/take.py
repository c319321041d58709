"""What every motion-capture reader gives: a :class:`MocapTake` in metres, with what it noticed; the checks
every take passes (times, rate, plausible units); and the :class:`Reader` protocol of the format modules."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from pipeline.errors import PipelineError

INCH = 0.0254
MAX_SEGMENTS = 1000
"""A skeleton (BVH joints and end sites, ASF bones) with more is refused: a full body with hands and face has
a few hundred, and every segment costs frames x 3 numbers however few channels the file gives it."""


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


@dataclass(frozen=True)
class ReadOptions:
    """What a map may set over a file's own word: ``rate_hz`` (AMC files store none), ``scale`` (metres per
    file unit) and ``max_residual`` (C3D samples above it, in the file's units, are gaps)."""

    rate_hz: float | None = None
    scale: float | None = None
    max_residual: float | None = None


class Reader(Protocol):
    """A format module's ``read``: the file's path and bytes (read once, bounded by the caller) to a take."""

    def __call__(self, path: Path, data: bytes, options: ReadOptions) -> MocapTake: ...


def text_of(path: Path, data: bytes) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        try:
            return data.decode("latin-1")
        except UnicodeDecodeError:  # pragma: no cover - latin-1 decodes any bytes
            raise MocapError(f"{path}: not text") from None


def floats(path: Path, words: list[str], what: str) -> NDArray[np.float64]:
    try:
        out = np.asarray([float(w) for w in words], dtype=np.float64)
    except ValueError:
        raise MocapError(f"{path}: {what} is not numbers: {' '.join(words)[:60]!r}") from None
    if not np.all(np.isfinite(out)):
        raise MocapError(f"{path}: {what} is not finite")
    return out


def check_times(path: Path, t: NDArray[np.float64], what: str) -> None:
    """Frame times must be finite and strictly increasing."""
    if not np.all(np.isfinite(t)):
        raise MocapError(f"{path}: the {what} column holds values that are not numbers")
    if len(t) > 1 and np.any(np.diff(t) <= 0):
        k = int(np.argmax(np.diff(t) <= 0))
        raise MocapError(f"{path}: times do not increase at row {k + 2} ({t[k]:.6g} then {t[k + 1]:.6g} s; {what})")


PERSON_M = (1.0, 2.3)
"""How tall a recorded person's skeleton stands (or its markers reach), m."""
MAX_SPEED_M_S = 50.0
"""Faster than any hand, ball or marker a throw moves (a baseball pitch is about 45 m/s)."""


PLAUSIBILITY_PAIRS = 4096
"""Pairs of consecutive frames the checks below look at, evenly spread over the take."""


def plausibility(take: MocapTake) -> list[str]:
    """Warnings, with the likely fix, where the metres a reader made look wrong: a skeleton or a marker set
    that stands far outside a person's height, or points that move faster than anything in a throw."""
    n = len(take.t_s)
    if not take.points or not n:
        return []
    # statistics, so a sample of frame pairs does: memory stays that of the take, however long
    at = np.unique(np.linspace(0, max(n - 2, 0), min(max(n - 1, 1), PLAUSIBILITY_PAIRS)).astype(np.int64))
    pairs = np.stack([at, np.minimum(at + 1, n - 1)])
    xyz = np.stack([to_rep103(v[pairs.ravel()], take.up) for v in take.points.values()], axis=1)
    xyz = xyz.reshape(2, len(at), len(take.points), 3)  # (first or second of a pair, pairs, points, 3)
    out = []
    with np.errstate(all="ignore"):
        z = xyz[0, :, :, 2]
        finite = np.isfinite(z)
        ok = finite.sum(axis=1) >= 3
        if ok.any() and len(take.points) >= 5:
            zz = np.where(finite, z, np.nan)[ok]
            extent = float(np.median(np.nanmax(zz, axis=1) - np.nanmin(zz, axis=1)))
            if extent > 0 and not PERSON_M[0] / 2 <= extent <= PERSON_M[1] * 1.5:
                out.append(_units_warning(take, extent))
        if n > 2:
            dt = (take.t_s[pairs[1]] - take.t_s[pairs[0]])[:, None]
            speed = np.linalg.norm(xyz[1] - xyz[0], axis=2) / dt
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


MAX_POINT_SAMPLES = 10_000_000
"""Frames x segments a skeleton reader computes at most (240 MB of positions): a skeleton's points are made
from its channels, so a small file can ask for far more than it holds (1000 channel-less joints x 20,000
frames is 2e7 points from 267 kB). A 10-minute take at 120 Hz of 100 segments is 7.2e6."""


def check_point_samples(path: Path, frames: int, segments: int) -> None:
    """Refuse a skeleton take whose forward kinematics would compute more than :data:`MAX_POINT_SAMPLES`."""
    if frames * segments > MAX_POINT_SAMPLES:
        raise MocapError(
            f"{path}: {frames} frames x {segments} segments is {frames * segments:.3g} positions, more than "
            f"{MAX_POINT_SAMPLES:.0e} (split the take)"
        )


def check_rate(path: Path, rate: float) -> None:
    """A frame rate a motion-capture system records at: from 0.1 Hz to 100 kHz."""
    if not (np.isfinite(rate) and 0.1 <= rate <= 1e5):
        raise MocapError(f"{path}: a frame rate of {rate:g} Hz is no motion-capture rate (0.1 Hz to 100 kHz)")
