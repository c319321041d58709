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
    """One heat map (x, y -> landing error in cm) per entry, as the paper's Fig. 3, each on its own scale."""
    panels = {k: v for k, v in errors.items() if v is not None}
    xs, ys = np.unique(goals[:, 0]), np.unique(goals[:, 1])
    fig, axes = plt.subplots(1, len(panels), figsize=(6.5 * len(panels), 3.8), squeeze=False)
    for ax, (name, err) in zip(axes[0], panels.items(), strict=True):
        vmax = float(np.max(err)) * 100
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
    """Hand speed of every example over time (the paper's Fig. 2); with ``knots``, a second panel over
    normalized time s = t / T with the common knots marked."""
    if demos.velocities is None:
        raise ValueError("the demonstrations carry no velocities")
    panels = 1 if knots is None else 2
    fig, axes = plt.subplots(1, panels, figsize=(7 * panels, 4), squeeze=False)
    cmap = plt.get_cmap("viridis")
    origin = np.asarray(demos.base_xy) if demos.base_xy is not None else demos.goals.mean(axis=0)
    dist = np.linalg.norm(demos.goals[:, :2] - origin, axis=1)
    lo, hi = float(dist.min()), float(dist.max())
    for i in np.argsort(dist):
        speed = np.linalg.norm(demos.velocities[i], axis=1)
        color = cmap((dist[i] - lo) / max(hi - lo, 1e-9))
        axes[0, 0].plot(demos.times[i] * 1000, speed, color=color, lw=0.8)
        if knots is not None:
            axes[0, 1].plot(demos.times[i] / demos.durations[i], speed, color=color, lw=0.8)
    axes[0, 0].set_xlabel("time (ms)")
    axes[0, 0].set_title(f"Hand speed of {len(demos)} example movements")
    if knots is not None:
        inner = np.unique(knots)[1:-1]
        for k in inner:
            axes[0, 1].axvline(k, color="0.75", lw=0.5, zorder=0)
        axes[0, 1].set_xlabel("normalized time s = t / T")
        axes[0, 1].set_title(f"Normalized, with the {len(inner)} common knots")
    for ax in axes[0]:
        ax.set_ylabel("hand speed (m/s)")
        ax.grid(alpha=0.3)
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(lo, hi))
    fig.colorbar(sm, ax=list(axes[0]), label="goal distance from the thrower (m)")
    _save(fig, path)
