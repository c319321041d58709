"""How sure a synthesized throw is: a landing radius it falls within with a stated probability, learned
from leave-one-out residuals as a function of where the goal sits in the examples' support.

A held-out example's landing error grows with its distance from the other examples' goals and, beyond
their convex hull, with how far it extrapolates. The scale of a goal ``g`` is

    s(g) = spacing + d_nn(g) + OUTSIDE_WEIGHT * outside(g)

(``spacing``: the median nearest-neighbour distance of the examples' goals; ``d_nn``: distance to the
nearest example; ``outside``: distance outside their convex hull, 0 inside), and the radius is
``r(g) = q * s(g)``, ``q`` the ``quantile`` of the folds' ``error / s``. Its calibration is measured by a
nested leave-one-out over the folds: each fold's radius from the quantile of the other folds' ratios.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "OUTSIDE_WEIGHT",
    "QUANTILE",
    "LandingUncertainty",
    "fit_landing_uncertainty",
    "propose_goals",
    "support_features",
]

QUANTILE = 0.9
SAME_GOAL_M = 1e-3
"""Goals closer than this are one target demonstrated again, not a spacing."""
OUTSIDE_WEIGHT = 2.0
"""Extrapolation counts twice the distance to the nearest example: beyond the hull nothing brackets it."""


def _outside_hull_2d(points: NDArray[np.float64], queries: NDArray[np.float64]) -> NDArray[np.float64]:
    """Distance ``(g,)`` of 2-D ``queries`` outside the convex hull of ``points`` (0 inside); a bounding box
    where the points are collinear."""
    hull = _hull_2d(points)
    if len(hull) < 3:
        return _outside_box(points, queries)
    a, b = hull, np.roll(hull, -1, axis=0)  # the hull's edges, counter-clockwise
    ab = b - a
    rel = queries[:, None, :] - a[None]
    inside = np.all(ab[None, :, 0] * rel[..., 1] - ab[None, :, 1] * rel[..., 0] >= 0, axis=1)
    length2 = np.maximum(np.sum(ab * ab, axis=1), 1e-300)
    t = np.clip(np.einsum("gek,ek->ge", rel, ab) / length2, 0.0, 1.0)
    nearest = a[None] + t[..., None] * ab[None]
    dist = np.min(np.linalg.norm(queries[:, None, :] - nearest, axis=2), axis=1)
    return np.where(inside, 0.0, dist)


def _hull_2d(points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Vertices of the convex hull of 2-D ``points``, counter-clockwise, without collinear ones (Andrew's
    monotone chain; no Qhull, so that one goal's radius needs no scipy)."""
    # np.unique(points, axis=0): sorted by x, then y, each point once (np.unique imports numpy.ma)
    p = points[np.lexsort((points[:, 1], points[:, 0]))]
    p = p[np.r_[True, np.any(np.diff(p, axis=0) != 0, axis=1)]]
    if len(p) < 3:
        return p
    # points strictly inside the polygon of the extremes in 8 directions (counter-clockwise) are no vertex
    x, y = p[:, 0], p[:, 1]
    ext = p[[np.argmax(d) for d in (x, x + y, y, y - x, -x, -x - y, -y, x - y)]]
    ext = ext[np.r_[True, np.any(np.diff(ext, axis=0) != 0, axis=1)]]  # each extreme once, in order
    if len(ext) > 1 and np.array_equal(ext[-1], ext[0]):
        ext = ext[:-1]
    if len(ext) >= 3:
        e = ext[np.r_[1 : len(ext), 0]] - ext
        rel = p[:, None, :] - ext[None]
        inside = np.all(e[None, :, 0] * rel[..., 1] - e[None, :, 1] * rel[..., 0] > 0, axis=1)
        p = p[~inside]

    def chain(seq: NDArray[np.float64]) -> list[NDArray[np.float64]]:
        out: list[NDArray[np.float64]] = []
        for x in seq:
            while len(out) >= 2:
                (ax, ay), (bx, by) = out[-2], out[-1]
                if (bx - ax) * (x[1] - ay) - (by - ay) * (x[0] - ax) > 0:
                    break
                out.pop()
            out.append(x)
        return out

    lower, upper = chain(p), chain(p[::-1])
    return np.array(lower[:-1] + upper[:-1])


def _outside_box(points: NDArray[np.float64], queries: NDArray[np.float64]) -> NDArray[np.float64]:
    lo, hi = points.min(axis=0), points.max(axis=0)
    return np.asarray(np.linalg.norm(np.maximum(lo - queries, 0.0) + np.maximum(queries - hi, 0.0), axis=1))


def support_features(goals: ArrayLike, queries: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Distance ``(g,)`` of each query to the nearest of the examples' ``goals (n, m)``, and how far it lies
    outside their convex hull (2-D goals; a bounding box otherwise), in the goals' units (m)."""
    g = np.asarray(goals, dtype=np.float64)
    q = np.atleast_2d(np.asarray(queries, dtype=np.float64))
    if len(q) * len(g) <= 1 << 16:  # a few goals: every distance (no KD-tree, no scipy to import)
        d_nn = np.linalg.norm(q[:, None, :] - g[None], axis=2).min(axis=1)
    else:
        from scipy.spatial import cKDTree

        d_nn = np.asarray(cKDTree(g).query(q)[0], dtype=np.float64)  # not a (queries x goals) distance matrix
    return d_nn, _outside(g, q)


def _outside(g: NDArray[np.float64], q: NDArray[np.float64]) -> NDArray[np.float64]:
    return _outside_hull_2d(g, q) if g.shape[1] == 2 and len(g) >= 3 else _outside_box(g, q)


def _spacing(goals: NDArray[np.float64]) -> float:
    """Median distance from each goal to the nearest other distinct goal (repeated targets share one)."""
    from scipy.spatial import cKDTree

    k = min(len(goals), 32)  # a goal's nearest distinct one is among its 32 nearest, unless repeated 31 times
    d = np.asarray(cKDTree(goals).query(goals, k=k)[0], dtype=np.float64).reshape(len(goals), k)
    d[d <= SAME_GOAL_M] = np.inf
    near = d.min(axis=1)
    near = near[np.isfinite(near)]
    return float(np.median(near)) if near.size else 1.0


@dataclass(frozen=True)
class LandingUncertainty:
    """A landing radius ``r(g) = ratio * s(g)`` holding with probability ``quantile`` (see the module).

    Attributes
    ----------
    ratio : float
        The ``quantile`` of the folds' landing error over their scale.
    spacing : float
        Median nearest-neighbour distance of the examples' goals, m.
    quantile : float
    n_folds : int
        Leave-one-out folds it was learned from.
    coverage : float
        Share of those folds within their radius by a nested leave-one-out (each fold's radius learned
        without it): the calibration, to compare with ``quantile``.
    """

    ratio: float
    spacing: float
    quantile: float
    n_folds: int
    coverage: float

    def scale(self, goals: ArrayLike, queries: ArrayLike) -> NDArray[np.float64]:
        """``s (g,)`` of ``queries`` against the library's example ``goals``, m."""
        d_nn, outside = support_features(goals, queries)
        return np.asarray(self.spacing + d_nn + OUTSIDE_WEIGHT * outside)

    def radius(self, goals: ArrayLike, queries: ArrayLike) -> NDArray[np.float64]:
        """The landing radius ``(g,)`` of ``queries``, m."""
        return np.asarray(self.ratio * self.scale(goals, queries))

    def to_dict(self) -> dict[str, float | int]:
        return {"ratio": self.ratio, "spacing_m": self.spacing, "quantile": self.quantile, "n_folds": self.n_folds,
                "coverage": self.coverage, "outside_weight": OUTSIDE_WEIGHT}  # fmt: skip

    @staticmethod
    def from_dict(d: dict[str, float | int]) -> LandingUncertainty:
        return LandingUncertainty(float(d["ratio"]), float(d["spacing_m"]), float(d["quantile"]), int(d["n_folds"]),
                                  float(d["coverage"]))  # fmt: skip


def fold_scales(goals: ArrayLike) -> NDArray[np.float64]:
    """``s (n,)`` of each example's goal against the others' (what a leave-one-out fold sees)."""
    from scipy.spatial import ConvexHull, QhullError, cKDTree

    g = np.asarray(goals, dtype=np.float64)
    n = len(g)
    d_nn = np.asarray(cKDTree(g).query(g, k=2)[0], dtype=np.float64)[:, 1] if n > 1 else np.zeros(n)
    # only an example that bounds the others can lie outside them: a hull vertex (2-D), or one at an
    # extreme of a coordinate; the rest lie inside the others' hull (or box), which they did not shape
    edge = np.ones(n, dtype=bool)  # every example, where no hull tells them apart
    if g.shape[1] != 2:
        edge = np.any((g == g.min(axis=0)) | (g == g.max(axis=0)), axis=1)
    elif n >= 4:
        try:
            edge = np.isin(np.arange(n), ConvexHull(g).vertices)
        except QhullError:  # collinear goals: a box, as support_features takes then
            pass
    outside = np.zeros(n)
    for i in np.nonzero(edge)[0]:
        outside[i] = _outside(np.delete(g, i, axis=0), g[i : i + 1])[0]
    return np.asarray(_spacing(g) + d_nn + OUTSIDE_WEIGHT * outside)


def fit_landing_uncertainty(
    goals: ArrayLike, errors: ArrayLike, quantile: float = QUANTILE
) -> LandingUncertainty | None:
    """The radius model from leave-one-out landing ``errors (n,)`` (m; NaN or inf where a fold has none) of
    the examples at ``goals (n, m)``; None with fewer than 5 folds with a landing."""
    g = np.asarray(goals, dtype=np.float64)
    err = np.asarray(errors, dtype=np.float64)
    ok = np.isfinite(err)
    if ok.sum() < 5 or len(g) < 3:
        return None
    s = fold_scales(g)
    r = err[ok] / s[ok]
    q = float(np.quantile(r, quantile))
    nested = np.array([np.quantile(np.delete(r, k), quantile) for k in range(len(r))])
    coverage = float(np.mean(r <= nested))
    return LandingUncertainty(q, _spacing(g), quantile, int(ok.sum()), coverage)


def error_field(goals: ArrayLike, errors: ArrayLike, points: ArrayLike) -> NDArray[np.float64]:
    """The landing error expected at ``points (a, m)`` from the leave-one-out ``errors (n,)`` of the
    examples at ``goals (n, m)``: inverse-square-distance weighting (a fold without a landing counts as
    the worst one)."""
    g = np.asarray(goals, dtype=np.float64)
    e = np.asarray(errors, dtype=np.float64)
    finite = np.isfinite(e)
    e = np.where(finite, e, np.max(e[finite]) if finite.any() else 1.0)
    d = np.linalg.norm(np.atleast_2d(np.asarray(points, dtype=np.float64))[:, None, :] - g[None], axis=2)
    w = 1.0 / np.maximum(d, 1e-9) ** 2
    return np.asarray((w * e).sum(axis=1) / w.sum(axis=1))


def propose_goals(
    goals: ArrayLike, area: ArrayLike, candidates: ArrayLike, n: int, weights: ArrayLike | None = None
) -> NDArray[np.float64]:
    """The ``n`` goals ``(n, m)`` among ``candidates (c, m)`` to demonstrate next that most lower the
    predicted error over the ``area`` points ``(a, m)``: the scale ``s`` (so the radius) weighted by the
    error expected there (``weights (a,)``, e.g. :func:`error_field` of the leave-one-out errors; default
    uniform), chosen greedily. Each candidate's gain counts its own distance as a new nearest example and
    bounds the extrapolation by it (a goal added outside the hull brings the hull to it), and each pick
    joins the examples before the next."""
    g = np.asarray(goals, dtype=np.float64)
    a = np.atleast_2d(np.asarray(area, dtype=np.float64))
    c = np.atleast_2d(np.asarray(candidates, dtype=np.float64))
    w = np.ones(len(a)) if weights is None else np.asarray(weights, dtype=np.float64)
    picks: list[NDArray[np.float64]] = []
    d_nn, outside = support_features(g, a)
    dist = np.linalg.norm(a[:, None, :] - c[None], axis=2)  # (area, candidates)
    for _ in range(n):
        now = d_nn + OUTSIDE_WEIGHT * outside
        after = np.minimum(d_nn[:, None], dist) + OUTSIDE_WEIGHT * np.minimum(outside[:, None], dist)
        gain = np.sum(w[:, None] * (now[:, None] - after), axis=0)
        k = int(np.argmax(gain))
        picks.append(c[k])
        g = np.vstack([g, c[k]])
        d_nn, outside = support_features(g, a)
    return np.array(picks).reshape(n, c.shape[1])
