"""Figures (PNG, matplotlib with the non-interactive Agg backend)."""

from __future__ import annotations

import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from pipeline.demonstrations import Demonstrations


def _save(fig: plt.Figure, path: Path) -> None:
    path = Path(path)
    with tempfile.NamedTemporaryFile(dir=path.parent, prefix=f".{path.name}.", suffix=".png", delete=False) as f:
        tmp = Path(f.name)
    try:
        fig.savefig(tmp, dpi=120, bbox_inches="tight")
        tmp.chmod(0o644)
        tmp.replace(path)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)


def error_heatmaps(
    goals: NDArray[np.float64], errors: dict[str, NDArray[np.float64] | None], path: Path, title: str
) -> None:
    """One heat map (x, y -> landing error in cm) per entry, as the paper's Fig. 3, on a shared scale."""
    panels = {k: v for k, v in errors.items() if v is not None}
    xs, ys = np.unique(goals[:, 0]), np.unique(goals[:, 1])
    fig, axes = plt.subplots(1, len(panels), figsize=(6.5 * len(panels), 3.8), squeeze=False)
    vmax = max(float(np.percentile(v * 100, 99.5)) for v in panels.values())
    for ax, (name, err) in zip(axes[0], panels.items(), strict=True):
        grid = np.full((len(ys), len(xs)), np.nan)
        grid[np.searchsorted(ys, goals[:, 1]), np.searchsorted(xs, goals[:, 0])] = err * 100
        im = ax.imshow(
            grid, origin="lower", extent=(xs[0], xs[-1], ys[0], ys[-1]), cmap="magma", vmin=0, vmax=vmax, aspect="equal"
        )
        ax.set_title(f"{name}\nmean {np.mean(err) * 100:.2f} cm, max {np.max(err) * 100:.2f} cm", fontsize=10)
        ax.set_xlabel("basket x (m)")
        ax.set_ylabel("basket y (m)")
        fig.colorbar(im, ax=ax, label="landing error (cm)", shrink=0.8)
    fig.suptitle(title)
    _save(fig, path)


def velocity_profiles(demos: Demonstrations, path: Path, knots: NDArray[np.float64] | None = None) -> None:
    """Hand speed of every example over time (the paper's Fig. 2); common knots as ticks if given."""
    if demos.velocities is None:
        raise ValueError("the demonstrations carry no velocities")
    fig, ax = plt.subplots(figsize=(7, 4))
    cmap = plt.get_cmap("viridis")
    dist = np.linalg.norm(demos.goals - demos.goals.mean(axis=0), axis=1)
    order = np.argsort(dist)
    for rank, i in enumerate(order):
        speed = np.linalg.norm(demos.velocities[i], axis=1)
        ax.plot(demos.times[i] * 1000, speed, color=cmap(rank / max(len(order) - 1, 1)), lw=0.8)
    if knots is not None:
        for k in np.unique(knots)[1:-1]:
            ax.axvline(k * float(np.mean(demos.durations)) * 1000, color="0.8", lw=0.5, zorder=0)
    ax.set_xlabel("time (ms)")
    ax.set_ylabel("hand speed (m/s)")
    ax.set_title(f"Hand speed of {len(demos)} example throws")
    ax.grid(alpha=0.3)
    _save(fig, path)
