"""Cutting throws out of continuous tracks: movements, release times, ball flights (pure numpy).

Tracks are sampled irregularly (occlusion gaps): ``t (n,)`` in s, positions ``(n, 3)`` in m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.signal import savgol_filter

from pipeline.core.ballistics import DRAG_FREE, FlightModel
from pipeline.core.flight_fit import fit_states


def nominal_period(t: NDArray[np.float64]) -> float:
    """Median sample period (s) of a track."""
    d = np.diff(t)
    return float(np.median(d)) if d.size else 0.0


def smooth_track(
    t: NDArray[np.float64], p: NDArray[np.float64], window_s: float = 0.025, order: int = 3
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Savitzky–Golay smoothed positions and velocities ``(n, 3)`` at the samples' own times.

    The track is put on a uniform grid at its nominal rate for the filter (across gaps, linearly,
    only inside this computation), filtered, and read back at the original times: no sample is added.
    """
    dt = nominal_period(t)
    if dt <= 0 or len(t) < order + 2:
        return p.copy(), np.zeros_like(p)
    grid = t[0] + dt * np.arange(int(np.floor((t[-1] - t[0]) / dt + 1e-9)) + 1)
    u = np.column_stack([np.interp(grid, t, p[:, d]) for d in range(p.shape[1])])
    win = max(order + 2 | 1, round(window_s / dt) | 1)
    if win > len(grid):
        win = len(grid) if len(grid) % 2 else len(grid) - 1
    if win <= order:
        return p.copy(), np.zeros_like(p)
    ps = savgol_filter(u, win, order, axis=0, mode="interp")
    vs = savgol_filter(u, win, order, deriv=1, delta=dt, axis=0, mode="interp")
    back = np.column_stack([np.interp(t, grid, ps[:, d]) for d in range(p.shape[1])])
    vback = np.column_stack([np.interp(t, grid, vs[:, d]) for d in range(p.shape[1])])
    return back, vback


def movements(
    t: NDArray[np.float64],
    speed: NDArray[np.float64],
    v_on: float,
    v_off: float,
    min_rest_s: float,
    bridge_s: float = 0.05,
) -> list[tuple[int, int]]:
    """Index spans ``[i0, i1]`` between rests: a rest is a run of samples at or below ``v_off`` lasting at
    least ``min_rest_s``; a span counts if its speed exceeds ``v_on`` (hysteresis). ``i0`` is the last
    sample of the rest before, ``i1`` the first of the rest after.

    Marker noise lifts the speed of a resting hand above ``v_off`` now and then; excursions shorter
    than ``bridge_s`` that stay below ``v_on`` do not break a rest (otherwise the rests around a
    throw would split into runs too short to count, and the throw would run into the next movement).
    """
    low = speed <= v_off
    high = np.r_[False, ~low, False]
    edges = np.diff(high.astype(np.int8))
    h0, h1 = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0] - 1  # inclusive runs above v_off
    if h0.size:
        peak = np.maximum.reduceat(speed, h0)  # each run's max: what follows it until the next is below v_off
        inner = (h0 > 0) & (h1 < len(t) - 1)
        short = inner & (t[np.minimum(h1 + 1, len(t) - 1)] - t[np.maximum(h0 - 1, 0)] <= bridge_s) & (peak < v_on)
        fill = np.zeros(len(t) + 1, dtype=np.int64)
        np.add.at(fill, h0[short], 1)
        np.add.at(fill, h1[short] + 1, -1)
        low |= np.cumsum(fill)[:-1] > 0
    low = np.r_[False, low, False]
    edges = np.diff(low.astype(np.int8))
    starts, stops = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0] - 1  # inclusive runs
    long = (t[stops] - t[starts] >= min_rest_s) | (starts == 0) | (stops == len(t) - 1)
    rs, re = starts[long], stops[long]
    out = []
    for a, b in zip(np.r_[0, re], np.r_[rs, len(t) - 1], strict=True):
        if b > a and np.max(speed[a : b + 1]) > v_on:
            out.append((int(a), int(b)))
    return out


REST_FLOOR_MIN = 0.002
"""Slowest speed counted as moving, m/s: an encoder-precise arm at rest reads zero."""


def rest_floor(speed: NDArray[np.float64], v_off: float) -> float:
    """A track's own noise floor (m/s): three times the 90th percentile of its speeds at rest (at or below
    ``v_off``), at least :data:`REST_FLOOR_MIN`; marker noise lifts it, an arm's encoders leave it low."""
    rest = speed[speed <= v_off]
    return max(REST_FLOOR_MIN, 3.0 * float(np.percentile(rest, 90))) if rest.size else v_off


def extent_above(speed: NDArray[np.float64], i0: int, i1: int, floor: float) -> tuple[int, int]:
    """The movement ``[i0, i1]`` widened to the samples where the speed falls to ``floor``."""
    below = np.nonzero(speed[: i0 + 1] <= floor)[0]
    j0 = int(below[-1]) if below.size else 0
    after = np.nonzero(speed[i1:] <= floor)[0]
    j1 = i1 + int(after[0]) if after.size else len(speed) - 1
    return min(j0, i0), max(j1, i1)


@dataclass(frozen=True)
class Release:
    """Attributes:
    time: release time (s).
    position, velocity: ball state at release, ``(3,)`` (m, m/s).
    rms: RMS residual of the ball track about the fitted model (m).
    samples: ball samples used.
    """

    time: float
    position: NDArray[np.float64]
    velocity: NDArray[np.float64]
    rms: float
    samples: int


def fit_release(
    th: NDArray[np.float64],
    hp: NDArray[np.float64],
    tb: NDArray[np.float64],
    pb: NDArray[np.float64],
    t_away: float,
    window_s: float = 0.08,
    flight_s: float = 0.3,
    degree: int = 3,
    model: FlightModel = DRAG_FREE,
) -> Release:
    """Release time from the hand track ``(th, hp)`` and the ball track ``(tb, pb)``, to a fraction of a sample.

    The ball's flight after ``t_away`` (a time when it has surely left the hand) is fitted with the
    flight ``model`` (many samples, so the fit is precise) and extrapolated back. At the release
    the ball moves with the hand, so the hand's velocity relative to the parabola vanishes there:
    the relative position ``h(t) - P(t)`` is fitted by a polynomial of ``degree`` over
    ``+- window_s`` around the current estimate, and the estimate moves to where its derivative is
    smallest (twice, the second time centred on the first answer).
    """
    sel = (tb >= t_away) & (tb <= t_away + flight_s)
    if sel.sum() < 6:
        raise ValueError("too few ball samples in flight after the release")
    p0, v0, rms = fit_flight(tb[sel], pb[sel], t_away, model)

    def parabola(t: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.asarray(model.positions(p0, v0, t - t_away)[0], dtype=np.float64)

    tau = t_away - 0.04
    for _ in range(2):
        near = (th >= tau - window_s) & (th <= tau + window_s)
        if near.sum() < degree + 2:
            raise ValueError("too few hand samples around the release")
        d = th[near] - tau
        rel = hp[near] - parabola(th[near])
        coef, *_ = np.linalg.lstsq(np.vander(d, degree + 1, increasing=True), rel, rcond=None)
        grid = np.linspace(-window_s / 2, window_s / 2, 4001)
        deriv = np.column_stack([k * grid ** (k - 1) for k in range(1, degree + 1)]) @ coef[1:]
        tau += float(grid[np.argmin(np.sum(deriv**2, axis=1))])
    pos, vel = model.states(p0, v0, [tau - t_away])
    return Release(tau, pos[0, 0], vel[0, 0], rms, int(sel.sum()))


def fit_flight(
    tb: NDArray[np.float64], pb: NDArray[np.float64], t0: float, model: FlightModel = DRAG_FREE
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """The ball's state ``p0, v0`` at ``t0`` whose flight under ``model`` best fits the samples, and the
    residual RMS (m); drag-free: the linear fit ``p(t) = p0 + v0 (t - t0) - g/2 (t - t0)^2 z``."""
    if not model.drag_free:
        p0, v0, each = fit_states([(tb - t0, pb)], model.drag, model.gravity)
        return p0[0], v0[0], float(each[0])
    gravity = model.gravity
    d = tb - t0
    a = np.column_stack([np.ones_like(d), d])
    y = pb.copy()
    y[:, 2] += 0.5 * gravity * d**2
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    rms = float(np.sqrt(np.mean(np.sum((a @ coef - y) ** 2, axis=1))))
    return coef[0], coef[1], rms


def free_flight(
    tb: NDArray[np.float64],
    pb: NDArray[np.float64],
    t0: float,
    tolerance: float = 0.02,
    min_samples: int = 6,
    model: FlightModel = DRAG_FREE,
) -> int:
    """How many leading samples ``(k,)`` of a ball track after release are its free flight.

    A real ball's flight ends: it hits the floor, a wall or the basket, bounces, rolls or lies where
    it landed, and samples after that bend a ballistic fit. The flight is grown from its first
    ``min_samples`` samples: fit, predict forward, stop at the first sample the flight ``model``'s
    prediction misses by more than ``tolerance`` (m: a bounce, a stop, an impact), refit on the samples before it,
    until the cut no longer moves.
    """
    n = len(tb)
    if n < min_samples:
        return n
    k = min_samples
    for _ in range(20):
        p0, v0, _ = fit_flight(tb[:k], pb[:k], t0, model)
        pred = model.positions(p0, v0, tb - t0)[0]
        off = np.linalg.norm(pred - pb, axis=1) > tolerance
        off[:min_samples] = False
        cut = int(np.argmax(off)) if off.any() else n
        if cut <= k:
            return k
        k = cut
    return k


def estimate_pivot(points: NDArray[np.float64], directions: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    """Least-squares intersection ``(2,)`` of horizontal lines through ``points (k, 2)`` along
    ``directions (k, 2)`` (the throws' release directions), and the RMS distance of the lines from it."""
    d = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    proj = np.eye(2)[None] - d[:, :, None] * d[:, None, :]  # projections onto each line's normal
    a = proj.sum(axis=0)
    b = np.einsum("kij,kj->i", proj, points)
    x = np.linalg.solve(a, b)
    r = np.einsum("kij,kj->ki", proj, points - x)
    return x, float(np.sqrt(np.mean(np.sum(r**2, axis=1))))
