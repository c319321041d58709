"""Ballistic flight of a released ball (Ude et al. 2010, §IV, eq. 13), in ``world`` (REP 103: z up, metres).

All functions are vectorized over a leading batch axis: positions and velocities ``(n, 3)``.
Air drag is neglected, as in the paper.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.errors import PipelineError

GRAVITY = 9.81
"""Gravitational acceleration, m/s^2, acting along -z."""


class BallisticsError(PipelineError, ValueError):
    """A throw that cannot be designed or evaluated."""


def _as_batch(x: ArrayLike, name: str) -> NDArray[np.float64]:
    a = np.atleast_2d(np.asarray(x, dtype=np.float64))
    if a.shape[-1] != 3:
        raise BallisticsError(f"{name} must have 3 coordinates (x, y, z), got shape {a.shape}")
    return a


def flight(release: ArrayLike, velocity: ArrayLike, t: ArrayLike, gravity: float = GRAVITY) -> NDArray[np.float64]:
    """Ball positions ``(n, len(t), 3)`` at times ``t`` (s) after release from ``release`` with ``velocity``."""
    p0 = _as_batch(release, "release")
    v0 = _as_batch(velocity, "velocity")
    tt = np.asarray(t, dtype=np.float64)[None, :, None]
    acc = np.array([0.0, 0.0, -gravity])
    return p0[:, None, :] + v0[:, None, :] * tt + 0.5 * acc * tt**2


def descent_time(
    release: ArrayLike, velocity: ArrayLike, height: float | ArrayLike, gravity: float = GRAVITY
) -> NDArray[np.float64]:
    """Time (s) after release at which the ball, descending, passes through ``height`` (m), ``(n,)``.

    NaN where the ball never reaches that height (it starts below it and does not rise enough).
    """
    p0 = _as_batch(release, "release")
    v0 = _as_batch(velocity, "velocity")
    dz = p0[:, 2] - np.asarray(height, dtype=np.float64)
    disc = v0[:, 2] ** 2 + 2.0 * gravity * dz
    with np.errstate(invalid="ignore"):
        root = np.sqrt(np.where(disc >= 0, disc, np.nan))
    return (v0[:, 2] + root) / gravity


def sampled_flight(
    release: ArrayLike, velocity: ArrayLike, height: float, rate_hz: float, gravity: float = GRAVITY
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """One ball's flight sampled at ``rate_hz`` from release until it descends through ``height``
    (the last sample exactly there): times after release ``(k,)`` s and positions ``(k, 3)``; None if
    it never gets there."""
    tau = float(descent_time(release, velocity, height, gravity)[0])
    if not np.isfinite(tau):
        return None
    dt = np.append(np.arange(0.0, tau, 1.0 / rate_hz), tau)
    return dt, flight(release, velocity, dt, gravity)[0]


def landing_point(
    release: ArrayLike, velocity: ArrayLike, height: float | ArrayLike, gravity: float = GRAVITY
) -> NDArray[np.float64]:
    """Horizontal point ``(n, 2)`` where the descending ball passes through ``height``; NaN if it never does."""
    p0 = _as_batch(release, "release")
    v0 = _as_batch(velocity, "velocity")
    tau = descent_time(p0, v0, height, gravity)
    return p0[:, :2] + v0[:, :2] * tau[:, None]


def landing_error(
    release: ArrayLike,
    velocity: ArrayLike,
    target_xy: ArrayLike,
    height: float | ArrayLike,
    gravity: float = GRAVITY,
) -> NDArray[np.float64]:
    """Horizontal distance (m) from the basket centre ``target_xy (n, 2)`` to the landing point, ``(n,)``.

    ``inf`` where the ball never descends through the opening height.
    """
    land = landing_point(release, velocity, height, gravity)
    err = np.linalg.norm(land - np.atleast_2d(np.asarray(target_xy, dtype=np.float64)), axis=1)
    return np.where(np.isnan(err), np.inf, err)


def velocity_for_entry(
    release: ArrayLike, target: ArrayLike, entry_angle: float, gravity: float = GRAVITY
) -> NDArray[np.float64]:
    """Release velocity ``(n, 3)`` flying from ``release`` into ``target`` at ``entry_angle`` (rad) below horizontal.

    With horizontal distance ``dx``, height difference ``dz = z_target - z_release`` and flight time
    ``tau``: the slope at the target gives ``tau^2 = 2 (dz + dx tan(entry)) / g``, then the horizontal
    speed is ``dx / tau`` and the vertical one ``g tau - dx tan(entry) / tau``.
    """
    p0 = _as_batch(release, "release")
    pt = _as_batch(target, "target")
    horiz = pt[:, :2] - p0[:, :2]
    dx = np.linalg.norm(horiz, axis=1)
    if np.any(dx <= 0):
        raise BallisticsError("the target must not be directly above or below the release point")
    dz = pt[:, 2] - p0[:, 2]
    tan_e = np.tan(entry_angle)
    tau2 = 2.0 * (dz + dx * tan_e) / gravity
    if np.any(tau2 <= 0):
        raise BallisticsError(
            f"no throw enters the target at {np.degrees(entry_angle):.1f} deg from this release point"
        )
    tau = np.sqrt(tau2)
    u = dx / tau
    w = gravity * tau - dx * tan_e / tau
    return np.column_stack([horiz / dx[:, None] * u[:, None], w])


def speed_scale_to_reach(
    release: ArrayLike,
    velocity: ArrayLike,
    target_xy: ArrayLike,
    height: float | ArrayLike,
    gravity: float = GRAVITY,
) -> NDArray[np.float64]:
    """Factor ``a (n,)`` by which to scale ``velocity`` so that the ball, descending through ``height``,
    is as near ``target_xy (n, 2)`` as the release direction allows: at the target's distance along the
    horizontal direction of the throw.

    With ``D`` that distance, horizontal speed ``u``, vertical ``w`` and ``dz`` the release height above
    ``height``: the flight time to ``D`` is ``tau = sqrt(2 (dz + D w / u) / g)`` and ``a = D / (u tau)``.
    NaN where no speed along this direction gets there descending (the target lies behind the throw, the
    line of the throw passes below it, or the ball would still rise through the height there).
    """
    p0 = _as_batch(release, "release")
    v0 = _as_batch(velocity, "velocity")
    tgt = np.atleast_2d(np.asarray(target_xy, dtype=np.float64))
    u = np.linalg.norm(v0[:, :2], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.sum((tgt - p0[:, :2]) * v0[:, :2], axis=1) / u
        tau2 = 2.0 * (p0[:, 2] - np.asarray(height, dtype=np.float64) + d * v0[:, 2] / u) / gravity
        tau = np.sqrt(np.where(tau2 > 0, tau2, np.nan))
        a = d / (u * tau)
        descending = a * v0[:, 2] - gravity * tau < 0
    return np.asarray(np.where((d > 0) & (u > 0) & descending, a, np.nan), dtype=np.float64)
