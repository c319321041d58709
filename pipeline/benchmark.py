"""``pipeline benchmark``: the paper's evaluation protocol (ude2007) and the speed benchmark (speed).

ude2007 (§IV-A): training grids of 1.0, 0.5 and 0.25 m over the 4 x 2 m basket area (15, 45 and
153 designed throws); 13041 test throws on a 2.5 cm grid; each synthesized throw is released at
its synthesized release time with the hand's synthesized position and velocity and flown
ballistically; the error is the horizontal distance from the basket centre where the ball
descends through the opening height, over the full area and over the area shrunk by one grid
side along each edge.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from pipeline.core.ballistics import landing_error
from pipeline.core.choices import AimChoice, Fit, FrameChoice, TimingChoice
from pipeline.core.regression import METHODS, naive_solve, naive_system
from pipeline.core.throw_design import ThrowScenario
from pipeline.domain.demonstrations import Demonstrations
from pipeline.domain.designed import designed_demonstrations, simulate_grid
from pipeline.domain.library import DEFAULT_METHOD, BuildOptions, Library, library_samples
from pipeline.domain.paper import CELLS, PAPER_CM
from pipeline.domain.proposals import next_goals
from pipeline.domain.retargeting import retarget
from pipeline.domain.robot_design import area_goals, default_robot_design, line_goals, robot_demonstrations
from pipeline.domain.synthesis import synthesize_many, with_uncertainty
from pipeline.io.artifacts import is_bench_json
from pipeline.io.atomic import check_output, write_text_atomic
from pipeline.io.processes import usable_cores
from pipeline.io.tables import write_atomic_dir
from pipeline.progress import Progress, no_progress

GRIDS_M = (1.0, 0.5, 0.25)
TEST_SPACING_M = 0.025
FITS = (Fit.POS_VEL, Fit.POS)
FRAMES = (FrameChoice.WORLD, FrameChoice.GOAL_FACING)
DEFAULT_BUILD = BuildOptions(frame=FrameChoice.GOAL_FACING)
PAPER_AIM = AimChoice.NONE
"""Tables I-II are the paper's method: the timing function's duration as it is (no flight aim)."""


@dataclass(frozen=True)
class Condition:
    grid_m: float
    fit: Fit
    frame: FrameChoice
    joint: bool = False

    @property
    def space(self) -> str:
        """The label of the space in the tables."""
        return "joint" if self.joint else "cartesian"


def evaluate_library(
    library: Library, test_goals: NDArray[np.float64], method: str, height: float
) -> NDArray[np.float64]:
    """Landing error (m) of the throw synthesized for every test goal ``(g, 2)``; in joint space the
    release state is forward kinematics and Jacobian of the synthesized joints."""
    batch = synthesize_many(library, test_goals, method, max_miss=np.inf, allow_over_limits=True, check_limits=False)
    p, v = batch.release  # the miss is what is measured
    return landing_error(p, v, test_goals, height)


def summarize(err_m: NDArray[np.float64], reduced: NDArray[np.bool_]) -> dict[str, float]:
    cm = err_m * 100.0
    return {
        "mean_full_cm": float(np.mean(cm)),
        "mean_reduced_cm": float(np.mean(cm[reduced])),
        "max_full_cm": float(np.max(cm)),
        "max_reduced_cm": float(np.max(cm[reduced])),
    }


def ude2007(
    out: Path,
    scenario: ThrowScenario = ThrowScenario(),
    grids: tuple[float, ...] = GRIDS_M,
    progress: Progress = no_progress,
    test_spacing: float = TEST_SPACING_M,
    joint_space: bool = True,
    workers: int | None = None,
    bench_json: Path | None = None,
    profile_txt: Path | None = None,
) -> list[dict[str, Any]]:
    """Run the protocol, write ``tables.json``, ``tables.md`` and figures into ``out``; return the rows.

    The conditions run in ``workers`` processes (default: 2, or fewer cores), each on one core.
    ``bench_json`` gets the protocol's wall time beside the same conditions' own times one after another;
    ``profile_txt`` where the time of the heaviest condition goes (run again, in this process)."""
    check_output(out, "benchmark")
    if profile_txt is not None:
        check_output(
            profile_txt, "profile", (), False, lambda p: p.read_text(errors="replace").startswith(PROFILE_HEAD)
        )
    t_start = time.perf_counter()
    test = scenario.area_grid(test_spacing)
    spaces = (False, True) if joint_space else (False,)
    conditions = [Condition(g, f, fr, sp) for sp in spaces for g in grids for f in FITS for fr in FRAMES]
    workers = min(len(conditions), os.cpu_count() or 1, 2 if workers is None else workers)
    heat_grid = 0.5 if 0.5 in grids else grids[0]
    heat_title = f"Landing error, {heat_grid:g} m training grid, positions + velocities"
    timer: dict[str, float] = {}

    def fill(tmp: Path) -> None:
        from pipeline.io import plots

        with contextlib.ExitStack() as stack:
            pool = None
            if workers > 1:
                ctx = multiprocessing.get_context("spawn")  # numba's OpenMP threads do not survive a fork
                pool = stack.enter_context(
                    ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_condition_worker)
                )
                for _ in range(workers):
                    pool.submit(int)  # the workers start (imports, compiled kernels) while this process simulates
            # simulate once and retarget once per grid; the conditions run in parallel, one core each: the
            # Cartesian ones while this process retargets, then the joint-space ones (each set largest first,
            # so that no worker is left with a large one at the end)
            demos_by_grid = {g: simulate_grid(g, scenario) for g in grids}
            fig2 = demos_by_grid.get(0.5) or simulate_grid(0.5, scenario)
            order: list[int] = []
            jobs: dict[int, tuple[Condition, Demonstrations, ThrowScenario, NDArray[np.float64], float]] = {}
            running: list[Any] = []

            def run(joint: bool, by_grid: dict[float, Demonstrations]) -> None:
                ks = [k for k, c in enumerate(conditions) if c.joint == joint]
                for k in sorted(ks, key=lambda k: (-len(by_grid[conditions[k].grid_m]), k)):
                    jobs[k] = (conditions[k], by_grid[conditions[k].grid_m], scenario, test, heat_grid)
                    order.append(k)
                    running.append(pool.submit(_condition, jobs[k]) if pool is not None else None)

            run(False, demos_by_grid)
            if joint_space:
                run(True, {g: retarget(demos_by_grid[g])[0] for g in grids})
            timer["pre"] = time.perf_counter() - t_start  # simulation and retargeting, in this process
            timer["pool_start"] = time.perf_counter()
            robot_job = pool.submit(robot_protocol, scenario) if pool is not None and joint_space else None
            # the figures are drawn here while the workers run: Fig. 2 now, Fig. 3 once its conditions are done
            t0 = time.perf_counter()
            _fig2(fig2, tmp, plots)
            timer["figures"] = time.perf_counter() - t0
            heat_last = max((i for i, k in enumerate(order) if _gives_heat(conditions[k], heat_grid)), default=0)
            results: list[Any] = []
            for i in progress(range(len(order)), "ude2007", len(order)):
                results.append(running[i].result() if pool is not None else _condition(jobs[order[i]]))
                if i == heat_last:
                    t0 = time.perf_counter()
                    _fig3(test, {k: v for r in results for k, v in r[1].items()}, tmp, heat_title, plots)
                    timer["figures"] += time.perf_counter() - t0
            if robot_job is not None:
                robot = robot_job.result()
            else:
                robot = robot_protocol(scenario) if joint_space else []
        timer["pool_end"] = time.perf_counter()
        done = [results[0]] * len(conditions)  # back in the order of the conditions
        for k, result in zip(order, results, strict=True):
            done[k] = result
        rows = [r for cond_rows, _, _ in done for r in cond_rows]
        timer["conditions"] = sum(dt for _, _, dt in done)
        fill_rows.extend(rows)
        (tmp / "tables.json").write_text(json.dumps(rows, indent=2))
        (tmp / "robot.json").write_text(json.dumps(robot, indent=2))
        (tmp / "tables.md").write_text(tables_markdown(rows) + robot_markdown(robot))
        heaviest.append(jobs[order[0]])  # the first of the largest libraries

    fill_rows: list[dict[str, Any]] = []
    heaviest: list[tuple[Condition, Demonstrations, ThrowScenario, NDArray[np.float64], float]] = []
    write_atomic_dir(out, fill, "benchmark")
    wall = time.perf_counter() - t_start
    rows = fill_rows
    t_pre, t_conditions, t_pool_start, t_pool_end = (
        timer["pre"],
        timer["conditions"],
        timer["pool_start"],
        timer["pool_end"],
    )
    if bench_json is not None:
        t_after = wall - (t_pool_end - t_start)  # writing the tables
        serial = t_pre + t_conditions + timer["figures"] + t_after
        merge_bench(bench_json, [{
            "name": "ude2007_protocol_s", "value": wall, "unit": "s",
            "baseline": "the same work one condition after another (the conditions' own times in the workers, "
                        "plus simulation, retargeting and figures)",
            "baseline_value": serial, "ratio": serial / wall,
            "detail": {"conditions": len(conditions), "workers": workers, "test_goals": len(test),
                       "simulate_and_retarget_s": t_pre, "conditions_sum_s": t_conditions,
                       "conditions_wall_s": t_pool_end - t_pool_start, "figures_s": timer["figures"],
                       "after_s": t_after,
                       "target_s": 30.0},
        }])  # fmt: skip
    if profile_txt is not None:
        c = heaviest[0][0]
        profiled(f"pipeline benchmark ude2007: its heaviest condition ({c.space}, grid {c.grid_m:g} m, {c.fit}, "
                 f"{c.frame}), the work of one worker, run again in one process", profile_txt,
                 lambda: _condition(heaviest[0]))  # fmt: skip
    return rows


def _fig2(demos: Demonstrations, folder: Path, plots: Any) -> None:
    """Fig. 2: the examples' hand speeds, with the common knots of the default build of ``demos``."""
    knots = Library.build(demos, DEFAULT_BUILD).knots
    plots.velocity_profiles(demos.times, demos.velocities or [], demos.durations, demos.goals[:, :2], demos.base_xy,
                            folder / "fig2_velocity_profiles.png", knots)  # fmt: skip


def _gives_heat(cond: Condition, heat_grid: float) -> bool:
    """Whether ``cond`` gives Fig. 3 its landing errors (see :func:`_condition`)."""
    return cond.grid_m == heat_grid and cond.fit == "pos+vel" and not cond.joint


def _fig3(
    test: NDArray[np.float64], heat: dict[str, NDArray[np.float64]], folder: Path, title: str, plots: Any
) -> None:
    """Fig. 3: the landing error over the test goals of the paper's method and of the default."""
    panels = {
        "paper's method (constant, world frame)": heat.get("constant/world"),
        "default (linear, goal-facing frame)": heat.get("linear/goal_facing"),
    }
    plots.error_heatmaps(test, panels, folder / "fig3_error_heatmap.png", title=title)


def _condition_worker() -> None:
    import numba

    from pipeline.io.processes import die_with_parent

    die_with_parent()
    numba.set_num_threads(1)  # a process per core: the compiled solvers run on their own core only


def _condition(
    job: tuple[Condition, Demonstrations, ThrowScenario, NDArray[np.float64], float],
) -> tuple[list[dict[str, Any]], dict[str, NDArray[np.float64]], float]:
    """The table rows of one condition (every method; and the default build with its flight aim), and
    its landing errors for the heat maps, and the seconds it took."""
    t0 = time.perf_counter()
    cond, demos, scenario, test, heat_grid = job
    rows: list[dict[str, Any]] = []
    heat: dict[str, NDArray[np.float64]] = {}
    library = Library.build(demos, BuildOptions(fit=cond.fit, frame=cond.frame, aim=PAPER_AIM))
    reduced = scenario.reduced_mask(test, cond.grid_m)
    base = {"space": cond.space, "fit": cond.fit, "frame": cond.frame, "grid_m": cond.grid_m,
            "n_examples": len(demos), "n_test": len(test)}  # fmt: skip
    if cond.fit == DEFAULT_BUILD.fit and cond.frame == DEFAULT_BUILD.frame:  # and as `build` makes it
        aimed = Library.build(demos, BuildOptions(fit=cond.fit, frame=cond.frame))
        err = evaluate_library(aimed, test, DEFAULT_METHOD, scenario.basket_height)
        rows.append({"method": DEFAULT_METHOD, **base, **summarize(err, reduced), "n_knots": len(aimed.knots) - 12,
                     "default": False, "aim": aimed.manifest.timing.aim})  # fmt: skip
    for method in METHODS:
        err = evaluate_library(library, test, method, scenario.basket_height)
        is_default = method == DEFAULT_METHOD and cond.fit == DEFAULT_BUILD.fit and cond.frame == DEFAULT_BUILD.frame
        rows.append({"method": method, **base, **summarize(err, reduced), "n_knots": len(library.knots) - 12,
                     "default": bool(is_default), "aim": PAPER_AIM})  # fmt: skip
        if _gives_heat(cond, heat_grid):
            heat[f"{method}/{cond.frame}"] = err
    return rows, heat, time.perf_counter() - t0


PAPER_ROBOT_CM = 3.36
"""The paper's robot experiment: average landing error over throws tested from 1.4 to 2.1 m."""


def robot_protocol(scenario: ThrowScenario) -> list[dict[str, Any]]:
    """The paper's robot experiment with the shipped arm within its limits (joint space): five examples
    along a line (the paper's distances scaled to the arm's reach), tested every 1 cm across the paper's
    1.4-2.1 m (scaled); and a 5 x 5 area in front of the arm, tested on a 15 x 15 grid inside it. Rows:
    landing error (cm) and how many tested throws exceed a joint limit."""
    design = default_robot_design(scenario)
    height = scenario.basket_height
    base = design.spec.arm().base
    line, scale = line_goals(design, height)
    line_test = np.array([[base[0] + scale * d, base[1]] for d in np.arange(1.40, 2.1001, 0.01)])
    area = area_goals(design, height, 5, 5)
    area_test = area_goals(design, height, 15, 15, near=0.62, far=0.95, half_angle_deg=24.0)
    rows = []
    cases = [("line", line, line_test, 1), ("area", area, area_test, None)]
    for name, goals, test, k in cases:
        demos, rejected = robot_demonstrations(design, goals, height, f"benchmark:robot:{name}")
        for aim in (AimChoice.FLIGHT, AimChoice.NONE):
            library = Library.build(demos, BuildOptions(kernel_neighbors=k, aim=aim))
            batch = synthesize_many(library, test, "constant", max_miss=np.inf, allow_over_limits=True)
            err = landing_error(*batch.release, test, height) * 100
            k_used = library.manifest.fit.kernel_neighbors
            rows.append({
                "protocol": name, "method": "constant", "aim": aim, "kernel_neighbors": k_used,
                "n_examples": len(demos), "out_of_reach": len(rejected), "n_test": len(test),
                "mean_cm": float(np.mean(err)), "max_cm": float(np.max(err)),
                "over_limits": int(sum(bool(o) for o in batch.over_limits)),
                "scale": float(scale), "max_release_speed_m_s": design.max_speed, "reach_m": design.reach(height),
            })  # fmt: skip
    return rows


def robot_markdown(rows: list[dict[str, Any]]) -> str:
    """The robot protocol beside the paper's 3.36 cm."""
    if not rows:
        return ""
    r0 = rows[0]
    lines = [
        "",
        "## The robot experiment (§IV-B), within the arm's limits (joint space)",
        "",
        f"The shipped arm (hung at 1.56 m, 90 % of its joint speed and acceleration limits) releases at most at "
        f"{r0['max_release_speed_m_s']:.2f} m/s and throws {r0['reach_m']:.2f} m from its base, so the paper's line "
        f"(examples at 1.37-2.18 m, tested 1.4-2.1 m) is scaled by {r0['scale']:.3f}. Method `constant` (the "
        "paper's); `aim none` is the paper's timing as it is. Over limits: tested throws exceeding any joint's "
        "speed or acceleration limit.",
        "",
        "| protocol | examples | tests | aim | kernel neighbours | mean (cm) | max (cm) | over limits | paper (cm) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        paper = f"{PAPER_ROBOT_CM:.2f}" if r["protocol"] == "line" else "-"
        lines.append(f"| {r['protocol']} | {r['n_examples']} | {r['n_test']} | {r['aim']} | {r['kernel_neighbors']} | "
                     f"{r['mean_cm']:.3f} | {r['max_cm']:.3f} | {r['over_limits']} | {paper} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def tables_markdown(rows: list[dict[str, Any]]) -> str:
    """Tables I and II side by side with the paper's numbers (cm), Cartesian then joint space."""
    lines = [
        "# Ude et al. (2010) protocol: errors of synthesized throws (cm)",
        "",
        "Training grids of 1.0, 0.5 and 0.25 m over the 4 x 2 m basket area; "
        f"{rows[0]['n_test'] if rows else 0} test throws on a regular grid. Full = whole area, "
        "reduced = area shrunk by one grid side along each edge. Joint space: the designed throws "
        "retargeted to the 7-DoF arm (Pinocchio IK), evaluated through forward kinematics at the "
        "synthesized release. `default` marks what `pipeline build` + `pipeline synthesize` use "
        "without options. Ratio = paper / ours (> 1: ours is better).",
        "",
    ]
    titles = {"pos+vel": "Table I: positions and velocities in the data", "pos": "Table II: positions only"}
    aimed = [r for r in rows if r["aim"] != PAPER_AIM]
    rows = [r for r in rows if r["aim"] == PAPER_AIM]
    for space in ("cartesian", "joint"):
        srows = [r for r in rows if r["space"] == space]
        if not srows:
            continue
        for fit in FITS:
            lines += [f"## {titles[fit]} ({space} space)", ""]
            lines.append("| grid (m) | method | frame | mean full | mean reduced | max full | max reduced | knots |")
            lines.append("|---|---|---|---|---|---|---|---|")
            for grid in sorted({r["grid_m"] for r in srows}):
                paper = PAPER_CM[space][fit][grid]
                lines.append(
                    f"| {grid:g} | **paper** | world | " + " | ".join(f"{paper[c]:.2f}" for c in CELLS) + " | |"
                )
                for r in srows:
                    if r["fit"] != fit or r["grid_m"] != grid:
                        continue
                    name = f"{r['method']} (default)" if r["default"] else r["method"]
                    lines.append(
                        f"| {grid:g} | {name} | {r['frame']} | "
                        + " | ".join(f"{r[c]:.2f}" for c in CELLS)
                        + f" | {r['n_knots']} |"
                    )
            lines.append("")
        lines += [f"## Default method against the paper's Table I ({space} space)", ""]
        lines.append("| grid (m) | " + " | ".join(f"{c} ratio" for c in CELLS) + " |")
        lines.append("|---|" + "---|" * len(CELLS))
        for r in srows:
            if r["default"]:
                paper = PAPER_CM[space][r["fit"]][r["grid_m"]]
                lines.append(f"| {r['grid_m']:g} | " + " | ".join(f"{paper[c] / r[c]:.1f}x" for c in CELLS) + " |")
        lines.append("")
    if aimed:
        lines += [
            "## With `build`'s default flight aim (cm)",
            "",
            "The tables above are the paper's method (`--aim none`). `pipeline build` by default also scales each "
            "synthesized duration so that the released ball reaches the goal's distance along the throw; the "
            "designed throws lie in the plane of the goal-facing frame, so what is left is what the shape gets "
            "wrong across the throw.",
            "",
            "| space | grid (m) | method | mean full | mean reduced | max full | max reduced |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in aimed:
            lines.append(
                f"| {r['space']} | {r['grid_m']:g} | {r['method']} | " + " | ".join(f"{r[c]:.3f}" for c in CELLS) + " |"
            )
        lines.append("")
    return "\n".join(lines)


def synthesis_flops(n_basis: int, band: int, dims: int, terms: int, support: float) -> float:
    """Floating-point operations of one goal's solve (:func:`pipeline.core.banded.local_normal_solve`),
    counting a multiply-add as 2: the weighted moments of ``support`` examples' Gram bands (``n_basis`` x
    ``band`` entries, one moment per pair of the ``terms`` model terms) and right-hand sides (``dims``
    columns), the banded Cholesky of order ``n_basis terms`` with ``terms band`` diagonals, and the two
    triangular solves."""
    pairs = terms * (terms + 1) / 2
    order, width = n_basis * terms, terms * band
    moments = 2.0 * support * (pairs * n_basis * band + terms * n_basis * dims)
    cholesky = order * width * (width + 1)  # ~ n b^2: per column, b divisions and b (b + 1) / 2 updates x 2
    solves = 2 * 2.0 * order * width * dims
    return moments + cholesky + solves


def peak_gflops(n: int = 1500, repeats: int = 3) -> float:
    """The machine's measured peak: the best of ``repeats`` float64 matrix products (BLAS dgemm, every
    core), GFLOP/s."""
    a = np.random.default_rng(0).random((n, n))
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        a @ a
        best = min(best, time.perf_counter() - t0)
    return 2.0 * n**3 / best / 1e9


def speed(
    out_json: Path, n_goals: int = 2000, n_naive: int = 8, seed: int = 0, grid: float = 0.25, repeats: int = 15
) -> list[dict[str, Any]]:
    """Batched synthesis per goal against the naive per-goal sparse solve, on the 153-example library:
    the best of ``repeats`` batched runs against the best of the naive goals (medians in the detail).

    Appends/replaces entries in ``out_json`` (a list of ``{name, value, unit, baseline,
    baseline_value, ratio}``; ratio = baseline_value / value, > 1 means faster).
    """
    scenario = ThrowScenario()
    demos = simulate_grid(grid, scenario)
    library = Library.build(demos, DEFAULT_BUILD)
    samples = library_samples(demos, library.frame)
    rng = np.random.default_rng(seed)
    lo = np.asarray(scenario.area_origin)
    goals = lo + rng.random((n_goals, 2)) * np.asarray(scenario.area_size)
    vw = float(library.manifest.fit.velocity_weight)
    peak = peak_gflops()
    reg = library.regressor
    support = float(np.mean(np.count_nonzero(reg.weights(goals) > 0, axis=1)))
    entries = []
    for method in ("constant", "linear"):
        library.regressor.solve(goals[:16], method)  # warm-up
        times = []
        # the best of several runs, as timeit reports: a shared machine's speed varies by 2x within minutes
        for _ in range(repeats):
            t0 = time.perf_counter()
            batched, _ = library.regressor.solve(goals, method)
            times.append((time.perf_counter() - t0) / n_goals)
        per_goal = min(times)
        naive, naive_times = [], []
        for g in goals[:n_naive]:
            t0 = time.perf_counter()
            naive.append(naive_solve(samples, library.knots, library.goals, library.regressor.scales, g, method, vw))
            naive_times.append(time.perf_counter() - t0)
        naive_per_goal = min(naive_times)  # the baseline's best goal, too
        diff = float(max(np.linalg.norm(x - batched[k]) for k, x in enumerate(naive)))
        terms = 1 + goals.shape[1] if method == "linear" else 1
        band = reg.band.shape[2]  # the Gram band the solve reads (h + 1 diagonals)
        flops = synthesis_flops(reg.rhs.shape[1], band, reg.rhs.shape[2], terms, support)
        bound = 0.0  # both are backward-stable solves: each within P eps cond of the exact solution
        for k, g in enumerate(goals[:n_naive]):
            a = naive_system(samples, library.knots, library.goals, library.regressor.scales, g, method, vw)[0]
            a = a.toarray()
            bound = max(bound, 2 * a.shape[0] * np.finfo(float).eps * np.linalg.cond(a) * np.linalg.norm(naive[k]))
        entries.append(
            {
                "name": f"synthesis_{method}_per_goal",
                "value": per_goal,
                "unit": "s/goal",
                "baseline": f"naive per-goal sparse weighted least squares (scipy spsolve), {method}",
                "baseline_value": naive_per_goal,
                "ratio": naive_per_goal / per_goal,
                "detail": {
                    "n_examples": len(demos),
                    "n_samples": int(samples.s.size),
                    "n_basis": library.manifest.n_basis,
                    "batched_goals": n_goals,
                    "naive_goals": n_naive,
                    "repeats": repeats,
                    "median_s_per_goal": float(np.median(times)),
                    "naive_median_s_per_goal": float(np.median(naive_times)),
                    "max_difference": diff,
                    "difference_bound": bound,
                    "mean_support": support,
                    "flops_per_goal": flops,
                    "gflops": flops / per_goal / 1e9,
                    "peak_gflops": peak,
                    "peak_fraction": flops / per_goal / 1e9 / peak,
                },
            }
        )
    entries.append(per_sample_encoding(library, goals[:50]))
    merge_bench(out_json, entries)
    return entries


def per_sample_encoding(library: Library, goals: NDArray[np.float64]) -> dict[str, Any]:
    """Encoding the per-sample topics of synthesized MCAP files (hand pose, hand velocity, hand TF, ball)
    in bulk (:mod:`pipeline.io.cdr`) against one ``rosbags`` message object and serializer call per
    sample, for the same movements; the bytes are checked equal."""
    from pipeline.io import cdr
    from pipeline.io import mcap_writer as mw

    T = mw.typestore().types
    batch = synthesize_many(library, goals)
    moves = [batch.movement(i) for i in range(len(goals)) if batch.ok[i]]
    states = []
    for mv in moves:
        t = mv.sample_times(library.manifest.sample_rate_hz)
        p, v = mv.hand_state(t)
        states.append((np.round(t * 1e9).astype(np.int64), p, v))
    t0 = time.perf_counter()
    bulk = [
        (cdr.pose_stamped(ns, "world", p), cdr.twist_stamped(ns, "world", v), cdr.tf_message(ns, "world", "hand", p),
         cdr.point_stamped(ns, "world", p))
        for ns, p, v in states
    ]  # fmt: skip
    bulk_s = time.perf_counter() - t0
    ident, zero = np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3)
    ser = mw.typestore().serialize_cdr
    t0 = time.perf_counter()
    naive = []
    for ns, p, v in states:
        rows = []
        for k in range(len(ns)):
            s = int(ns[k])
            tr = T["geometry_msgs/msg/TransformStamped"](header=mw.header(s, "world"), child_frame_id="hand",
                transform=T["geometry_msgs/msg/Transform"](translation=mw.vector3(p[k]),
                rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))  # fmt: skip
            rows.append((bytes(ser(mw.pose_stamped(s, "world", p[k], ident), "geometry_msgs/msg/PoseStamped")),
                         bytes(ser(mw.twist_stamped(s, "world", v[k], zero), "geometry_msgs/msg/TwistStamped")),
                         bytes(ser(T["tf2_msgs/msg/TFMessage"](transforms=[tr]), "tf2_msgs/msg/TFMessage")),
                         bytes(ser(mw.point_stamped(s, "world", p[k]), "geometry_msgs/msg/PointStamped"))))  # fmt: skip
        naive.append(rows)
    naive_s = time.perf_counter() - t0
    same = all(
        b[j][k] == rows[k][j] for b, rows in zip(bulk, naive, strict=True) for k in range(len(rows)) for j in range(4)
    )
    n_msgs = 4 * sum(len(ns) for ns, _, _ in states)
    return {
        "name": "mcap_per_sample_encoding",
        "value": n_msgs / bulk_s,
        "unit": "messages/s",
        "baseline": "one rosbags message object and serialize_cdr call per message",
        "baseline_value": n_msgs / naive_s,
        "ratio": naive_s / bulk_s,
        "detail": {"movements": len(states), "messages": n_msgs, "bytes_identical": bool(same)},
    }


T = TypeVar("T")
PROFILE_HEAD = "# Profile of"


def profiled(what: str, out_txt: Path, run: Callable[[], T]) -> T:
    """Run ``run()`` under cProfile and write where its time went (the 40 functions with the largest
    cumulative time, and the 25 with the largest own time) to ``out_txt``; returns what it returned."""
    import cProfile
    import io
    import pstats

    check_output(out_txt, "profile", (), False, lambda p: p.read_text(errors="replace").startswith(PROFILE_HEAD))
    prof = cProfile.Profile()
    result = prof.runcall(run)
    text = io.StringIO()
    stats = pstats.Stats(prof, stream=text).strip_dirs()
    stats.sort_stats("cumulative").print_stats(40)
    stats.sort_stats("tottime").print_stats(25)
    write_text_atomic(out_txt, f"{PROFILE_HEAD} {what}\n\n" + text.getvalue())
    return result


def describe_entry(e: dict[str, Any]) -> str:
    """One line for people: an entry of ``bench.json`` against its baseline."""
    if e["unit"] == "s/goal":
        return (f"{e['name']}: {e['value'] * 1e3:.3f} ms/goal vs {e['baseline_value'] * 1e3:.1f} ms/goal naive "
                f"-> {e['ratio']:.0f}x (difference {e['detail']['max_difference']:.1e}, "
                f"float64 bound {e['detail']['difference_bound']:.1e}); {e['detail']['flops_per_goal']:.3g} flop/goal, "
                f"{e['detail']['gflops']:.2f} GFLOP/s = {e['detail']['peak_fraction']:.1%} of the measured dgemm peak "
                f"{e['detail']['peak_gflops']:.1f}")  # fmt: skip
    line = (f"{e['name']}: {e['value']:.4g} {e['unit']} vs {e['baseline_value']:.4g} ({e['baseline']}) "
            f"-> {e['ratio']:.1f}x")  # fmt: skip
    if "libraries_import_s" in e.get("detail", {}):
        d = e["detail"]
        line += f"; `{d['libraries']}` alone: {d['libraries_import_s']:.4g} s ({d['libraries_import_ratio']:.2f}x)"
    return line


def merge_bench(path: Path, entries: list[dict[str, Any]]) -> None:
    """Replace entries of the same name in ``path`` (creating it), written atomically."""
    path = Path(path)
    check_output(path, "benchmark results file", (), False, is_bench_json)
    current: list[dict[str, Any]] = []
    if path.is_file():
        current = [e for e in json.loads(path.read_text()) if e["name"] not in {x["name"] for x in entries}]
    write_text_atomic(path, json.dumps(current + entries, indent=2))


_WARM_START = (
    "import numpy as np; import pipeline.cli, pipeline.synthesize; from pipeline.core.banded import local_normal_solve;"
    " b = np.zeros((2, 6, 2)); b[:, :, 0] = 1.0;"
    " local_normal_solve(b, np.ones((2, 6, 1)), np.array([[0, 1]]), np.ones((1, 2)), np.ones((1, 2, 1)));"
    " import gc; gc.freeze()"  # and it ends as the CLI ends (pipeline.cli.main)
)


def batch_output(
    out_json: Path, n_files: int = 200, n_table: int = 100_000, n_single: int = 3, n_large: int = 1000
) -> list[dict[str, Any]]:
    """``pipeline synthesize`` as a user runs it (separate processes, the designed 0.5 m library): ``--goals``
    of ``n_files`` goals into MCAP files (the best of ``n_single`` runs), and of ``n_large`` goals (the rate
    once the start is spread over more files), against one ``--goal`` process per goal; ``--table`` of
    ``n_table`` goals; and one ``--goal`` process against the start of a process that solves nothing
    (imports and the compiled solver loaded, nothing solved)."""
    import compileall
    import subprocess
    import sys
    import tempfile

    # the package's bytecode, as `pip install` leaves it and a first run writes it (an editable install
    # under PYTHONDONTWRITEBYTECODE would otherwise compile every module at every start: 0.4-0.5 s)
    compileall.compile_dir(str(Path(__file__).parent), quiet=1)
    exe = [sys.executable, "-m", "pipeline.cli"]
    scenario = ThrowScenario()
    rng = np.random.default_rng(1)
    lo, size = np.asarray(scenario.area_origin), np.asarray(scenario.area_size)

    def timed(args: list[str], command: list[str] = exe) -> float:
        t0 = time.perf_counter()
        subprocess.run([*command, *args], check=True, capture_output=True)
        return time.perf_counter() - t0

    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        # as `pipeline build` writes it: with its landing radius model (else each synthesis learns it again)
        lib = with_uncertainty(Library.build(simulate_grid(0.5, scenario), DEFAULT_BUILD)).save(tmp / "library")
        goals = lo + 0.1 * size + rng.random((max(n_files, n_table, n_large), 2)) * 0.8 * size
        np.savetxt(tmp / "files.csv", goals[:n_files], delimiter=",", fmt="%.4f")
        np.savetxt(tmp / "large.csv", goals[:n_large], delimiter=",", fmt="%.4f")
        np.savetxt(tmp / "table.csv", goals[:n_table], delimiter=",", fmt="%.4f")
        # the start of a process that imports what `synthesize` imports, and loads the compiled solver
        start = min(timed(["-c", _WARM_START], [sys.executable]) for _ in range(n_single))
        single = min(
            timed(["synthesize", str(lib), "--goal", f"{g[0]:.4f},{g[1]:.4f}", "--out", str(tmp / f"one_{k}.mcap")])
            for k, g in enumerate(goals[:n_single])
        )
        many = ["synthesize", str(lib), "--goals"]
        # the default (a process per core writing files) and this process alone, alternating
        one, t_all = [], []
        for k in range(n_single):
            t_all.append(timed([*many, str(tmp / "files.csv"), "--out", str(tmp / f"files{k}"), "--quiet"]))
            one.append(
                timed([*many, str(tmp / "files.csv"), "--out", str(tmp / f"one{k}"), "--quiet", "--workers", "1"])
            )
        t_files, t_one = min(t_all), min(one)
        written = len(list((tmp / "files0").glob("*.mcap")))
        t_large = timed([*many, str(tmp / "large.csv"), "--out", str(tmp / "large"), "--quiet"])
        written_large = len(list((tmp / "large").glob("*.mcap")))
        t_table = timed([*many, str(tmp / "table.csv"), "--table", str(tmp / "t.parquet"), "--quiet"])

    def files_entry(name: str, goals: int, files: int, wall: float) -> dict[str, Any]:
        return {
            "name": name,
            "value": files / wall,
            "unit": "files/s",
            "baseline": "one `pipeline synthesize --goal` process per goal (same library, same run)",
            "baseline_value": 1.0 / single,
            "ratio": (files / wall) * single,
            "detail": {
                "goals": goals,
                "files_written": files,
                "wall_s": wall,
                "process_start_s": start,
                "files_per_s_after_start": files / max(wall - start, 1e-9),
                "cores": usable_cores(),
                "target_files_per_s": 50,
            },
        }

    entries = [
        files_entry("synthesize_goals_mcap_files_per_s", n_files, written, t_files),
        files_entry("synthesize_goals_mcap_files_per_s_large", n_large, written_large, t_large),
        {"name": "synthesize_table_goals_s", "value": t_table, "unit": "s",
         "baseline": f"the same {n_table} goals at the rate of `--goals` into MCAP files (measured above, scaled)",
         "baseline_value": n_table * t_files / max(written, 1), "ratio": n_table * t_files / max(written, 1) / t_table,
         "detail": {"goals": n_table}},
        {"name": "synthesize_single_goal_cli_s", "value": single, "unit": "s",
         "baseline": "the start of a process that imports what `synthesize` imports and loads the compiled solver",
         "baseline_value": start, "ratio": start / single,
         "detail": {"solve_and_write_s": single - start, "process_start_share": start / single}},
    ]  # fmt: skip
    entries[0]["detail"] |= {"one_process_wall_s": t_one, "one_process_files_per_s": written / t_one}
    merge_bench(out_json, entries)
    return entries


def ingest_speed(out_json: Path, files: list[Path], topic_map_path: Path, repeats: int = 3) -> list[dict[str, Any]]:
    """Ingest time per message of each file against plain ``rosbags`` ``AnyReader`` deserialization of the
    same file in the same run (best of ``repeats``, one process each)."""
    from rosbags.highlevel import AnyReader

    from pipeline.io.topic_map import TopicMap
    from pipeline.io.tracks import read_recording

    topic_map = TopicMap.load(topic_map_path)
    entries = []
    for path in files:
        base = ours = float("inf")
        n = 0
        for _ in range(repeats):
            t0 = time.perf_counter()
            with AnyReader([path]) as reader:
                n = 0
                for conn, _, raw in reader.messages():
                    reader.deserialize(raw, conn.msgtype)
                    n += 1
            base = min(base, time.perf_counter() - t0)
            t0 = time.perf_counter()
            rec = read_recording(path, topic_map)
            ours = min(ours, time.perf_counter() - t0)
        if rec.messages_read != n:
            raise RuntimeError(f"{path}: ingest read {rec.messages_read} messages, AnyReader {n}")
        entries.append(
            {
                "name": f"ingest_{path.suffix.lstrip('.')}_per_message",
                "value": ours / n,
                "unit": "s/message",
                "baseline": "rosbags AnyReader messages() + deserialize() of the same file",
                "baseline_value": base / n,
                "ratio": base / ours,
                "detail": {"file": str(path), "messages": n, "msgs_per_s": n / ours, "baseline_msgs_per_s": n / base},
            }
        )
    merge_bench(out_json, entries)
    return entries


def ik_speed(out_json: Path, grid: float = 0.25, n_cold: int = 300, seed: int = 0) -> list[dict[str, Any]]:
    """Retargeting throughput (IK warm-started along every trajectory of the grid's designed throws)
    against cold-started per-sample solves from the rest posture, in the same run."""
    from pipeline.core.kinematics import ik_path
    from pipeline.domain.retargeting import RetargetOptions, make_robot

    demos = simulate_grid(grid)
    arm = make_robot(demos, RetargetOptions()).arm()
    n = sum(len(p) for p in demos.positions)
    ik_path(arm, demos.positions[0][:2])  # compiles the kernel on a new install (or loads it): not timed
    t0 = time.perf_counter()
    worst = 0.0
    for p in demos.positions:
        _, res, _ = ik_path(arm, p)
        worst = max(worst, float(res.max()))
    warm = (time.perf_counter() - t0) / n
    rng = np.random.default_rng(seed)
    allp = np.concatenate(demos.positions)
    pick = allp[rng.choice(len(allp), size=min(n_cold, len(allp)), replace=False)]
    t0 = time.perf_counter()
    cold_worst = 0.0
    for p in pick:
        _, res, _ = ik_path(arm, p[None])
        cold_worst = max(cold_worst, float(res.max()))
    cold = (time.perf_counter() - t0) / len(pick)
    # the same warm-started steps with a Pinocchio call per step (how arms that are not revolute chains run)
    stepwise = arm.stepwise()
    few = demos.positions[: max(1, len(demos.positions) // 20)]
    t0 = time.perf_counter()
    worst_step = max(float(ik_path(stepwise, p)[1].max()) for p in few)
    per_step = (time.perf_counter() - t0) / sum(len(p) for p in few)
    entry = {
        "name": "retarget_ik_per_sample",
        "value": warm,
        "unit": "s/sample",
        "baseline": "cold-started per-sample IK from the rest posture",
        "baseline_value": cold,
        "ratio": cold / warm,
        "detail": {
            "examples": len(demos),
            "samples": n,
            "samples_per_s": 1 / warm,
            "worst_residual_m": worst,
            "cold_worst_residual_m": cold_worst,
            "cold_samples": len(pick),
            "pinocchio_per_step_samples_per_s": 1 / per_step,
            "pinocchio_per_step_worst_residual_m": worst_step,
        },
    }
    merge_bench(out_json, [entry])
    return [entry]


FLIGHT_RATES_HZ = (100.0, 120.0, 240.0)
FLIGHT_BALLS = ("tennis", "none")


def _flight_set(job: tuple[str, float, int, Path]) -> dict[str, Any]:
    """One recorded set for :func:`flight_accuracy`, through the CLI as a user runs it: 45 throws in 4
    sessions (1 mm marker noise, a miss per session, balls that lie where they land), ingested, segmented
    and built with default options, with ``--aim none``, and segmented as drag-free (``--drag 0``, the
    flight as it was computed before it was learned). Each library's throws over the area are judged by
    the flight the ball was recorded with."""
    import subprocess
    import sys

    from pipeline.core.ballistics import BALLS, FlightModel

    ball, rate, seed, tmp = job
    exe = [sys.executable, "-m", "pipeline.cli"]

    def run(*args: str) -> None:
        subprocess.run([*exe, *args], check=True, capture_output=True)

    rec, ing = tmp / "rec", tmp / "ing"
    run("simulate", "--grid", "0.5", "--as-recording", "--rate", f"{rate:g}", "--throws-per-file", "12",
        "--misses", "1", "--noise-mm", "1", "--ball-down", "lie", "--ball", ball, "--format", "mcap", "--seed",
        str(seed), "--out", str(rec))  # fmt: skip
    run("ingest", *sorted(str(p) for p in rec.glob("*.mcap")), "--map", str(rec / "topic_map.toml"), "--out", str(ing))
    run("segment", str(ing), "--out", str(tmp / "dem"))
    run("segment", str(ing), "--out", str(tmp / "dem_drag_free"), "--drag", "0")
    run("build", str(tmp / "dem"), "--out", str(tmp / "default"))
    run("build", str(tmp / "dem"), "--out", str(tmp / "aim_none"), "--aim", "none")
    run("build", str(tmp / "dem_drag_free"), "--out", str(tmp / "drag_free"))
    true = FlightModel(BALLS[ball])
    goals = ThrowScenario().area_grid(0.25)
    out: dict[str, Any] = {"ball": ball, "rate_hz": rate, "seed": seed, "drag_true_per_m": true.drag}
    for name in ("default", "aim_none", "drag_free"):
        lib = Library.load(tmp / name)
        every = synthesize_many(lib, goals, max_miss=np.inf)
        kept = synthesize_many(lib, goals)  # the library's own --max-miss
        height = lib.manifest.goal_height
        assert height is not None
        real = true.landing_error(*every.release, goals, height)
        real[~every.ok] = np.inf
        ok = every.ok
        out[name] = {
            "synthesized": int(ok.sum()),
            "mean_cm": float(np.mean(real[ok]) * 100),
            "max_cm": float(np.max(real[ok]) * 100),
            "refused": int((~kept.ok).sum()),
            "refused_landing_within_max_miss": int(np.sum(~kept.ok & (real <= lib.manifest.max_miss))),
            "predicted_minus_real_cm": float(np.max(np.abs(every.landing_error[ok] - real[ok])) * 100),
        }
        if name == "default":
            f = lib.manifest.flight
            out["flight"] = {**f.to_dict(), "describe": f.describe()}
    return out


def flight_accuracy(
    out: Path, rates: tuple[float, ...] = FLIGHT_RATES_HZ, balls: tuple[str, ...] = FLIGHT_BALLS, seed: int = 7,
    progress: Progress = no_progress,
) -> list[dict[str, Any]]:  # fmt: skip
    """Recorded sets of real balls (``tennis``: drag; ``none``: drag-free) at each rate, end to end with
    default options: where their synthesized throws land, against ``--aim none`` and against the flight
    computed drag-free, in the same run; the fitted drag against the one the recordings were made with.
    Writes ``flight.json`` and ``flight.md`` into ``out``."""
    import tempfile
    from concurrent.futures import ThreadPoolExecutor

    check_output(out, "benchmark", (), False)
    with tempfile.TemporaryDirectory() as tmp_s:
        jobs = [(b, r, seed, Path(tmp_s) / f"{b}_{r:g}") for b in balls for r in rates]
        with ThreadPoolExecutor(max(1, min(len(jobs), usable_cores()))) as pool:  # each a chain of processes
            rows = list(progress(pool.map(_flight_set, jobs), "recorded sets", len(jobs)))

    def fill(tmp: Path) -> None:
        (tmp / "flight.json").write_text(json.dumps(rows, indent=2))
        (tmp / "flight.md").write_text(flight_markdown(rows))

    write_atomic_dir(out, fill, "benchmark")
    return rows


def flight_markdown(rows: list[dict[str, Any]]) -> str:
    """The table of :func:`flight_accuracy` for people."""
    lines = [
        "# Real balls: landing error of synthesized throws, judged by the flight the ball was recorded with",
        "",
        "Recorded sets of 45 throws (the 0.5 m grid) in 4 sessions, 1 mm marker noise, a miss per session, "
        "balls that lie where they land; `pipeline simulate --as-recording --ball BALL`, then `ingest`, "
        "`segment` and `build` with default options. 153 goals on a 0.25 m grid over the 4 x 2 m area; each "
        "synthesized release flown with the recording's own drag. Baselines in the same run: `build --aim none` "
        "(the paper's timing) and `segment --drag 0` (every flight computed drag-free, as before the flight "
        "model). Refused: by the library's own `--max-miss` (5 cm); 'within' counts refused throws that land "
        "within it in reality.",
        "",
        "| ball | rate (Hz) | drag, true (1/m) | drag, fitted (1/m) | default: mean / max (cm) | refused (within) "
        "| --aim none | drag-free flight | predicted - real, max (cm) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        f, d, a, z = r["flight"], r["default"], r["aim_none"], r["drag_free"]
        fitted = (
            f"{f['drag_per_m']:.5f} +- {f['drag_sigma_per_m']:.5f}"
            if f["source"] == "fitted"
            else f"0 ({f['source']}: {f['drag_estimate_per_m']:.5f} +- {f['drag_sigma_per_m']:.5f})"
        )

        def cell(x: dict[str, Any], refused: bool = True) -> str:
            text = f"{x['mean_cm']:.2f} / {x['max_cm']:.2f}"
            return text + (f", refused {x['refused']} ({x['refused_landing_within_max_miss']})" if refused else "")

        lines.append(
            f"| {r['ball']} | {r['rate_hz']:g} | {r['drag_true_per_m']:.5f} | {fitted} | {cell(d, False)} | "
            f"{d['refused']} ({d['refused_landing_within_max_miss']}) | {cell(a)} | {cell(z)} | "
            f"{d['predicted_minus_real_cm']:.3f} |"
        )
    return "\n".join(lines) + "\n"


def next_demonstrations(
    out: Path, grid: float = 1.0, n_new: int = 5, draws: int = 20, seed: int = 11, progress: Progress = no_progress
) -> dict[str, Any]:
    """Where to demonstrate next, judged: designed throws on a ``grid`` (m) plus ``n_new`` more, placed as
    the report proposes (:func:`pipeline.domain.proposals.next_goals`, from the library's leave-one-out), at random over
    the area (the mean of ``draws`` draws) or as a regular refinement (the finer grid's new points, evenly
    spread); each library is built with the paper's timing (``--aim none``, where the landing errors are
    centimetres) and judged by the landing error over the area on a 0.1 m grid (mean and max, cm).
    Writes ``next.json`` and ``next.md`` into ``out``."""
    scenario = ThrowScenario()
    # the same options for every library (a regular grid alone would get its own kernel and timing)
    opts = BuildOptions(frame=FrameChoice.GOAL_FACING, aim=AimChoice.NONE, kernel_neighbors=2,
                        timing=TimingChoice.LOCAL)  # fmt: skip
    base = scenario.area_grid(grid)
    test = scenario.area_grid(0.1)
    lo, hi = np.asarray(scenario.area_origin), np.asarray(scenario.area_origin) + np.asarray(scenario.area_size)
    base_lib = Library.build(designed_demonstrations(base, scenario), opts)
    folds = [synthesize_many(base_lib.without(i), base_lib.goals[i], max_miss=np.inf, allow_over_limits=True,
                             check_limits=False).landing_error[0] for i in range(len(base))]  # fmt: skip
    proposed = next_goals(base_lib, n_new, np.array(folds))  # as the report proposes, from the same folds
    finer = scenario.area_grid(grid / 2)
    new = finer[[not np.any(np.all(np.isclose(p, base), axis=1)) for p in finer]]
    regular = new[np.round(np.linspace(0, len(new) - 1, n_new)).astype(int)]
    rng = np.random.default_rng(seed)
    randoms = [lo + rng.random((n_new, 2)) * (hi - lo) for _ in range(draws)]

    def judged(extra: NDArray[np.float64]) -> tuple[float, float]:
        lib = Library.build(designed_demonstrations(np.vstack([base, extra]), scenario), opts)
        err = evaluate_library(lib, test, DEFAULT_METHOD, scenario.basket_height) * 100
        return float(np.mean(err)), float(np.max(err))

    jobs = [("proposed", proposed), ("regular", regular)] + [(f"random {k}", r) for k, r in enumerate(randoms)]
    results = {name: judged(extra) for name, extra in progress(jobs, "next demonstrations", len(jobs))}
    err0 = evaluate_library(base_lib, test, DEFAULT_METHOD, scenario.basket_height) * 100
    rand = np.array([results[f"random {k}"] for k in range(draws)])
    doc: dict[str, Any] = {
        "grid_m": grid, "n_examples": len(base), "n_new": n_new, "test_goals": len(test), "draws": draws,
        "method": DEFAULT_METHOD, "aim": "none",
        "before": {"mean_cm": float(np.mean(err0)), "max_cm": float(np.max(err0))},
        "proposed": {"goals": proposed.tolist(), "mean_cm": results["proposed"][0], "max_cm": results["proposed"][1]},
        "regular": {"goals": regular.tolist(), "mean_cm": results["regular"][0], "max_cm": results["regular"][1]},
        "random": {"mean_cm": float(rand[:, 0].mean()), "max_cm": float(rand[:, 1].mean()),
                   "mean_cm_per_draw": rand[:, 0].tolist(), "max_cm_per_draw": rand[:, 1].tolist()},
    }  # fmt: skip
    md = [
        f"# Where to demonstrate next: {n_new} throws added to the {grid:g} m grid ({len(base)} designed throws)",
        "",
        f"Landing error over the area ({len(test)} goals on a 0.1 m grid), method {DEFAULT_METHOD}, the paper's "
        "timing (`--aim none`: with the flight aim every placement lands within 1e-12 m), every library built with "
        f"the same options (kernel neighbours 2, local timing). Random: the mean of {draws} draws of {n_new} goals "
        f"uniform over the area. Regular: {n_new} of the {grid / 2:g} m grid's new points, evenly spread. Proposed: "
        "the report's next goals, from the leave-one-out of the first library.",
        "",
        "| placement | mean (cm) | max (cm) |",
        "|---|---|---|",
        f"| none (the {len(base)} throws) | {doc['before']['mean_cm']:.3f} | {doc['before']['max_cm']:.3f} |",
        f"| proposed (the report's next goals) | {doc['proposed']['mean_cm']:.3f} | {doc['proposed']['max_cm']:.3f} |",
        f"| random (mean of {draws} draws) | {doc['random']['mean_cm']:.3f} | {doc['random']['max_cm']:.3f} |",
        f"| regular refinement | {doc['regular']['mean_cm']:.3f} | {doc['regular']['max_cm']:.3f} |",
        "",
        "Proposed goals: " + ", ".join(f"({x:.2f}, {y:.2f})" for x, y in proposed),
        "",
    ]
    out = Path(out)

    def fill(tmp: Path) -> None:
        (tmp / "next.json").write_text(json.dumps(doc, indent=2) + "\n")
        (tmp / "next.md").write_text("\n".join(md))

    write_atomic_dir(out, fill, "benchmark")
    return doc


def _timed_process(
    command: list[str], env: dict[str, str] | None = None, cwd: Path | None = None
) -> tuple[float, float]:
    """Wall seconds and peak resident memory (MB) of one child process, which must succeed."""
    import subprocess
    import tempfile

    with tempfile.TemporaryFile() as err:  # a file, not a pipe: a child that writes much cannot block on it
        t0 = time.perf_counter()
        proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=err, env=env, cwd=cwd)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        if proc.returncode:
            err.seek(0)
            text = err.read().decode(errors="replace").strip()[-400:]
            raise RuntimeError(f"{' '.join(command)} failed ({proc.returncode}): {text}")
    return wall, usage.ru_maxrss / 1024


_START_FLOOR = "import numpy, click, pyarrow.parquet, mcap.writer"
"""What ``synthesize --goal`` imports of other packages (it reads Parquet and writes MCAP): the part of its
start that is not the pipeline's, timed beside it."""


def start_speed(out_json: Path, repeats: int = 5) -> list[dict[str, Any]]:
    """``pipeline synthesize LIB --goal X,Y`` against ``python -c "import numpy"`` (best of ``repeats`` each,
    alternating), and the first such run after an install against the second: in a copy of the package
    with no compiled kernels, after ``python -m pipeline.warmup`` as ``make install`` runs it (and, for
    comparison, the first run in another copy without it)."""
    import compileall
    import shutil
    import sys
    import tempfile

    compileall.compile_dir(str(Path(__file__).parent), quiet=1)  # the bytecode, as an install leaves it
    exe = sys.executable
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        lib = with_uncertainty(Library.build(simulate_grid(0.5), DEFAULT_BUILD)).save(tmp / "library")  # as `build`
        goal = ["synthesize", str(lib), "--goal", "3.1,1.25", "--force", "--out"]
        numpy_s, single_s, floor_s = [], [], []
        for k in range(repeats):
            numpy_s.append(_timed_process([exe, "-c", "import numpy"])[0])
            single_s.append(_timed_process([exe, "-m", "pipeline.cli", *goal, str(tmp / f"g{k}.mcap")])[0])
            floor_s.append(_timed_process([exe, "-c", _START_FLOOR])[0])
        runs: dict[str, list[float]] = {}
        for name, warm in (("warm", True), ("cold", False)):
            pkg = tmp / f"install_{name}"
            root = Path(__file__).resolve().parents[1]
            shutil.copytree(
                root / "pipeline", pkg / "pipeline", ignore=shutil.ignore_patterns("__pycache__", "_compiled*")
            )
            shutil.copytree(root / "schemas", pkg / "schemas")
            env = dict(os.environ, PYTHONPATH=str(pkg), PYTHONDONTWRITEBYTECODE="")
            t_warm = _timed_process([exe, "-m", "pipeline.warmup"], env, tmp)[0] if warm else 0.0
            runs[name] = [t_warm] + [
                _timed_process([exe, "-m", "pipeline.cli", *goal, str(tmp / f"{name}{k}.mcap")], env, tmp)[0]
                for k in range(2)
            ]
    t_numpy, t_single, t_floor = min(numpy_s), min(single_s), min(floor_s)
    (t_warmup, first, second), cold = runs["warm"], runs["cold"]
    entries = [
        {"name": "synthesize_goal_cli_start_s", "value": t_single, "unit": "s",
         "baseline": '`python -c "import numpy"` (best of the same number of runs, alternating)',
         "baseline_value": t_numpy, "ratio": t_single / t_numpy,
         "detail": {"runs": repeats, "target_ratio": 2.0, "libraries_import_s": t_floor,
                    "libraries_import_ratio": t_floor / t_numpy, "libraries": _START_FLOOR}},
        {"name": "synthesize_first_run_after_install_s", "value": first, "unit": "s",
         "baseline": "the second run after the same install (a copy of the package, `python -m pipeline.warmup` "
                     "as `make install` runs it)",
         "baseline_value": second, "ratio": first / second,
         "detail": {"warmup_s": t_warmup, "first_run_without_warmup_s": cold[1],
                    "second_run_without_warmup_s": cold[2], "target_ratio": 2.0}},
    ]  # fmt: skip
    merge_bench(out_json, entries)
    return entries


def loo_speed(
    out_json: Path, recorded: Path | None = None, sampled_folds: int = 8, repeats: int = 3
) -> list[dict[str, Any]]:
    """``leave_one_out`` (shared knot search and fits) against refitting every fold from scratch (the same
    rows, their largest difference in the entry): 45 designed throws, ``recorded`` demonstrations (the
    shipped throws segmented), each the best of ``repeats`` runs of both, and 561 designed throws (one run),
    whose refit is timed on ``sampled_folds`` folds and scaled to all of them."""
    from pipeline.domain import evaluation

    sets = [("designed_45", simulate_grid(0.5))]
    if recorded is not None:
        sets.append(("recorded", Demonstrations.read(recorded)))
    sets.append(("designed_561", simulate_grid(0.125)))
    entries = []
    fields = ("trajectory_rms", "hand_rms_m", "duration_error_s", "release_error_s", "landing_error_m")
    for name, demos in sets:
        lib = Library.build(demos)
        opts = BuildOptions.of(lib.manifest)
        n = len(demos)
        runs = repeats if n <= 50 else 1  # the best of a few, as timeit reports (a shared machine's speed varies)
        t_new = np.inf
        for _ in range(runs):
            t0 = time.perf_counter()
            rows = evaluation.leave_one_out(lib, demos, opts)
            t_new = min(t_new, time.perf_counter() - t0)
        folds = range(n) if n <= 50 else np.linspace(0, n - 1, sampled_folds).astype(int).tolist()
        t_ref = np.inf
        for _ in range(runs):
            t0 = time.perf_counter()
            ref = []
            for i in folds:
                fold = Library.build(demos.subset([k for k in range(n) if k != i]), opts)
                ref += evaluation._fold_rows(lib, demos, fold, i, METHODS, None)
            t_ref = min(t_ref, (time.perf_counter() - t0) * n / len(folds))
        by_key = {(r.example_id, r.method): r for r in rows}
        diff = max(
            (abs(getattr(by_key[(r.example_id, r.method)], f) - getattr(r, f)) for r in ref for f in fields
             if np.isfinite(getattr(r, f))),
            default=0.0,
        )  # fmt: skip
        entries.append({
            "name": f"leave_one_out_{name}_s", "value": t_new, "unit": "s",
            "baseline": "every fold built from scratch (Library.build of the others), the same rows"
                        + ("" if len(folds) == n else f"; timed on {len(folds)} folds and scaled to all {n}"),
            "baseline_value": t_ref, "ratio": t_ref / t_new,
            "detail": {"examples": n, "folds_refitted": len(folds), "largest_row_difference": float(diff), "runs": runs,
                       "target_s": 2.0 if n <= 50 else None},
        })  # fmt: skip
    merge_bench(out_json, entries)
    return entries


def build_scale(out_json: Path, grids: tuple[float, float] = (0.125, 0.04)) -> list[dict[str, Any]]:
    """``pipeline build`` of designed throws written by ``pipeline simulate`` on two grids (561 and 5151
    examples): wall time and peak memory of each process, against the smaller one, and against a process
    that only imports what ``build`` imports (numba loaded, as a build loads it, and scipy's spatial)."""
    import sys
    import tempfile

    exe = [sys.executable, "-m", "pipeline.cli"]
    _, imports_mb = _timed_process(
        [
            sys.executable,
            "-c",
            "import pipeline.cli, pipeline.build, pipeline.domain.synthesis, scipy.spatial; "
            "from pipeline.core import jit; jit.use_jit()",
        ]
    )
    runs = []
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        for g in grids:
            _timed_process([*exe, "simulate", "--grid", f"{g:g}", "--out", str(tmp / f"d{g:g}")])
            n = len(Demonstrations.read(tmp / f"d{g:g}").ids)
            wall, peak = _timed_process([*exe, "build", str(tmp / f"d{g:g}"), "--out", str(tmp / f"l{g:g}")])
            size = sum(f.stat().st_size for f in (tmp / f"l{g:g}").iterdir()) / 1e6
            runs.append({"examples": n, "wall_s": wall, "peak_mb": peak, "library_mb": size})
    small, large = runs
    slope = (large["peak_mb"] - small["peak_mb"]) / (large["examples"] - small["examples"])
    intercept = small["peak_mb"] - imports_mb - slope * small["examples"]
    entries = [{
        "name": f"build_{large['examples']}_examples", "value": large["wall_s"], "unit": "s",
        "baseline": f"the build of {small['examples']} examples (same run), scaled by the number of examples",
        "baseline_value": small["wall_s"] * large["examples"] / small["examples"],
        "ratio": small["wall_s"] * large["examples"] / small["examples"] / large["wall_s"],
        "detail": {"runs": runs, "imports_mb": imports_mb, "peak_mb_per_example": slope,
                   "peak_mb_beyond_imports_at_0": intercept,
                   "target": "peak under 100 MB + 0.1 MB per example (beyond the imports)"},
    }]  # fmt: skip
    merge_bench(out_json, entries)
    return entries


def scale_speed(out_json: Path, grid: float = 0.125, rate_hz: float = 500.0) -> list[dict[str, Any]]:
    """``pipeline ingest`` of an archive of one-throw recordings written by ``pipeline simulate
    --as-recording`` (``grid`` 0.125 m: 561 of them), each run a fresh process into a fresh folder: the
    local executor with one process and by default; then, on a Ray cluster started by this process (a
    local instance of 2 CPUs, as a cluster user's would be running already), the command with 1 and 2
    workers, and the command starting its own Ray instance. Files per second against the local default,
    the efficiency against one process per worker, and whether all folders are the same bytes."""
    import hashlib
    import sys
    import tempfile

    import ray

    exe = [sys.executable, "-m", "pipeline.cli"]
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        arch = tmp / "archive"
        _timed_process([*exe, "simulate", "--grid", f"{grid:g}", "--as-recording", "--throws-per-file", "1",
                        "--format", "mcap", "--rate", f"{rate_hz:g}", "--out", str(arch)])  # fmt: skip
        files = sorted(arch.glob("*.mcap"))
        archive_mb = sum(f.stat().st_size for f in files) / 1e6
        base = [*exe, "ingest", str(arch), "--map", str(arch / "topic_map.toml"), "--quiet", "--out"]
        runs: dict[str, dict[str, Any]] = {}

        def timed(name: str, extra: list[str], workers: int) -> None:
            out = tmp / f"out_{name}"
            wall, peak = _timed_process([*base, str(out), *extra])
            digest = hashlib.sha256()
            for f in sorted(p for p in out.rglob("*") if p.is_file()):
                digest.update(f.relative_to(out).as_posix().encode() + f.read_bytes())
            runs[name] = {"wall_s": wall, "files_per_s": len(files) / wall, "peak_mb": peak,
                          "workers": workers, "sha256": digest.hexdigest()}  # fmt: skip

        timed("local_1", ["--workers", "1"], 1)
        timed("local_default", [], min(len(files), _cores()))
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
        try:
            address = ray.get_runtime_context().gcs_address
            timed("ray_1", ["--executor", "ray", "--ray-address", address, "--workers", "1"], 1)
            timed("ray_2", ["--executor", "ray", "--ray-address", address, "--workers", "2"], 2)
        finally:
            ray.shutdown()
        timed("ray_own_instance_2", ["--executor", "ray", "--workers", "2"], 2)
    one = runs["local_1"]["files_per_s"]
    for r in runs.values():
        r["efficiency"] = r["files_per_s"] / (one * r["workers"])
    identical = len({r["sha256"] for r in runs.values()}) == 1
    default = runs["local_default"]
    entries = [
        {"name": f"scale_ingest_{name}_files_per_s", "value": runs[name]["files_per_s"], "unit": "files/s",
         "baseline": f"--executor local with its default workers ({default['workers']}), same archive, same run",
         "baseline_value": default["files_per_s"], "ratio": runs[name]["files_per_s"] / default["files_per_s"],
         "detail": {"recordings": len(files), "archive_mb": archive_mb, "rate_hz": rate_hz,
                    "per_recording_s_one_process": 1 / one, "runs": runs, "outputs_identical": identical,
                    "target": "ray_2 within 20 % of local_default (ratio >= 0.8)"}}
        for name in ("local_1", "ray_1", "ray_2", "ray_own_instance_2")
    ]  # fmt: skip
    merge_bench(out_json, entries)
    return entries


def _cores() -> int:
    from pipeline.io.processes import usable_cores

    return usable_cores()
