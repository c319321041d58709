"""Figures (PNG, matplotlib with the non-interactive Agg backend)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from pipeline.io.atomic import atomic_file


def _save(fig: plt.Figure, path: Path) -> None:
    try:
        with atomic_file(Path(path)) as tmp:
            fig.savefig(tmp, dpi=120, bbox_inches="tight", format="png")
    finally:
        plt.close(fig)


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


def velocity_profiles(
    times: list[NDArray[np.float64]],
    velocities: list[NDArray[np.float64]],
    durations: NDArray[np.float64],
    goals_xy: NDArray[np.float64],
    base_xy: tuple[float, float] | None,
    path: Path,
    knots: NDArray[np.float64] | None = None,
) -> None:
    """Hand speed of every example over time ``times[i] (n_i,)`` s from hand velocities ``(n_i, 3)`` m/s
    and durations ``(n,)`` s (the paper's Fig. 2), coloured by the distance of the goal ``(n, 2)`` from
    the thrower; with ``knots``, a second panel over normalized time s = t / T with the common knots marked."""
    panels = 1 if knots is None else 2
    fig, axes = plt.subplots(1, panels, figsize=(7 * panels, 4), squeeze=False)
    cmap = plt.get_cmap("viridis")
    origin = np.asarray(base_xy) if base_xy is not None else goals_xy.mean(axis=0)
    dist = np.linalg.norm(goals_xy - origin, axis=1)
    lo, hi = float(dist.min()), float(dist.max())
    for i in np.argsort(dist):
        speed = np.linalg.norm(velocities[i], axis=1)
        color = cmap((dist[i] - lo) / max(hi - lo, 1e-9))
        axes[0, 0].plot(times[i] * 1000, speed, color=color, lw=0.8)
        if knots is not None:
            axes[0, 1].plot(times[i] / durations[i], speed, color=color, lw=0.8)
    axes[0, 0].set_xlabel("time (ms)")
    axes[0, 0].set_title(f"Hand speed of {len(times)} example movements")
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


def timing_maps(
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    values: dict[str, NDArray[np.float64]],
    goals: NDArray[np.float64],
    own: dict[str, NDArray[np.float64]],
    path: Path,
) -> None:
    """The timing function over the goal area (the paper's Figs. 4 and 7): one map per output
    ``values[name] (ny, nx)`` (s; NaN where refused), with the examples' own values ``own[name] (n,)``
    drawn at their goals on the same colour scale."""
    fig, axes = plt.subplots(1, len(values), figsize=(6.2 * len(values), 4.2), squeeze=False)
    for ax, (name, grid) in zip(axes[0], values.items(), strict=True):
        # colour scale of the examples' own values (+-20 %): extrapolated predictions far outside it saturate
        span = float(np.ptp(own[name])) or abs(float(own[name][0])) or 1.0
        lo, hi = float(np.min(own[name])) - 0.2 * span, float(np.max(own[name])) + 0.2 * span
        im = ax.pcolormesh(x, y, grid, cmap="viridis", vmin=lo, vmax=hi, shading="auto")
        ax.contour(x, y, grid, levels=np.linspace(lo, hi, 9), colors="white", linewidths=0.5, alpha=0.7)
        ax.scatter(
            goals[:, 0],
            goals[:, 1],
            c=own[name],
            cmap="viridis",
            vmin=lo,
            vmax=hi,
            edgecolors="black",
            s=36,
            linewidths=0.8,
            label="examples (own value)",
        )
        ax.set_aspect("equal")
        ax.set_title(name.replace("_s", " (s)").replace("_", " "))
        ax.set_xlabel("goal x (m)")
        ax.set_ylabel("goal y (m)")
        fig.colorbar(im, ax=ax, label="s (white: refused)", shrink=0.85, extend="both")
    axes[0, 0].legend(loc="lower left", fontsize=8)
    _save(fig, path)


def coverage_map(
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    status: NDArray[np.int64],
    support: NDArray[np.int64],
    goals: NDArray[np.float64],
    path: Path,
    radius: NDArray[np.float64] | None = None,
    proposals: NDArray[np.float64] | None = None,
) -> None:
    """Where synthesis is interpolated, extrapolated or refused over the goal area, with the number
    of examples that carry weight; with ``radius (ny, nx)`` (m) its 90 % landing radius as dashed
    contours (cm), and ``proposals (k, 2)``, the goals to demonstrate next, as stars."""
    from matplotlib.colors import ListedColormap

    fig, ax = plt.subplots(figsize=(7.5, 4.6))
    colors = ["#cfe8cf", "#f6dfa8", "#e8b0b0", "#b9b0e8"]
    cmap = ListedColormap(colors)
    ax.pcolormesh(x, y, status, cmap=cmap, vmin=-0.5, vmax=3.5, shading="auto")
    cs = ax.contour(x, y, support, levels=[1, 2, 3, 5, 8], colors="0.3", linewidths=0.7)
    ax.clabel(cs, fmt="%d", fontsize=7)
    ax.scatter(goals[:, 0], goals[:, 1], c="black", s=14, label="example goals")
    handles: list[Any] = [plt.Rectangle((0, 0), 1, 1, color=c) for c in colors] + [ax.collections[-1]]
    labels = [
        "interpolated (inside the goals' hull)",
        "extrapolated",
        "refused (no support, undetermined, implausible timing, or a predicted miss)",
        "beyond the arm's joint limits (refused; --allow-over-limits)",
        "example goals",
    ]
    if radius is not None and np.isfinite(radius).any():
        rc = ax.contour(x, y, radius * 100, levels=6, colors="#2050a0", linewidths=0.8, linestyles="dashed")
        ax.clabel(rc, fmt="%.1f cm", fontsize=7)
        handles.append(plt.Line2D([], [], color="#2050a0", linestyle="dashed"))
        labels.append("90 % landing radius (cm)")
    if proposals is not None and len(proposals):
        star = ax.scatter(proposals[:, 0], proposals[:, 1], marker="*", s=160, c="#d03030", edgecolors="black",
                          linewidths=0.6, zorder=5)  # fmt: skip
        for k, (px, py) in enumerate(proposals[:, :2]):
            ax.annotate(str(k + 1), (px, py), textcoords="offset points", xytext=(6, 4), fontsize=8)
        handles.append(star)
        labels.append("demonstrate next (in order)")
    ax.legend(
        handles,
        labels,
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        fontsize=8,
    )
    ax.set_aspect("equal")
    ax.set_xlabel("goal x (m)")
    ax.set_ylabel("goal y (m)")
    ax.set_title("Coverage of the goal area (contours: examples with weight)")
    _save(fig, path)


def per_example_bars(
    ids: list[str], series: dict[str, NDArray[np.float64]], ylabel: str, title: str, path: Path
) -> None:
    """Grouped bars, one group per example (x axis), one bar per series."""
    n, k = len(ids), len(series)
    fig, ax = plt.subplots(figsize=(max(7.0, 0.16 * n * k + 2), 3.8))
    width = 0.8 / max(k, 1)
    for j, (name, vals) in enumerate(series.items()):
        ax.bar(np.arange(n) + (j - (k - 1) / 2) * width, vals, width, label=name)
    ax.set_xticks(np.arange(n))
    ax.set_xticklabels([i[-18:] for i in ids], rotation=90, fontsize=6)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    if k > 1:
        ax.legend(fontsize=8)
    _save(fig, path)


def goal_scatter(
    goals: NDArray[np.float64], values: dict[str, NDArray[np.float64]], label: str, title: str, path: Path
) -> None:
    """One map per entry: each example's goal coloured by its value (NaN drawn as an open circle)."""
    cols = min(2, len(values))
    rows = -(-len(values) // cols)
    fig, axes2 = plt.subplots(rows, cols, figsize=(6.0 * cols, 3.6 * rows), squeeze=False)
    axes = axes2.reshape(1, -1)
    for ax in axes[0][len(values) :]:
        ax.set_visible(False)
    finite = np.concatenate([v[np.isfinite(v)] for v in values.values()] + [np.zeros(1)])
    vmax = float(np.percentile(finite, 98)) if finite.size > 1 else 1.0
    for ax, (name, v) in zip(axes[0], values.items(), strict=False):
        ok = np.isfinite(v)
        sc = ax.scatter(
            goals[ok, 0],
            goals[ok, 1],
            c=v[ok],
            cmap="magma_r",
            vmin=0,
            vmax=max(vmax, 1e-9),
            s=40,
            edgecolors="black",
            linewidths=0.5,
        )
        ax.scatter(goals[~ok, 0], goals[~ok, 1], facecolors="none", edgecolors="red", s=40)
        refused = f", {int((~ok).sum())} refused (red rings)" if (~ok).any() else ""
        ax.set_title(f"{name}: mean {np.nanmean(v) if ok.any() else np.nan:.2f}{refused}", fontsize=10)
        ax.set_aspect("equal")
        ax.set_xlabel("goal x (m)")
        ax.set_ylabel("goal y (m)")
        fig.colorbar(sc, ax=ax, label=label, shrink=0.85)
    fig.suptitle(title)
    _save(fig, path)


def limit_use_map(ids: list[str], ratios: NDArray[np.float64], joints: list[str], title: str, path: Path) -> None:
    """Peak joint speed over its limit, examples x joints (> 1: the limit is exceeded)."""
    fig, ax = plt.subplots(figsize=(max(6.0, 0.14 * len(ids) + 2.5), 3.6))
    im = ax.imshow(ratios.T, aspect="auto", cmap="RdYlGn_r", vmin=0, vmax=max(2.0, float(ratios.max())))
    ax.set_yticks(np.arange(len(joints)))
    ax.set_yticklabels(joints, fontsize=8)
    ax.set_xticks(np.arange(len(ids)))
    ax.set_xticklabels([i[-18:] for i in ids], rotation=90, fontsize=6)
    ax.set_title(title)
    fig.colorbar(im, ax=ax, label="peak speed / limit")
    _save(fig, path)
