"""Flight of a ball under gravity and quadratic air drag, compiled (numba): ``a = -g e_z - k |v| v``.

No closed form exists, so each flight is integrated by classical Runge-Kutta (RK4) with a fixed step
of at most :data:`STEP_S`, landing exactly on every requested time; crossings of a height are solved
by Newton iterations on a final partial step. Drag acts along the velocity, so the horizontal motion
keeps the release's horizontal direction: a throw lands on the line of its release velocity.

The step is fixed, not adapted: for a ball (``k |v|`` below about 1 /s) the RK4 error of a one-second
flight is below 1e-9 m (tested against an adaptive integrator at 1e-12), far under any tracker's
noise, and the same inputs always give the same bits.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from pipeline.core.jit import kernel

STEP_S = 1.0 / 128.0
"""Largest integration step, s."""
MAX_FLIGHT_S = 30.0
"""A ball that has not come down after this long is taken never to."""
_NEWTON = 4


@kernel(cache=True, inline="always")
def _acc(vx: float, vy: float, vz: float, k: float, g: float) -> tuple[float, float, float]:
    s = k * math.sqrt(vx * vx + vy * vy + vz * vz)
    return -s * vx, -s * vy, -g - s * vz


@kernel(cache=True, inline="always")
def _rk4(
    x: float, y: float, z: float, vx: float, vy: float, vz: float, h: float, k: float, g: float
) -> tuple[float, float, float, float, float, float]:
    """One RK4 step of length ``h`` (negative: backwards) of the state (position, velocity)."""
    a1x, a1y, a1z = _acc(vx, vy, vz, k, g)
    b = 0.5 * h
    v2x, v2y, v2z = vx + b * a1x, vy + b * a1y, vz + b * a1z
    a2x, a2y, a2z = _acc(v2x, v2y, v2z, k, g)
    v3x, v3y, v3z = vx + b * a2x, vy + b * a2y, vz + b * a2z
    a3x, a3y, a3z = _acc(v3x, v3y, v3z, k, g)
    v4x, v4y, v4z = vx + h * a3x, vy + h * a3y, vz + h * a3z
    a4x, a4y, a4z = _acc(v4x, v4y, v4z, k, g)
    c = h / 6.0
    return (
        x + c * (vx + 2.0 * (v2x + v3x) + v4x),
        y + c * (vy + 2.0 * (v2y + v3y) + v4y),
        z + c * (vz + 2.0 * (v2z + v3z) + v4z),
        vx + c * (a1x + 2.0 * (a2x + a3x) + a4x),
        vy + c * (a1y + 2.0 * (a2y + a3y) + a4y),
        vz + c * (a1z + 2.0 * (a2z + a3z) + a4z),
    )


@kernel(cache=True)
def _advance(
    s: tuple[float, float, float, float, float, float], dt: float, k: float, g: float
) -> tuple[float, float, float, float, float, float]:
    """The state ``dt`` s later (earlier if negative), in equal steps of at most :data:`STEP_S`."""
    n = math.ceil(abs(dt) / STEP_S - 1e-12)
    if n == 0:
        return s
    h = dt / n
    for _ in range(n):
        s = _rk4(s[0], s[1], s[2], s[3], s[4], s[5], h, k, g)
    return s


@kernel(cache=True, aot="UniTuple(f8[:, :, ::1], 2)(f8[:, ::1], f8[:, ::1], f8[:, ::1], f8, f8)")
def states(
    p0: NDArray[np.float64], v0: NDArray[np.float64], t: NDArray[np.float64], k: float, g: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Positions and velocities ``(n, s, 3)`` at times ``t (n, s)`` (s after the state ``p0, v0 (n, 3)``;
    any order, negative times integrate backwards; NaN times give NaN)."""
    n, m = t.shape
    pos = np.full((n, m, 3), np.nan)
    vel = np.full((n, m, 3), np.nan)
    for i in range(n):
        order = np.argsort(t[i])
        for direction in (1.0, -1.0):
            s = (p0[i, 0], p0[i, 1], p0[i, 2], v0[i, 0], v0[i, 1], v0[i, 2])
            now = 0.0
            for jj in range(m):
                j = order[jj] if direction > 0 else order[m - 1 - jj]
                tj = t[i, j]
                if not math.isfinite(tj) or tj * direction < 0 or (direction < 0 and tj == 0):
                    continue
                s = _advance(s, tj - now, k, g)
                now = tj
                pos[i, j, 0], pos[i, j, 1], pos[i, j, 2] = s[0], s[1], s[2]
                vel[i, j, 0], vel[i, j, 1], vel[i, j, 2] = s[3], s[4], s[5]
    return pos, vel


@kernel(cache=True)
def _descent_one(
    s: tuple[float, float, float, float, float, float], height: float, k: float, g: float
) -> tuple[float, tuple[float, float, float, float, float, float]]:
    """Time after the state ``s`` at which the ball, descending, passes through ``height``, and its state
    then; NaN when it never does (it is below the height and falling, or after :data:`MAX_FLIGHT_S`)."""
    nan = math.nan
    none = (nan, nan, nan, nan, nan, nan)
    if not (s[2] > height or (s[2] == height and s[5] < 0.0) or s[5] > 0.0):
        return nan, none
    t = 0.0
    for _ in range(int(MAX_FLIGHT_S / STEP_S)):
        if s[2] < height and s[5] <= 0.0:  # below and falling before reaching it: never rises to it
            return nan, none
        nxt = _rk4(s[0], s[1], s[2], s[3], s[4], s[5], STEP_S, k, g)
        if s[2] >= height and nxt[2] <= height and nxt[5] < 0.0:
            # Newton on the partial step from s: z(tau) - height, dz/dtau = vz(tau)
            dz = s[2] - nxt[2]
            tau = STEP_S * (s[2] - height) / dz if dz > 0 else 0.0
            for _ in range(_NEWTON):
                st = _rk4(s[0], s[1], s[2], s[3], s[4], s[5], tau, k, g)
                if st[5] >= 0.0:
                    break
                tau -= (st[2] - height) / st[5]
                tau = min(max(tau, 0.0), STEP_S)
            st = _rk4(s[0], s[1], s[2], s[3], s[4], s[5], tau, k, g)
            return t + tau, st
        s = nxt
        t += STEP_S
    return nan, none


@kernel(cache=True, aot="Tuple((f8[::1], f8[:, ::1], f8[:, ::1]))(f8[:, ::1], f8[:, ::1], f8[::1], f8, f8)")
def descent(
    p0: NDArray[np.float64], v0: NDArray[np.float64], height: NDArray[np.float64], k: float, g: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Descent time ``(n,)`` through ``height (n,)`` and the position and velocity ``(n, 3)`` then (NaN
    where it never descends through it)."""
    n = p0.shape[0]
    tau = np.full(n, np.nan)
    pos = np.full((n, 3), np.nan)
    vel = np.full((n, 3), np.nan)
    for i in range(n):
        s = (p0[i, 0], p0[i, 1], p0[i, 2], v0[i, 0], v0[i, 1], v0[i, 2])
        ti, st = _descent_one(s, height[i], k, g)
        if math.isfinite(ti):
            tau[i] = ti
            pos[i, 0], pos[i, 1], pos[i, 2] = st[0], st[1], st[2]
            vel[i, 0], vel[i, 1], vel[i, 2] = st[3], st[4], st[5]
    return tau, pos, vel


@kernel(cache=True)
def _reach(
    p: NDArray[np.float64], v: NDArray[np.float64], a: float, ux: float, uy: float, h: float, k: float, g: float
) -> float:
    """Distance along the horizontal direction ``(ux, uy)`` at which the ball released at ``a`` times ``v``
    descends through ``h``; -inf where it never does (too slow to come up to it)."""
    s = (p[0], p[1], p[2], a * v[0], a * v[1], a * v[2])
    tau, st = _descent_one(s, h, k, g)
    if not math.isfinite(tau):
        return -math.inf
    return float((st[0] - p[0]) * ux + (st[1] - p[1]) * uy)


@kernel(cache=True, aot="f8[::1](f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[::1], f8[::1], f8, f8)")
def speed_scale(
    p0: NDArray[np.float64],
    v0: NDArray[np.float64],
    target: NDArray[np.float64],
    height: NDArray[np.float64],
    start: NDArray[np.float64],
    k: float,
    g: float,
) -> NDArray[np.float64]:
    """Factor ``a (n,)`` by which to scale ``v0`` so that the ball descends through ``height`` at the
    target's distance along the throw's horizontal direction; ``start`` is a first guess (the drag-free
    factor: drag only shortens a throw, so the answer is at least that). Bracketed, then the Illinois
    variant of false position to 1e-10 m. NaN where ``start`` is NaN or no factor up to 100x gets there."""
    n = p0.shape[0]
    out = np.full(n, np.nan)
    for i in range(n):
        a0 = start[i]
        u = math.hypot(v0[i, 0], v0[i, 1])
        if not (math.isfinite(a0) and a0 > 0.0 and u > 0.0):
            continue
        ux, uy = v0[i, 0] / u, v0[i, 1] / u
        d = (target[i, 0] - p0[i, 0]) * ux + (target[i, 1] - p0[i, 1]) * uy
        lo, hi = a0, a0 * 1.02
        flo = _reach(p0[i], v0[i], lo, ux, uy, height[i], k, g) - d
        for _ in range(60):  # lo below the target (drag shortens: lo = a0 normally is)
            if flo <= 0.0:
                break
            lo /= 1.1
            flo = _reach(p0[i], v0[i], lo, ux, uy, height[i], k, g) - d
        fhi = _reach(p0[i], v0[i], hi, ux, uy, height[i], k, g) - d
        for _ in range(60):
            if fhi >= 0.0 or hi > 100.0 * a0:
                break
            lo, flo = hi, fhi
            hi *= 1.1
            fhi = _reach(p0[i], v0[i], hi, ux, uy, height[i], k, g) - d
        if not (flo <= 0.0 <= fhi):
            continue
        if not math.isfinite(flo):  # the low end never comes up: split until it does
            for _ in range(200):
                mid = 0.5 * (lo + hi)
                fm = _reach(p0[i], v0[i], mid, ux, uy, height[i], k, g) - d
                if fm >= 0.0:
                    hi, fhi = mid, fm
                else:
                    lo, flo = mid, fm
                if math.isfinite(flo):
                    break
            if not math.isfinite(flo):
                continue
        side = 0
        a = lo
        for _ in range(100):
            a = (lo * fhi - hi * flo) / (fhi - flo)
            fa = _reach(p0[i], v0[i], a, ux, uy, height[i], k, g) - d
            if abs(fa) <= 1e-10 or hi - lo <= 1e-15 * hi:
                break
            if fa < 0.0:
                lo, flo = a, fa
                if side == -1:
                    fhi *= 0.5
                side = -1
            else:
                hi, fhi = a, fa
                if side == 1:
                    flo *= 0.5
                side = 1
        out[i] = a
    return out
