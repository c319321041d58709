"""The kernels' two builds (pipeline.core.jit): the ahead-of-time one gives the just-in-time one's bits on
the inputs a synthesis really passes (Cartesian and joint-space), and a one-goal CLI call imports neither
numba nor scipy."""

from __future__ import annotations

import importlib
import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any, cast

import numpy as np
import pytest

from pipeline.core import jit
from pipeline.core.ballistics import FlightModel
from pipeline.core.banded import band_from_dense, cholesky_solve_banded
from pipeline.core.fit import SampleSet
from pipeline.core.knots import extract_common_knots
from pipeline.core.regression import METHODS
from pipeline.domain.library import Library
from pipeline.domain.robot_design import area_goals, default_robot_design, robot_demonstrations
from pipeline.domain.synthesis import synthesize_many, with_uncertainty
from pipeline.domain.throw_file import throw_file

REPO = Path(__file__).resolve().parents[2]


def _aot_module() -> Any:
    current, why = jit.aot_status()
    if not current:
        pytest.skip(f"no current ahead-of-time build here: {why}")
    return importlib.import_module(f"pipeline.core.{jit.COMPILED}")


def _copy(values: tuple[Any, ...]) -> list[Any]:
    return [v.copy() if isinstance(v, np.ndarray) else v for v in values]


@pytest.fixture
def recorded_calls() -> Iterator[list[tuple[jit.Kernel, list[Any], list[Any], Any]]]:
    """Every call of a kernel that has an ahead-of-time build, run by its jit build: (kernel, arguments
    before, arguments after, result)."""
    for name in jit.KERNEL_MODULES:  # every kernel declared, those imported later on too
        importlib.import_module(f"pipeline.core.{name}")
    jit.use_jit()
    calls: list[tuple[jit.Kernel, list[Any], list[Any], Any]] = []
    aot = [k for k in jit.kernels() if k.aot is not None]
    for k in aot:

        def record(*args: Any, _k: jit.Kernel = k, _d: Any = k.dispatcher) -> Any:
            before = _copy(args)
            out = _d(*args)
            calls.append((_k, before, _copy(args), out.copy() if isinstance(out, np.ndarray) else out))
            return out

        k._impl = record
    yield calls
    for k in aot:
        k._impl = None


def test_ahead_of_time_build_gives_the_jit_bits(
    recorded_calls: list[tuple[jit.Kernel, list[Any], list[Any], Any]], library_05m: Library
) -> None:
    module = _aot_module()
    lo, hi = library_05m.goals.min(axis=0), library_05m.goals.max(axis=0)
    goals = lo + (hi - lo) * np.random.default_rng(3).random((19, 2))  # 3 tiles of 8, the last one short
    for method in METHODS:
        batch = synthesize_many(library_05m, goals, method)
        batch.movement(0).state(np.linspace(0.0, batch.movement(0).duration, 50))
        synthesize_many(library_05m, goals[:1], method).movement(0)
    design = default_robot_design()  # a joint-space library: its hand topics are forward kinematics
    demos, _ = robot_demonstrations(design, area_goals(design, 0.3, 3, 3), 0.3, "test")
    joint = Library.build(demos)
    throw_file(synthesize_many(joint, joint.goals[:1], "constant", np.inf, allow_over_limits=True).movement(0), "t")
    tennis = FlightModel(drag=0.0205)  # a ball with drag: its flight is integrated by the drag kernels
    for n in (1, 3):
        p, v = np.tile([0.0, 0.0, 1.5], (n, 1)), np.tile([4.0, 1.0, 3.0], (n, 1))
        tennis.states(p, v, np.linspace(0.0, 0.8, 9))
        tennis.descent(p, v, 0.3)
        tennis.speed_scale_to_reach(p, v, [[3.0, 0.75]], 0.3)
    rng = np.random.default_rng(4)
    a = rng.random((11, 30, 30))
    spd = a @ a.transpose(0, 2, 1) + 30 * np.eye(30)
    band = band_from_dense(spd, 5)
    cholesky_solve_banded(band, rng.random((11, 30, 3)))

    called = {k.export_name for k, *_ in recorded_calls}
    assert called == {k.export_name for k in jit.kernels() if k.aot is not None}
    for k, before, after, out in recorded_calls:
        args = _copy(tuple(before))
        got = getattr(module, k.export_name)(*args)
        for x, y in zip(args, after, strict=True):
            np.testing.assert_array_equal(x, y, err_msg=k.export_name, strict=True)
        for x, y in zip(*((r if isinstance(r, tuple) else (r,)) for r in (got, out)), strict=True):
            np.testing.assert_array_equal(x, y, err_msg=k.export_name, strict=True)


def test_a_stale_build_is_not_used(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(jit._State, "aot", None)
    monkeypatch.setattr(jit, "source_digest", lambda: "0" * 64)
    current, why = jit.aot_status()
    assert not current and "older than the sources" in why
    monkeypatch.setattr(jit._State, "aot", None)  # looked for again by the next caller


_IMPORTED = """
import json, sys
from pipeline.cli import cli
try:
    cli(sys.argv[1:], prog_name="pipeline")
except SystemExit as exc:
    code = exc.code
print(json.dumps({"code": code, "modules": sorted({m.split(".")[0] for m in sys.modules})}))
"""


def test_one_goal_from_the_cli_imports_neither_numba_nor_scipy(library_05m: Library, tmp_path: Path) -> None:
    _aot_module()
    library = with_uncertainty(library_05m).save(tmp_path / "library")  # as `pipeline build` writes it
    out = tmp_path / "t.mcap"
    args = ["synthesize", str(library), "--goal", "3.1,1.25", "--out", str(out)]
    run = subprocess.run([sys.executable, "-c", _IMPORTED, *args], capture_output=True, text=True, check=True)
    report = json.loads(run.stdout.strip().splitlines()[-1])
    assert report["code"] == 0 and out.is_file()
    assert {"numba", "scipy", "pandas", "pinocchio", "rerun"} & set(report["modules"]) == set()


def test_a_failed_ahead_of_time_build_leaves_the_jit_one(monkeypatch: pytest.MonkeyPatch) -> None:
    """Where numba's pycc or the C toolchain fails, the warm-up says so in one line and goes on."""
    from pipeline import warmup

    def fails() -> Path:
        raise RuntimeError("no C compiler")

    monkeypatch.setattr(jit, "compile_ahead", fails)
    line = warmup.compile_ahead()
    assert line.startswith("ahead-of-time kernels not built (RuntimeError: no C compiler)") and "\n" not in line


def test_arguments_the_ahead_of_time_signature_does_not_take_go_to_numba(monkeypatch: pytest.MonkeyPatch) -> None:
    """The ahead-of-time build does not check its arguments (a view or another dtype is read as memory it
    is not: a crash), so a call with such arguments goes to numba's build: the same answer, written into
    the array given."""
    from pipeline.core.regression import _moments, _most_positive

    module = _aot_module()
    for k in (_most_positive, _moments):
        kern = cast(jit.Kernel, k)
        monkeypatch.setattr(kern, "_impl", getattr(module, kern.export_name))
    w = np.array([[0.0, 1.0, 2.0, 0.0], [1.0, 1.0, 1.0, 1.0], [0.0, 0.0, 0.0, 3.0]])
    assert _most_positive(w[:, ::2]) == 2 and _most_positive(w.astype(np.float32)) == 4 and _most_positive(w) == 4
    big = np.zeros((2, 2, 4))
    _moments(np.ones((2, 3)), np.ones((2, 3, 2)), big[:, :, ::2])  # the output a view
    assert np.array_equal(big[:, :, ::2], np.full((2, 2, 2), 3.0)) and not big[:, :, 1::2].any()
    assert jit._takes(cast(jit.Kernel, _moments)._spec, (np.ones((2, 3)), np.ones((2, 3, 2)), np.ones((2, 2, 2))))


def test_the_serial_builds_for_threads_give_the_parallel_bits(demos_1m: Any) -> None:
    """Every kernel with parallel loops that a build and a synthesis call, replayed by its serial build that
    releases the GIL (:func:`jit.serial_kernels`, for leave-one-out's threads), gives the bits of its
    parallel build; kernels calling kernels included (the row update calls the rows' evaluation)."""
    jit.use_jit()

    def work() -> None:
        times = [np.linspace(0.0, 1.0, n) for n in (300, 340, 5000)]  # the last one: the rows' parallel loop
        pos = [np.column_stack([np.tanh((t - 0.5) * (8 + k)), np.sin(3 * t + k), t**2]) for k, t in enumerate(times)]
        vel = [np.gradient(p, t, axis=0) for p, t in zip(pos, times, strict=True)]
        extract_common_knots(SampleSet.from_examples(times, np.ones(3), pos, vel), 1e-4, 0.01, 30)
        lib = with_uncertainty(Library.build(demos_1m))
        lo, hi = lib.goals.min(axis=0), lib.goals.max(axis=0)
        goals = lo + (hi - lo) * np.random.default_rng(5).random((40, 2))
        for method in METHODS:
            synthesize_many(lib, goals, method).movement(0)

    work()  # compiled first where the cache lacks a build: a kernel compiled while recorded would call the recorder
    calls: list[tuple[jit.Kernel, list[Any], list[Any], Any]] = []
    parallel = [k for k in jit.kernels() if k.options.get("parallel")]
    seen: dict[str, int] = {}
    for k in parallel:

        def record(*args: Any, _k: jit.Kernel = k, _d: Any = k.dispatcher) -> Any:
            keep = seen.get(_k.export_name, 0) < 3  # the first calls of each: a few MB, not every insertion's
            before = _copy(args) if keep else []
            out = _d(*args)
            if keep:
                seen[_k.export_name] = seen.get(_k.export_name, 0) + 1
                calls.append((_k, before, _copy(args), out.copy() if isinstance(out, np.ndarray) else out))
            return out

        k._impl = k._dispatcher = record  # what a kernel without an ahead-of-time build calls
    try:
        work()
    finally:
        for k in parallel:
            k._impl = k._dispatcher = None
    called = {k.export_name for k, *_ in calls}
    assert {"fit___gram_rhs", "fit___errors", "bspline___rows_insert_runs", "bspline___rows_parallel",
            "banded___solve_many", "regression___tricube_weights"} <= called  # fmt: skip
    for k, before, after, out in calls:
        args = _copy(tuple(before))
        with jit.serial_kernels():
            got = k(*args)
        assert k._serial is not None  # the serial build ran, not the parallel one
        for x, y in zip(args, after, strict=True):
            np.testing.assert_array_equal(x, y, err_msg=k.export_name, strict=True)
        for x, y in zip(*((r if isinstance(r, tuple) else (r,)) for r in (got, out)), strict=True):
            np.testing.assert_array_equal(x, y, err_msg=k.export_name, strict=True)


def test_serial_kernels_holds_for_its_thread_only() -> None:
    import threading

    seen: list[bool] = []
    with jit.serial_kernels():
        other = threading.Thread(target=lambda: seen.append(jit._THREAD.serial))
        other.start()
        other.join()
        assert jit._THREAD.serial
        with jit.serial_kernels():
            pass
        assert jit._THREAD.serial  # nested: the outer one still holds
    assert seen == [False] and not jit._THREAD.serial


def test_the_thread_budget_is_numbas_setting_once_loaded() -> None:
    """A pool's worker sets numba to 1 thread: leave-one-out's folds then run in that thread alone."""
    import numba

    jit.use_jit()
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        assert jit.thread_budget() == 1
    finally:
        numba.set_num_threads(before)
    assert jit.thread_budget() == before
