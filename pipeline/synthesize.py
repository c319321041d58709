"""``pipeline synthesize``: movements for new goals from a library, written as MCAP (or as one table).

The synthesis is :mod:`pipeline.domain.synthesis`; this stage reads goals, writes one MCAP file per
goal (topics in ``schemas/synthesized.json``) and, for a goals file, the index table of
``schemas/synthesis_index.json`` saying which file holds which goal and why a goal was refused.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from numpy.typing import NDArray

from pipeline.core.choices import Method
from pipeline.domain.library import Library
from pipeline.domain.manifest import Manifest
from pipeline.domain.synthesis import Batch, SynthesisError, SynthesizedMovement, synthesize_many
from pipeline.domain.throw_file import throw_file
from pipeline.io.artifacts import TRAJECTORY_GOAL_HEAD, is_synthesized_mcap, is_table_of, is_trajectory_goal
from pipeline.io.atomic import check_output, check_suffix, write_text_atomic
from pipeline.io.synthesized_mcap import ThrowFile, write_throw, write_throws
from pipeline.io.tables import write_atomic_dir, write_table_atomic
from pipeline.progress import Progress, no_progress

INDEX = "synthesis_index"


def write_mcap(
    movement: SynthesizedMovement, path: Path, library_name: str, start_ns: int = 0, atomic: bool = True
) -> Path:
    """Write one synthesized movement as an MCAP file (topics in ``schemas/synthesized.json``), its
    stamps (= log times) from ``start_ns`` (ns since the epoch); ``atomic=False`` inside a temporary
    folder that is swapped in whole (:class:`~pipeline.io.mcap_writer.Ros2McapWriter`).

    For a joint-space library the hand topics are forward kinematics of the synthesized joints, which
    are written too: ``/synthesized/joint_states`` and the same points as one
    ``trajectory_msgs/JointTrajectory`` a controller takes, with the arm's link transforms on ``/tf``
    and its URDF as an attachment and on ``/robot_description``. Cartesian files carry the hand on
    ``/tf``. The basket, the release, the hand path and the predicted flight are ``/markers``.
    """
    return write_throw(throw_file(movement, library_name, start_ns), path, atomic)


DEFAULT_TRAJECTORY_RATE_HZ = 100.0
"""Points per second of the trajectory handed to a controller: ``joint_trajectory_controller`` interpolates
between points (quintic with positions, velocities and accelerations), so 100 Hz follows a throw to well
under a microradian while its FollowJointTrajectory goal stays near 40 KB, a third of what one shell
argument may hold (``ros2 action send_goal ... "$(cat FILE.yaml)"``; Linux: 128 KiB)."""


def trajectory_points(
    movement: SynthesizedMovement, rate_hz: float = DEFAULT_TRAJECTORY_RATE_HZ
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Times ``(k,)`` (s from the start, 0 and T included) and joints ``q, qd, qdd (k, J)`` of the
    trajectory a controller is sent, at ``rate_hz`` (a joint-space movement)."""
    lib = movement.library
    if not lib.manifest.space.is_joint:
        raise SynthesisError(f"{lib.manifest.source_name}: a controller trajectory needs a joint-space library")
    if not (np.isfinite(rate_hz) and 1.0 <= rate_hz <= lib.manifest.sample_rate_hz * 4):
        raise SynthesisError(
            f"trajectory rate must be 1 to {lib.manifest.sample_rate_hz * 4:g} Hz (4x the library's), got {rate_hz}"
        )
    t = np.unique(np.concatenate([[0.0], movement.sample_times(rate_hz), [movement.duration]]))
    t = t[np.concatenate([[True], np.diff(t) > 1e-6])]  # no two points within a microsecond
    q, qd = movement.state(t)
    return t, q, qd, movement.acceleration(t)


def interpolation_error(movement: SynthesizedMovement, rate_hz: float = DEFAULT_TRAJECTORY_RATE_HZ) -> float:
    """Largest joint error (rad) of the quintic interpolation a controller makes between the points of
    :func:`trajectory_points` (positions, velocities, accelerations), against the movement itself, on a
    grid 20x finer."""
    from scipy.interpolate import BPoly

    t, q, qd, qdd = trajectory_points(movement, rate_hz)
    fine = np.linspace(0.0, movement.duration, max(2, 20 * len(t)))
    exact, _ = movement.state(fine)
    err = 0.0
    for j in range(q.shape[1]):
        poly = BPoly.from_derivatives(t, np.column_stack([q[:, j], qd[:, j], qdd[:, j]]))
        err = max(err, float(np.max(np.abs(poly(fine) - exact[:, j]))))
    return err


def joint_trajectory(movement: SynthesizedMovement, rate_hz: float = DEFAULT_TRAJECTORY_RATE_HZ) -> Any:
    """The ``trajectory_msgs/msg/JointTrajectory`` a controller takes (a rosbags message object of the
    ROS 2 definitions): the points of :func:`trajectory_points`, ``header.stamp`` zero (start on receipt)."""
    from pipeline.io import mcap_writer

    t, q, qd, qdd = trajectory_points(movement, rate_hz)
    names = list(movement.library.manifest.space.arm().joint_names)
    return mcap_writer.joint_trajectory(0, names, np.round(t * 1e9).astype(np.int64), q, qd, qdd)


MAX_GOAL_BYTES = 64_000
"""The automatic trajectory rate keeps a FollowJointTrajectory goal under this (half of Linux's 128 KiB
limit for one argument)."""


def trajectory_yaml(movement: SynthesizedMovement, rate_hz: float | None = None) -> str:
    """A ``control_msgs/action/FollowJointTrajectory`` goal as ``ros2 action send_goal`` reads it: the
    points of :func:`trajectory_points` (positions, velocities, accelerations, time_from_start; 9
    significant digits, a nanoradian), ``header.stamp`` zero (start on receipt), the interpolation error
    a controller makes between them in the head. ``rate_hz`` None: :data:`DEFAULT_TRAJECTORY_RATE_HZ`,
    halved while the goal would exceed :data:`MAX_GOAL_BYTES` (a long movement)."""
    if rate_hz is None:
        rate = DEFAULT_TRAJECTORY_RATE_HZ
        text = _trajectory_yaml(movement, rate)
        while len(text) > MAX_GOAL_BYTES and rate > 5.0:
            rate /= 2
            text = _trajectory_yaml(movement, rate)
        return text
    return _trajectory_yaml(movement, rate_hz)


def _trajectory_yaml(movement: SynthesizedMovement, rate_hz: float) -> str:
    import yaml

    t, q, qd, qdd = trajectory_points(movement, rate_hz)
    ns = np.round(t * 1e9).astype(np.int64)

    def row(a: NDArray[np.float64]) -> list[float]:
        return [float(f"{v:.9g}") for v in a]

    points = [
        {
            "positions": row(q[k]),
            "velocities": row(qd[k]),
            "accelerations": row(qdd[k]),
            "time_from_start": {"sec": int(ns[k] // 1_000_000_000), "nanosec": int(ns[k] % 1_000_000_000)},
        }
        for k in range(len(t))
    ]
    names = list(movement.library.manifest.space.arm().joint_names)
    header = {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""}
    doc = {"trajectory": {"header": header, "joint_names": names, "points": points}}
    err = interpolation_error(movement, rate_hz)
    head = (
        f"{TRAJECTORY_GOAL_HEAD} for {movement.describe()}\n"
        f"# {len(t)} points at {rate_hz:g} Hz; a controller's quintic interpolation between them is within "
        f"{err:.2g} rad of the synthesized movement; stamp 0: start on receipt\n"
        f"# release (open the gripper) at {movement.release_time} s from the start\n"
        "# ros2 action send_goal /joint_trajectory_controller/follow_joint_trajectory "
        'control_msgs/action/FollowJointTrajectory "$(cat FILE.yaml)"\n'
    )
    return head + yaml.safe_dump(doc, default_flow_style=None, sort_keys=False, width=200)


def write_trajectory_goal(
    movement: SynthesizedMovement,
    path: Path,
    rate_hz: float | None = None,
    overwrite: bool = False,
) -> Path:
    """Write :func:`trajectory_yaml` to ``path`` (``.yaml``), atomically, under the output policy of
    ``--trajectory-out``: a new path or this tool's earlier goal file, unless ``overwrite``."""
    path = Path(path).expanduser()
    check_suffix(path, (".yaml", ".yml"), "a FollowJointTrajectory goal (YAML)")
    check_output(path, "trajectory goal", (), overwrite, is_trajectory_goal)
    write_text_atomic(path, trajectory_yaml(movement, rate_hz))
    return path


def write_movement_mcap(movement: SynthesizedMovement, path: Path, overwrite: bool = False, start_ns: int = 0) -> Path:
    """Write ``movement`` as the MCAP file ``synthesize --out`` writes (``schemas/synthesized.json``),
    atomically, under the output policy of ``--out``: a new path or this tool's earlier MCAP, unless
    ``overwrite``; stamps (= log times) from ``start_ns``."""
    path = Path(path).expanduser()
    check_suffix(path, (".mcap",), "an MCAP file")
    check_output(path, "synthesized MCAP", (), overwrite, is_synthesized_mcap)
    return write_mcap(movement, path, movement.library.manifest.source_name, start_ns)


def parse_goal(text: str, dims: int) -> NDArray[np.float64]:
    """``"3.1,1.25"`` -> array; the number of values must match the library's goal dimensions."""
    try:
        values = np.array([float(v) for v in text.split(",")])
    except ValueError as exc:
        raise SynthesisError(f"goal '{text}' is not a comma-separated list of numbers") from exc
    if values.size != dims:
        raise SynthesisError(f"goal '{text}' has {values.size} values, the library's goals have {dims}")
    if not np.all(np.isfinite(values)):
        raise SynthesisError(f"goal '{text}': coordinates must be finite numbers")
    return values


@dataclass(frozen=True)
class GoalsFile:
    """The goals of a text file: ``goals (g, m)`` (NaN rows where a line is not a goal), the ``lines``
    they are on, and ``errors`` (``""`` for a good line)."""

    goals: NDArray[np.float64]
    lines: tuple[int, ...]
    errors: tuple[str, ...]


MAX_GOALS = 2_000_000
CHUNK = 20_000
MAX_WORKERS = 4
"""Processes writing MCAP files for ``--goals`` at most (the writing is bound by ``mcap``'s Python)."""
FILES_PER_HELPER = 32
"""Each process beyond the first for at least this many goals (a helper's start is about 0.5 s of a core)."""
HELPER_JOB = 4
"""Files per job handed to a helper (each job is pickled to it: a few hundred kB)."""
"""Goals synthesized at a time by :func:`run_many` (bounds memory to some hundred MB)."""


GOAL_LINE_BYTES = 100
"""The longest a goals file's line may be on average (a goal, a comment)."""


def read_goals(path: Path, dims: int) -> GoalsFile:
    """Goals from a CSV/whitespace text file, one goal per line (``#`` comments and a header line allowed);
    a line that is not a goal is kept as an error, so that every other goal can still be synthesized."""
    try:
        with open(path, "rb") as f:  # bounded: a goal is a short line, MAX_GOALS of them at most
            data = f.read(MAX_GOALS * GOAL_LINE_BYTES + 1)
        if len(data) > MAX_GOALS * GOAL_LINE_BYTES or data.count(b"\n") > 2 * MAX_GOALS:
            raise SynthesisError(f"{path}: more than {MAX_GOALS} goals could fill it; split the file")
        text = data.decode("utf-8-sig")  # a byte-order mark is no part of the first goal
    except OSError as exc:
        raise SynthesisError(f"{path}: cannot read goals ({exc.strerror})") from exc
    except UnicodeDecodeError:
        raise SynthesisError(f"{path}: not UTF-8 text") from None
    rows: list[list[float]] = []
    lines: list[int] = []
    errors: list[str] = []
    for no, line in enumerate(text.splitlines(), 1):
        body = line.split("#", 1)[0].strip()
        if not body:
            continue
        parts = body.replace(",", " ").split()
        try:
            row = [float(p) for p in parts]
        except ValueError:
            if not rows and no == 1:
                continue  # a header line
            rows.append([np.nan] * dims)
            lines.append(no)
            errors.append(f"{path}:{no}: not a list of numbers")
            continue
        ok = len(row) == dims and all(np.isfinite(row))
        rows.append(row if ok else [np.nan] * dims)
        lines.append(no)
        errors.append("" if ok else f"{path}:{no}: {len(row)} finite values expected {dims}" if len(row) != dims
                      else f"{path}:{no}: coordinates must be finite numbers")  # fmt: skip
        if len(rows) > MAX_GOALS:
            raise SynthesisError(f"{path}: more than {MAX_GOALS} goals")
    if not rows:
        raise SynthesisError(f"{path}: no goals in the file")
    return GoalsFile(np.array(rows, dtype=np.float64).reshape(-1, dims), tuple(lines), tuple(errors))


@dataclass(frozen=True)
class BatchResult:
    """What a goals file gave: how many goals, the index table, the refused or invalid lines, MCAPs written."""

    n_goals: int
    index: pa.Table
    refused: tuple[str, ...]
    written: int

    def refusal_counts(self) -> dict[str, int]:
        """Goals per refusal code (``schemas/synthesis_index.json`` column ``refusal``), most first."""
        from collections import Counter

        return dict(Counter(c for c in self.index.column("refusal").to_pylist() if c is not None).most_common())


def index_table(
    batch: Batch, goals: GoalsFile, files: list[str | None], library_path: Path
) -> tuple[pa.Table, tuple[str, ...]]:
    """The flat table of ``schemas/synthesis_index.json`` and a line per refused or invalid goal."""
    table = batch.arrow(files, list(goals.lines), list(goals.errors), str(library_path))
    status, reasons = table.column("status").to_pylist(), table.column("reason").to_pylist()
    refused = tuple(f"line {ln}: {r}" if st == "refused" else r
                    for ln, r, st in zip(goals.lines, reasons, status, strict=True) if st != "ok")  # fmt: skip
    return table, refused


def index_csv(table: pa.Table) -> str:
    """``index.parquet`` as CSV: the same flat columns, nulls empty."""
    import pyarrow.csv as pcsv

    sink = pa.BufferOutputStream()
    pcsv.write_csv(table, sink, pcsv.WriteOptions(quoting_style="needed"))
    return sink.getvalue().to_pybytes().decode("utf-8")


def parse_start_time(text: str) -> int:
    """``--start-time``: ``now``, or seconds since the epoch (``0``: stamps from zero) -> ns."""
    import decimal
    import time

    if text.strip().lower() == "now":
        return time.time_ns()
    try:
        value = decimal.Decimal(text.strip())  # exact: a float has no nanoseconds left at 1.7e9 s
    except decimal.InvalidOperation:
        raise SynthesisError(f"start time '{text}' is neither 'now' nor seconds since the epoch") from None
    if not (value.is_finite() and 0 <= value < 4_000_000_000):
        raise SynthesisError(f"start time {text} s is not between 0 and 4e9 s since the epoch")
    return int(value * 1_000_000_000)


@dataclass(frozen=True)
class SynthesisOptions:
    """How ``synthesize`` serves goals: the options of the CLI, as one value.

    Attributes
    ----------
    method : Method or None
        Regression method; None: the library's.
    max_miss : float or None
        Refuse a throw predicted to land farther than this from its goal, m; None: the library's.
    allow_over_limits : bool
        Joint-space libraries: write a movement over a joint limit (flagged) instead of refusing it.
    start_ns : int
        Stamps (= log times) of the MCAP start here, ns since the epoch.
    force : bool
        Replace outputs that are not this tool's earlier outputs of the same kind.
    """

    method: Method | None = None
    max_miss: float | None = None
    allow_over_limits: bool = False
    start_ns: int = 0
    force: bool = False

    def __post_init__(self) -> None:
        if self.method is not None:
            if self.method not in tuple(Method):
                raise SynthesisError(f"unknown method '{self.method}'; choose one of {', '.join(Method)}")
            object.__setattr__(self, "method", Method(self.method))


def run_one(
    library_path: Path,
    goal: NDArray[np.float64],
    out: Path,
    options: SynthesisOptions = SynthesisOptions(),
    trajectory_out: Path | None = None,
    library: Library | None = None,
    trajectory_rate_hz: float | None = None,
) -> SynthesizedMovement:
    """Synthesize one goal and write it to ``out`` (an error if the goal is refused), and with
    ``trajectory_out`` the joints as a FollowJointTrajectory goal (YAML). ``library``: the library of
    ``library_path`` already loaded (else it is loaded here)."""
    check_suffix(out, (".mcap",), "an MCAP file")
    check_output(out, "synthesized MCAP", [library_path], options.force, is_synthesized_mcap)
    if trajectory_out is not None:
        check_suffix(trajectory_out, (".yaml", ".yml"), "a FollowJointTrajectory goal (YAML)")
        check_output(trajectory_out, "trajectory goal", [library_path], options.force, is_trajectory_goal)
    library = library if library is not None else Library.load(library_path)
    if trajectory_out is not None and not library.manifest.space.is_joint:
        raise SynthesisError(f"{library_path}: --trajectory-out needs a joint-space library (retarget, or a robot log)")
    batch = synthesize_many(library, goal[None], options.method, options.max_miss, options.allow_over_limits)
    movement = batch.movement(0)
    write_mcap(movement, out, str(library_path), options.start_ns)
    if trajectory_out is not None:
        write_text_atomic(trajectory_out, trajectory_yaml(movement, trajectory_rate_hz))
    return movement


RAY_CHUNK = 256
"""Goals per task on a Ray cluster."""


@dataclass(frozen=True)
class _ChunkShared:
    library: Library
    library_path: str
    options: SynthesisOptions
    write: bool


def synthesize_chunk(
    job: tuple[int, GoalsFile], shared: _ChunkShared
) -> tuple[pa.Table, tuple[str, ...], list[tuple[str, bytes]]]:
    """One task: the goals of ``job = (first index, goals)``, their index rows, refusals and MCAP files
    (name and bytes: a worker of a cluster need not see the output folder)."""
    import tempfile

    lo, sub = job
    o = shared.options
    batch = synthesize_many(shared.library, sub.goals, o.method, o.max_miss, o.allow_over_limits)
    files: list[str | None] = [None] * len(batch)
    blobs: list[tuple[str, bytes]] = []
    if shared.write:
        with tempfile.TemporaryDirectory() as scratch:
            for k in np.flatnonzero(batch.ok):
                files[k] = name = f"throw_{lo + k:05d}.mcap"
                path = Path(scratch) / name
                write_throw(throw_file(batch.movement(int(k)), shared.library_path, o.start_ns), path, atomic=False)
                blobs.append((name, path.read_bytes()))
    table, bad = index_table(batch, sub, files, Path(shared.library_path))
    return table, bad, blobs


def run_many(
    library_path: Path,
    goals_path: Path,
    out: Path | None,
    options: SynthesisOptions = SynthesisOptions(),
    table_out: Path | None = None,
    progress: Progress = no_progress,
    workers: int | None = 1,
    library: Library | None = None,
    executor: str = "local",
    ray_address: str | None = None,
) -> BatchResult:
    """Synthesize every goal of a goals file: one MCAP per good goal plus ``index.parquet`` and ``index.csv``
    in folder ``out`` (written whole, then swapped in), and/or only the index table at ``table_out``.

    ``workers`` processes write the MCAP files, this one included; ``None``: one per core, each further
    one for at least ``FILES_PER_HELPER`` goals (as the CLI does; the helpers are spawned, so a script
    calling this needs the ``if __name__ == "__main__":`` guard). The files are the same bytes however
    many processes write them. ``library``: the library of ``library_path`` already loaded (else it is
    loaded while the helpers start). ``executor="ray"``: one task per ``RAY_CHUNK`` goals on a Ray cluster
    (``ray_address``, else a local instance), the library put in its object store once; the same files
    and index."""
    from pipeline.io.executor import TaskFailure, make_executor  # here: a one-goal call starts no processes
    from pipeline.io.processes import Helpers, usable_cores

    force, method, start_ns = options.force, options.method, options.start_ns
    if out is not None:
        check_output(out, "synthesized", [library_path, goals_path], force)
    if table_out is not None:
        check_suffix(table_out, (".parquet",), "a Parquet table")
        check_output(table_out, "synthesis index", [library_path, goals_path], force, is_table_of(INDEX))
    goal_names = (
        library.manifest if library is not None else Manifest.read(Path(library_path) / "manifest.json")
    ).goal_names
    goals = read_goals(goals_path, len(goal_names))
    n = len(goals.goals)
    asked = workers
    if workers is None:
        workers = min(usable_cores(), MAX_WORKERS, 1 + n // FILES_PER_HELPER)
    workers = min(workers, 1 + -(-n // HELPER_JOB))  # no helper without a job to take
    parts: list[pa.Table] = []
    refused: list[str] = []
    written = 0

    def ray_chunks(tmp: Path | None) -> None:
        nonlocal written
        lib = library if library is not None else Library.load(library_path)
        jobs = [(lo, GoalsFile(goals.goals[lo : lo + RAY_CHUNK], goals.lines[lo : lo + RAY_CHUNK],
                               goals.errors[lo : lo + RAY_CHUNK])) for lo in range(0, n, RAY_CHUNK)]  # fmt: skip
        results: dict[int, tuple[pa.Table, tuple[str, ...]]] = {}
        with make_executor("ray", asked, ray_address) as runner:
            shared = _ChunkShared(lib, str(library_path), options, tmp is not None)
            for i, result in progress(runner.run(synthesize_chunk, jobs, shared), "synthesize", len(jobs)):
                if isinstance(result, TaskFailure):
                    raise SynthesisError(f"{goals_path}: goals from line {goals.lines[jobs[i][0]]}: {result.reason}")
                table, bad, blobs = result
                for name, data in blobs:
                    (tmp / name).write_bytes(data)
                written += len(blobs)
                results[i] = (table, bad)
        for i in sorted(results):
            parts.append(results[i][0])
            refused.extend(results[i][1])

    def chunks(tmp: Path | None, helpers: Helpers) -> None:
        nonlocal written
        if executor != "local":
            ray_chunks(tmp)
            return
        lib = library if library is not None else Library.load(library_path)
        ticks = iter(progress(range(n), "synthesize", n))
        for lo in range(0, n, CHUNK):  # bounded memory: the movements of one chunk at a time
            sub = GoalsFile(goals.goals[lo : lo + CHUNK], goals.lines[lo : lo + CHUNK], goals.errors[lo : lo + CHUNK])
            batch = synthesize_many(lib, sub.goals, method, options.max_miss, options.allow_over_limits)
            files: list[str | None] = [None] * len(batch)
            jobs: list[tuple[ThrowFile, Path]] = []
            for k in range(len(batch)):
                if tmp is not None and batch.ok[k]:
                    files[k] = name = f"throw_{lo + k:05d}.mcap"
                    jobs.append((throw_file(batch.movement(k), str(library_path), start_ns), tmp / name))
                    written += 1
                if len(jobs) == HELPER_JOB or (k == len(batch) - 1 and jobs):
                    if not helpers.offer(write_throws, jobs):
                        write_throws(jobs)
                    jobs = []
                next(ticks, None)
            table, bad = index_table(batch, sub, files, library_path)
            parts.append(table)
            refused.extend(bad)

    if out is not None:

        def fill(tmp: Path) -> None:
            # the helpers start at once (they import the MCAP writer only) while this process loads the
            # library; every file is written (or the helpers stopped) before the folder is swapped in
            with Helpers(workers - 1 if executor == "local" else 0, ("pipeline.io.synthesized_mcap",)) as helpers:
                chunks(tmp, helpers)
            table = pa.concat_tables(parts)
            write_table_atomic(table, tmp / "index.parquet", INDEX, "index")
            (tmp / "index.csv").write_text(index_csv(table))

        write_atomic_dir(out, fill, "synthesized")
    else:
        chunks(None, Helpers(0))
    table = pa.concat_tables(parts)
    if table_out is not None:
        write_table_atomic(table, table_out, INDEX, "index")
    return BatchResult(len(goals.goals), table, tuple(refused), written)
