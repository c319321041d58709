"""The ball's flight model learned from tracked flights: one quadratic drag constant shared by all
throws, each throw with its own initial state (pure numpy on top of :mod:`pipeline.core.drag`).

Each flight ``i`` is samples ``p_ij`` at times ``t_ij`` (s after the flight's reference time); its model
is ``x(t; p0_i, v0_i, k)``, the flight from the state ``(p0_i, v0_i)`` under gravity and drag ``k``.
Position enters linearly (drag depends on the velocity only), velocity and ``k`` by Gauss-Newton with
forward-difference derivatives. The normal equations have one 6 x 6 block per flight and one column
shared by all (``k``): they are solved by the Schur complement on ``k``, whose inverse, times the
residual variance, is the variance of ``k``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pipeline.core import drag as kernels
from pipeline.core.ballistics import GRAVITY

SIGNIFICANCE = 5.0
"""A drag constant counts only when it exceeds this many standard errors (else the flight is drag-free). On
drag-free recordings the estimate comes out about one standard error high on average (each flight's own
state is estimated too; measured over simulated sets of 45 throws), so 5 rather than 2 or 3; a real ball's
drag is hundreds of standard errors (a tennis ball's 400-650 on 45 throws at 100-240 Hz)."""
OUTLIER_RMS = 3.0
"""A flight whose residual RMS exceeds this multiple of the median flight's is left out of the fit of k."""
TRIM = 3.0
"""A sample farther than this many times the noise from its flight's fit ends the flight (contact)."""
MIN_SAMPLES = 6
"""Fewest samples a flight needs to inform the drag."""
_DV = 1e-6  # m/s, forward-difference step of the velocity
_DK = 1e-6  # 1/m, of the drag constant


@dataclass(frozen=True)
class FlightFit:
    """Flights fitted with one drag constant.

    Attributes
    ----------
    drag : float
        Estimated ``k``, 1/m (unconstrained: may come out negative for drag-free data).
    sigma : float
        Its standard error, 1/m (NaN when the drag was held fixed).
    p0, v0 : ndarray, shape (n, 3)
        Each flight's state at its reference time, m and m/s.
    rms : ndarray, shape (n,)
        Each flight's residual RMS about the model the data support (``k`` if significant, else
        drag-free), m.
    rms_drag_free : ndarray, shape (n,)
        The same about a drag-free fit, m.
    samples : ndarray of int, shape (n,)
        Samples of each flight the fit kept (the end of a flight after contact is cut).
    used : ndarray of bool, shape (n,)
        Flights the drag was fitted on (the others' residuals say they are no free flight).
    """

    drag: float
    sigma: float
    p0: NDArray[np.float64]
    v0: NDArray[np.float64]
    rms: NDArray[np.float64]
    rms_drag_free: NDArray[np.float64]
    samples: NDArray[np.int64]
    used: NDArray[np.bool_]

    @property
    def significant(self) -> bool:
        """The data say there is drag: ``k`` above :data:`SIGNIFICANCE` standard errors."""
        return bool(np.isfinite(self.sigma) and self.sigma > 0 and self.drag > SIGNIFICANCE * self.sigma)


def _pad(
    flights: list[tuple[NDArray[np.float64], NDArray[np.float64]]],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Times ``(n, S)`` (NaN padded), positions ``(n, S, 3)`` (0 padded) and the mask ``(n, S)``."""
    width = max(len(t) for t, _ in flights)
    t = np.full((len(flights), width), np.nan)
    p = np.zeros((len(flights), width, 3))
    for i, (ti, pi) in enumerate(flights):
        t[i, : len(ti)], p[i, : len(ti)] = ti, pi
    return t, p, np.isfinite(t)


def drag_free_states(
    t: NDArray[np.float64], p: NDArray[np.float64], mask: NDArray[np.bool_], gravity: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Linear least-squares drag-free states ``(n, 3)`` of padded flights."""
    n = len(t)
    tt = np.where(mask, t, 0.0)
    y = p.copy()
    y[:, :, 2] += 0.5 * gravity * tt**2
    w = mask.astype(np.float64)
    s0, s1, s2 = w.sum(1), (w * tt).sum(1), (w * tt * tt).sum(1)
    a = np.stack([np.stack([s0, s1], -1), np.stack([s1, s2], -1)], -2)  # (n, 2, 2)
    b = np.stack([(w[:, :, None] * y).sum(1), (w[:, :, None] * tt[:, :, None] * y).sum(1)], 1)  # (n, 2, 3)
    coef = np.linalg.solve(a, b)
    return coef[:, 0].reshape(n, 3), coef[:, 1].reshape(n, 3)


def _rms(r: NDArray[np.float64], mask: NDArray[np.bool_]) -> NDArray[np.float64]:
    return np.asarray(np.sqrt(np.sum(r**2, axis=(1, 2)) / np.maximum(mask.sum(1), 1)), dtype=np.float64)


def _residual(
    t: NDArray[np.float64], p: NDArray[np.float64], mask: NDArray[np.bool_], p0: NDArray[np.float64],
    v0: NDArray[np.float64], k: float, gravity: float,
) -> NDArray[np.float64]:  # fmt: skip
    x, _ = kernels.states(p0, v0, t, k, gravity)
    return np.where(mask[:, :, None], p - np.nan_to_num(x), 0.0)


def _gauss_newton(
    t: NDArray[np.float64],
    p: NDArray[np.float64],
    mask: NDArray[np.bool_],
    p0: NDArray[np.float64],
    v0: NDArray[np.float64],
    k: float,
    free_k: bool,
    gravity: float,
    iterations: int = 30,
) -> tuple[NDArray[np.float64], NDArray[np.float64], float, float]:
    """States (and ``k`` if ``free_k``) minimizing the squared residuals; returns ``p0, v0, k`` and the
    Schur complement of ``k`` in the normal equations (its information, before the residual variance)."""
    n = len(t)
    eye = np.broadcast_to(np.eye(3), (n, 3, 3))
    info = np.nan
    for _ in range(iterations):
        # the model and its derivatives in one compiled call: base, v0 + dv e_j (j = 0..2), k + dk
        pp = np.concatenate([p0] * 5)
        vv = np.concatenate([v0] + [v0 + _DV * eye[:, j] for j in range(3)] + [v0])
        x, _ = kernels.states(pp, vv, np.concatenate([t] * 5), k, gravity)
        if free_k:
            xk, _ = kernels.states(p0, v0, t, k + _DK, gravity)
        x = np.nan_to_num(x).reshape(5, n, *t.shape[1:], 3)
        m = mask[:, :, None].astype(np.float64)
        r = (p - x[0]) * m
        jv = np.stack([(x[1 + j] - x[0]) / _DV for j in range(3)], axis=-1) * m[..., None]  # (n, S, 3, 3)
        # parameters (p0, v0): d x / d p0 = I
        jp = np.broadcast_to(np.eye(3), jv.shape) * m[..., None]
        jt = np.concatenate([jp, jv], axis=-1)  # (n, S, 3, 6)
        a = np.einsum("nsdi,nsdj->nij", jt, jt)
        b = np.einsum("nsdi,nsd->ni", jt, r)
        if free_k:
            jk = (np.nan_to_num(xk) - x[0]) / _DK * m  # (n, S, 3)
            c = np.einsum("nsdi,nsd->ni", jt, jk)
            ainv_b = np.linalg.solve(a, b[..., None])[..., 0]
            ainv_c = np.linalg.solve(a, c[..., None])[..., 0]
            info = float(np.sum(jk * jk) - np.sum(c * ainv_c))
            dk = float((np.sum(jk * r) - np.sum(c * ainv_b)) / info) if info > 0 else 0.0
            step = ainv_b - ainv_c * dk
        else:
            dk = 0.0
            step = np.linalg.solve(a, b[..., None])[..., 0]
        p0, v0, k = p0 + step[:, :3], v0 + step[:, 3:], k + dk
        if np.max(np.abs(step)) < 1e-10 and abs(dk) < 1e-12:
            break
    return p0, v0, k, info


def fit_states(
    flights: list[tuple[NDArray[np.float64], NDArray[np.float64]]], drag: float = 0.0, gravity: float = GRAVITY
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Each flight's state ``p0, v0 (n, 3)`` at its time 0 for a known drag constant, and its residual RMS
    ``(n,)`` m. ``flights``: times ``(s_i,)`` s and positions ``(s_i, 3)`` m, at least 3 samples each."""
    t, p, mask = _pad(flights)
    p0, v0 = drag_free_states(t, p, mask, gravity)
    if drag != 0.0:
        p0, v0, _, _ = _gauss_newton(t, p, mask, p0, v0, drag, False, gravity)
        return p0, v0, _rms(_residual(t, p, mask, p0, v0, drag, gravity), mask)
    r = np.where(mask[:, :, None], p - (p0[:, None] + v0[:, None] * np.nan_to_num(t)[:, :, None]), 0.0)
    r[:, :, 2] += 0.5 * gravity * np.nan_to_num(t) ** 2 * mask
    return p0, v0, _rms(r, mask)


def fit_drag(flights: list[tuple[NDArray[np.float64], NDArray[np.float64]]], gravity: float = GRAVITY) -> FlightFit:
    """One drag constant for all ``flights`` (times ``(s_i,)`` s after each one's reference, positions
    ``(s_i, 3)`` m; at least 6 samples each), with each flight's state.

    A tracked flight ends in contact (the basket, the floor, a hand) and its last samples can be no free
    flight while still near it: a flight's trailing samples farther than :data:`TRIM` times the noise (the
    median flight's residual RMS) from the fit are cut, and k fitted again, until nothing changes. A
    flight whose residual is :data:`OUTLIER_RMS` times the median's is no free flight (a rim, a bounce)
    and does not inform k; it still gets a state and a residual. The states and ``rms`` are those of the
    drag the data support: ``k`` if :attr:`FlightFit.significant`, else none."""
    if not flights:
        raise ValueError("no flights to fit")
    t, p, mask = _pad(flights)
    p0, v0 = drag_free_states(t, p, mask, gravity)
    rms_free = _rms(_residual(t, p, mask, p0, v0, 0.0, gravity), mask)
    k, sigma, used = 0.0, np.nan, np.ones(len(flights), dtype=bool)
    for _ in range(6):  # fit, then again without the samples and flights the fit does not explain
        samples = mask.sum(1)
        dof = 3 * int(samples[used].sum()) - 6 * int(used.sum()) - 1
        if dof <= 0:
            break
        sel = np.nonzero(used)[0]
        pu, vu, k, info = _gauss_newton(t[sel], p[sel], mask[sel], p0[sel], v0[sel], 0.0, True, gravity)
        ssr = float(np.sum(_residual(t[sel], p[sel], mask[sel], pu, vu, k, gravity) ** 2))
        sigma = float(np.sqrt(ssr / dof / info)) if info > 0 else np.nan
        pa, va, _, _ = _gauss_newton(t, p, mask, p0, v0, k, False, gravity)
        r = _residual(t, p, mask, pa, va, k, gravity)
        noise = float(np.median(_rms(r, mask)[used]))
        # the trailing run of samples off the fit: a contact that a fit bent towards it still leaves them off
        near = (np.linalg.norm(r, axis=2) <= TRIM * noise) & mask
        last = np.where(near.any(axis=1), mask.shape[1] - 1 - np.argmax(near[:, ::-1], axis=1), -1)
        trimmed = mask & (np.arange(mask.shape[1])[None, :] <= last[:, None])
        rest = _rms(np.where(trimmed[:, :, None], r, 0.0), trimmed)  # what the cut leaves must be a flight
        keep = (rest <= OUTLIER_RMS * noise + 1e-12) & (trimmed.sum(1) >= MIN_SAMPLES)
        if np.array_equal(keep, used) and np.array_equal(trimmed | ~keep[:, None], mask | ~keep[:, None]):
            break
        used = keep
        mask = np.where(keep[:, None], trimmed, mask)
    kf = max(k, 0.0) if np.isfinite(sigma) and k > SIGNIFICANCE * sigma else 0.0
    if kf > 0:
        p0, v0, _, _ = _gauss_newton(t, p, mask, p0, v0, kf, False, gravity)
    rms = _rms(_residual(t, p, mask, p0, v0, kf, gravity), mask)
    return FlightFit(float(k), float(sigma), p0, v0, rms, rms_free, mask.sum(1).astype(np.int64), used)
