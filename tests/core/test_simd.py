import numba
import numpy as np
import pytest
from numba.core.errors import TypingError

from pipeline.core.banded import _weighted_sums
from pipeline.core.simd import vdiv, vload, vmad, vnms, vsplat, vstore, vzero


@numba.njit(cache=False)
def _lanes(a, b, c, x, out):
    va, vb, vc = vload(a, 0), vload(b, 0), vload(c, 0)
    vstore(out, 0, vnms(va, vb, vc))
    vstore(out, 4, vmad(va, vb, vc))
    vstore(out, 8, vdiv(va, vb))
    vstore(out, 12, vsplat(x))
    vstore(out, 16, vzero())
    vstore(out, 21, vload(a, np.uint64(0)))  # unaligned store, unsigned index


def test_lane_arithmetic_is_ieee_per_operation():
    rng = np.random.default_rng(0)
    a, b, c = rng.normal(size=(3, 4))
    out = np.full(25, np.nan)
    _lanes(a, b, c, 2.5, out)
    np.testing.assert_array_equal(out[0:4], a - b * c)  # rounded product, then difference: no FMA
    np.testing.assert_array_equal(out[4:8], a + b * c)
    np.testing.assert_array_equal(out[8:12], a / b)
    np.testing.assert_array_equal(out[12:16], 2.5)
    np.testing.assert_array_equal(out[16:20], 0.0)
    assert np.isnan(out[20])  # untouched between the stores
    np.testing.assert_array_equal(out[21:25], a)


def test_loads_refuse_other_arrays_at_compile_time():
    @numba.njit(cache=False)
    def load(arr):
        return vload(arr, 0)

    with pytest.raises(TypingError, match="contiguous 1-D float64"):
        load(np.zeros((2, 4)))
    with pytest.raises(TypingError, match="contiguous 1-D float64"):
        load(np.zeros(8, dtype=np.float32))
    with pytest.raises(TypingError, match="contiguous 1-D float64"):
        load(np.zeros(16)[::2])


@pytest.mark.parametrize("width", [3, 16, 47, 510])
def test_weighted_sums_equal_the_sequential_loop_bit_for_bit(width):
    """Register accumulation over the examples, 16 columns at a time plus a scalar tail, adds in the
    same order as one example at a time, so the sums are identical, not only close."""
    rng = np.random.default_rng(width)
    rows = rng.normal(size=(9, width))
    act = np.array([4, 0, 7, 2, 8, 0], dtype=np.int64)
    ns = 5  # the last entry is not active
    coef = rng.normal(size=(3, act.size))
    out = np.empty(3 * width)
    _weighted_sums(rows, act, coef, ns, width, width - width % 16, out)
    ref = np.zeros((3, width))
    for j in range(ns):
        ref = ref + coef[:, j : j + 1] * rows[act[j]]
    np.testing.assert_array_equal(out.reshape(3, width), ref)
