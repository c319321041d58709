"""Ballistic flight of a released ball (Ude et al. 2010, §IV, eq. 13), in ``world`` (REP 103: z up, metres).

All functions are vectorized over a leading batch axis: positions and velocities ``(n, 3)``.
The module-level functions neglect air drag, as the paper does (closed forms). A real ball has drag:
:class:`FlightModel` adds quadratic drag ``-k |v| v`` (integrated by :mod:`pipeline.core.drag`) and
falls back on the closed forms when ``k = 0``, so drag-free results keep their bits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.errors import PipelineError

GRAVITY = 9.81
"""Gravitational acceleration, m/s^2, acting along -z."""


AIR_DENSITY = 1.204
"""kg/m^3, dry air at 20 degC and sea level."""
MAX_DRAG = 10.0
"""Largest drag constant accepted, 1/m (a table-tennis ball has about 0.14)."""


class BallisticsError(PipelineError, ValueError):
    """A throw that cannot be designed or evaluated."""


def drag_constant(
    mass_kg: float, diameter_m: float, drag_coefficient: float, air_density: float = AIR_DENSITY
) -> float:
    """Quadratic drag constant ``k = rho Cd A / (2 m)`` (1/m) of a sphere: the deceleration is ``k v^2``."""
    area = math.pi * (0.5 * diameter_m) ** 2
    return air_density * drag_coefficient * area / (2.0 * mass_kg)


BALLS: dict[str, float] = {
    "none": 0.0,
    "tennis": drag_constant(0.057, 0.067, 0.55),
    "baseball": drag_constant(0.145, 0.074, 0.35),
}
"""Drag constants (1/m) of common balls: a tennis ball (57 g, 67 mm, Cd 0.55), a baseball (145 g, 74 mm,
Cd 0.35); ``none`` is drag-free."""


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
    out: NDArray[np.float64] = p0[:, None, :] + v0[:, None, :] * tt + 0.5 * acc * tt**2
    return out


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


@dataclass(frozen=True)
class FlightModel:
    """How a released ball flies: ``a = -g e_z - k |v| v`` in ``world`` (z up).

    Attributes
    ----------
    drag : float
        Quadratic drag constant ``k = rho Cd A / (2 m)``, 1/m (0: drag-free, the paper's eq. 13).
    gravity : float
        m/s^2.
    """

    drag: float = 0.0
    gravity: float = GRAVITY

    def __post_init__(self) -> None:
        if not (math.isfinite(self.drag) and 0.0 <= self.drag <= MAX_DRAG):
            raise BallisticsError(f"drag constant must be a number from 0 to {MAX_DRAG:g} 1/m, got {self.drag}")
        if not (math.isfinite(self.gravity) and self.gravity > 0):
            raise BallisticsError(f"gravity must be a positive number of m/s^2, got {self.gravity}")

    @property
    def drag_free(self) -> bool:
        return self.drag == 0.0

    def states(
        self, release: ArrayLike, velocity: ArrayLike, t: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Positions and velocities ``(n, len(t), 3)`` at times ``t`` (s, any order and sign) after the
        states ``release, velocity (n, 3)``."""
        p0, v0 = _as_batch(release, "release"), _as_batch(velocity, "velocity")
        tt = np.asarray(t, dtype=np.float64)
        if self.drag_free:
            pos = flight(p0, v0, tt, self.gravity)
            vel = np.repeat(v0[:, None, :], len(tt), axis=1)
            vel[:, :, 2] -= self.gravity * tt[None, :]
            return pos, vel
        from pipeline.core import drag

        grid = np.array(np.broadcast_to(tt, (len(p0), len(tt))), order="C")  # a copy: writable, as the kernels take
        return drag.states(p0, v0, grid, self.drag, self.gravity)

    def positions(self, release: ArrayLike, velocity: ArrayLike, t: ArrayLike) -> NDArray[np.float64]:
        """Ball positions ``(n, len(t), 3)`` at times ``t`` (s) after release."""
        if self.drag_free:
            return flight(release, velocity, t, self.gravity)
        return self.states(release, velocity, t)[0]

    def descent(
        self, release: ArrayLike, velocity: ArrayLike, height: float | ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Time ``(n,)`` after release at which the ball, descending, passes through ``height`` (m), and
        its position and velocity ``(n, 3)`` then; NaN where it never does."""
        p0, v0 = _as_batch(release, "release"), _as_batch(velocity, "velocity")
        h = np.broadcast_to(np.asarray(height, dtype=np.float64), (len(p0),))
        if self.drag_free:
            tau = descent_time(p0, v0, h, self.gravity)
            pos = p0 + v0 * tau[:, None]
            pos[:, 2] -= 0.5 * self.gravity * tau**2
            vel = v0.copy()
            vel[:, 2] -= self.gravity * tau
            return tau, pos, vel
        from pipeline.core import drag

        return drag.descent(p0, v0, np.array(h, order="C"), self.drag, self.gravity)

    def descent_time(self, release: ArrayLike, velocity: ArrayLike, height: float | ArrayLike) -> NDArray[np.float64]:
        """Time (s) after release at which the descending ball passes through ``height`` (m), ``(n,)``."""
        if self.drag_free:
            return descent_time(release, velocity, height, self.gravity)
        return self.descent(release, velocity, height)[0]

    def landing_point(self, release: ArrayLike, velocity: ArrayLike, height: float | ArrayLike) -> NDArray[np.float64]:
        """Horizontal point ``(n, 2)`` where the descending ball passes through ``height``; NaN if never."""
        if self.drag_free:
            return landing_point(release, velocity, height, self.gravity)
        return np.asarray(self.descent(release, velocity, height)[1][:, :2])

    def landing_error(
        self, release: ArrayLike, velocity: ArrayLike, target_xy: ArrayLike, height: float | ArrayLike
    ) -> NDArray[np.float64]:
        """Horizontal distance (m) from ``target_xy (n, 2)`` to the landing point; ``inf`` where none."""
        land = self.landing_point(release, velocity, height)
        err = np.linalg.norm(land - np.atleast_2d(np.asarray(target_xy, dtype=np.float64)), axis=1)
        return np.where(np.isnan(err), np.inf, err)

    def sampled(
        self, release: ArrayLike, velocity: ArrayLike, height: float, rate_hz: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """One ball's flight at ``rate_hz`` from release until it descends through ``height`` (the last
        sample exactly there): times after release ``(k,)`` s and positions ``(k, 3)``; None if never."""
        if self.drag_free:
            return sampled_flight(release, velocity, height, rate_hz, self.gravity)
        tau = float(self.descent_time(release, velocity, height)[0])
        if not np.isfinite(tau):
            return None
        dt = np.append(np.arange(0.0, tau, 1.0 / rate_hz), tau)
        return dt, self.positions(release, velocity, dt)[0]

    def speed_scale_to_reach(
        self, release: ArrayLike, velocity: ArrayLike, target_xy: ArrayLike, height: float | ArrayLike
    ) -> NDArray[np.float64]:
        """Factor ``a (n,)`` by which to scale ``velocity`` so that the ball, descending through ``height``,
        lands at the target's distance along the throw's horizontal direction (drag keeps a throw on that
        line); NaN where no speed along this direction gets there descending (see
        :func:`speed_scale_to_reach`, the drag-free answer and the search's start)."""
        a0 = speed_scale_to_reach(release, velocity, target_xy, height, self.gravity)
        if self.drag_free:
            return a0
        from pipeline.core import drag

        p0, v0 = _as_batch(release, "release"), _as_batch(velocity, "velocity")
        tgt = np.atleast_2d(np.asarray(target_xy, dtype=np.float64))
        tgt = np.array(np.broadcast_to(tgt, (len(p0), 2)), order="C")
        h = np.array(np.broadcast_to(np.asarray(height, dtype=np.float64), (len(p0),)), order="C")
        return drag.speed_scale(p0, v0, tgt, h, np.array(a0, dtype=np.float64, order="C"), self.drag, self.gravity)

    def describe(self) -> str:
        return "drag-free" if self.drag_free else f"quadratic drag k = {self.drag:.4g} 1/m"


DRAG_FREE = FlightModel()
