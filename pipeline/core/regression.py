"""Goal-indexed synthesis by locally weighted regression (Ude et al. 2010, §III-B, eqs. 4–9).

For a query goal ``q`` every example ``i`` gets the weight ``w_i = W(||q - q_i|| / a_i)`` with the
tricube kernel ``W`` (eq. 9) and ``a_i = 2 min_j ||q_i - q_j||`` (eq. 8). The methods:

``constant``  eq. (6): the spline coefficients minimizing the weighted squared error over *all*
              example samples. The weighted sparse system is ``sum_i w_i G_i b = sum_i w_i r_i``
              with each example's Gram matrix ``G_i`` precomputed, so a goal costs one small
              banded solve.
``linear``    locally weighted *linear* regression (Atkeson, Moore & Schaal 1997, the paper's
              ref. [2]): the coefficients are a linear model ``b + B (q_i - q)`` in the goal, fitted
              with the same weights over the same samples; ``b`` is the answer at ``q``. It removes
              the first-order bias that eq. (6) has wherever the neighbours are not symmetric
              about ``q`` (the edges of the goal area).
``blend``     eq. (5): the kernel-weighted mean of the examples' own spline coefficients.
``nearest``   the coefficients of the example with the closest goal, unmodified.

Shapes: ``n`` examples, ``m`` goal dimensions, ``N`` basis functions, ``D`` trajectory dimensions,
``g`` query goals.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.core.banded import NotPositiveDefinite, local_normal_solve
from pipeline.core.bspline import DEGREE, design_matrix, n_basis
from pipeline.core.choices import Method
from pipeline.core.fit import SampleSet, dense_from_bands
from pipeline.core.jit import deferred, kernel, use_jit
from pipeline.errors import PipelineError

prange = deferred("numba", "prange")  # numba's, once it is loaded (pipeline.core.jit)


METHODS: tuple[Method, ...] = tuple(Method)
"""Synthesis methods, in the order the benchmark reports them."""

JIT_GOALS = 20_000
"""From this many goals in one solve, the kernels' just-in-time builds (:mod:`pipeline.core.jit`): on 2
cores they solve a goal 2.6x faster than the single-core ahead-of-time build (14 against 36 µs, linear,
153 examples), which repays loading numba (0.5 s) from about 20,000 goals."""

_CHUNK = 2048
"""Query goals solved per batch (bounds memory to a few tens of MB)."""


class SynthesisError(PipelineError, ValueError):
    """A library or query that synthesis cannot serve; ``code`` says which kind (a :class:`Refusal`)."""

    def __init__(self, message: str, code: Refusal | None = None) -> None:
        super().__init__(message)
        self.code = code


class Refusal(StrEnum):
    """Why a goal was refused: one code per kind of reason, to group by (the message says the rest)."""

    INVALID_GOAL = "invalid_goal"
    """The goal is no goal: coordinates not finite, or a line of a goals file that holds no goal."""
    OUTSIDE_SUPPORT = "outside_support"
    """No example's kernel reaches the goal."""
    NOT_SPANNED = "not_spanned"
    """``linear``: the supporting examples do not span the goal space."""
    SINGULAR = "singular_system"
    """The goal's weighted least-squares system is singular."""
    IMPLAUSIBLE_DURATION = "implausible_duration"
    """The timing function predicts a duration far outside the examples'."""
    PREDICTED_MISS = "predicted_miss"
    """The synthesized throw is predicted to land farther from the goal than allowed."""
    OVER_JOINT_LIMITS = "over_joint_limits"
    """The movement exceeds the arm's joint speed, acceleration or jerk limits."""


def _fmt(q: NDArray[np.float64]) -> str:
    return "(" + ", ".join(f"{v:.6g}" for v in q) + ")"


def tricube(d: ArrayLike) -> NDArray[np.float64]:
    """Tricube kernel (eq. 9): ``(1 - |d|^3)^3`` for ``|d| < 1``, else 0."""
    x = np.abs(np.asarray(d, dtype=np.float64))
    t = 1.0 - x * x * x  # products, not powers: 25x faster on the (goals x examples) arrays of synthesis
    return np.where(x < 1.0, t * t * t, 0.0)


SAME_GOAL = 0.02
"""Goals closer than this (in goal units, m) are one target: repeated throws at it, whose goals differ
only by the tracking noise of the basket."""


def goal_groups(goals: ArrayLike, tolerance: float = SAME_GOAL) -> NDArray[np.int64]:
    """``(n,)`` group index of each goal ``(n, m)``: goals within ``tolerance`` of each other (transitively)
    share one (repeated throws at one target), numbered in order of first appearance. The close pairs come
    from a KD-tree (memory and time grow as n log n), judged by the distance ``||q_i - q_j||`` itself."""
    from scipy.sparse import coo_array
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    q = np.asarray(goals, dtype=np.float64)
    n = len(q)
    pairs = cKDTree(q).query_pairs(tolerance * (1 + 1e-9) + 1e-300, output_type="ndarray").reshape(-1, 2)
    pairs = pairs[np.linalg.norm(q[pairs[:, 0]] - q[pairs[:, 1]], axis=1) <= tolerance]
    close = coo_array((np.ones(len(pairs), dtype=np.int8), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(close, directed=False)
    _, first, inverse = np.unique(labels, return_index=True, return_inverse=True)
    rank = np.argsort(np.argsort(first))  # components renumbered by their first member
    return np.asarray(rank[inverse], dtype=np.int64)


def kernel_scales(goals: ArrayLike, ids: Sequence[str] | None = None, neighbors: int = 1) -> NDArray[np.float64]:
    """``a_i = 2 min_j ||q_i - q_j||`` over the examples at *other* targets (eq. 8) for goals ``(n, m)``;
    shape ``(n,)``. Examples at one target (goals within :data:`SAME_GOAL`: repeated throws) count once.

    ``neighbors = k > 1`` takes twice the distance to the k-th nearest other target instead: for
    scattered goals (recorded throws, relabeled misses), where two close examples would otherwise
    get tiny supports that no local linear model can be fitted on.
    """
    q = np.asarray(goals, dtype=np.float64)
    if q.ndim != 2:
        raise SynthesisError(f"goals must be a 2-D array (examples x goal dimensions), got shape {q.shape}")
    names = list(ids) if ids is not None else [str(i) for i in range(len(q))]
    if len(q) < 2:
        raise SynthesisError(f"a library needs at least 2 examples with distinct goals, got {len(q)}")
    group = goal_groups(q)
    targets = int(group.max()) + 1
    if targets < 2:
        raise SynthesisError(
            f"all {len(q)} examples ('{names[0]}' ...) share one goal {_fmt(q[0])}: a library needs examples at "
            "2 or more targets"
        )
    if not 1 <= neighbors < targets:
        raise SynthesisError(
            f"kernel neighbors must be between 1 and {targets - 1} (distinct targets), got {neighbors}"
        )
    return 2.0 * nearest_other_target(q, group, neighbors)


def kernel_scales_without(
    goals: ArrayLike,
    scales: NDArray[np.float64],
    neighbors: int,
    index: int,
    ids: Sequence[str] | None = None,
    group: NDArray[np.int64] | None = None,
    tree: Any = None,
) -> NDArray[np.float64]:
    """``kernel_scales(goals without example index)`` from the ``scales`` of all ``goals (n, m)``: only the
    radii that the held-out goal can change are computed again (those of the examples it is within reach
    of: closer than their k-th nearest target plus the spread of its own target), so a leave-one-out fold
    costs a few nearest-neighbour queries instead of all of them. The same numbers as computing the fold's.
    ``group`` (:func:`goal_groups` of all goals) and ``tree`` (a ``cKDTree`` of them) may be given, for many
    folds of one library."""
    q = np.asarray(goals, dtype=np.float64)
    keep = np.arange(len(q)) != index
    group = goal_groups(q) if group is None else group
    own = np.flatnonzero(group == group[index])
    rest = own[own != index]
    fold_group = group.copy()
    if rest.size > 1:  # without it, its target may fall apart into several
        parts = goal_groups(q[rest])
        fold_group[rest] = np.where(parts == 0, group[index], group.max() + parts)
    targets = len(np.unique(fold_group[keep]))
    if len(q) < 3 or targets < 2 or not 1 <= neighbors < targets:
        fold_ids = None if ids is None else [s for k, s in enumerate(ids) if keep[k]]
        return kernel_scales(q[keep], fold_ids, neighbors)  # the fold's own error
    spread = float(np.max(np.linalg.norm(q[own] - q[index], axis=1)))
    reach = np.linalg.norm(q - q[index], axis=1) <= (np.asarray(scales) / 2 + spread) * (1 + 1e-9) + 1e-12
    out: NDArray[np.float64] = np.array(scales, dtype=np.float64)
    near = np.flatnonzero(reach & keep)
    if near.size:
        out[near] = 2.0 * nearest_other_target(q, fold_group, neighbors, near, tree, exclude=index)
    return np.asarray(out[keep], dtype=np.float64)


def nearest_other_target(
    q: NDArray[np.float64],
    group: NDArray[np.int64],
    k: int,
    rows: NDArray[np.int64] | None = None,
    tree: Any = None,
    exclude: int | None = None,
) -> NDArray[np.float64]:
    """For each goal ``q[rows]`` (default: all), the distance to the ``k``-th nearest target other than its
    own group (each target at its nearest member; inf if there are fewer), as ``||q_i - q_j||``: from a
    KD-tree's nearest neighbours (``tree``, a ``cKDTree`` of ``q``, or one made here), more of them for a
    goal until they hold its ``k`` nearest targets (no n x n matrix). ``exclude``: a goal that is not there."""
    from scipy.spatial import cKDTree

    n, targets = len(q), int(group.max()) + 1
    todo = np.arange(n) if rows is None else np.asarray(rows, dtype=np.int64)
    where = np.full(n, -1)
    where[todo] = np.arange(len(todo))
    out = np.full(len(todo), np.nan)
    tree = cKDTree(q) if tree is None else tree
    m = min(n, 2 * k + 8 + (exclude is not None))
    while todo.size:
        dkd, idx = tree.query(q[todo], k=m)
        dkd, idx = np.asarray(dkd).reshape(len(todo), m), np.asarray(idx).reshape(len(todo), m)
        d = np.linalg.norm(q[todo][:, None, :] - q[idx], axis=2)
        g = group[idx]
        d[g == group[todo][:, None]] = np.inf
        if exclude is not None:
            d[idx == exclude] = np.inf
        order = np.argsort(d, axis=1, kind="stable")
        d, g = np.take_along_axis(d, order, axis=1), np.take_along_axis(g, order, axis=1)
        # each target's first (nearest) appearance in its row; own-group entries (inf) sort last
        _, first = np.unique((np.arange(len(todo))[:, None] * targets + g).ravel(), return_index=True)
        first.sort()
        row = first // m
        rank = np.arange(len(first)) - np.searchsorted(row, row)
        kth = np.full(len(todo), np.inf)
        pick = rank == k - 1
        kth[row[pick]] = d.ravel()[first[pick]]
        # complete where the k-th target lies within the neighbours found (closer than the farthest of them)
        done = (m == n) | (np.isfinite(kth) & (kth < dkd[:, -1] * (1 - 1e-12)))  # inf: fewer than k other targets
        out[where[todo[done]]] = kth[done]
        todo = todo[~done]
        m = min(n, 2 * m)
    return out


@dataclass(frozen=True)
class GoalRegressor:
    """The numerical content of a library, ready to synthesize for any goal.

    Attributes:
        goals: ``(n, m)`` example goals.
        scales: ``(n,)`` kernel radii ``a_i``.
        band: ``(n, N, h + 1)`` the lower band of each example's Gram matrix, ``band[i, k, e] = G_i[k + e, k]``
            (a B-spline Gram matrix has half-bandwidth ``h`` = the degree; :attr:`gram` is the dense form).
        rhs: ``(n, N, D)`` per-example right-hand sides ``r_i``.
        coefficients: ``(n, N, D)`` each example's own spline fit (for ``blend`` and ``nearest``).
        ids: example ids, used in error messages.
    """

    goals: NDArray[np.float64]
    scales: NDArray[np.float64]
    band: NDArray[np.float64]
    rhs: NDArray[np.float64]
    coefficients: NDArray[np.float64]
    ids: tuple[str, ...]

    @property
    def goal_dim(self) -> int:
        return int(self.goals.shape[1])

    def weights(self, queries: ArrayLike) -> NDArray[np.float64]:
        """Kernel weights ``(g, n)``; raises :class:`SynthesisError` for a goal no example supports."""
        q = self._queries(queries)
        w, count = self._kernel(q)
        empty = np.nonzero(count == 0)[0]
        if empty.size:
            raise SynthesisError(self._unsupported(q[int(empty[0])]), Refusal.OUTSIDE_SUPPORT)
        return w

    def _kernel(self, q: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """Weights ``(g, n)`` of finite queries ``(g, m)``, :func:`tricube` of distance over radius (the
        same numbers, compiled), and the count of non-zero ones per goal ``(g,)``."""
        w = np.empty((len(q), len(self.goals)))
        count = np.empty(len(q), dtype=np.int64)
        _tricube_weights(np.ascontiguousarray(q), self.goals, self.scales, w, count)
        return w, count

    def _unsupported(self, q: NDArray[np.float64]) -> str:
        dist = np.linalg.norm(self.goals - q, axis=1)
        near = int(np.argmin(dist))
        return (
            f"goal {_fmt(q)} is outside the support of every example: the nearest, '{self.ids[near]}' at "
            f"{_fmt(self.goals[near])}, is {dist[near]:.4g} away (its kernel radius is {self.scales[near]:.4g})"
        )

    def _unspanned(self, q: NDArray[np.float64], w: NDArray[np.float64]) -> str:
        used = ", ".join(self.ids[i] for i in np.nonzero(w > 0)[0])
        return (
            f"goal {_fmt(q)}: the examples that support it ({used}) do not span the {self.goal_dim}-D goal "
            "space, so a local linear model is undetermined; use method 'constant' or add examples"
        )

    def refusals(self, queries: NDArray[np.float64], method: str) -> list[str]:
        """Per goal ``(g, m)``: why this regression cannot serve it (``""`` where it can): a non-finite goal,
        no example's support, or (``linear``) supporting examples that do not span the goal space."""
        return self.screen(queries, method)[1]

    def screen(
        self, queries: NDArray[np.float64], method: str
    ) -> tuple[list[Refusal | None], list[str], NDArray[np.float64]]:
        """The :class:`Refusal` code (None where served) and the message of :meth:`refusals` per goal, and
        the kernel weights ``(g, n)`` of the goals (0 for non-finite goals; all 0 for ``nearest``), to give
        to :meth:`solve` for the goals not refused."""
        q = np.atleast_2d(np.asarray(queries, dtype=np.float64))
        finite = np.all(np.isfinite(q), axis=1)
        reasons = np.where(finite, "", "goal coordinates must be finite numbers").astype(object).tolist()
        codes: list[Refusal | None] = [None if f else Refusal.INVALID_GOAL for f in finite.tolist()]
        fin = np.nonzero(finite)[0]
        weights = np.zeros((len(q), len(self.goals)))
        if method == "nearest" or not fin.size:
            return codes, reasons, weights
        w, count = self._kernel(q[fin])
        weights[fin] = w
        empty = count == 0
        for k in np.nonzero(empty)[0]:
            reasons[int(fin[k])] = self._unsupported(q[fin[k]])
            codes[int(fin[k])] = Refusal.OUTSIDE_SUPPORT
        if method == "linear":
            sup = np.nonzero(~empty)[0]
            for k in sup[self.undetermined(q[fin][sup], w[sup])] if sup.size else sup:
                reasons[int(fin[k])] = self._unspanned(q[fin[k]], w[k])
                codes[int(fin[k])] = Refusal.NOT_SPANNED
        return codes, reasons, weights

    def _queries(self, queries: ArrayLike) -> NDArray[np.float64]:
        q = np.atleast_2d(np.asarray(queries, dtype=np.float64))
        if q.ndim != 2 or q.shape[1] != self.goal_dim:
            raise SynthesisError(f"goal has {q.shape[-1]} dimensions, the library's goals have {self.goal_dim}")
        if not np.all(np.isfinite(q)):
            raise SynthesisError("goal coordinates must be finite numbers", Refusal.INVALID_GOAL)
        return q

    def solve(
        self, queries: ArrayLike, method: str = "linear", screened: NDArray[np.float64] | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Coefficients ``(g, N, D)`` of the synthesized movements and the weights ``(g, n)`` used.

        ``screened``: the weights :meth:`screen` gave for these goals, none of which it refused (then
        they are not computed again, nor the spread of the supporting examples checked again)."""
        if method not in METHODS:
            raise SynthesisError(f"unknown method '{method}'; choose one of {', '.join(METHODS)}")
        q = self._queries(queries)
        if len(q) >= JIT_GOALS:
            use_jit()
        if method == "nearest":
            dist = np.linalg.norm(q[:, None, :] - self.goals[None, :, :], axis=2)
            near = np.argmin(dist, axis=1)
            w = np.zeros_like(dist)
            w[np.arange(len(q)), near] = 1.0
            return self.coefficients[near], w
        w = self.weights(q) if screened is None else np.asarray(screened, dtype=np.float64)
        if method == "blend":
            blend = (w / w.sum(axis=1, keepdims=True)) @ self.coefficients.reshape(len(self.goals), -1)
            return blend.reshape(len(q), *self.coefficients.shape[1:]), w
        out = np.empty((len(q), *self.rhs.shape[1:]))
        for lo in range(0, len(q), _CHUNK):
            sl = slice(lo, lo + _CHUNK)
            self._solve_local(q[sl], w[sl], method == "linear", check=screened is None, out=out[sl])
        return out, w

    def local_values(
        self, queries: ArrayLike, weights: NDArray[np.float64], values: ArrayLike, method: str
    ) -> NDArray[np.float64]:
        """Per-example scalars ``values (n, k)`` (e.g. durations) at the queries ``(g, m)`` by the same
        locally weighted model and weights as the coefficients: ``(g, k)``.

        ``linear`` fits a weighted linear model in the goal, ``constant`` and ``blend`` take the
        weighted mean, ``nearest`` the nearest example's value.
        """
        q = self._queries(queries)
        y = np.asarray(values, dtype=np.float64).reshape(len(self.goals), -1)
        if method == "nearest":
            return np.asarray(y[np.argmax(weights, axis=1)], dtype=np.float64)
        if method != "linear":
            return np.asarray((weights @ y) / weights.sum(axis=1, keepdims=True), dtype=np.float64)
        support, ws = self._supported(weights)
        z = self._design_offsets(q, support)
        moment = _moment(ws, z)
        rhs = np.einsum("gi,gia,gik->gak", ws, z, y[support])
        return np.asarray(np.linalg.solve(moment, rhs)[:, 0, :], dtype=np.float64)

    @property
    def gram(self) -> NDArray[np.float64]:
        """The per-example Gram matrices ``G_i`` ``(n, N, N)``, dense (made from :attr:`band` on each call)."""
        return dense_from_bands(self.band)

    def _design_offsets(self, q: NDArray[np.float64], examples: NDArray[np.int64]) -> NDArray[np.float64]:
        """``z_gi = [1, (q_i - q_g) / a]`` of shape ``(g, s, 1 + m)`` over ``examples (g, s)`` per goal;
        ``a`` only conditions the system."""
        z = np.empty((*examples.shape, 1 + self.goal_dim))
        _offsets(np.ascontiguousarray(q), self.goals, examples, _median(self.scales), z)
        return z

    def _supported(self, w: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """``(g, s)`` the examples with non-zero weight for each goal first, in index order (padded with the
        first zero-weight ones), and their weights."""
        w = np.ascontiguousarray(w, dtype=np.float64)
        width = max(_most_positive(w), 1)
        support = np.empty((len(w), min(width, w.shape[1])), dtype=np.int64)
        ws = np.empty(support.shape)
        _compact(w, support, ws)
        return support, ws

    def undetermined(self, queries: ArrayLike, weights: NDArray[np.float64]) -> NDArray[np.bool_]:
        """``(g,)`` True where the supporting examples do not span the goal space, so that the local
        linear model (method ``linear``) is undetermined and synthesis refuses the goal."""
        q = self._queries(queries)
        support, ws = self._supported(weights)
        return _ill_conditioned(ws, self._design_offsets(q, support))

    def _solve_local(
        self,
        q: NDArray[np.float64],
        w: NDArray[np.float64],
        linear: bool,
        check: bool = True,
        out: NDArray[np.float64] | None = None,
    ) -> NDArray[np.float64]:
        """Weighted normal equations of eq. (6) (``linear=False``) or of the local linear model, from the
        Gram bands of the examples inside the kernel only (:func:`local_normal_solve`), into ``out``."""
        support, ws = self._supported(w)
        z = self._design_offsets(q, support) if linear else np.ones((*support.shape, 1))
        if linear and check:
            bad = np.nonzero(_ill_conditioned(ws, z))[0]
            if bad.size:
                raise SynthesisError(self._unspanned(q[bad[0]], w[bad[0]]), Refusal.NOT_SPANNED)
        try:
            return local_normal_solve(self.band, self.rhs, support, ws, z, out)
        except NotPositiveDefinite as exc:
            k = int(exc.batch[0])
            raise SynthesisError(
                f"goal {_fmt(q[k])}: the weighted least-squares problem is singular "
                f"(supported by {int(np.sum(w[k] > 0))} example(s)); add examples near it",
                Refusal.SINGULAR,
            ) from None


def _median(x: NDArray[np.float64]) -> float:
    """``np.median(x)``, the same value, without numpy's masked-array check (it imports ``numpy.ma``:
    10 ms of a one-goal CLI call)."""
    v = np.sort(np.asarray(x, dtype=np.float64).ravel())
    h = v.size // 2
    if v.size == 0 or np.isnan(v[-1]):
        return float("nan")
    return float(v[h]) if v.size % 2 else float((v[h - 1] + v[h]) / 2.0)


def _moment(w: NDArray[np.float64], z: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(g, P, P)``: the weighted moment ``sum_i w_i z_i z_i^T`` of ``w (g, s)``, ``z (g, s, P)``."""
    moment = np.empty((len(w), z.shape[2], z.shape[2]))
    _moments(np.ascontiguousarray(w), np.ascontiguousarray(z), moment)
    return moment


def _ill_conditioned(w: NDArray[np.float64], z: NDArray[np.float64]) -> NDArray[np.bool_]:
    """``(g,)`` True where the weighted moment ``sum_i w_i z_i z_i^T`` of ``w (g, s)``, ``z (g, s, P)``
    has a condition number of 1e10 or more (its eigenvalue ratio: the matrix is symmetric)."""
    lam = extreme_eigenvalues(_moment(w, z))
    return np.asarray(~(lam[:, 1] < 1e10 * lam[:, 0]))


def extreme_eigenvalues(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(g, 2)``: the smallest and the largest eigenvalue of each small symmetric matrix ``a (g, P, P)``,
    by cyclic Jacobi rotations (compiled; LAPACK's ``eigvalsh`` costs 2 µs per 3 x 3 matrix in call
    overhead). Jacobi keeps the small eigenvalues of a positive semi-definite matrix accurate relative
    to the large one, which is what a condition test needs."""
    a = np.array(a, dtype=np.float64, order="C", copy=True)
    out = np.empty((a.shape[0], 2))
    _jacobi_extremes(a, out)
    return out


# Compiled per-goal loops (numba, cached on disk): numpy pays a (goals x examples) temporary per step,
# and an argsort per goal to gather the few examples inside the kernel. Same arithmetic as numpy's,
# in the same order (no fast-math), so the same numbers.


@kernel(
    cache=True, parallel=True, error_model="numpy", aot="void(f8[:, ::1], f8[:, ::1], f8[::1], f8[:, ::1], i8[::1])"
)
def _tricube_weights(  # pragma: no cover - compiled
    q: NDArray[np.float64],
    goals: NDArray[np.float64],
    scales: NDArray[np.float64],
    w: NDArray[np.float64],
    count: NDArray[np.int64],
) -> None:
    n, m = goals.shape
    for g in prange(q.shape[0]):
        c = 0
        for i in range(n):
            d2 = 0.0
            for k in range(m):
                d = q[g, k] - goals[i, k]
                d2 += d * d
            x = np.sqrt(d2) / scales[i]
            if x < 1.0:
                t = 1.0 - x * x * x
                w[g, i] = t * t * t
                if w[g, i] > 0.0:
                    c += 1
            else:
                w[g, i] = 0.0
        count[g] = c


@kernel(cache=True, aot="i8(f8[:, ::1])")
def _most_positive(w: NDArray[np.float64]) -> int:  # pragma: no cover - compiled
    """The largest count of positive weights in a row of ``w (g, n)`` (0 for no rows)."""
    most = 0
    for g in range(w.shape[0]):
        c = 0
        for i in range(w.shape[1]):
            c += w[g, i] > 0.0
        most = max(most, c)
    return most


@kernel(cache=True, parallel=True, aot="void(f8[:, ::1], i8[:, ::1], f8[:, ::1])")
def _compact(w: NDArray[np.float64], support: NDArray[np.int64], ws: NDArray[np.float64]) -> None:  # pragma: no cover
    width = support.shape[1]
    for g in prange(w.shape[0]):
        s = 0
        for inside in (True, False):
            for i in range(w.shape[1]):
                if s == width:
                    break
                if (w[g, i] > 0.0) == inside:
                    support[g, s] = i
                    ws[g, s] = w[g, i]
                    s += 1


@kernel(
    cache=True, parallel=True, error_model="numpy", aot="void(f8[:, ::1], f8[:, ::1], i8[:, ::1], f8, f8[:, :, ::1])"
)
def _offsets(  # pragma: no cover - compiled
    q: NDArray[np.float64], goals: NDArray[np.float64], idx: NDArray[np.int64], a: float, z: NDArray[np.float64]
) -> None:
    m = goals.shape[1]
    for g in prange(idx.shape[0]):
        for s in range(idx.shape[1]):
            z[g, s, 0] = 1.0
            for k in range(m):
                z[g, s, 1 + k] = (goals[idx[g, s], k] - q[g, k]) / a


@kernel(cache=True, parallel=True, aot="void(f8[:, ::1], f8[:, :, ::1], f8[:, :, ::1])")
def _moments(w: NDArray[np.float64], z: NDArray[np.float64], out: NDArray[np.float64]) -> None:  # pragma: no cover
    p = z.shape[2]
    for g in prange(w.shape[0]):
        for a in range(p):
            for b in range(a, p):
                acc = 0.0
                for s in range(w.shape[1]):
                    acc += w[g, s] * z[g, s, a] * z[g, s, b]
                out[g, a, b] = acc
                out[g, b, a] = acc


@kernel(cache=True, parallel=True, error_model="numpy", aot="void(f8[:, :, ::1], f8[:, ::1])")
def _jacobi_extremes(a: NDArray[np.float64], out: NDArray[np.float64]) -> None:  # pragma: no cover - compiled
    p = a.shape[1]
    for g in prange(a.shape[0]):
        m = a[g]
        for _ in range(50):  # quadratic convergence: 3 x 3 matrices take 3-5 sweeps
            off = 0.0
            for i in range(p):
                for j in range(i + 1, p):
                    off += abs(m[i, j])
            if off == 0.0:
                break
            for i in range(p):
                for j in range(i + 1, p):
                    apq = m[i, j]
                    if apq == 0.0:
                        continue
                    # an off-diagonal entry below the rounding of both diagonal entries is zero
                    if abs(m[i, i]) + 100.0 * abs(apq) == abs(m[i, i]) and abs(m[j, j]) + 100.0 * abs(apq) == abs(
                        m[j, j]
                    ):
                        m[i, j] = 0.0
                        m[j, i] = 0.0
                        continue
                    theta = (m[j, j] - m[i, i]) / (2.0 * apq)
                    t = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0))
                    if theta < 0.0:
                        t = -t
                    c = 1.0 / np.sqrt(t * t + 1.0)
                    sn = t * c
                    tau = sn / (1.0 + c)
                    m[i, i] -= t * apq
                    m[j, j] += t * apq
                    m[i, j] = 0.0
                    m[j, i] = 0.0
                    for r in range(p):
                        if r != i and r != j:
                            gi = m[r, i]
                            hj = m[r, j]
                            m[r, i] = gi - sn * (hj + gi * tau)
                            m[r, j] = hj + sn * (gi - hj * tau)
                            m[i, r] = m[r, i]
                            m[j, r] = m[r, j]
        lo = m[0, 0]
        hi = m[0, 0]
        for i in range(1, p):
            lo = min(lo, m[i, i])
            hi = max(hi, m[i, i])
        out[g, 0] = lo
        out[g, 1] = hi


def naive_system(
    samples: SampleSet,
    knots: NDArray[np.float64],
    goals: ArrayLike,
    scales: ArrayLike,
    query: ArrayLike,
    method: str = "constant",
    velocity_weight: float = 0.0,
    degree: int = DEGREE,
) -> tuple[Any, NDArray[np.float64]]:
    """The normal equations of eq. (6) for one goal, built from every sample (not from Gram matrices):
    a sparse ``(P, P)`` matrix and the right-hand sides ``(P, D)``, where ``P = N`` for ``constant`` and
    ``N (1 + m)`` for ``linear``, whose unknowns are ``[b, B]`` (each sample row is ``z_i^T kron A_ij``)."""
    import scipy.sparse as sp

    q = np.asarray(query, dtype=np.float64).ravel()
    gq = np.asarray(goals, dtype=np.float64)
    w_ex = tricube(np.linalg.norm(gq - q, axis=1) / np.asarray(scales))
    rows = [design_matrix(samples.s, knots, degree)]
    targets = [samples.position]
    row_w = [w_ex[samples.example]]
    if velocity_weight > 0 and samples.velocity is not None:
        rows.append(design_matrix(samples.s, knots, degree, nu=1))
        targets.append(samples.velocity)
        row_w.append(velocity_weight * w_ex[samples.example])
    a = sp.vstack(rows).tocsr()
    y = np.vstack(targets)
    wr = np.concatenate(row_w)
    if method == "linear":
        diff = (gq[np.concatenate([samples.example] * len(rows))] - q) / _median(np.asarray(scales))
        a = sp.hstack([a] + [sp.diags_array(diff[:, k]) @ a for k in range(gq.shape[1])]).tocsr()
    elif method != "constant":
        raise SynthesisError(f"the naive reference solves 'constant' and 'linear', not '{method}'")
    keep = wr > 0
    aw = sp.diags_array(np.sqrt(wr[keep])) @ a[keep]
    return (aw.T @ aw).tocsc(), np.asarray(aw.T @ (np.sqrt(wr[keep])[:, None] * y[keep]))


def naive_solve(
    samples: SampleSet,
    knots: NDArray[np.float64],
    goals: ArrayLike,
    scales: ArrayLike,
    query: ArrayLike,
    method: str = "constant",
    velocity_weight: float = 0.0,
    degree: int = DEGREE,
) -> NDArray[np.float64]:
    """Reference solution for one goal: :func:`naive_system` solved with a sparse direct solver. ``(N, D)``."""
    import scipy.sparse.linalg as spla

    normal, rhs = naive_system(samples, knots, goals, scales, query, method, velocity_weight, degree)
    sol = np.column_stack([spla.spsolve(normal, rhs[:, d]) for d in range(rhs.shape[1])])
    return sol[: n_basis(knots, degree)]
