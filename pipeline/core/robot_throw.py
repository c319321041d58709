"""Throws a real arm can execute: a release state within the joints' speed limits, and a wind-up and
follow-through within their acceleration limits (the paper's robot experiment, §IV-B, in joint space).

The release velocity of the hand is a Jacobian image of the joint velocities, ``v = J(q_r) qdot_r``.
For a release posture and a direction of throw, the fastest release within the speed limits is a
linear program (:func:`fastest_release`); every slower throw in that direction scales those joint
velocities. Each joint then moves on two quintic pieces: from rest to ``(q_r, qdot_r)`` with zero
acceleration at both ends, displaced by ``qdot_r T / 2`` (so its speed rises monotonically and peaks
at the release), and the mirror image back to rest. The peak acceleration of such a piece is
``1.5 |qdot_r| / T``, which sets ``T`` from the acceleration limits.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linprog

from pipeline.errors import PipelineError

PEAK_ACCELERATION = 1.5
"""Peak acceleration of a wind-up piece in units of ``|qdot_r| / T``."""


class RobotThrowError(PipelineError, ValueError):
    """A throw the arm cannot make within its limits."""


def fastest_release(
    jacobian: NDArray[np.float64], direction: NDArray[np.float64], speed_limits: NDArray[np.float64]
) -> tuple[float, NDArray[np.float64]]:
    """The largest hand speed ``s`` (m/s) along the unit ``direction (3,)`` that joint velocities within
    ``speed_limits (J,)`` produce through ``jacobian (3, J)``, and those joint velocities ``(J,)``."""
    nj = jacobian.shape[1]
    cost = np.zeros(nj + 1)
    cost[-1] = -1.0
    res = linprog(
        cost,
        A_eq=np.hstack([jacobian, -direction[:, None]]),
        b_eq=np.zeros(3),
        bounds=[(-v, v) for v in speed_limits] + [(0.0, None)],
        method="highs",
    )
    if res.status != 0 or res.x[-1] <= 0:
        raise RobotThrowError("no joint velocities within the limits move the hand in this direction")
    return float(res.x[-1]), np.asarray(res.x[:nj], dtype=np.float64)


def piece_duration(qdot: NDArray[np.float64], acceleration_limits: NDArray[np.float64]) -> float:
    """Shortest wind-up (and follow-through) ``T`` (s) within the acceleration limits ``(J,)``."""
    return float(np.max(PEAK_ACCELERATION * np.abs(qdot) / acceleration_limits))


def throw_profile(
    q_release: NDArray[np.float64], qdot_release: NDArray[np.float64], piece_s: float, rate_hz: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], float]:
    """Times ``(n,)`` s, joints ``(n, J)`` and joint velocities ``(n, J)`` of a throw from rest through
    ``(q_release, qdot_release)`` at ``piece_s`` back to rest at ``2 piece_s``, sampled at ``rate_hz`` (the
    release on a sample); and the release time, s."""
    n = 2 * max(1, round(piece_s * rate_hz))  # even: the release falls on a sample
    t = np.arange(n + 1) * (2 * piece_s / n)
    tau = np.clip(t / piece_s, 0.0, 2.0)
    up = tau <= 1.0
    a = np.where(up, tau, 2.0 - tau)  # wind-up time, or the follow-through's mirror of it
    w = a**3 - 0.5 * a**4  # w(0)=0, w'(0)=w''(0)=0, w(1)=1/2, w'(1)=1, w''(1)=0
    dw = 3 * a**2 - 2 * a**3
    span = qdot_release * piece_s
    q = np.where(up[:, None], q_release - span / 2 + span * w[:, None], q_release + span / 2 - span * w[:, None])
    qd = qdot_release[None, :] * dw[:, None]
    return np.asarray(t, dtype=np.float64), np.asarray(q, dtype=np.float64), np.asarray(qd, dtype=np.float64), piece_s
