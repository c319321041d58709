"""Write a simulated session as motion-capture software exports it: C3D (through ``ezc3d``: markers
in mm, z up, a negative residual where a marker is not seen) and a Motive-style trajectory CSV
(millimetres, y up, empty cells where a marker is not seen). Both write into the output folder that
``pipeline simulate`` makes atomically."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from pipeline.core.session import Session

MARKERS = ("RWRIST", "BALL", "BASKET")
TOPIC_MAP = """# Map for exports written by `pipeline simulate --as-recording --format {fmt}`.
up = "{up}"

[hand]
marker = "RWRIST"

[ball]
marker = "BALL"

[target]
marker = "BASKET"
"""


def _markers(session: Session) -> NDArray[np.float64]:
    """``(n, 3 markers, 3)`` in world, m: hand, ball, and the basket held between its 10 Hz updates."""
    k = np.clip(np.searchsorted(session.basket_t, session.t, side="right") - 1, 0, len(session.basket_t) - 1)
    return np.stack([session.hand, session.ball, session.basket[k]], axis=1)


def write_c3d(session: Session, path: Path, rate_hz: float) -> Path:
    import ezc3d

    xyz = _markers(session) * 1000.0  # mm
    n = len(session.t)
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [rate_hz]
    c["parameters"]["POINT"]["LABELS"]["value"] = MARKERS
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    pts = np.ones((4, len(MARKERS), n))
    pts[:3] = np.nan_to_num(np.transpose(xyz, (2, 1, 0)))
    residual = np.where(np.isfinite(np.transpose(xyz[..., 0])), 0.0, -1.0)[None]
    c["data"]["points"] = pts
    c["data"]["meta_points"] = {"residuals": residual, "camera_masks": np.zeros((7, len(MARKERS), n), dtype=bool)}
    c.write(str(path))  # ezc3d names the file itself: it is written inside the output folder being made
    return path


def write_motive_csv(session: Session, path: Path, rate_hz: float) -> Path:
    """Motive's layout: a header line, a Type/Name/ID/Position block, ``Frame,Time (Seconds),X,Y,Z,...``."""
    world = _markers(session) * 1000.0
    yup = world[..., [1, 2, 0]]  # REP 103 (x, y, z) -> Motive's y-up (file x = world y, y = z, z = x)
    cols = len(MARKERS) * 3
    head = [
        "Format Version,1.23,Take Name,simulated,Capture Frame Rate,"
        f"{rate_hz:.6f},Export Frame Rate,{rate_hz:.6f},Rotation Type,Quaternion,Length Units,Millimeters,"
        "Coordinate Space,Global",
        "",
        ",Type," + ",".join(["Marker"] * cols),
        ",Name," + ",".join(m for m in MARKERS for _ in range(3)),
        ",ID," + ",".join(str(i + 1) for i in range(len(MARKERS)) for _ in range(3)),
        ",," + ",".join(["Position"] * cols),
        "Frame,Time (Seconds)," + ",".join(["X", "Y", "Z"] * len(MARKERS)),
    ]
    flat = yup.reshape(len(session.t), cols)
    cells = np.where(np.isfinite(flat), np.char.mod("%.4f", np.nan_to_num(flat)), "")
    rows = [f"{k},{t:.6f}," + ",".join(r) for k, (t, r) in enumerate(zip(session.t, cells.tolist(), strict=True))]
    Path(path).write_text("\n".join(head + rows) + "\n")
    return path
