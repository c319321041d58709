"""Compiled solvers for the many small banded SPD systems of synthesis, one per query goal.

LAPACK's banded Cholesky (``dpbsv``) is unblocked for narrow bands and costs a BLAS call per column
(about 200 µs for 255 unknowns with a half-bandwidth of 17 here); vectorizing over goals with numpy
pays a temporary array per column. These kernels (numba, compiled once and cached on disk) run the
textbook column Cholesky on tiles of 8 goals, the goals in SIMD lanes, tiles split over the cores.

Storage is lower band, column-wise: ``ab[j, d] = A[j + d, j]`` for ``d = 0 .. b``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from pipeline.core.jit import deferred, kernel

__all__ = ["NotPositiveDefinite", "band_from_dense", "cholesky_solve_banded", "local_normal_solve"]

prange, u8 = deferred("numba", "prange", "uint64")
vdiv, vload, vmad, vnms, vsplat, vstore, vzero = deferred(
    "pipeline.core.simd", "vdiv", "vload", "vmad", "vnms", "vsplat", "vstore", "vzero"
)  # numba's, once it is loaded (pipeline.core.jit)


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


_T = 8
"""Goals per tile: two 4-lane vectors (:mod:`pipeline.core.simd`), so that a factor column stays in
registers while the trailing band is updated. The tile's update window (18 columns of 18 offsets for
255 unknowns) then fits the L1 cache; 16 goals per tile measured no faster, 32 with loops over the
goals (LLVM's own vectorization) 1.6x slower."""


@kernel(cache=True, nogil=True, error_model="numpy")
def _solve_tile(ab: NDArray[np.float64], r: NDArray[np.float64], ok: NDArray[np.bool_]) -> None:  # pragma: no cover
    """Factor the tile ``ab (n, b + 1, 8)`` in place (``L``) and overwrite ``r (n, k, 8)`` with the
    solutions; ``ok[t]`` turns False where a pivot is not positive (that goal then goes on with 1).

    Indices are unsigned and the arrays flat so that the address arithmetic carries no negative-index checks.
    """
    n, w, _ = ab.shape
    b = w - 1
    k = r.shape[1]
    a_ = ab.reshape(-1)
    r_ = r.reshape(-1)
    col = np.empty(w * _T)
    sw = u8(w * _T)
    sk = u8(k * _T)
    h = u8(4)
    for j in range(n):
        m = min(b, n - 1 - j)
        base = u8(j) * sw
        for t in range(_T):
            piv = a_[base + u8(t)]
            if not piv > 0.0:
                ok[t] = False
                piv = 1.0
            root = np.sqrt(piv)
            col[t] = root
            a_[base + u8(t)] = root
        p0 = vload(col, u8(0))
        p1 = vload(col, h)
        for d in range(1, m + 1):
            o = base + u8(d * _T)
            x0 = vdiv(vload(a_, o), p0)
            x1 = vdiv(vload(a_, o + h), p1)
            vstore(a_, o, x0)
            vstore(a_, o + h, x1)
            vstore(col, u8(d * _T), x0)
            vstore(col, u8(d * _T) + h, x1)
        # A[j+d2, j+d1] -= L[j+d2, j] L[j+d1, j] for 1 <= d1 <= d2, stored at column j+d1, offset d2-d1
        for d1 in range(1, m + 1):
            row = u8(j + d1) * sw
            y0 = vload(col, u8(d1 * _T))
            y1 = vload(col, u8(d1 * _T) + h)
            for d2 in range(d1, m + 1):
                dst = row + u8((d2 - d1) * _T)
                c2 = u8(d2 * _T)
                vstore(a_, dst, vnms(vload(a_, dst), y0, vload(col, c2)))
                vstore(a_, dst + h, vnms(vload(a_, dst + h), y1, vload(col, c2 + h)))
    for j in range(n):  # L y = r
        m = min(b, n - 1 - j)
        diag = u8(j) * sw
        p0 = vload(a_, diag)
        p1 = vload(a_, diag + h)
        for c in range(k):
            rb = u8(j) * sk + u8(c * _T)
            y0 = vdiv(vload(r_, rb), p0)
            y1 = vdiv(vload(r_, rb + h), p1)
            vstore(r_, rb, y0)
            vstore(r_, rb + h, y1)
            for d in range(1, m + 1):
                ro = u8(j + d) * sk + u8(c * _T)
                ao = diag + u8(d * _T)
                vstore(r_, ro, vnms(vload(r_, ro), vload(a_, ao), y0))
                vstore(r_, ro + h, vnms(vload(r_, ro + h), vload(a_, ao + h), y1))
    for j in range(n - 1, -1, -1):  # L^T x = y
        m = min(b, n - 1 - j)
        diag = u8(j) * sw
        p0 = vload(a_, diag)
        p1 = vload(a_, diag + h)
        for c in range(k):
            rb = u8(j) * sk + u8(c * _T)
            y0 = vload(r_, rb)
            y1 = vload(r_, rb + h)
            for d in range(1, m + 1):
                ro = u8(j + d) * sk + u8(c * _T)
                ao = diag + u8(d * _T)
                y0 = vnms(y0, vload(a_, ao), vload(r_, ro))
                y1 = vnms(y1, vload(a_, ao + h), vload(r_, ro + h))
            vstore(r_, rb, vdiv(y0, p0))
            vstore(r_, rb + h, vdiv(y1, p1))


@kernel(cache=True, parallel=True, aot="void(f8[:, :, ::1], f8[:, :, ::1], b1[::1])")
def _solve_many(ab: NDArray[np.float64], rhs: NDArray[np.float64], ok: NDArray[np.bool_]) -> None:  # pragma: no cover
    g_count, n, w = ab.shape
    k = rhs.shape[2]
    for tile in prange((g_count + _T - 1) // _T):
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


@kernel(cache=True, nogil=True, error_model="numpy")
def _weighted_sums(  # pragma: no cover - compiled
    rows: NDArray[np.float64],
    act: NDArray[np.int64],
    coef: NDArray[np.float64],
    ns: int,
    width: int,
    w16: int,
    out: NDArray[np.float64],
) -> None:
    """``out[m width : (m + 1) width] = sum_j coef[m, j] rows[act[j]]`` for every row ``m`` of ``coef``,
    summed in the order of ``j`` (as a loop adding one example at a time would). Sixteen columns are
    accumulated in registers across the examples; ``w16`` is ``width`` rounded down to a multiple of 16."""
    flat = rows.reshape(-1)
    n_row = rows.shape[1]
    for q in range(0, w16, 16):  # columns outermost: the examples' 16 columns stay in L1 across the rows m
        for m in range(coef.shape[0]):
            a0 = vzero()
            a1 = vzero()
            a2 = vzero()
            a3 = vzero()
            for j in range(ns):
                cv = vsplat(coef[m, j])
                o = u8(act[j] * n_row + q)
                a0 = vmad(a0, cv, vload(flat, o))
                a1 = vmad(a1, cv, vload(flat, o + u8(4)))
                a2 = vmad(a2, cv, vload(flat, o + u8(8)))
                a3 = vmad(a3, cv, vload(flat, o + u8(12)))
            o = u8(m * width + q)
            vstore(out, o, a0)
            vstore(out, o + u8(4), a1)
            vstore(out, o + u8(8), a2)
            vstore(out, o + u8(12), a3)
    for m in range(coef.shape[0]):
        mo = u8(m * width)
        for q in range(w16, width):
            acc = 0.0
            for j in range(ns):
                acc += coef[m, j] * rows[act[j], q]
            out[mo + u8(q)] = acc


@kernel(
    cache=True,
    parallel=True,
    error_model="numpy",
    aot="void(f8[:, :, ::1], f8[:, :, ::1], i8[:, ::1], f8[:, ::1], f8[:, :, ::1], f8[:, :, ::1], b1[::1])",
)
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
    ne = nb * h1
    nr = nb * dim
    gflat = gband.reshape(n_ex, ne)
    rflat = rhs_ex.reshape(n_ex, nr)
    nu = nb * p
    wb = p * h1
    # moments M_ab = sum_i w_i z_ia z_ib G_i, one per pair a <= b, each stored like gband: [pair ne + k h1 + e]
    pair = np.empty((p, p), dtype=np.int64)
    c = 0
    for a in range(p):
        for bb in range(a, p):
            pair[a, bb] = c
            pair[bb, a] = c
            c += 1
    # where each band entry of the system comes from: A[(k + e) p + b, k p + a] = M_ab[k + e, k] sits
    # at column k p + a, offset e p + b - a; -1 marks entries outside the matrix (zero)
    src = np.full((nu, wb), -1, dtype=np.int64)
    for k in range(nb):
        for a in range(p):
            for e in range(min(h1, nb - k)):
                for bb in range(p):
                    off = e * p + bb - a
                    if off >= 0:
                        src[k * p + a, off] = pair[a, bb] * ne + k * h1 + e
    q16 = ne - ne % 16
    r16 = nr - nr % 16
    for tile in prange((g_count + _T - 1) // _T):
        mom = np.empty((_T, c * ne))
        rm = np.empty((_T, p * nr))  # [a nr + k dim + c]: sum_i w_i z_ia r_i[k, c]
        act = np.empty(width, dtype=np.int64)
        cw = np.empty((c, width))
        wa = np.empty((p, width))
        for t in range(_T):
            g = min(tile * _T + t, g_count - 1)
            ns = 0
            for s in range(width):
                if w[g, s] != 0.0:
                    act[ns] = idx[g, s]
                    for a in range(p):
                        wa[a, ns] = w[g, s] * z[g, s, a]
                        for bb in range(a, p):
                            cw[pair[a, bb], ns] = wa[a, ns] * z[g, s, bb]
                    ns += 1
            _weighted_sums(gflat, act, cw, ns, ne, q16, mom[t])
            _weighted_sums(rflat, act, wa, ns, nr, r16, rm[t])
        # the tile goal-last, each band entry gathered from the goals' moments
        ab = np.empty((nu, wb, _T))
        r = np.empty((nu, dim, _T))
        for u in range(nu):
            for off in range(wb):
                at = src[u, off]
                for t in range(_T):
                    ab[u, off, t] = mom[t, at] if at >= 0 else 0.0
            k, a = divmod(u, p)
            for cd in range(dim):
                at = a * nr + k * dim + cd
                for t in range(_T):
                    r[u, cd, t] = rm[t, at]
        good = np.ones(_T, dtype=np.bool_)
        _solve_tile(ab, r, good)
        for t in range(min(_T, g_count - tile * _T)):
            g = tile * _T + t
            ok[g] = good[t]
            for k in range(nb):
                for cd in range(dim):
                    out[g, k, cd] = r[k * p, cd, t]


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
    out: NDArray[np.float64] | None = None,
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
        out: ``(g, N, D)`` C-contiguous float64 array to write the solutions into (a caller's slice of
            its own result: a new array of that size costs its first writes as much as a tenth of the
            solve, in page faults); a new one if None.

    Returns:
        ``(g, N, D)`` the constant term ``a = 0`` of each goal's solution (``out`` if given).

    Raises:
        NotPositiveDefinite: naming the goals whose system is singular.
    """
    g = support.shape[0]
    shape = (g, gram_band.shape[1], rhs.shape[2])
    if out is None:
        out = np.empty(shape)
    elif out.shape != shape or out.dtype != np.float64 or not out.flags.c_contiguous or not out.flags.writeable:
        raise ValueError(f"out must be a writable C-contiguous float64 array of shape {shape}, got {out.shape}")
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
