"""Explicit 4-lane float64 vectors for the compiled solvers (numba intrinsics emitting LLVM vector IR).

numba vectorizes only innermost loops, so a value that should stay in a register across an inner loop
(a column of the Cholesky factor while the trailing band is updated, a running sum of a substitution)
is reloaded on every iteration. With these a kernel holds such values as :data:`f64x4` locals. LLVM
lowers ``<4 x double>`` to one AVX register, or to two SSE/NEON registers where AVX is missing.

Arithmetic is IEEE, rounded per operation (no contraction into FMA), so a kernel gives the same bits
as the scalar loop it replaces. Loads and stores are not bounds-checked: the caller keeps ``i + 4``
within the array.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, cast

import numpy as np
from llvmlite import ir
from numba import types
from numba.core.errors import TypingError
from numba.extending import intrinsic, models, register_model
from numpy.typing import NDArray

__all__ = ["f64x4", "vadd", "vdiv", "vload", "vmad", "vmul", "vnms", "vset", "vsplat", "vstore", "vsub", "vzero"]

_LANES = 4
_VEC = ir.VectorType(ir.DoubleType(), _LANES)


class F64x4(types.Type):
    """numba type of four float64 lanes."""

    def __init__(self) -> None:
        super().__init__(name="f64x4")


f64x4 = F64x4()


@register_model(F64x4)
class _F64x4Model(models.PrimitiveModel):
    def __init__(self, dmm: Any, fe_type: Any) -> None:
        super().__init__(dmm, fe_type, _VEC)  # type: ignore[no-untyped-call,unused-ignore]


def _check_array(arr: Any, idx: Any) -> None:
    if not (isinstance(arr, types.Array) and arr.ndim == 1 and arr.layout == "C" and arr.dtype == types.float64):
        raise TypingError(f"a vector load or store needs a contiguous 1-D float64 array, not {arr}")
    if not isinstance(idx, types.Integer):
        raise TypingError(f"a vector index must be an integer, not {idx}")


def _address(context: Any, builder: Any, arr_type: Any, arr: Any, idx: Any) -> Any:
    data = context.make_array(arr_type)(context, builder, arr).data
    return builder.bitcast(builder.gep(data, [idx]), _VEC.as_pointer())


@intrinsic
def _vload(typingctx: Any, arr: Any, idx: Any) -> Any:
    """``arr[idx : idx + 4]`` as a vector."""
    _check_array(arr, idx)

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        return builder.load(_address(context, builder, sig.args[0], args[0], args[1]), align=8)

    return f64x4(arr, idx), codegen


@intrinsic
def _vstore(typingctx: Any, arr: Any, idx: Any, v: Any) -> Any:
    """``arr[idx : idx + 4] = v``."""
    _check_array(arr, idx)

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        builder.store(args[2], _address(context, builder, sig.args[0], args[0], args[1]), align=8)
        return context.get_dummy_value()

    return types.none(arr, idx, f64x4), codegen


def _product_then(combine: str, doc: str) -> Any:
    """An intrinsic ``(a, b, c) -> a combine (b * c)``, lane by lane, the product rounded first."""

    def op(typingctx: Any, a: Any, b: Any, c: Any) -> Any:
        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            return getattr(builder, combine)(args[0], builder.fmul(args[1], args[2]))

        return f64x4(f64x4, f64x4, f64x4), codegen

    op.__doc__ = doc
    return intrinsic(op)


_vnms = _product_then("fsub", "``a - b * c`` lane by lane, the product rounded before the subtraction.")
_vmad = _product_then("fadd", "``a + b * c`` lane by lane, the product rounded before the addition.")


def _binary(name: str, doc: str) -> Any:
    """An intrinsic ``(a, b) -> a op b``, lane by lane."""

    def op(typingctx: Any, a: Any, b: Any) -> Any:
        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            return getattr(builder, name)(args[0], args[1])

        return f64x4(f64x4, f64x4), codegen

    op.__doc__ = doc
    return intrinsic(op)


_vdiv = _binary("fdiv", "``a / b`` lane by lane.")
_vadd = _binary("fadd", "``a + b`` lane by lane.")
_vsub = _binary("fsub", "``a - b`` lane by lane.")
_vmul = _binary("fmul", "``a * b`` lane by lane.")


@intrinsic
def _vsplat(typingctx: Any, x: Any) -> Any:
    """``x`` in every lane."""
    if x != types.float64:
        raise TypingError(f"vsplat needs a float64, not {x}")

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        v = ir.Constant(_VEC, ir.Undefined)
        for lane in range(_LANES):
            v = builder.insert_element(v, args[0], ir.Constant(ir.IntType(32), lane))
        return v

    return f64x4(x), codegen


@intrinsic
def _vset(typingctx: Any, a: Any, b: Any, c: Any, d: Any) -> Any:
    """The vector ``(a, b, c, d)``, built in registers (no store and reload)."""
    if any(x != types.float64 for x in (a, b, c, d)):
        raise TypingError("vset needs four float64")

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        v = ir.Constant(_VEC, ir.Undefined)
        for lane in range(_LANES):
            v = builder.insert_element(v, args[lane], ir.Constant(ir.IntType(32), lane))
        return v

    return f64x4(a, b, c, d), codegen


@intrinsic
def _vzero(typingctx: Any) -> Any:
    """``0.0`` in every lane."""

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        return ir.Constant(_VEC, [0.0] * _LANES)

    return f64x4(), codegen


# The intrinsics as kernels call them (numba resolves the objects; the annotations are for type checkers).
_Vec = Any
vload = cast(Callable[[NDArray[np.float64], int | np.integer[Any]], _Vec], _vload)
vstore = cast(Callable[[NDArray[np.float64], int | np.integer[Any], _Vec], None], _vstore)
vnms = cast(Callable[[_Vec, _Vec, _Vec], _Vec], _vnms)
vmad = cast(Callable[[_Vec, _Vec, _Vec], _Vec], _vmad)
vdiv = cast(Callable[[_Vec, _Vec], _Vec], _vdiv)
vadd = cast(Callable[[_Vec, _Vec], _Vec], _vadd)
vsub = cast(Callable[[_Vec, _Vec], _Vec], _vsub)
vmul = cast(Callable[[_Vec, _Vec], _Vec], _vmul)
vsplat = cast(Callable[[float], _Vec], _vsplat)
vzero = cast(Callable[[], _Vec], _vzero)
vset = cast(Callable[[float, float, float, float], _Vec], _vset)
