"""Compiled kernels that import numba only when one has to be compiled.

Importing numba and loading its cached kernels costs a CLI call about 0.5 s, most of a one-goal
``pipeline synthesize``. So a kernel is declared with :func:`kernel` instead of ``numba.njit``, and
runs one of the builds of the same source:

- **ahead of time**: ``python -m pipeline.warmup`` (``make install``) compiles every kernel declared
  with an ``aot`` signature into an extension module beside this file (``_compiled*.so``, with
  ``_compiled.json`` holding the digest of the sources and of the numba and numpy versions it was
  compiled with). A process that finds it
  current calls it without importing numba. Its kernels run on one core (parallel loops become plain
  loops) for the CPU family, not the exact CPU.
- **just in time**: ``numba.njit`` with the kernel's options, cached on disk, used by every kernel from
  the moment numba is loaded in the process: by a kernel that has no ahead-of-time build, or by
  :func:`use_jit` (work over many goals, where the parallel loops pay).
- **serial, for threads**: the build the ahead-of-time one compiles, without parallel loops and releasing
  the GIL, cached on disk under a name of its own; run by every kernel in a thread inside
  :func:`serial_kernels` (leave-one-out's folds, one thread per core: parallel loops there would spin
  against each other).

All builds do the same IEEE operations in the same order (no fast-math, no FMA contraction), so they
give the same bits; ``tests/core/test_jit.py`` checks that on the kernels' real inputs.

Inside a kernel, numba objects (``prange``, ``uint64``, the :mod:`pipeline.core.simd` intrinsics) are
module globals made by :func:`deferred`: placeholders until numba is loaded, then the objects
themselves, which is what numba's compiler looks up.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import sys
import threading
import types
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType
from typing import Any, TypeVar, cast

import numpy as np

__all__ = [
    "COMPILED", "Kernel", "aot_status", "deferred", "kernel", "kernels", "serial_kernels", "source_digest",
    "thread_budget", "use_jit",
]  # fmt: skip

COMPILED = "_compiled"
"""Name of the ahead-of-time extension module in this package (``pipeline.core._compiled``)."""

_HERE = Path(__file__).resolve().parent
F = TypeVar("F", bound=Callable[..., Any])
_REGISTRY: list[Kernel] = []


class _State:
    numba: ModuleType | None = None  # loaded: every kernel runs its just-in-time build
    aot: ModuleType | bool | None = None  # None: not looked for yet; False: absent or stale
    aot_reason = "not looked for yet"
    serial = False  # while compiling ahead of time: kernels called from kernels in their serial build


class _Thread(threading.local):
    serial = False  # this thread runs every kernel's serial build that releases the GIL (:func:`serial_kernels`)


_THREAD = _Thread()


@contextmanager
def serial_kernels() -> Iterator[None]:
    """In this thread, every kernel runs its build without parallel loops that releases the GIL
    (:attr:`Kernel.serial`): for work spread over threads, one per core, which parallel loops would
    oversubscribe. The same bits as the other builds."""
    before = _THREAD.serial
    _THREAD.serial = True
    try:
        yield
    finally:
        _THREAD.serial = before


def thread_budget() -> int | None:
    """Threads this thread's compiled work may run on: numba's setting (a pool's worker, one core of
    several, is given 1); None before numba is loaded."""
    return None if _State.numba is None else int(_State.numba.get_num_threads())


class Deferred:
    """A numba object a kernel module names before numba is imported (``module:name``)."""

    __slots__ = ("module", "name")

    def __init__(self, module: str, name: str) -> None:
        self.module, self.name = module, name

    def resolve(self) -> Any:
        return getattr(importlib.import_module(self.module), self.name)

    def __repr__(self) -> str:
        return f"<deferred {self.module}.{self.name}>"


def deferred(module: str, *names: str) -> Any:
    """Placeholders for ``module.name`` (``deferred("numba", "prange", "uint64")``), replaced in the
    calling module by the objects themselves when numba is loaded; a tuple for several names."""
    out = tuple(Deferred(module, n) for n in names)
    if _State.numba is not None:
        out = tuple(d.resolve() for d in out)
    return out if len(out) > 1 else out[0]


class Kernel:
    """A function compiled by numba, called like the function (see the module's docstring)."""

    def __init__(self, fn: Callable[..., Any], options: dict[str, Any], aot: str | None) -> None:
        self.py_func, self.options, self.aot = fn, options, aot
        self.__name__, self.__qualname__, self.__module__ = fn.__name__, fn.__qualname__, fn.__module__
        self.__doc__ = fn.__doc__
        self._dispatcher: Any = None
        self._serial: Any = None
        self._spec = _parameters(aot) if aot is not None else ()
        self._impl: Callable[..., Any] | None = None

    @property
    def export_name(self) -> str:
        """Its name in the ahead-of-time module: ``<module>__<function>``."""
        return f"{self.__module__.rsplit('.', 1)[-1]}__{self.__name__}"

    @property
    def dispatcher(self) -> Any:
        """numba's dispatcher of the just-in-time build (imports numba)."""
        if _State.serial:
            return self.serial
        if self._dispatcher is None:
            self._dispatcher = _load_numba().njit(self.py_func, **self.options)
        return self._dispatcher

    @property
    def serial(self) -> Any:
        """numba's dispatcher of the build without parallel loops, which releases the GIL: what the
        ahead-of-time build compiles, and what threads run (:func:`serial_kernels`). Cached on disk under a
        name of its own: numba's cache does not tell builds of one function apart by their options."""
        if self._serial is None:
            f = self.py_func
            fn = types.FunctionType(f.__code__, f.__globals__, f.__name__, f.__defaults__, f.__closure__)
            fn.__qualname__, fn.__module__, fn.__doc__ = f"{f.__qualname__}__nogil", f.__module__, f.__doc__
            options = {k: v for k, v in self.options.items() if k not in ("parallel", "nogil")}
            self._serial = _load_numba().njit(fn, nogil=True, **options)
        return self._serial

    def __call__(self, *args: Any) -> Any:
        if _THREAD.serial:
            return self.serial(*args)
        impl = self._impl
        if impl is None:
            impl = self._impl = _choose(self)
        if impl is not self._dispatcher and not _takes(self._spec, args):
            return self.dispatcher(*args)  # arguments the ahead-of-time build does not take: numba's, for them
        return impl(*args)

    def __repr__(self) -> str:
        return f"<kernel {self.__module__}.{self.__name__}>"


def kernel(aot: str | None = None, **options: Any) -> Callable[[F], F]:
    """Declare a kernel: ``options`` are ``numba.njit``'s; ``aot`` is the numba signature of its
    ahead-of-time build (``"void(f8[:, ::1], i8)"``), for the kernels a one-goal synthesis calls. The
    :class:`Kernel` it makes is typed as the function, for type checkers."""

    def wrap(fn: F) -> F:
        k = Kernel(fn, options, aot)
        _REGISTRY.append(k)
        return cast(F, k)

    return wrap


def kernels() -> list[Kernel]:
    """Every kernel declared so far (those of the modules imported)."""
    return list(_REGISTRY)


def use_jit() -> None:
    """Run every kernel's just-in-time build from now on (imports numba, loads the cached kernels)."""
    _load_numba()


def source_digest() -> str:
    """SHA-256 of what an ahead-of-time build depends on: this package's modules and the versions of numba
    and of numpy, whose C interface the module calls (read from their metadata, without importing them)."""
    from importlib.metadata import version

    h = hashlib.sha256(f"numba {version('numba')}\nnumpy {version('numpy')}\n".encode())
    for path in sorted(_HERE.glob("*.py")):
        h.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def aot_status() -> tuple[bool, str]:
    """Whether the ahead-of-time module is found and current, and why not."""
    _aot()
    return bool(_State.aot), _State.aot_reason


def _aot() -> ModuleType | None:
    if _State.aot is None:
        _State.aot = False
        stamp = _HERE / f"{COMPILED}.json"
        try:
            built = json.loads(stamp.read_text())
        except (OSError, ValueError):
            _State.aot_reason = f"no ahead-of-time build ({stamp.name} absent: run `python -m pipeline.warmup`)"
            return None
        if built.get("sources_sha256") != source_digest():
            _State.aot_reason = "the ahead-of-time build is older than the sources (run `python -m pipeline.warmup`)"
            return None
        try:
            _State.aot = importlib.import_module(f"{__package__}.{COMPILED}")
            _State.aot_reason = "current"
        except ImportError as exc:
            _State.aot_reason = f"the ahead-of-time build does not load ({exc})"
    return _State.aot if isinstance(_State.aot, ModuleType) else None


_DTYPES = {"f8": np.float64, "i8": np.int64, "b1": np.bool_}


def _parameters(signature: str) -> tuple[tuple[type, int], ...]:
    """``(dtype, ndim)`` of each parameter of an ahead-of-time signature (ndim 0: a scalar), e.g.
    ``"void(f8[:, ::1], i8)"``: the arrays it takes are C-contiguous and writable."""
    end = start = signature.rindex(")")
    depth = 0
    while depth or start == end:  # back to the "(" that the last ")" closes: the parameters' list
        depth += {")": 1, "(": -1}.get(signature[start], 0)
        start -= 1
    inner = signature[start + 2 : end]
    out, depth, start = [], 0, 0
    for i, ch in enumerate(inner + ","):
        if ch in "[(":
            depth += 1
        elif ch in "])":
            depth -= 1
        elif ch == "," and depth == 0:
            arg = inner[start:i].strip()
            out.append((_DTYPES[arg[:2]], arg.count(":") - arg.count("::") if "[" in arg else 0))
            start = i + 1
    return tuple(out)


def _takes(spec: tuple[tuple[type, int], ...], args: tuple[Any, ...]) -> bool:
    """Whether ``args`` are what the ahead-of-time build was compiled for: it does not check them, and a
    view or another dtype would be read as the memory it is not (a crash)."""
    if len(args) != len(spec):
        return False
    for a, (dtype, ndim) in zip(args, spec, strict=True):
        if ndim:
            if not (isinstance(a, np.ndarray) and a.dtype == dtype and a.ndim == ndim and a.flags.c_contiguous
                    and a.flags.writeable):  # fmt: skip
                return False
        elif dtype is np.int64:
            if not isinstance(a, int | np.integer) or isinstance(a, bool | np.bool_):
                return False
        elif dtype is np.bool_:
            if not isinstance(a, bool | np.bool_):
                return False
        elif not isinstance(a, int | float | np.integer | np.floating) or isinstance(a, bool | np.bool_):
            return False
    return True


def _choose(k: Kernel) -> Callable[..., Any]:
    if _State.numba is None and k.aot is not None:
        module = _aot()
        fn: Callable[..., Any] | None = getattr(module, k.export_name, None) if module is not None else None
        if fn is not None:
            return fn
    dispatcher: Callable[..., Any] = k.dispatcher
    return dispatcher


def _load_numba() -> ModuleType:
    """Import numba; from now on every kernel runs (and kernels call each other as) its jit build."""
    if _State.numba is not None:
        return _State.numba
    import numba
    from numba.core.typing.typeof import typeof, typeof_impl

    @typeof_impl.register(Kernel)
    def _typeof_kernel(val: Kernel, c: Any) -> Any:  # a kernel calling a kernel calls its dispatcher
        inner = val.serial if _THREAD.serial else val.dispatcher  # a serial build calls serial builds
        return typeof(inner, c.purpose)  # type: ignore[no-untyped-call,unused-ignore]

    _State.numba = numba
    for k in _REGISTRY:
        k._impl = None
        module = sys.modules.get(k.__module__)
        if module is not None:
            for name, value in list(vars(module).items()):
                if isinstance(value, Deferred):
                    setattr(module, name, value.resolve())
    return numba


def export_signature(k: Kernel) -> tuple[str, Callable[..., Any]]:
    """What the ahead-of-time build exports for ``k``: its name and a wrapper with ``k``'s parameters
    that calls ``k``'s serial build (so that its options, e.g. the error model, hold)."""
    import inspect

    params = list(inspect.signature(k.py_func).parameters)
    args = ", ".join(params)
    scope: dict[str, Any] = {"_k": k.serial}
    exec(f"def {k.export_name}({args}):\n    return _k({args})\n", scope)
    return k.export_name, scope[k.export_name]


KERNEL_MODULES = ("banded", "bspline", "drag", "fit", "kinematics", "knots", "regression")
"""The modules of this package that declare kernels."""


def compile_ahead() -> Path:
    """Compile every kernel with an ``aot`` signature into ``pipeline.core._compiled`` beside this file,
    then write its ``_compiled.json`` stamp; returns the module's path. Needs numba's ``pycc`` and a C
    compiler."""
    import os
    import tempfile
    import warnings

    for name in KERNEL_MODULES:
        importlib.import_module(f"{__package__}.{name}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pycc is deprecated in numba; it is what builds without numba at run time
        from numba.pycc import CC  # type: ignore[attr-defined,unused-ignore]

    out = _HERE
    digest = source_digest()
    _State.serial = True
    try:
        with tempfile.TemporaryDirectory(dir=out, prefix=".compiling-") as tmp:
            cc = CC(COMPILED)  # type: ignore[no-untyped-call,unused-ignore]
            cc.output_dir = tmp
            for k in _REGISTRY:
                if k.aot is not None:
                    name, fn = export_signature(k)
                    cc.export(name, k.aot)(fn)  # type: ignore[no-untyped-call,unused-ignore]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                cc.compile()
            (built,) = Path(tmp).glob(f"{COMPILED}*")
            target = out / built.name
            os.replace(built, target)
    finally:
        _State.serial = False
    stamp = out / f"{COMPILED}.json"
    tmp_stamp = stamp.with_suffix(".json.partial")
    tmp_stamp.write_text(json.dumps({"sources_sha256": digest, "module": target.name}) + "\n")
    os.replace(tmp_stamp, stamp)
    _State.aot = None  # look again
    return target
