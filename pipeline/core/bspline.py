"""Clamped B-splines on the normalized time interval [0, 1] (Ude et al. 2010, §III, eq. 1).

A movement is ``M(s) = sum_k b_k B_k(s)`` with ``B_k`` the degree-5 ("fifth order") B-spline
basis on a clamped knot vector: ``degree + 1`` copies of 0, the interior knots, ``degree + 1``
copies of 1. Coefficients ``b`` have shape ``(N, D)`` for ``N`` basis functions and a
``D``-dimensional trajectory (3 for a Cartesian hand path, 7 for a 7-DoF arm).

Splines are evaluated from the non-zero basis values of each site (de Boor's triangle, compiled);
sparse collocation matrices come from :func:`scipy.interpolate.BSpline.design_matrix`, imported when
first needed (synthesis does not, and saves the import at start). Higher derivatives use the standard
identity that the derivative of a degree-p spline is a degree-(p-1) spline on the knot vector with
its first and last knot removed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.core.jit import deferred, kernel
from pipeline.errors import PipelineError

prange = deferred("numba", "prange")
vadd, vdiv, vload, vmad, vmul, vset, vsplat, vstore, vsub, vzero = deferred(
    "pipeline.core.simd", "vadd", "vdiv", "vload", "vmad", "vmul", "vset", "vsplat", "vstore", "vsub", "vzero"
)  # numba's, once it is loaded (pipeline.core.jit)


if TYPE_CHECKING:
    import scipy.sparse as sp

DEGREE = 5
"""Polynomial degree of the movement splines (the paper's "fifth order")."""


class SplineError(PipelineError, ValueError):
    """Invalid knots, parameters or data for a spline operation."""


def clamped_knots(interior: ArrayLike = (), degree: int = DEGREE) -> NDArray[np.float64]:
    """Clamped knot vector on [0, 1]: ``degree + 1`` zeros, sorted ``interior``, ``degree + 1`` ones.

    With no interior knots and degree 5 this is the paper's initial sequence K1 of 12 knots.
    """
    inner = np.sort(np.asarray(interior, dtype=np.float64).ravel())
    if inner.size and (inner[0] <= 0.0 or inner[-1] >= 1.0):
        raise SplineError(f"interior knots must lie strictly inside (0, 1), got [{inner[0]}, {inner[-1]}]")
    return np.concatenate([np.zeros(degree + 1), inner, np.ones(degree + 1)])


def n_basis(knots: NDArray[np.float64], degree: int = DEGREE) -> int:
    """Number of basis functions defined by a knot vector."""
    return int(len(knots) - degree - 1)


def _check_params(s: NDArray[np.float64], knots: NDArray[np.float64]) -> None:
    if s.ndim != 1:
        raise SplineError(f"parameters must be a 1-D array, got shape {s.shape}")
    if s.size and (np.min(s) < knots[0] or np.max(s) > knots[-1]):
        raise SplineError(f"parameters must lie in [{knots[0]}, {knots[-1]}], got [{np.min(s)}, {np.max(s)}]")


def design_matrix(s: ArrayLike, knots: NDArray[np.float64], degree: int = DEGREE, nu: int = 0) -> sp.csr_array:
    """Sparse collocation matrix ``A[j, k] = d^nu B_k / ds^nu (s_j)``, shape ``(len(s), N)``.

    Every row has exactly ``degree + 1`` stored entries in consecutive columns (for ``nu = 0``).
    """
    import scipy.sparse as sp
    from scipy.interpolate import BSpline

    x = np.asarray(s, dtype=np.float64)
    _check_params(x, knots)
    if nu == 0:
        return BSpline.design_matrix(x, knots, degree)
    if nu > degree:
        raise SplineError(f"derivative order {nu} exceeds degree {degree}")
    n = n_basis(knots, degree)
    scale = _derivative_scale(knots, degree)
    rows = np.repeat(np.arange(n - 1), 2)
    cols = np.stack([np.arange(n - 1), np.arange(1, n)], axis=1).ravel()
    vals = np.stack([-scale, scale], axis=1).ravel()
    diff = sp.csr_array((vals, (rows, cols)), shape=(n - 1, n))
    lower = design_matrix(x, knots[1:-1], degree - 1, nu - 1)
    return sp.csr_array(lower @ diff)


BasisRows = tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]
"""Per site: first non-zero basis function ``(n,)``, basis values and first derivatives ``(n, degree + 1)``."""


def rows_at(s: ArrayLike, knots: NDArray[np.float64], degree: int = DEGREE, extrapolate: bool = False) -> BasisRows:
    """The ``degree + 1`` non-zero basis values and first derivatives at each site ``s (n,)``.

    With ``extrapolate`` sites outside the knots' range take the polynomial piece of the nearest end
    span (as :class:`scipy.interpolate.BSpline` with ``extrapolate=True``); otherwise they are an error.
    """
    x = np.ascontiguousarray(s, dtype=np.float64)
    if x.ndim != 1:
        raise SplineError(f"parameters must be a 1-D array, got shape {x.shape}")
    if not extrapolate and x.size and not (np.min(x) >= knots[0] and np.max(x) <= knots[-1]):
        raise SplineError(f"parameters must lie in [{knots[0]}, {knots[-1]}]")
    if n_basis(knots, degree) < 1:
        raise SplineError(f"{len(knots)} knots define no basis function of degree {degree}")
    t = np.ascontiguousarray(knots, dtype=np.float64)
    first = np.empty(x.size, np.int64)
    val = np.empty((x.size, degree + 1))
    der = np.empty((x.size, degree + 1))
    if x.size <= _SERIAL:
        _rows_block(x, t, degree, 0, x.size, first, val, der)
    else:
        _rows_parallel(x, t, degree, first, val, der)
    return first, val, der


def simple_knot_index(knots: NDArray[np.float64], knot: float, degree: int = DEGREE) -> int | None:
    """Index of ``knot`` in ``knots`` if it is a simple interior knot (with ``degree`` knots on either
    side of it), else None."""
    m = int(np.searchsorted(knots, knot, side="left"))
    if degree < m < knots.size - degree - 1 and knots[m] == knot and knots[m - 1] < knot < knots[m + 1]:
        return m
    return None


def increasing_runs(s: NDArray[np.float64]) -> NDArray[np.int64]:
    """Starts of the runs of ``s`` that do not decrease, and ``s.size`` last (one run per example for
    examples' sites in time order): :func:`insert_knot_rows` finds a knot's sites in each by bisection."""
    x = np.asarray(s, dtype=np.float64)
    return np.concatenate([[0], np.flatnonzero(~(x[1:] >= x[:-1])) + 1, [x.size]]).astype(np.int64)


def insert_knot_rows(
    s: NDArray[np.float64],
    rows: BasisRows,
    knots: NDArray[np.float64],
    knot: float,
    degree: int = DEGREE,
    runs: NDArray[np.int64] | None = None,
) -> BasisRows:
    """``rows_at(s, knots)`` from ``rows = rows_at(s, knots without knot)``, updating ``rows`` in place.

    A site's basis values depend on the ``2 degree`` knots around its span only, so inserting the simple
    knot ``knot`` changes those of the sites within ``degree`` knots of it; they are evaluated again,
    the others keep their values (the same bits) and, right of it, the index of their first function
    moves up by one. A knot that is not simple in ``knots`` gets all rows evaluated again. ``runs``:
    :func:`increasing_runs` of ``s`` (found here if not given), so that only the sites near the knot are
    visited.
    """
    first, val, der = rows
    x = np.ascontiguousarray(s, dtype=np.float64)
    m = simple_knot_index(knots, knot, degree)
    if m is None or first.shape != x.shape:
        return rows_at(x, knots, degree)
    t = np.ascontiguousarray(knots, dtype=np.float64)
    lo, hi = float(knots[m - degree]), float(knots[m + degree])
    runs = increasing_runs(x) if runs is None else np.ascontiguousarray(runs, dtype=np.int64)
    _rows_insert_runs(x, runs, t, degree, lo, hi, first, val, der)
    return first, val, der


def evaluate(
    coefficients: NDArray[np.float64],
    knots: NDArray[np.float64],
    s: ArrayLike,
    nu: int = 0,
    degree: int = DEGREE,
) -> NDArray[np.float64]:
    """Evaluate a spline (coefficients ``(N, D)``) or its ``nu``-th derivative at ``s``: shape ``(len(s), D)``."""
    return evaluate_orders(coefficients, knots, s, (nu,), degree)[0]


def evaluate_orders(
    coefficients: NDArray[np.float64],
    knots: NDArray[np.float64],
    s: ArrayLike,
    orders: tuple[int, ...],
    degree: int = DEGREE,
) -> list[NDArray[np.float64]]:
    """:func:`evaluate` for each derivative order in ``orders``, from one spline object."""
    c = np.asarray(coefficients, dtype=np.float64)
    if c.shape[0] != n_basis(knots, degree):
        raise SplineError(f"expected {n_basis(knots, degree)} coefficients for these knots, got {c.shape[0]}")
    x = np.asarray(s, dtype=np.float64)
    flat = x.ravel()
    inside = (flat >= knots[0]) & (flat <= knots[-1])  # outside (and NaN): NaN, as BSpline(extrapolate=False)
    sites = np.where(inside, flat, knots[0])
    levels: dict[int, tuple[BasisRows, NDArray[np.float64], int]] = {}
    out = []
    for nu in orders:
        if nu < 0:
            raise SplineError(f"derivative order must be 0 or more, got {nu}")
        level = max(nu - 1, 0)  # order nu is the value (nu = 0) or first derivative of the (nu-1)-th derivative
        if level not in levels:
            cc, kk, pp = c, np.asarray(knots, dtype=np.float64), degree
            for _ in range(min(level, degree)):
                cc, kk, pp = _derivative(cc, kk, pp)
            levels[level] = (rows_at(sites, kk, pp), cc, pp)
        (first, val, der), cc, _ = levels[level]
        v = _combine(first, val if nu == 0 else der, np.ascontiguousarray(cc.reshape(len(cc), -1)))
        v[~inside] = np.nan
        out.append(v.reshape(x.shape + c.shape[1:]))
    return out


def _derivative(
    c: NDArray[np.float64], knots: NDArray[np.float64], degree: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
    """Coefficients, knots and degree of the derivative of a spline (degree - 1 on the inner knots)."""
    scale = _derivative_scale(knots, degree)
    return scale.reshape(-1, *([1] * (c.ndim - 1))) * (c[1:] - c[:-1]), knots[1:-1], degree - 1


def _derivative_scale(knots: NDArray[np.float64], degree: int) -> NDArray[np.float64]:
    """``(N - 1,)``: d/ds sum_k b_k B_{k,p} = sum_k p (b_k - b_{k-1}) / (t_{k+p} - t_k) B_{k,p-1} on t[1:-1]."""
    n = n_basis(knots, degree)
    span = knots[degree + 1 : degree + n] - knots[1:n]
    return np.asarray(np.where(span > 0, degree / np.where(span > 0, span, 1.0), 0.0), dtype=np.float64)


def retime(knots: NDArray[np.float64], duration: float) -> NDArray[np.float64]:
    """Knot vector K' = T * K (eq. 12): the same coefficients then define the movement on [0, T].

    Velocities of the re-timed spline are the normalized ones divided by T, accelerations by T**2.
    """
    if not np.isfinite(duration) or duration <= 0:
        raise SplineError(f"duration must be a positive number of seconds, got {duration}")
    return np.asarray(knots, dtype=np.float64) * float(duration)


def schoenberg_whitney(s: ArrayLike, knots: NDArray[np.float64], degree: int = DEGREE) -> bool:
    """True if the sites ``s`` admit a unique least-squares spline fit on ``knots``.

    Schoenberg–Whitney: there is an increasing subsequence of sites ``x_0 < ... < x_{N-1}`` with
    ``B_k(x_k) != 0`` for every basis function ``k``; checked greedily on the sorted sites.
    """
    x = np.unique(np.asarray(s, dtype=np.float64))
    n = n_basis(knots, degree)
    if x.size < n:
        return False
    first, values, _ = rows_at(x, knots, degree)
    cols = first[:, None] + np.arange(degree + 1)
    used = -1
    for k in range(n):
        hits = np.nonzero(((cols == k) & (values > 0)).any(axis=1))[0]
        hits = hits[hits > used]
        if hits.size == 0:
            return False
        used = int(hits[0])
    return True


# de Boor's triangle per site, compiled (numba, cached on disk): scipy's collocation matrices cost a
# sparse matrix per call, and importing scipy.interpolate half a second at the start of every process.


_SERIAL = 4096
"""Sites evaluated in the calling thread: below this, starting the parallel loop costs more than it saves
(70 µs against 60 µs of work for 400 sites)."""


@kernel(cache=True, inline="always")
def bisect(v: NDArray[Any], a: int, b: int, x: float, right: bool) -> int:  # pragma: no cover - compiled
    """``a + np.searchsorted(v[a:b], x, side="right" if right else "left")`` for non-decreasing ``v`` (NaN
    after every value, as numpy sorts it), as a plain binary search: numba's searchsorted cost a fifth
    of a site's evaluation."""
    if x != x:
        return b
    while a < b:
        mid = (a + b) >> 1
        if (v[mid] <= x) if right else (v[mid] < x):
            a = mid + 1
        else:
            b = mid
    return a


_L = 4
"""Sites evaluated together, one per vector lane (:mod:`pipeline.core.simd`)."""


@kernel(cache=True, error_model="numpy")
def _rows_of(  # pragma: no cover - compiled
    s: NDArray[np.float64],
    idx: NDArray[np.int64],
    count: int,
    knots: NDArray[np.float64],
    p: int,
    first: NDArray[np.int64],
    val: NDArray[np.float64],
    der: NDArray[np.float64],
) -> None:
    """Sites ``s[idx[:count]]`` into their rows of ``first (n,)``, ``val`` and ``der`` ``(n, p + 1)``: the
    first of each site's ``p + 1`` non-zero basis functions, their values and first derivatives (de Boor's
    triangle, The NURBS Book A2.3). Four sites at a time, one per lane, each with the scalar algorithm's
    operations in its order (the same bits). A site outside the knots takes the polynomial of the nearest
    end span."""
    nb = knots.size - p - 1
    w = p + 1
    u = np.empty(_L)
    span = np.empty(_L, np.int64)
    vals, ders = np.empty(w * _L), np.empty(w * _L)  # [r * L + lane]
    scratch = np.empty((5, w * _L))
    at = p  # the last site's span: sites in increasing order walk from it
    for start in range(0, count, _L):
        m = min(_L, count - start)
        for lane in range(_L):  # a short last group repeats its last site
            x = s[idx[start + min(lane, m - 1)]]
            u[lane] = x
            if x != x:
                at = nb - 1
            else:
                if x < knots[at]:
                    at = p
                while at < nb - 1 and knots[at + 1] <= x:
                    at += 1
            span[lane] = at
        if p == 5:  # the usual degree: the triangle in registers (1.5x)
            _de_boor_5(u, span, knots, vals, ders)
        else:
            _de_boor(u, span, knots, p, vals, ders, scratch)
        for lane in range(m):
            k = idx[start + lane]
            for r in range(w):
                val[k, r] = vals[r * _L + lane]
                der[k, r] = ders[r * _L + lane]
            first[k] = span[lane] - p


@kernel(cache=True, error_model="numpy")
def _de_boor(  # pragma: no cover - compiled
    u: NDArray[np.float64],
    span: NDArray[np.int64],
    knots: NDArray[np.float64],
    p: int,
    val: NDArray[np.float64],
    der: NDArray[np.float64],
    scratch: NDArray[np.float64],
) -> None:
    """De Boor's triangle for the four sites ``u (4,)`` in their spans ``span (4,)``, one per lane: the
    values and derivatives of their ``p + 1`` non-zero basis functions into ``val`` and ``der``
    ``[r * 4 + lane]``; ``scratch (5, (p + 1) * 4)``."""
    w = p + 1
    uv = vset(u[0], u[1], u[2], u[3])
    s0, s1, s2, s3 = span[0], span[1], span[2], span[3]
    left, right, col, new, quot = scratch[0], scratch[1], scratch[2], scratch[3], scratch[4]  # [j * L + lane]
    vstore(col, 0, vsplat(1.0))
    for j in range(1, w):
        vstore(left, j * _L, vsub(uv, _knots_at(knots, s0, s1, s2, s3, 1 - j)))
        vstore(right, j * _L, vsub(_knots_at(knots, s0, s1, s2, s3, j), uv))
        saved = vzero()
        for r in range(j):
            rr, lr = vload(right, (r + 1) * _L), vload(left, (j - r) * _L)
            temp = vdiv(vload(col, r * _L), vadd(rr, lr))
            if j == p:  # the last column's quotients, which the derivatives reuse (no division again)
                vstore(quot, r * _L, temp)
            vstore(new, r * _L, vmad(saved, rr, temp))
            saved = vmul(lr, temp)
        vstore(new, j * _L, saved)
        if j < p:
            col, new = new, col
    if p == 0:
        new = col
    # new: the values (column p); quot: column p - 1 over the knot differences of column p
    order = vsplat(float(p))
    for r in range(w):
        vstore(val, r * _L, vload(new, r * _L))
        d = vzero()
        if r >= 1:
            d = vadd(d, vload(quot, (r - 1) * _L))
        if r <= p - 1:
            d = vsub(d, vload(quot, r * _L))
        vstore(der, r * _L, vmul(order, d))


@kernel(cache=True, error_model="numpy")
def _knots_at(knots: NDArray[np.float64], s0: int, s1: int, s2: int, s3: int, offset: int) -> Any:  # pragma: no cover
    """The vector of ``knots[s + offset]`` for the four lanes' spans."""
    return vset(knots[s0 + offset], knots[s1 + offset], knots[s2 + offset], knots[s3 + offset])


@kernel(cache=True, error_model="numpy")
def _de_boor_5(  # pragma: no cover - compiled
    u: NDArray[np.float64],
    span: NDArray[np.int64],
    knots: NDArray[np.float64],
    val: NDArray[np.float64],
    der: NDArray[np.float64],
) -> None:
    """:func:`_de_boor` at degree 5, written out so that the triangle's columns stay in registers (the
    loop holds them in scratch arrays): ``l{j}``, ``r{j}`` the knot distances, ``t{j}_{r}`` the quotients,
    ``n{j}_{r}`` the new column, ``m{j}_{r}`` the running ``saved``; the same operations in the same order."""
    uv = vset(u[0], u[1], u[2], u[3])
    s0, s1, s2, s3 = span[0], span[1], span[2], span[3]
    one, zero = vsplat(1.0), vzero()
    l1, r1 = vsub(uv, _knots_at(knots, s0, s1, s2, s3, 0)), vsub(_knots_at(knots, s0, s1, s2, s3, 1), uv)
    t1_0 = vdiv(one, vadd(r1, l1))
    n1_0 = vmad(zero, r1, t1_0)
    m1_0 = vmul(l1, t1_0)
    l2 = vsub(uv, _knots_at(knots, s0, s1, s2, s3, -1))
    r2 = vsub(_knots_at(knots, s0, s1, s2, s3, 2), uv)
    t2_0 = vdiv(n1_0, vadd(r1, l2))
    n2_0 = vmad(zero, r1, t2_0)
    m2_0 = vmul(l2, t2_0)
    t2_1 = vdiv(m1_0, vadd(r2, l1))
    n2_1 = vmad(m2_0, r2, t2_1)
    m2_1 = vmul(l1, t2_1)
    l3 = vsub(uv, _knots_at(knots, s0, s1, s2, s3, -2))
    r3 = vsub(_knots_at(knots, s0, s1, s2, s3, 3), uv)
    t3_0 = vdiv(n2_0, vadd(r1, l3))
    n3_0 = vmad(zero, r1, t3_0)
    m3_0 = vmul(l3, t3_0)
    t3_1 = vdiv(n2_1, vadd(r2, l2))
    n3_1 = vmad(m3_0, r2, t3_1)
    m3_1 = vmul(l2, t3_1)
    t3_2 = vdiv(m2_1, vadd(r3, l1))
    n3_2 = vmad(m3_1, r3, t3_2)
    m3_2 = vmul(l1, t3_2)
    l4 = vsub(uv, _knots_at(knots, s0, s1, s2, s3, -3))
    r4 = vsub(_knots_at(knots, s0, s1, s2, s3, 4), uv)
    t4_0 = vdiv(n3_0, vadd(r1, l4))
    n4_0 = vmad(zero, r1, t4_0)
    m4_0 = vmul(l4, t4_0)
    t4_1 = vdiv(n3_1, vadd(r2, l3))
    n4_1 = vmad(m4_0, r2, t4_1)
    m4_1 = vmul(l3, t4_1)
    t4_2 = vdiv(n3_2, vadd(r3, l2))
    n4_2 = vmad(m4_1, r3, t4_2)
    m4_2 = vmul(l2, t4_2)
    t4_3 = vdiv(m3_2, vadd(r4, l1))
    n4_3 = vmad(m4_2, r4, t4_3)
    m4_3 = vmul(l1, t4_3)
    l5 = vsub(uv, _knots_at(knots, s0, s1, s2, s3, -4))
    r5 = vsub(_knots_at(knots, s0, s1, s2, s3, 5), uv)
    t5_0 = vdiv(n4_0, vadd(r1, l5))
    n5_0 = vmad(zero, r1, t5_0)
    m5_0 = vmul(l5, t5_0)
    t5_1 = vdiv(n4_1, vadd(r2, l4))
    n5_1 = vmad(m5_0, r2, t5_1)
    m5_1 = vmul(l4, t5_1)
    t5_2 = vdiv(n4_2, vadd(r3, l3))
    n5_2 = vmad(m5_1, r3, t5_2)
    m5_2 = vmul(l3, t5_2)
    t5_3 = vdiv(n4_3, vadd(r4, l2))
    n5_3 = vmad(m5_2, r4, t5_3)
    m5_3 = vmul(l2, t5_3)
    t5_4 = vdiv(m4_3, vadd(r5, l1))
    n5_4 = vmad(m5_3, r5, t5_4)
    m5_4 = vmul(l1, t5_4)
    for r, v in enumerate((n5_0, n5_1, n5_2, n5_3, n5_4, m5_4)):
        vstore(val, r * _L, v)
    order = vsplat(5.0)
    vstore(der, 0, vmul(order, vsub(zero, t5_0)))
    vstore(der, 4, vmul(order, vsub(vadd(zero, t5_0), t5_1)))
    vstore(der, 8, vmul(order, vsub(vadd(zero, t5_1), t5_2)))
    vstore(der, 12, vmul(order, vsub(vadd(zero, t5_2), t5_3)))
    vstore(der, 16, vmul(order, vsub(vadd(zero, t5_3), t5_4)))
    vstore(der, 20, vmul(order, vadd(zero, t5_4)))


@kernel(cache=True, error_model="numpy", aot="void(f8[::1], f8[::1], i8, i8, i8, i8[::1], f8[:, ::1], f8[:, ::1])")
def _rows_block(  # pragma: no cover - compiled
    s: NDArray[np.float64],
    knots: NDArray[np.float64],
    p: int,
    lo: int,
    hi: int,
    first: NDArray[np.int64],
    val: NDArray[np.float64],
    der: NDArray[np.float64],
) -> None:
    """Sites ``lo .. hi - 1`` into ``first (n,)``, ``val`` and ``der`` ``(n, p + 1)`` (:func:`_rows_of`)."""
    idx = np.arange(lo, hi)
    _rows_of(s, idx, idx.size, knots, p, first, val, der)


@kernel(cache=True, error_model="numpy", parallel=True)
def _rows_insert_runs(  # pragma: no cover - compiled
    s: NDArray[np.float64],
    runs: NDArray[np.int64],
    knots: NDArray[np.float64],
    p: int,
    lo: float,
    hi: float,
    first: NDArray[np.int64],
    val: NDArray[np.float64],
    der: NDArray[np.float64],
) -> None:
    """Rows on ``knots`` from rows on them without the knot inside ``[lo, hi]``, for sites in non-decreasing
    runs (starts ``runs``): in each, the sites in ``[lo, hi]`` are found by bisection and evaluated again,
    and those after them (right of the knot) move up by one; the sites before them are not visited."""
    for r in prange(runs.size - 1):
        r0, r1 = runs[r], runs[r + 1]
        start = bisect(s, r0, r1, lo, False)
        end = bisect(s, start, r1, hi, True)
        for k in range(end, r1):
            first[k] += 1
        idx = np.arange(start, end)
        _rows_of(s, idx, idx.size, knots, p, first, val, der)


@kernel(cache=True, error_model="numpy", parallel=True)
def _rows_parallel(  # pragma: no cover - compiled
    s: NDArray[np.float64],
    knots: NDArray[np.float64],
    p: int,
    first: NDArray[np.int64],
    val: NDArray[np.float64],
    der: NDArray[np.float64],
) -> None:
    block = 1024
    for blk in prange((s.size + block - 1) // block):
        _rows_block(s, knots, p, blk * block, min(s.size, (blk + 1) * block), first, val, der)


@kernel(cache=True, error_model="numpy", aot="f8[:, ::1](i8[::1], f8[:, ::1], f8[:, ::1])")
def _combine(  # pragma: no cover - compiled
    first: NDArray[np.int64], basis: NDArray[np.float64], c: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``(n, D)``: ``sum_a basis[k, a] c[first[k] + a]`` for coefficients ``c (N, D)``."""
    n, w = basis.shape
    out = np.zeros((n, c.shape[1]))
    for k in range(n):
        f = first[k]
        for a in range(w):
            b = basis[k, a]
            for j in range(c.shape[1]):
                out[k, j] += b * c[f + a, j]
    return out
