"""Compiled solvers for the many small banded SPD systems of synthesis, one per query goal.

LAPACK's banded Cholesky (``dpbsv``) is unblocked for narrow bands and costs a BLAS call per column
(about 200 µs for 255 unknowns with a half-bandwidth of 17 here); vectorizing over goals with numpy
pays a temporary array per column. These kernels (numba, compiled once and cached on disk) run the
textbook column Cholesky on tiles of a few goals, the goal innermost (SIMD), tiles split over the cores.

Storage is lower band, column-wise: ``ab[j, d] = A[j + d, j]`` for ``d = 0 .. b``.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import uint64 as u8
from numpy.typing import NDArray

__all__ = ["NotPositiveDefinite", "band_from_dense", "cholesky_solve_banded", "local_normal_solve"]


class NotPositiveDefinite(ArithmeticError):
    """A pivot of the Cholesky factorization was not positive; ``batch`` holds the failing systems."""

    def __init__(self, batch: NDArray[np.int64]) -> None:
        super().__init__(f"{batch.size} system(s) are not positive definite")
        self.batch = batch


def band_from_dense(a: NDArray[np.float64], bandwidth: int) -> NDArray[np.float64]:
    """Lower band storage ``(g, n, b + 1)`` of dense symmetric matrices ``(g, n, n)`` (for tests)."""
    g, n, _ = a.shape
    ab = np.zeros((g, n, bandwidth + 1))
    for d in range(bandwidth + 1):
        ab[:, : n - d, d] = np.diagonal(a, offset=-d, axis1=1, axis2=2)
    return ab


_T = 32
"""Goals per tile. The innermost loops run over a tile's goals, contiguous in memory, so that they
compile to SIMD; 8 goals leave the loop set-up dominant, 128 spill the tile out of the cache (measured
for 255 unknowns: 32 is the fastest). The width is read from the arrays, not compiled in: a constant
width makes LLVM unroll every goal loop, which doubles the compile time and runs slower."""


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _solve_tile(ab: NDArray[np.float64], r: NDArray[np.float64], ok: NDArray[np.bool_]) -> None:  # pragma: no cover
    """Factor the tile ``ab (n, b + 1, T)`` in place (``L``) and overwrite ``r (n, k, T)`` with the
    solutions; ``ok[t]`` turns False where a pivot is not positive (that goal then goes on with 1).

    Indices are unsigned and the arrays flat so that the goal loops carry no negative-index checks.
    """
    n, w, tw = ab.shape
    b = w - 1
    k = r.shape[1]
    a_ = ab.reshape(-1)
    r_ = r.reshape(-1)
    col = np.empty(w * tw)
    sw = w * tw
    sk = k * tw
    for j in range(n):
        m = min(b, n - 1 - j)
        base = u8(j * sw)
        for t in range(tw):
            piv = a_[base + u8(t)]
            if not piv > 0.0:
                ok[t] = False
                piv = 1.0
            root = np.sqrt(piv)
            col[t] = root
            a_[base + u8(t)] = root
        for d in range(1, m + 1):
            o = base + u8(d * tw)
            for t in range(tw):
                v = a_[o + u8(t)] / col[t]
                a_[o + u8(t)] = v
                col[u8(d * tw) + u8(t)] = v
        # A[j+d2, j+d1] -= L[j+d2, j] L[j+d1, j] for 1 <= d1 <= d2, stored at column j+d1, offset d2-d1
        for d1 in range(1, m + 1):
            row = u8((j + d1) * sw)
            c1 = u8(d1 * tw)
            for d2 in range(d1, m + 1):
                dst = row + u8((d2 - d1) * tw)
                c2 = u8(d2 * tw)
                for t in range(tw):
                    a_[dst + u8(t)] -= col[c1 + u8(t)] * col[c2 + u8(t)]
    for j in range(n):  # L y = r
        m = min(b, n - 1 - j)
        diag = u8(j * sw)
        for c in range(k):
            rb = u8(j * sk + c * tw)
            for t in range(tw):
                r_[rb + u8(t)] /= a_[diag + u8(t)]
            for d in range(1, m + 1):
                ro = u8((j + d) * sk + c * tw)
                ao = u8(j * sw + d * tw)
                for t in range(tw):
                    r_[ro + u8(t)] -= a_[ao + u8(t)] * r_[rb + u8(t)]
    for j in range(n - 1, -1, -1):  # L^T x = y
        m = min(b, n - 1 - j)
        diag = u8(j * sw)
        for c in range(k):
            rb = u8(j * sk + c * tw)
            for d in range(1, m + 1):
                ro = u8((j + d) * sk + c * tw)
                ao = u8(j * sw + d * tw)
                for t in range(tw):
                    r_[rb + u8(t)] -= a_[ao + u8(t)] * r_[ro + u8(t)]
            for t in range(tw):
                r_[rb + u8(t)] /= a_[diag + u8(t)]


@numba.njit(cache=True, parallel=True)
def _solve_many(ab: NDArray[np.float64], rhs: NDArray[np.float64], ok: NDArray[np.bool_]) -> None:  # pragma: no cover
    g_count, n, w = ab.shape
    k = rhs.shape[2]
    for tile in numba.prange((g_count + _T - 1) // _T):
        fac = np.empty((n, w, _T))
        r = np.empty((n, k, _T))
        good = np.ones(_T, dtype=np.bool_)
        for t in range(_T):
            g = min(tile * _T + t, g_count - 1)
            fac[:, :, t] = ab[g]
            r[:, :, t] = rhs[g]
        _solve_tile(fac, r, good)
        for t in range(min(_T, g_count - tile * _T)):
            g = tile * _T + t
            ok[g] = good[t]
            rhs[g] = r[:, :, t]


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _local_many(  # pragma: no cover - compiled
    gband: NDArray[np.float64],
    rhs_ex: NDArray[np.float64],
    idx: NDArray[np.int64],
    w: NDArray[np.float64],
    z: NDArray[np.float64],
    out: NDArray[np.float64],
    ok: NDArray[np.bool_],
) -> None:
    n_ex, nb, h1 = gband.shape
    dim = rhs_ex.shape[2]
    g_count, width, p = z.shape
    half = p * h1 - 1
    ne = nb * h1
    nr = nb * dim
    gflat = gband.reshape(n_ex, ne)
    rflat = rhs_ex.reshape(n_ex, nr)
    nu = nb * p
    wb = half + 1
    for tile in numba.prange((g_count + _T - 1) // _T):
        # each goal's band is assembled contiguously, then the tile is transposed goal-last in one copy
        per_ab = np.zeros((_T, nu * wb))
        per_r = np.empty((_T, nu * dim))
        mom = np.empty(p * p * ne)  # [(a p + b) ne + k h1 + e]: sum_i w_i z_ia z_ib G_i[k + e, k], a <= b
        rm = np.empty(p * nr)  # [a nr + k dim + c]: sum_i w_i z_ia r_i[k, c]
        for t in range(_T):
            g = min(tile * _T + t, g_count - 1)
            mom[:] = 0.0
            rm[:] = 0.0
            for s in range(width):
                wi = w[g, s]
                if wi == 0.0:
                    continue
                gi = gflat[idx[g, s]]
                ri = rflat[idx[g, s]]
                for a in range(p):
                    wa = wi * z[g, s, a]
                    ro = u8(a * nr)
                    for q in range(nr):
                        rm[ro + u8(q)] += wa * ri[q]
                    for bb in range(a, p):
                        c = wa * z[g, s, bb]
                        mo = u8((a * p + bb) * ne)
                        for q in range(ne):
                            mom[mo + u8(q)] += c * gi[q]
            # A[(k + e) p + b, k p + a] is at column k p + a, offset e p + b - a
            pa = per_ab[t]
            pr = per_r[t]
            for a in range(p):
                for c in range(dim):
                    for k in range(nb):
                        pr[u8((k * p + a) * dim + c)] = rm[u8(a * nr + k * dim + c)]
                for bb in range(p):
                    pair = a * p + bb if a <= bb else bb * p + a
                    for e in range(h1):
                        off = e * p + bb - a
                        if off < 0:
                            continue
                        src = u8(pair * ne + e)
                        dst = u8(a * wb + off)
                        for k in range(nb - e):  # strided copy along the basis functions
                            pa[dst + u8(k * p * wb)] = mom[src + u8(k * h1)]
        ab = np.ascontiguousarray(per_ab.T).reshape(nu, wb, _T)
        r = np.ascontiguousarray(per_r.T).reshape(nu, dim, _T)
        good = np.ones(_T, dtype=np.bool_)
        _solve_tile(ab, r, good)
        for t in range(min(_T, g_count - tile * _T)):
            g = tile * _T + t
            ok[g] = good[t]
            for k in range(nb):
                for c in range(dim):
                    out[g, k, c] = r[k * p, c, t]


def cholesky_solve_banded(ab: NDArray[np.float64], rhs: NDArray[np.float64]) -> NDArray[np.float64]:
    """Solve ``A_g x_g = rhs_g`` for banded SPD ``A_g`` given in lower band storage.

    Args:
        ab: ``(g, n, b + 1)`` lower band of each matrix; not modified.
        rhs: ``(g, n, k)`` right-hand sides.

    Returns:
        ``(g, n, k)`` solutions.

    Raises:
        NotPositiveDefinite: naming the systems whose factorization broke down.
    """
    fac = np.array(ab, dtype=np.float64, order="C", copy=True)
    x = np.array(rhs, dtype=np.float64, order="C", copy=True)
    ok = np.ones(fac.shape[0], dtype=np.bool_)
    _solve_many(fac, x, ok)
    if not ok.all():
        raise NotPositiveDefinite(np.nonzero(~ok)[0])
    return x


def local_normal_solve(
    gram_band: NDArray[np.float64],
    rhs: NDArray[np.float64],
    support: NDArray[np.int64],
    weights: NDArray[np.float64],
    offsets: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Assemble and solve, per goal, ``sum_i w_i (z_i z_i^T kron G_i) u = sum_i w_i z_i kron r_i``.

    Unknowns are ordered coefficient-major, ``u = k P + a`` (basis function ``k``, model term ``a``),
    so the system is banded with half-bandwidth ``P (h + 1) - 1``. Only the examples in ``support``
    enter; a zero weight marks padding.

    Args:
        gram_band: ``(n, N, h + 1)`` lower band of every example's Gram matrix, ``[i, k, e] = G_i[k + e, k]``.
        rhs: ``(n, N, D)`` every example's right-hand side ``r_i``.
        support: ``(g, s)`` indices of the examples that support each goal.
        weights: ``(g, s)`` their kernel weights (0 for padding).
        offsets: ``(g, s, P)`` their model terms ``z_i`` (``[1]`` for a constant model).

    Returns:
        ``(g, N, D)`` the constant term ``a = 0`` of each goal's solution.

    Raises:
        NotPositiveDefinite: naming the goals whose system is singular.
    """
    g = support.shape[0]
    out = np.empty((g, gram_band.shape[1], rhs.shape[2]))
    ok = np.ones(g, dtype=np.bool_)
    _local_many(
        np.ascontiguousarray(gram_band, dtype=np.float64),
        np.ascontiguousarray(rhs, dtype=np.float64),
        np.ascontiguousarray(support, dtype=np.int64),
        np.ascontiguousarray(weights, dtype=np.float64),
        np.ascontiguousarray(offsets, dtype=np.float64),
        out,
        ok,
    )
    if not ok.all():
        raise NotPositiveDefinite(np.nonzero(~ok)[0])
    return out
