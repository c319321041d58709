"""Rigid transforms and their time series (quaternions x, y, z, w as in ROS), vectorized.

A transform ``(t, q)`` maps a point ``p`` of the child frame to ``t + R(q) p`` in the parent frame,
as a ``geometry_msgs/TransformStamped`` from ``header.frame_id`` to ``child_frame_id`` does.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def normalize(q: ArrayLike) -> NDArray[np.float64]:
    a = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    return np.asarray(np.where(n > 0, a / np.where(n > 0, n, 1.0), np.array([0.0, 0.0, 0.0, 1.0])))


UNIT_TOLERANCE = 0.01
"""A quaternion whose norm is within this of 1 is a rotation (and normalized); any other is refused."""


MAX_DISTANCE_M = 1e7
"""No coordinate of a position in a recording is larger: a point on the Earth is at most 6.4e6 m from its
centre (ECEF), so a larger one is a damaged value, and squaring it could overflow what follows."""


def valid_position(xyz: ArrayLike) -> NDArray[np.bool_]:
    """``(...)`` True where positions ``(..., 3)`` (metres) are finite with every coordinate within
    :data:`MAX_DISTANCE_M` of the origin."""
    a = np.asarray(xyz, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return np.asarray(np.all(np.abs(a) <= MAX_DISTANCE_M, axis=-1))


def valid_rotation(q: ArrayLike, tolerance: float = UNIT_TOLERANCE) -> NDArray[np.bool_]:
    """``(...)`` True where quaternions ``(..., 4)`` are finite with a norm within ``tolerance`` of 1."""
    a = np.asarray(q, dtype=np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        n = np.linalg.norm(a, axis=-1)
        return np.asarray(np.isfinite(n) & (np.abs(n - 1.0) <= tolerance))


def quat_multiply(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Hamilton product ``a * b`` of quaternions ``(..., 4)`` in x, y, z, w order."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def rotate(q: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotate vectors ``(..., 3)`` by unit quaternions ``(..., 4)``."""
    u, w = q[..., :3], q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return np.asarray(v + w * t + np.cross(u, t))


def compose(
    t_ab: NDArray[np.float64], q_ab: NDArray[np.float64], t_bc: NDArray[np.float64], q_bc: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``T_ac = T_ab T_bc`` (translations ``(..., 3)``, quaternions ``(..., 4)``)."""
    return t_ab + rotate(q_ab, t_bc), normalize(quat_multiply(q_ab, q_bc))


def invert(t: NDArray[np.float64], q: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    qi = q * np.array([-1.0, -1.0, -1.0, 1.0])
    return -rotate(qi, t), qi


def yaw_quaternion(yaw: ArrayLike) -> NDArray[np.float64]:
    y = np.asarray(yaw, dtype=np.float64)
    return np.stack([np.zeros_like(y), np.zeros_like(y), np.sin(y / 2), np.cos(y / 2)], axis=-1)


def interpolate(
    times: NDArray[np.int64], t: NDArray[np.float64], q: NDArray[np.float64], at: NDArray[np.int64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """A transform series sampled at ``times`` (sorted, ns) evaluated at ``at`` (ns).

    Translation is interpolated linearly and rotation by normalized linear interpolation on the
    shorter arc; a single sample is constant. Returns translations ``(k, 3)``, quaternions
    ``(k, 4)`` and ``valid (k,)`` (False outside the sampled span, where nothing is invented).
    """
    at = np.asarray(at, dtype=np.int64)
    if len(times) == 1:
        k = len(at)
        return np.repeat(t, k, axis=0), np.repeat(q, k, axis=0), np.ones(k, dtype=bool)
    hi = np.clip(np.searchsorted(times, at, side="left"), 1, len(times) - 1)
    lo = hi - 1
    span = (times[hi] - times[lo]).astype(np.float64)
    alpha = np.where(span > 0, (at - times[lo]) / np.where(span > 0, span, 1.0), 0.0)
    valid = (at >= times[0]) & (at <= times[-1])
    alpha = np.clip(alpha, 0.0, 1.0)[:, None]
    tt = t[lo] + alpha * (t[hi] - t[lo])
    q1 = np.where(np.sum(q[lo] * q[hi], axis=1, keepdims=True) < 0, -q[hi], q[hi])
    qq = normalize(q[lo] + alpha * (q1 - q[lo]))
    return tt, qq, valid
