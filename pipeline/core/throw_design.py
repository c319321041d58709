"""Designed throwing demonstrations (Ude et al. 2010, §IV-A) and every constant of that experiment.

For a basket on the floor area, the hand of an arm mounted at the robot base swings underarm in the
vertical plane through the shoulder and the basket: a circular back-swing about the shoulder, a
straight part along the release direction (the ball is released in its middle, at peak speed and
zero acceleration), and a circular follow-through, joined by curvature blends so that the hand's
acceleration is continuous. The release velocity is the one that
drops the ball into the basket at ``entry_angle_deg`` below horizontal (eq. 13); the release point
depends on the release direction, so both are found together by a fixed-point iteration.

Speed along the path follows two quintic timing laws that meet at the release: from rest to the
release speed ``v`` and from ``v`` back to rest, with zero acceleration at both ends and at the
release. Each phase lasts ``timing_ratio * length / v``, so faster (farther) throws are shorter.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import cumulative_simpson
from scipy.interpolate import CubicSpline

from pipeline.core.ballistics import GRAVITY, BallisticsError, FlightModel, velocity_for_entry


@dataclass(frozen=True)
class ThrowScenario:
    """All constants of the simulated throwing experiment (SI units, ``world`` frame, z up)."""

    sample_rate_hz: float = 500.0
    """Sampling rate of the designed demonstrations (the paper's 500 Hz)."""
    gravity: float = GRAVITY
    """m/s^2."""
    drag: float = 0.0
    """Quadratic drag constant of the ball, 1/m (0: drag-free, the paper's; a tennis ball about 0.02)."""
    area_origin: tuple[float, float] = (1.2, 0.1)
    """Lower-left corner (x, y) of the basket area, m (paper §IV-A)."""
    area_size: tuple[float, float] = (4.0, 2.0)
    """Size (x, y) of the basket area, m (paper: 4 x 2 m)."""
    base_xy: tuple[float, float] = (-0.5, 0.1)
    """Robot base (x, y), m (paper: (-0.5, 0.1)); the shoulder is above it."""
    shoulder_height: float = 1.2
    """Height of the shoulder joint (the centre of the back-swing circle) above the floor, m."""
    basket_height: float = 0.3
    """Height of the basket opening above the floor, m; the goal's z."""
    entry_angle_deg: float = 60.0
    """Angle below horizontal at which the ball falls into the basket (paper: 60 deg)."""
    swing_radius: float = 0.55
    """Radius of the circular parts of the hand path, m (kept inside a 7-DoF arm's reach)."""
    straight_half_length: float = 0.04
    """Half-length of the straight part centred on the release, m."""
    transition_length: float = 0.12
    """Path length over which the curvature blends (C2) between straight and circular, m."""
    length_before_release: float = 1.2
    """Path length from the start (at rest) to the release, m."""
    length_after_release: float = 0.6
    """Path length from the release to the end (at rest), m."""
    timing_ratio: float = 2.4
    """``v * t_phase / length`` of each timing phase (at most 2.5 keeps the speed monotonic)."""

    def area_grid(self, spacing: float) -> NDArray[np.float64]:
        """Goals ``(n, 2)`` on a regular grid of ``spacing`` m covering the area, edges included, x fastest."""
        nx = round(self.area_size[0] / spacing) + 1
        ny = round(self.area_size[1] / spacing) + 1
        if not np.isclose((nx - 1) * spacing, self.area_size[0]) or not np.isclose(
            (ny - 1) * spacing, self.area_size[1]
        ):
            raise BallisticsError(f"grid spacing {spacing} m does not divide the {self.area_size} m area")
        gx = self.area_origin[0] + spacing * np.arange(nx)
        gy = self.area_origin[1] + spacing * np.arange(ny)
        xx, yy = np.meshgrid(gx, gy)
        return np.column_stack([xx.ravel(), yy.ravel()])

    def reduced_mask(self, goals: ArrayLike, margin: float) -> NDArray[np.bool_]:
        """Goals inside the area shrunk by ``margin`` m along each edge (the paper's "reduced" area)."""
        q = np.atleast_2d(np.asarray(goals, dtype=np.float64))
        lo = np.asarray(self.area_origin) + margin - 1e-9
        hi = np.asarray(self.area_origin) + np.asarray(self.area_size) - margin + 1e-9
        return np.asarray(np.all((q >= lo) & (q <= hi), axis=1))

    @property
    def flight(self) -> FlightModel:
        """How the ball flies in this experiment."""
        return FlightModel(self.drag, self.gravity)

    @property
    def shoulder(self) -> NDArray[np.float64]:
        return np.array([self.base_xy[0], self.base_xy[1], self.shoulder_height])


@dataclass(frozen=True)
class DesignedThrow:
    """One designed demonstration.

    Attributes:
        goal: ``(2,)`` basket centre (x, y), m.
        t: ``(n,)`` sample times, s, from 0 (start of the movement, at rest).
        position: ``(n, 3)`` hand position in ``world``, m.
        velocity: ``(n, 3)`` hand velocity in ``world``, m/s.
        duration: movement duration T, s (the last sample is at or before it).
        release_time: s.
        release_position: ``(3,)`` m.
        release_velocity: ``(3,)`` m/s.
    """

    goal: NDArray[np.float64]
    t: NDArray[np.float64]
    position: NDArray[np.float64]
    velocity: NDArray[np.float64]
    duration: float
    release_time: float
    release_position: NDArray[np.float64]
    release_velocity: NDArray[np.float64]


def _timing_law(x: NDArray[np.float64], k: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Quintic f with f(0)=f'(0)=f''(0)=0, f(1)=1, f'(1)=k, f''(1)=0; returns f(x), f'(x)."""
    a, b, c = 10.0 - 4.0 * k, 7.0 * k - 15.0, 6.0 - 3.0 * k
    return a * x**3 + b * x**4 + c * x**5, 3 * a * x**2 + 4 * b * x**3 + 5 * c * x**4


def _curvature_integral(sigma: NDArray[np.float64], sc: ThrowScenario) -> NDArray[np.float64]:
    """Heading (rad) along the path relative to the release, ``theta(sigma) = int_0^sigma kappa``.

    Curvature ``kappa = (1 - b) / R`` with ``b = 1`` on the straight part, 0 on the circles and a
    quintic smoothstep between, so curvature, and with it the hand's acceleration, is continuous.
    """
    a, w, r = sc.straight_half_length, sc.transition_length, sc.swing_radius
    x = np.abs(sigma)
    u = np.clip((x - a) / w, 0.0, 1.0)
    # Integral of b from 0 to |sigma|: the straight length travelled so far.
    straight = np.minimum(x, a) + w * (u - (u**6 - 3 * u**5 + 2.5 * u**4))
    return np.sign(sigma) * (x - straight) / r


@lru_cache(maxsize=8)
def _path_shape(sc: ThrowScenario) -> tuple[CubicSpline, NDArray[np.float64]]:
    """Hand path in the release frame (release at the origin heading along +r), as a spline of the
    signed arc length from the release, and the centre ``(2,)`` of the back-swing circle."""
    lo, hi = -sc.length_before_release, sc.length_after_release
    sigma = np.linspace(lo, hi, int(np.ceil((hi - lo) / 2e-4)) + 1)
    theta = _curvature_integral(sigma, sc)
    zero = int(np.argmin(np.abs(sigma)))
    xy = np.column_stack(
        [
            cumulative_simpson(np.cos(theta), x=sigma, initial=0.0),
            cumulative_simpson(np.sin(theta), x=sigma, initial=0.0),
        ]
    )
    xy -= CubicSpline(sigma, xy)(0.0) if sigma[zero] != 0 else xy[zero]
    shape = CubicSpline(sigma, xy)
    start = shape(lo)
    centre = start + sc.swing_radius * np.array([-np.sin(theta[0]), np.cos(theta[0])])
    return shape, centre


def _rotate(v: NDArray[np.float64], angle: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotate plane vectors ``(n, 2)`` by ``angle (n,)`` (or broadcastable)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.column_stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]])


def _plane_basis(goals: NDArray[np.float64], sc: ThrowScenario) -> NDArray[np.float64]:
    """Unit horizontal direction ``(n, 3)`` from the shoulder towards each goal."""
    horiz = goals - sc.shoulder[:2]
    dist = np.linalg.norm(horiz, axis=1)
    if np.any(dist <= 0):
        raise BallisticsError("a basket directly below the shoulder cannot be thrown at")
    return np.column_stack([horiz / dist[:, None], np.zeros(len(goals))])


def _to_world(rz: NDArray[np.float64], e: NDArray[np.float64], origin: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.asarray(origin + rz[:, :1] * e + rz[:, 1:] * np.array([0.0, 0.0, 1.0]), dtype=np.float64)


def design_release(
    goals: ArrayLike, sc: ThrowScenario = ThrowScenario()
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Release elevation ``alpha (n,)`` (rad), release point ``(n, 3)`` and velocity ``(n, 3)`` for goals ``(n, 2)``.

    The release point is where the back-swing circle of the path, rotated to leave at ``alpha``,
    is centred on the shoulder; ``alpha`` is that of the entry velocity from there (fixed point). A ball
    with drag is thrown in the same direction, faster, so that it still reaches the basket (the thrower
    aims for the real ball).
    """
    q = np.atleast_2d(np.asarray(goals, dtype=np.float64))
    if q.shape[1] != 2:
        raise BallisticsError(f"throw goals are (x, y) basket positions, got shape {q.shape}")
    _, centre = _path_shape(sc)
    e = _plane_basis(q, sc)
    target = np.column_stack([q, np.full(len(q), sc.basket_height)])
    alpha = np.full(len(q), np.pi / 4)
    entry = np.radians(sc.entry_angle_deg)
    for _ in range(200):
        release = _to_world(-_rotate(np.tile(centre, (len(q), 1)), alpha), e, sc.shoulder)
        vel = velocity_for_entry(release, target, entry, sc.gravity)
        new = np.arctan2(vel[:, 2], np.linalg.norm(vel[:, :2], axis=1))
        if np.max(np.abs(new - alpha)) < 1e-14:
            break
        alpha = new
    else:
        raise BallisticsError("release design did not converge")
    if sc.drag > 0:
        scale = sc.flight.speed_scale_to_reach(release, vel, q, sc.basket_height)
        if not np.all(np.isfinite(scale)):
            raise BallisticsError(f"no release speed reaches every basket with drag {sc.drag} 1/m")
        vel = vel * scale[:, None]
    return alpha, release, vel


def design_timing(
    goals: ArrayLike, sc: ThrowScenario = ThrowScenario()
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Designed duration ``T (n,)`` and release time ``t_r (n,)`` (s) for goals ``(n, 2)``."""
    _, _, vel = design_release(goals, sc)
    speed = np.linalg.norm(vel, axis=1)
    t_r = sc.timing_ratio * sc.length_before_release / speed
    return t_r + sc.timing_ratio * sc.length_after_release / speed, t_r


def design_throw(goal: ArrayLike, sc: ThrowScenario = ThrowScenario()) -> DesignedThrow:
    """Hand trajectory that throws the ball into the basket at ``goal = (x, y)``."""
    q = np.asarray(goal, dtype=np.float64).reshape(1, 2)
    alpha, release, vel = design_release(q, sc)
    speed = float(np.linalg.norm(vel[0]))
    k = sc.timing_ratio
    sigma_r, sigma_f = sc.length_before_release, sc.length_after_release
    t_r, t_f = k * sigma_r / speed, k * sigma_f / speed
    duration = t_r + t_f
    t = np.arange(int(np.floor(duration * sc.sample_rate_hz + 1e-9)) + 1) / sc.sample_rate_hz

    before = t <= t_r
    f1, d1 = _timing_law(np.clip(t / t_r, 0, 1), k)
    f2, d2 = _timing_law(np.clip(1 - (t - t_r) / t_f, 0, 1), k)
    sigma = np.where(before, sigma_r * (f1 - 1), sigma_f * (1 - f2))  # arc length from the release
    sigma_dot = np.where(before, sigma_r / t_r * d1, sigma_f / t_f * d2)

    shape, _ = _path_shape(sc)
    heading = _curvature_integral(sigma, sc) + alpha[0]
    rz = _rotate(shape(sigma), alpha[0])
    vrz = sigma_dot[:, None] * np.column_stack([np.cos(heading), np.sin(heading)])
    e = _plane_basis(q, sc)
    origin = release[0] - _to_world(np.zeros((1, 2)), e, np.zeros(3))[0]
    position = _to_world(rz, e, origin)
    velocity = vrz[:, :1] * e + vrz[:, 1:] * np.array([0.0, 0.0, 1.0])
    return DesignedThrow(q[0], t, position, velocity, duration, t_r, release[0], vel[0])
