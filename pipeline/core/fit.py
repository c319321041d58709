"""Least-squares spline fits of many time-normalized examples on one shared knot vector.

All examples are stacked into one :class:`SampleSet`: ``n`` samples in total, each with its
example index, normalized time ``s`` in [0, 1], position ``p`` (D values) and, optionally, the
velocity with respect to normalized time ``dp/ds = T_i * dp/dt`` (D values).

The per-example normal equations ``G_i b = r_i`` (``G_i`` of shape ``(N, N)``, ``r_i`` of shape
``(N, D)``) are the building blocks of the paper's eq. (6): its weighted sparse system is the
weighted sum of these Gram matrices, which is what makes batched synthesis cheap.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.core.banded import cholesky_solve_banded
from pipeline.core.bspline import DEGREE, BasisRows, SplineError, bisect, n_basis, rows_at, simple_knot_index
from pipeline.core.jit import deferred, kernel

prange, u8 = deferred("numba", "prange", "uint64")  # numba's, once it is loaded (pipeline.core.jit)
vadd, vload, vmad, vmul, vset, vsplat, vstore = deferred(
    "pipeline.core.simd", "vadd", "vload", "vmad", "vmul", "vset", "vsplat", "vstore"
)


@dataclass(frozen=True)
class SampleSet:
    """Samples of all examples, stacked.

    Attributes:
        example: ``(n,)`` int, index of the example each sample belongs to (0 .. n_examples-1).
        s: ``(n,)`` normalized time ``t / T_i`` in [0, 1].
        position: ``(n, D)`` positions (m, or rad in joint space).
        velocity: ``(n, D)`` velocity with respect to normalized time (m or rad per unit s),
            or ``None`` when only positions are fitted.
        n_examples: number of examples.
    """

    example: NDArray[np.int64]
    s: NDArray[np.float64]
    position: NDArray[np.float64]
    velocity: NDArray[np.float64] | None
    n_examples: int

    def __post_init__(self) -> None:
        n = self.s.shape[0]
        if self.example.shape != (n,) or self.position.ndim != 2 or self.position.shape[0] != n:
            raise SplineError(
                f"samples: example {self.example.shape}, s {self.s.shape} and position "
                f"{self.position.shape} must describe the same {n} samples"
            )
        if self.velocity is not None and self.velocity.shape != self.position.shape:
            raise SplineError(
                f"samples: velocity shape {self.velocity.shape} differs from position shape {self.position.shape}"
            )

    @property
    def dim(self) -> int:
        return int(self.position.shape[1])

    @functools.cached_property
    def runs(self) -> tuple[NDArray[np.int64] | None, NDArray[np.int64], bool]:
        """How the kernels take these samples: the order that makes each example's samples one run (None:
        they are one already), the runs' starts ``(n_examples + 1,)``, and whether every run's sites
        increase (then a kernel finds the samples near a knot by bisection instead of visiting all)."""
        order = None if np.all(np.diff(self.example) >= 0) else np.argsort(self.example, kind="stable")
        ex, s = (self.example, self.s) if order is None else (self.example[order], self.s[order])
        starts = np.searchsorted(ex, np.arange(self.n_examples + 1)).astype(np.int64)
        inner = np.ones(max(s.size - 1, 0), dtype=np.bool_)
        inner[starts[1:-1][(starts[1:-1] > 0) & (starts[1:-1] < s.size)] - 1] = False  # a new run may start lower
        return order, starts, bool(np.all(np.diff(s)[inner] >= 0))

    @property
    def nbytes(self) -> int:
        """Bytes of its arrays."""
        arrays = (self.example, self.s, self.position, self.velocity)
        return sum(a.nbytes for a in arrays if a is not None)

    def without(self, example: int) -> SampleSet:
        """These samples without those of ``example``; the examples after it move down by one."""
        ex = self.rows_without(self.example, example)
        vel = None if self.velocity is None else self.rows_without(self.velocity, example)
        return SampleSet(ex - (ex > example), self.rows_without(self.s, example),
                         self.rows_without(self.position, example), vel, self.n_examples - 1)  # fmt: skip

    def rows_without(self, a: NDArray[Any], example: int) -> NDArray[Any]:
        """``a`` (a row per sample, in their order) without the rows of the samples of ``example``: two
        slices where each example's samples are one run (a mask's copy costs 5 times as much)."""
        order, starts, _ = self.runs
        if order is None:
            return np.concatenate([a[: starts[example]], a[starts[example + 1] :]])
        kept: NDArray[Any] = a[self.example != example]
        return kept

    @staticmethod
    def from_examples(
        times: Sequence[NDArray[np.float64]],
        durations: NDArray[np.float64],
        positions: Iterable[NDArray[np.float64]],
        velocities: Iterable[NDArray[np.float64]] | None = None,
    ) -> SampleSet:
        """Stack examples given in real time: ``times[i]`` (s) ``(n_i,)``, ``positions[i]`` ``(n_i, D)``,
        ``velocities[i]`` (per second) ``(n_i, D)``; ``durations[i] = T_i`` (s). Positions and velocities
        are taken one example at a time (they may be generators) and written into the stacked arrays."""
        durations = np.asarray(durations, dtype=np.float64)
        counts = np.array([len(t) for t in times], dtype=np.int64)
        starts = np.concatenate([[0], np.cumsum(counts)])
        n = int(starts[-1])
        s = np.empty(n)
        p: NDArray[np.float64] | None = None
        v: NDArray[np.float64] | None = None
        vels = iter(velocities) if velocities is not None else None
        for i, (t, d, pi) in enumerate(zip(times, durations, positions, strict=True)):
            run = slice(starts[i], starts[i + 1])
            pi = np.asarray(pi, dtype=np.float64)
            if p is None:
                p = np.empty((n, pi.shape[1]))
            p[run] = pi
            s[run] = np.asarray(t, dtype=np.float64) / d
            if vels is not None:
                vi = np.asarray(next(vels), dtype=np.float64) * d
                if v is None:
                    v = np.empty((n, vi.shape[1]))
                v[run] = vi
        if p is None:
            raise SplineError("samples: no examples to stack")
        return SampleSet(np.repeat(np.arange(len(times)), counts), np.clip(s, 0.0, 1.0, out=s), p, v, len(times))


_ROW = DEGREE + 1
"""Basis values per sample at the usual degree. Where the data has this width and 3 coordinates (a hand
path), the kernels below run loops of these constant lengths, which the compiler unrolls, on vector lanes
(the same operations in the same order, the same bits); the generic loops run every other width."""


@kernel(cache=True, error_model="numpy", parallel=True)
def _gram_rhs(  # pragma: no cover - compiled
    first: NDArray[np.int64],
    val: NDArray[np.float64],
    der: NDArray[np.float64],
    starts: NDArray[np.int64],
    pos: NDArray[np.float64],
    vel: NDArray[np.float64],
    w: float,
    band: NDArray[np.float64],
    rhs: NDArray[np.float64],
    c0: int,
    c1: int,
    ordered: bool,
) -> None:
    """Add every sample's terms to columns ``c0 .. c1`` of the lower bands ``[e, j, d] = G_e[j + d, j]``
    ``(n_examples, N, degree + 1)`` and of the right-hand sides ``(n_examples, N, D)``, in sample order,
    for samples sorted by example (example ``e`` holds samples ``starts[e]:starts[e + 1]``). ``ordered``:
    each example's sites increase, so its samples that touch the columns are one run, found by bisection
    (the same samples, the same sums). The columns hold zeros on entry (both callers zero them)."""
    p1, dim = val.shape[1], pos.shape[1]
    for e in prange(starts.size - 1):
        k0, k1 = starts[e], starts[e + 1]
        if ordered:  # first[k] does not decrease: skip the samples left of c0 and right of c1 at once
            k0 = bisect(first, k0, k1, c0 - p1, True)  # the first with first[k] + p1 > c0
            k1 = bisect(first, k0, k1, c1, True)  # the first with first[k] > c1
        if p1 == _ROW and dim == 3:  # the usual case: vectors of constant length (about 2.5x)
            _gram_rhs_of_3d(first, val, der, k0, k1, pos, vel, w, band[e], rhs[e], c0, c1)
        else:
            _gram_rhs_of(first, val, der, k0, k1, pos, vel, w, band[e], rhs[e], c0, c1, p1, dim)


@kernel(cache=True, error_model="numpy")
def _gram_rhs_of(  # pragma: no cover - compiled
    first: NDArray[np.int64],
    val: NDArray[np.float64],
    der: NDArray[np.float64],
    k0: int,
    k1: int,
    pos: NDArray[np.float64],
    vel: NDArray[np.float64],
    w: float,
    band: NDArray[np.float64],
    rhs: NDArray[np.float64],
    c0: int,
    c1: int,
    p1: int,
    dim: int,
) -> None:
    """:func:`_gram_rhs` for one example: samples ``k0 .. k1 - 1`` (those of the example that may touch the
    columns) into its bands ``(N, p1)`` and right-hand sides ``(N, dim)``; ``p1`` and ``dim``: the rows' and
    the positions' widths."""
    # flat arrays and unsigned indices: no negative-index checks in the loops (1.6x)
    vflat, dflat, pflat, qflat = val.reshape(-1), der.reshape(-1), pos.reshape(-1), vel.reshape(-1)
    be, re = band.reshape(-1), rhs.reshape(-1)
    for k in range(k0, k1):
        f = first[k]
        if f + p1 <= c0 or f > c1:
            continue
        vo, po = u8(k * p1), u8(k * dim)
        for b in range(p1):
            j = f + b
            if j < c0 or j > c1:
                continue
            vb, db = vflat[vo + u8(b)], dflat[vo + u8(b)]
            dst = u8(j) * u8(p1)
            for a in range(b, p1):
                be[dst + u8(a - b)] += vflat[vo + u8(a)] * vb + w * dflat[vo + u8(a)] * db
            ro = u8(j) * u8(dim)
            for d in range(dim):
                re[ro + u8(d)] += vb * pflat[po + u8(d)] + w * db * qflat[po + u8(d)]


@kernel(cache=True, error_model="numpy")
def _gram_rhs_of_3d(  # pragma: no cover - compiled
    first: NDArray[np.int64],
    val: NDArray[np.float64],
    der: NDArray[np.float64],
    k0: int,
    k1: int,
    pos: NDArray[np.float64],
    vel: NDArray[np.float64],
    w: float,
    band: NDArray[np.float64],
    rhs: NDArray[np.float64],
    c0: int,
    c1: int,
) -> None:
    """:func:`_gram_rhs_of` of three coordinates and :data:`_ROW` values per row, for columns that hold zeros:
    each column's sums are taken apart, 8 lanes for its band (2 unused) and 4 for its right-hand sides (one
    unused), and added to it at the end. A row's values from ``b`` on are one load (the lanes past its
    last value, from the next row, are multiplied by 0: they add zeros to lanes of no other sample); each
    lane does the scalar loop's operations in its order (the same bits)."""
    ncol = c1 - c0 + 1
    sums, rsums = np.zeros(ncol * 8), np.zeros(ncol * 4)
    vflat, dflat, pflat, qflat = val.reshape(-1), der.reshape(-1), pos.reshape(-1), vel.reshape(-1)
    wv, m3, m4, m5 = vsplat(w), vset(1.0, 1.0, 1.0, 0.0), vset(1.0, 1.0, 0.0, 0.0), vset(1.0, 0.0, 0.0, 0.0)
    for k in range(k0, k1):
        f = first[k]
        if f + _ROW <= c0 or f > c1:
            continue
        vo, po = u8(k * _ROW), u8(k * 3)
        pv = vset(pflat[po], pflat[po + u8(1)], pflat[po + u8(2)], 0.0)
        qv = vset(qflat[po], qflat[po + u8(1)], qflat[po + u8(2)], 0.0)
        for b in range(_ROW):
            j = f + b
            if j < c0 or j > c1:
                continue
            vb, db = vflat[vo + u8(b)], dflat[vo + u8(b)]
            o = u8(j - c0) * u8(8)
            if k == first.size - 1:  # no next row to load past this one's end
                for a in range(b, _ROW):
                    sums[o + u8(a - b)] += vflat[vo + u8(a)] * vb + w * dflat[vo + u8(a)] * db
            else:
                svb, sdb = vsplat(vb), vsplat(db)
                x = vadd(vmul(vload(vflat, vo + u8(b)), svb), vmul(vmul(wv, vload(dflat, vo + u8(b))), sdb))
                if b == 3:
                    x = vmul(x, m3)
                elif b == 4:
                    x = vmul(x, m4)
                elif b == 5:
                    x = vmul(x, m5)
                vstore(sums, o, vadd(vload(sums, o), x))
                if b <= 1:
                    y = vadd(vmul(vload(vflat, vo + u8(b + 4)), svb), vmul(vmul(wv, vload(dflat, vo + u8(b + 4))), sdb))
                    vstore(sums, o + u8(4), vadd(vload(sums, o + u8(4)), vmul(y, m4 if b == 0 else m5)))
            ro = u8(j - c0) * u8(4)
            vstore(rsums, ro, vadd(vload(rsums, ro), vadd(vmul(vsplat(vb), pv), vmul(vsplat(w * db), qv))))
    for c in range(ncol):
        for d in range(_ROW):
            band[c0 + c, d] += sums[c * 8 + d]
        for d in range(3):
            rhs[c0 + c, d] += rsums[c * 4 + d]


def basis_rows(samples: SampleSet, knots: NDArray[np.float64], degree: int = DEGREE) -> BasisRows:
    """The non-zero basis values and derivatives of every sample on ``knots`` (share them between
    :func:`normal_equations` and :func:`sample_errors` on the same knots)."""
    return rows_at(samples.s, knots, degree)


def _targets(samples: SampleSet, velocity_weight: float) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """Positions and velocities ``(n, D)`` for the kernels, and the velocity weight that applies (0 without
    velocities, whose place the positions then fill)."""
    pos = np.ascontiguousarray(samples.position, dtype=np.float64)
    if samples.velocity is None:
        return pos, pos, 0.0
    return pos, np.ascontiguousarray(samples.velocity, dtype=np.float64), float(velocity_weight)


def normal_bands(
    samples: SampleSet,
    knots: NDArray[np.float64],
    velocity_weight: float = 0.0,
    degree: int = DEGREE,
    rows: BasisRows | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`normal_equations` with the Gram matrices as lower bands ``(n_examples, N, degree + 1)``,
    ``[i, j, d] = G_i[j + d, j]`` (a B-spline Gram matrix has half-bandwidth ``degree``). Assembled
    sample by sample from the ``degree + 1`` non-zero basis values of each (a compiled kernel)."""
    first, val, der, starts, pos, vel, w = _by_example(samples, knots, velocity_weight, degree, rows)
    nb = n_basis(knots, degree)
    band = np.zeros((samples.n_examples, nb, degree + 1))
    rhs = np.zeros((samples.n_examples, nb, pos.shape[1]))
    _gram_rhs(first, val, der, starts, pos, vel, w, band, rhs, 0, nb - 1, samples.runs[2])
    return band, rhs


def normal_bands_after_insertion(
    samples: SampleSet,
    knots: NDArray[np.float64],
    knot: float,
    bands: tuple[NDArray[np.float64], NDArray[np.float64]],
    velocity_weight: float = 0.0,
    degree: int = DEGREE,
    rows: BasisRows | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`normal_bands` on ``knots`` from ``bands``, those on the same knots without the simple knot
    ``knot``: only the ``3 degree`` basis columns that the new knot's functions and the samples near it
    touch are summed again; the same numbers as :func:`normal_bands`, bit for bit (each entry adds the
    same samples in the same order)."""
    m = simple_knot_index(knots, knot, degree)
    if m is None:
        return normal_bands(samples, knots, velocity_weight, degree, rows)
    first, val, der, starts, pos, vel, w = _by_example(samples, knots, velocity_weight, degree, rows)
    # sites in [t_{m-p}, t_{m+p}] get new rows (first functions m-2p .. m-1), which touch columns up to m+p-1;
    # one more column on the left is margin
    c0, c1 = max(m - 2 * degree - 1, 0), min(m + degree - 1, n_basis(knots, degree) - 1)
    old_band, old_rhs = bands
    band = np.empty((samples.n_examples, old_band.shape[1] + 1, degree + 1))
    rhs = np.empty((samples.n_examples, old_rhs.shape[1] + 1, old_rhs.shape[2]))
    for new, old in ((band, old_band), (rhs, old_rhs)):  # the columns left of c0 stay, right of c1 move up one
        new[:, :c0], new[:, c0 : c1 + 1], new[:, c1 + 1 :] = old[:, :c0], 0.0, old[:, c1:]
    _gram_rhs(first, val, der, starts, pos, vel, w, band, rhs, c0, c1, samples.runs[2])
    return band, rhs


def _by_example(
    samples: SampleSet, knots: NDArray[np.float64], velocity_weight: float, degree: int, rows: BasisRows | None
) -> tuple[
    NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], NDArray[np.int64],
    NDArray[np.float64], NDArray[np.float64], float,
]:  # fmt: skip
    """The kernels' inputs: rows, positions and velocities with each example's samples as one run, the
    runs' starts, and the velocity weight that applies."""
    if velocity_weight > 0 and samples.velocity is None:
        raise SplineError("a velocity weight was given but the samples carry no velocities")
    first, val, der = basis_rows(samples, knots, degree) if rows is None else rows
    pos, vel, w = _targets(samples, velocity_weight)
    order, starts, _ = samples.runs
    if order is not None:  # the kernels take each example's samples as one run
        first, val, der, pos, vel = first[order], val[order], der[order], pos[order], vel[order]
    return first, val, der, starts, pos, vel, w


def normal_equations(
    samples: SampleSet,
    knots: NDArray[np.float64],
    velocity_weight: float = 0.0,
    degree: int = DEGREE,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per-example Gram matrices ``G (n_examples, N, N)`` and right-hand sides ``r (n_examples, N, D)``.

    ``G_i = A_i^T A_i + w A'_i^T A'_i`` and ``r_i = A_i^T p_i + w A'_i^T (dp/ds)_i`` with ``A_i`` the
    collocation matrix of example i, ``A'_i`` its derivative and ``w = velocity_weight`` (the
    velocity rows are used only when the samples carry velocities and ``w > 0``).
    """
    band, rhs = normal_bands(samples, knots, velocity_weight, degree)
    return dense_from_bands(band), rhs


def dense_from_bands(band: NDArray[np.float64]) -> NDArray[np.float64]:
    """Dense symmetric matrices ``(n, N, N)`` from their lower bands ``(n, N, h + 1)``, ``[i, j, d] =
    G_i[j + d, j]`` (:func:`normal_bands`)."""
    n_ex, nb, p1 = band.shape
    gram = np.zeros((n_ex, nb, nb))
    idx = np.arange(nb)
    for d in range(min(p1, nb)):
        gram[:, idx[d:], idx[: nb - d]] = band[:, : nb - d, d]
        gram[:, idx[: nb - d], idx[d:]] = band[:, : nb - d, d]
    return gram


def solve_examples(gram: NDArray[np.float64], rhs: NDArray[np.float64]) -> NDArray[np.float64]:
    """Each example's own least-squares coefficients ``(n_examples, N, D)`` from dense Gram matrices."""
    return np.asarray(np.linalg.solve(gram, rhs), dtype=np.float64)


def solve_bands(band: NDArray[np.float64], rhs: NDArray[np.float64]) -> NDArray[np.float64]:
    """:func:`solve_examples` from the lower bands of :func:`normal_bands` (banded Cholesky)."""
    return cholesky_solve_banded(band, rhs)


def solve_examples_from_bands(band: NDArray[np.float64], rhs: NDArray[np.float64]) -> NDArray[np.float64]:
    """:func:`solve_examples` of the dense matrices of ``band`` (the same numbers), made dense
    :data:`SOLVE_CHUNK` examples at a time, so that memory stays that of the bands."""
    out = np.empty_like(rhs)
    for lo in range(0, len(band), SOLVE_CHUNK):
        sl = slice(lo, lo + SOLVE_CHUNK)
        out[sl] = solve_examples(dense_from_bands(band[sl]), rhs[sl])
    return out


SOLVE_CHUNK = 256
"""Examples whose dense normal equations :func:`solve_examples_from_bands` solves at once."""


def evaluate_samples(
    samples: SampleSet,
    knots: NDArray[np.float64],
    coefficients: NDArray[np.float64],
    nu: int = 0,
    degree: int = DEGREE,
) -> NDArray[np.float64]:
    """Value (``nu = 0``) or normalized-time derivative (``nu = 1``) of every sample's own example spline,
    ``(n, D)``."""
    if nu not in (0, 1):
        raise SplineError(f"samples are evaluated with their value or first derivative, not derivative {nu}")
    out = np.empty(samples.position.shape[:1] + coefficients.shape[2:])
    for lo in range(0, len(samples.s), _EVALUATE_CHUNK):  # the basis rows a chunk at a time: memory stays flat
        sl = slice(lo, lo + _EVALUATE_CHUNK)
        first, val, der = rows_at(samples.s[sl], knots, degree)
        out[sl] = evaluate_rows(first, val if nu == 0 else der, coefficients, samples.example[sl])
    return out


_EVALUATE_CHUNK = 1 << 16
"""Samples evaluated at once by :func:`evaluate_samples`."""


def evaluate_rows(
    first: NDArray[np.int64], basis: NDArray[np.float64], coefficients: NDArray[np.float64], owner: NDArray[np.int64]
) -> NDArray[np.float64]:
    """``(n, D)``: row ``k`` of the spline ``coefficients[owner[k]]`` (``(m, N, D)``) from its non-zero basis
    values (or derivatives) ``basis (n, degree + 1)`` starting at basis function ``first[k]``
    (:func:`rows_at`); each sum over the ``degree + 1`` terms in their order."""
    coef = np.ascontiguousarray(coefficients, dtype=np.float64)
    first = np.ascontiguousarray(first, dtype=np.int64)
    owner = np.ascontiguousarray(owner, dtype=np.int64)
    basis = np.ascontiguousarray(basis, dtype=np.float64)
    n = first.shape[0]
    if first.ndim != 1 or coef.ndim != 3 or basis.ndim != 2 or basis.shape[0] != n or owner.shape != (n,):
        raise SplineError(
            f"evaluate_rows: rows {first.shape}, basis {basis.shape} and owners {owner.shape} must describe the "
            f"same samples, coefficients (m, N, D), got {coef.shape}"
        )
    if n and (owner.min() < 0 or owner.max() >= coef.shape[0] or first.min() < 0
              or first.max() + basis.shape[1] > coef.shape[1]):  # fmt: skip
        raise SplineError(f"evaluate_rows: rows or owners outside the coefficients {coef.shape}")
    return np.asarray(_evaluate_rows(first, basis, coef, owner))


@kernel(cache=True, error_model="numpy", parallel=True, aot="f8[:, ::1](i8[::1], f8[:, ::1], f8[:, :, ::1], i8[::1])")
def _evaluate_rows(  # pragma: no cover - compiled
    first: NDArray[np.int64], basis: NDArray[np.float64], coef: NDArray[np.float64], owner: NDArray[np.int64]
) -> NDArray[np.float64]:
    n, p1 = basis.shape
    dim = coef.shape[2]
    out = np.empty((n, dim))
    for k in prange(n):
        e, f = owner[k], first[k]
        for d in range(dim):
            acc = 0.0
            for a in range(p1):
                acc += basis[k, a] * coef[e, f + a, d]
            out[k, d] = acc
    return out


def sample_errors(
    samples: SampleSet,
    knots: NDArray[np.float64],
    coefficients: NDArray[np.float64],
    velocity_weight: float = 0.0,
    degree: int = DEGREE,
    rows: BasisRows | None = None,
) -> NDArray[np.float64]:
    """Squared error of every sample, ``||dp||^2 + w ||d(dp/ds)||^2`` (eq. 2, squared), shape ``(n,)``."""
    first, val, der = basis_rows(samples, knots, degree) if rows is None else rows
    pos, vel, w = _targets(samples, velocity_weight)
    example = np.ascontiguousarray(samples.example, dtype=np.int64)
    return np.asarray(
        _errors(first, val, der, example, np.ascontiguousarray(coefficients, dtype=np.float64), pos, vel, w)
    )


@kernel(cache=True, error_model="numpy", parallel=True)
def _errors(  # pragma: no cover - compiled
    first: NDArray[np.int64],
    val: NDArray[np.float64],
    der: NDArray[np.float64],
    example: NDArray[np.int64],
    coef: NDArray[np.float64],
    pos: NDArray[np.float64],
    vel: NDArray[np.float64],
    w: float,
) -> NDArray[np.float64]:
    n, p1 = val.shape
    dim = pos.shape[1]
    out = np.empty(n)
    block = 1024
    if p1 == _ROW and dim == 3:  # the usual case: a sample's three coordinates as one vector (2.2x)
        coef4 = np.zeros((coef.shape[0], coef.shape[1], 4))
        coef4[:, :, :3] = coef
        for blk in prange((n + block - 1) // block):
            _errors_of_3d(first, val, der, example, coef4, pos, vel, w, out, blk * block, min(n, (blk + 1) * block))
    else:
        for blk in prange((n + block - 1) // block):
            _errors_of(first, val, der, example, coef, pos, vel, w, out, blk * block, min(n, (blk + 1) * block),
                       p1, dim)  # fmt: skip
    return out


@kernel(cache=True, error_model="numpy")
def _errors_of_3d(  # pragma: no cover - compiled
    first: NDArray[np.int64],
    val: NDArray[np.float64],
    der: NDArray[np.float64],
    example: NDArray[np.int64],
    coef4: NDArray[np.float64],
    pos: NDArray[np.float64],
    vel: NDArray[np.float64],
    w: float,
    out: NDArray[np.float64],
    k0: int,
    k1: int,
) -> None:
    """:func:`_errors_of` of three coordinates and :data:`_ROW` values per row, the coordinates as the lanes of
    one vector: ``coef4 (m, N, 4)`` the coefficients with a fourth column of zeros. Each lane does the
    scalar loop's operations in its order (the same bits)."""
    nb = coef4.shape[1]
    cflat, vflat, dflat = coef4.reshape(-1), val.reshape(-1), der.reshape(-1)
    pflat, qflat = pos.reshape(-1), vel.reshape(-1)
    lanes = np.empty(8)
    for k in range(k0, k1):
        base = (u8(example[k]) * u8(nb) + u8(first[k])) * u8(4)
        vo, po = u8(k * _ROW), u8(k * 3)
        x = vset(-pflat[po], -pflat[po + u8(1)], -pflat[po + u8(2)], 0.0)
        y = vset(-qflat[po], -qflat[po + u8(1)], -qflat[po + u8(2)], 0.0)
        for a in range(_ROW):
            c = vload(cflat, base + u8(a * 4))
            x = vmad(x, vsplat(vflat[vo + u8(a)]), c)
            y = vmad(y, vsplat(dflat[vo + u8(a)]), c)
        vstore(lanes, 0, x)
        vstore(lanes, 4, y)
        acc = 0.0
        for d in range(3):
            acc += lanes[d] * lanes[d]
            if w > 0:
                acc += w * lanes[4 + d] * lanes[4 + d]
        out[k] = acc


@kernel(cache=True, error_model="numpy")
def _errors_of(  # pragma: no cover - compiled
    first: NDArray[np.int64],
    val: NDArray[np.float64],
    der: NDArray[np.float64],
    example: NDArray[np.int64],
    coef: NDArray[np.float64],
    pos: NDArray[np.float64],
    vel: NDArray[np.float64],
    w: float,
    out: NDArray[np.float64],
    k0: int,
    k1: int,
    p1: int,
    dim: int,
) -> None:
    """:func:`_errors` of samples ``k0 .. k1 - 1`` into ``out``; ``p1`` and ``dim`` as in :func:`_gram_rhs_of`."""
    nb = coef.shape[1]
    cflat, vflat, dflat = coef.reshape(-1), val.reshape(-1), der.reshape(-1)
    for k in range(k0, k1):
        base = (u8(example[k]) * u8(nb) + u8(first[k])) * u8(dim)  # coef[e, f, 0]
        vo = u8(k * p1)
        acc = 0.0
        for d in range(dim):
            x = -pos[k, d]
            for a in range(p1):
                x += vflat[vo + u8(a)] * cflat[base + u8(a * dim + d)]
            acc += x * x
            if w > 0:
                y = -vel[k, d]
                for a in range(p1):
                    y += dflat[vo + u8(a)] * cflat[base + u8(a * dim + d)]
                acc += w * y * y
        out[k] = acc


def state_at(
    t: NDArray[np.float64], p: NDArray[np.float64], v: NDArray[np.float64], tq: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Position and velocity ``(D,)`` at time ``tq`` between samples ``t (n,)`` of positions and
    velocities ``(n, D)``: the cubic Hermite segment through the two samples around it."""
    from scipy.interpolate import CubicHermiteSpline

    k = int(np.clip(np.searchsorted(t, tq), 1, len(t) - 1))
    h = CubicHermiteSpline(t[k - 1 : k + 1], p[k - 1 : k + 1], v[k - 1 : k + 1], axis=0)
    return np.asarray(h(tq)), np.asarray(h(tq, 1))
