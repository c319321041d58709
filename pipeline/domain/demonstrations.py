"""The demonstrations set: example movements with their goals, as defined in ``schemas/demonstrations.json``.

Written by ``pipeline simulate`` (and by segmentation of recordings); read by ``pipeline build``.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple, TypeVar

import numpy as np
import pyarrow as pa
from numpy.typing import NDArray

from pipeline.domain.flight import BallFlight
from pipeline.domain.space import CARTESIAN, MovementSpace, SpaceError
from pipeline.domain.summary import goal_spans, html_summary, line_summary, span
from pipeline.io.atomic import check_output
from pipeline.io.card import source_entry
from pipeline.io.tables import (
    DatasetError,
    decode_metadata,
    list_offsets,
    make_table,
    numbers,
    read_dataset,
    write_dataset,
)

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["Demonstrations", "RecordedTimes"]

SCHEMA = "demonstrations"
T = TypeVar("T")


class RecordedTimes(NamedTuple):
    """Where each example of a segmented set sits in its recording: one entry per example, in order."""

    recording_id: list[str]
    start_unix_s: list[float]
    release_unix_s: list[float]
    end_unix_s: list[float]
    method: list[str]
    """The release method of segmentation."""


@dataclass
class Demonstrations:
    """``n`` example movements.

    Attributes:
        ids, sources, outcomes: ``n`` strings each.
        goals: ``(n, m)`` goal vectors.
        durations: ``(n,)`` T_i, s.
        release_times: ``(n,)`` t_r, s (NaN where there is none).
        miss_distances: ``(n,)`` m (NaN where unknown).
        times: ``n`` arrays ``(n_i,)`` of sample times, s.
        positions: ``n`` arrays ``(n_i, D)``.
        velocities: ``n`` arrays ``(n_i, D)`` per second, or ``None``.
        goal_names, goal_units, position_names, position_units: dimension names and units.
        space: :class:`~pipeline.domain.space.MovementSpace`: Cartesian, or the joints of its robot.
        goal_height: height of the basket opening, m, or ``None``.
        base_xy: the thrower's base (x, y), m, or ``None``.
        flight: the ball's flight model (:class:`~pipeline.domain.flight.BallFlight`): fitted to the
            tracked ball by segmentation, or the simulator's.
    """

    ids: list[str]
    sources: list[str]
    goals: NDArray[np.float64]
    durations: NDArray[np.float64]
    release_times: NDArray[np.float64]
    outcomes: list[str]
    miss_distances: NDArray[np.float64]
    times: list[NDArray[np.float64]]
    positions: list[NDArray[np.float64]]
    velocities: list[NDArray[np.float64]] | None
    goal_names: list[str]
    goal_units: list[str]
    position_names: list[str] = field(default_factory=lambda: ["x", "y", "z"])
    position_units: list[str] = field(default_factory=lambda: ["m", "m", "m"])
    space: MovementSpace = CARTESIAN
    goal_height: float | None = None
    base_xy: tuple[float, float] | None = None
    flight: BallFlight = field(default_factory=BallFlight)

    def __len__(self) -> int:
        return len(self.ids)

    def _summary(self) -> dict[str, str]:
        n_samples = sum(len(t) for t in self.times)
        goals = goal_spans(self.goal_names, self.goal_units, self.goals)
        outcomes = ", ".join(f"{n} {o}" for o, n in Counter(self.outcomes).most_common(4))
        return {
            "samples": str(n_samples),
            "space": ", ".join(self.position_names[:8]) + (", ..." if len(self.position_names) > 8 else ""),
            "goals": goals,
            "durations": span(self.durations, "s"),
            "outcomes": outcomes,
            "flight": self.flight.describe(),
        }

    def __repr__(self) -> str:
        return line_summary("Demonstrations", f"of {len(self)} examples", self._summary())

    def _repr_html_(self) -> str:
        return html_summary("Demonstrations", f"of {len(self)} examples", self._summary())

    def to_pandas(self) -> pd.DataFrame:
        """One row per example: id, source, goal (one column per dimension), duration (s), release time
        (s from the movement's start), outcome, miss distance (m) and samples."""
        import pandas as pd

        cols: dict[str, object] = {"example_id": self.ids, "source": self.sources}
        for k, name in enumerate(self.goal_names):
            cols[f"goal_{name}"] = self.goals[:, k]
        cols |= {"duration_s": self.durations, "release_time_s": self.release_times, "outcome": self.outcomes,
                 "miss_distance_m": self.miss_distances, "samples": [len(t) for t in self.times]}  # fmt: skip
        return pd.DataFrame(cols)

    def subset(self, keep: list[int]) -> Demonstrations:
        """The examples at indices ``keep``, in that order (metadata unchanged)."""
        idx = np.asarray(keep, dtype=np.int64)
        if idx.size and (idx.min() < -len(self) or idx.max() >= len(self)):
            raise DatasetError(f"subset: indices must lie in [{-len(self)}, {len(self)}), got {keep}")

        def pick(xs: list[T]) -> list[T]:
            return [xs[k] for k in keep]

        return replace(
            self,
            ids=pick(self.ids),
            sources=pick(self.sources),
            goals=self.goals[idx],
            durations=self.durations[idx],
            release_times=self.release_times[idx],
            outcomes=pick(self.outcomes),
            miss_distances=self.miss_distances[idx],
            times=pick(self.times),
            positions=pick(self.positions),
            velocities=None if self.velocities is None else pick(self.velocities),
        )

    def validate(self, where: str | Path = "demonstrations") -> None:
        """Consistency checks with messages naming the offending example."""
        n = len(self.ids)
        if n == 0:
            raise DatasetError(f"{where}: no examples")
        if len(set(self.ids)) != n:
            dup = next(i for i in self.ids if self.ids.count(i) > 1)
            raise DatasetError(f"{where}: example id '{dup}' appears more than once")
        if self.goals.shape != (n, len(self.goal_names)):
            raise DatasetError(
                f"{where}: goals have shape {self.goals.shape}, expected ({n}, {len(self.goal_names)}) "
                f"for goal dimensions {self.goal_names}"
            )
        dim = len(self.position_names)
        for i, eid in enumerate(self.ids):
            t, p = self.times[i], self.positions[i]
            if p.shape != (len(t), dim):
                raise DatasetError(f"{where}: example '{eid}' has positions {p.shape}, expected ({len(t)}, {dim})")
            if len(t) < 2 or np.any(np.diff(t) <= 0):
                raise DatasetError(f"{where}: example '{eid}' needs at least 2 samples with increasing times")
            if not (self.durations[i] > 0 and t[-1] <= self.durations[i] + 1e-9 and t[0] >= -1e-9):
                raise DatasetError(
                    f"{where}: example '{eid}' has samples in [{t[0]}, {t[-1]}] s outside its duration "
                    f"{self.durations[i]} s"
                )
            if not np.all(np.isfinite(p)):
                raise DatasetError(f"{where}: example '{eid}' has non-finite positions")

    def release_states(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Hand position and velocity ``(n, 3)`` at each example's release, interpolated between its
        samples (the velocity by central differences where the set has none); NaN without a release or
        in joint space, where the hand is not among the positions."""
        n = len(self)
        p, v = np.full((n, 3), np.nan), np.full((n, 3), np.nan)
        if self.space.is_joint or len(self.position_names) != 3:
            return p, v
        for k, (t, x) in enumerate(zip(self.times, self.positions, strict=True)):
            tr = self.release_times[k]
            if not np.isfinite(tr) or len(t) < 2:
                continue
            vel = self.velocities[k] if self.velocities is not None else np.gradient(x, t, axis=0)
            p[k] = [np.interp(tr, t, x[:, d]) for d in range(3)]
            v[k] = [np.interp(tr, t, vel[:, d]) for d in range(3)]
        return p, v

    def throws_table(self, recorded: RecordedTimes | None = None) -> pa.Table:
        """The flat table of ``schemas/throws.json``: one row per example, with the recording's Unix times
        and segmentation method where ``recorded`` gives them."""
        from pipeline.io.tables import nan_as_null

        n = len(self)
        p, v = self.release_states()
        rel = self.release_times
        cols: dict[str, Any] = {
            "recording_id": list(recorded.recording_id) if recorded else [None] * n,
            "example_id": self.ids,
            "source": self.sources,
            "segmentation": list(recorded.method) if recorded else ["designed"] * n,
            **{
                f"{k}_unix_s": nan_as_null(
                    np.asarray(getattr(recorded, f"{k}_unix_s")) if recorded else np.full(n, np.nan)
                )
                for k in ("start", "release", "end")
            },
            "start_time_s": np.zeros(n),
            "release_time_s": nan_as_null(rel),
            "end_time_s": self.durations,
            "duration_s": self.durations,
        }
        for k, axis in enumerate("xyz"):
            cols[f"release_{axis}_m"] = nan_as_null(p[:, k])
        for k, axis in enumerate("xyz"):
            cols[f"release_v{axis}_m_s"] = nan_as_null(v[:, k])
        cols["release_speed_m_s"] = nan_as_null(np.linalg.norm(v, axis=1))
        for k, name in enumerate(self.goal_names):
            cols[f"goal_{name}"] = self.goals[:, k]
        cols["outcome"] = self.outcomes
        cols["miss_distance_m"] = nan_as_null(self.miss_distances)
        return make_table("throws", "throws", cols, {"goal_names": self.goal_names, "goal_units": self.goal_units})

    def write(
        self,
        out: Path,
        extra: dict[str, str] | None = None,
        also: dict[str, dict[str, pa.Table]] | None = None,
        overwrite: bool = False,
        recorded: RecordedTimes | None = None,
        sources: list[Path] | None = None,
        options: dict[str, Any] | None = None,
    ) -> Path:
        """Write the two Parquet tables, the flat ``throws.parquet`` (with ``recorded``'s times and
        methods) (and ``extra`` text files, and tables of other schemas ``also``) into folder ``out``,
        atomically. As ``--out`` does: ``out`` must be new, empty, or an earlier demonstrations folder of
        this tool; anything else (a user's folder or file, a library) is refused unless ``overwrite``
        (``--force``). ``sources`` (hashed) and ``options`` go into the folder's ``dataset.json``."""
        out = Path(out).expanduser()
        check_output(out, SCHEMA, (), overwrite)
        self.validate(out)
        meta: dict[str, object] = {
            "goal_names": self.goal_names,
            "goal_units": self.goal_units,
            "position_names": self.position_names,
            "position_units": self.position_units,
            "space": self.space.kind,
        }
        if self.goal_height is not None:
            meta["goal_height_m"] = self.goal_height
        if self.base_xy is not None:
            meta["base_xy"] = list(self.base_xy)
        if self.space.robot is not None:
            meta["robot"] = self.space.robot.to_dict()
        meta["ball_flight"] = self.flight.to_dict()

        def nan_to_none(a: NDArray[np.float64]) -> list[float | None]:
            return [None if np.isnan(v) else float(v) for v in a]

        examples = make_table(
            SCHEMA,
            "examples",
            {
                "example_id": self.ids,
                "source": self.sources,
                "goal": self.goals.tolist(),
                "duration_s": self.durations.tolist(),
                "release_time_s": nan_to_none(self.release_times),
                "outcome": self.outcomes,
                "miss_distance_m": nan_to_none(self.miss_distances),
            },
            meta,
        )
        counts = [len(t) for t in self.times]
        dim = len(self.position_names)
        pos = pa.FixedSizeListArray.from_arrays(np.concatenate(self.positions).ravel(), dim).cast(
            pa.list_(pa.float64())
        )
        if self.velocities is not None:
            vel = pa.FixedSizeListArray.from_arrays(np.concatenate(self.velocities).ravel(), dim).cast(
                pa.list_(pa.float64())
            )
        else:
            vel = pa.nulls(sum(counts), pa.list_(pa.float64()))
        samples = make_table(
            SCHEMA,
            "samples",
            {
                "example_id": np.repeat(np.array(self.ids, dtype=object), counts).tolist(),
                "t_s": np.concatenate(self.times),
                "position": pos,
                "velocity": vel,
            },
        )
        also = {**(also or {}), "throws": {"throws": self.throws_table(recorded)}}
        card = [source_entry(p) for p in sources] if sources is not None else None
        return write_dataset(out, SCHEMA, {"examples": examples, "samples": samples}, extra, also, card, options)

    def save(self, out: Path, overwrite: bool = False) -> Path:
        """:meth:`write`, named as :meth:`Library.save` is."""
        return self.write(out, overwrite=overwrite)

    @staticmethod
    def load(path: Path) -> Demonstrations:
        """:meth:`read`, named as :meth:`Library.load` is."""
        return Demonstrations.read(path)

    @staticmethod
    def read(path: Path) -> Demonstrations:
        """Read and validate a demonstrations folder."""
        tabs = read_dataset(path, SCHEMA)
        ex, sm = tabs["examples"], tabs["samples"]
        meta = decode_metadata(ex)
        ids = [str(i) for i in ex.column("example_id").to_pylist()]
        repeated = next((i for i, k in Counter(ids).items() if k > 1), None)
        if repeated is not None:  # before the samples are matched to them (as validate() says it)
            raise DatasetError(f"{Path(path) / 'examples.parquet'}: example id '{repeated}' appears more than once")
        goal_names = list(meta["goal_names"])
        position_names = list(meta["position_names"])
        dim = len(position_names)
        goals = _list_column(ex.column("goal"), len(goal_names), Path(path) / "examples.parquet", "goal")
        # numbers() copies (writable, not a view of the table); ChunkedArray.to_numpy would import pandas
        t = numbers(sm.column("t_s")).astype(np.float64, copy=False)
        pos = _list_column(sm.column("position"), dim, Path(path) / "samples.parquet", "position")
        vcol = sm.column("velocity")
        has_vel = vcol.null_count == 0 and len(vcol) > 0
        vel = _list_column(vcol, dim, Path(path) / "samples.parquet", "velocity") if has_vel else None
        if vcol.null_count not in (0, len(vcol)):
            raise DatasetError(f"{Path(path) / 'samples.parquet'}: velocity is given for some samples but not all")
        owner = _owners(sm.column("example_id"), ex.column("example_id"), Path(path) / "samples.parquet")
        del tabs, sm, vcol
        if np.any(np.diff(owner) < 0):  # each example's samples in file order, as one run
            order = np.argsort(owner, kind="stable")
            owner, t, pos = owner[order], t[order], pos[order]
            vel = None if vel is None else vel[order]
        pa.default_memory_pool().release_unused()  # the tables' buffers: what was read is in numpy now
        bounds = np.searchsorted(owner, np.arange(len(ids) + 1))
        times, positions, velocities = [], [], []
        for k, eid in enumerate(ids):
            if bounds[k] == bounds[k + 1]:
                raise DatasetError(f"{Path(path) / 'samples.parquet'}: example '{eid}' has no samples")
            run = slice(bounds[k], bounds[k + 1])  # views of one array per column, not a copy per example
            times.append(t[run])
            positions.append(pos[run])
            if vel is not None:
                velocities.append(vel[run])
        rel = numbers(ex.column("release_time_s")).astype(np.float64)
        miss = numbers(ex.column("miss_distance_m")).astype(np.float64)
        demos = Demonstrations(
            ids=ids,
            sources=[str(s) for s in ex.column("source").to_pylist()],
            goals=goals,
            durations=numbers(ex.column("duration_s")).astype(np.float64),
            release_times=rel,
            outcomes=[str(s) for s in ex.column("outcome").to_pylist()],
            miss_distances=miss,
            times=times,
            positions=positions,
            velocities=velocities if vel is not None else None,
            goal_names=goal_names,
            goal_units=list(meta["goal_units"]),
            position_names=position_names,
            position_units=list(meta["position_units"]),
            space=_space(meta, Path(path) / "examples.parquet"),
            goal_height=meta.get("goal_height_m"),
            base_xy=(float(meta["base_xy"][0]), float(meta["base_xy"][1])) if "base_xy" in meta else None,
            flight=BallFlight.from_dict(meta["ball_flight"], str(Path(path) / "examples.parquet"))
            if "ball_flight" in meta
            else BallFlight(),
        )
        demos.validate(path)
        return demos


def _space(meta: dict[str, Any], where: Path) -> MovementSpace:
    try:
        return MovementSpace.parse(meta.get("space"), meta.get("robot"), str(where))
    except SpaceError as exc:
        raise DatasetError(str(exc)) from exc


def _list_column(col: pa.ChunkedArray, width: int, where: Path, name: str) -> NDArray[np.float64]:
    """A ``list<float64>`` column whose lists all have ``width`` values, as an ``(n, width)`` array."""
    arr = col.combine_chunks()
    if pa.types.is_list(arr.type) and arr.null_count == 0:
        lengths = np.diff(list_offsets(arr))
    else:  # a null row, or another list type
        lengths = arr.value_lengths().to_numpy(zero_copy_only=False)
    if np.any(lengths != width):
        row = int(np.nonzero(lengths != width)[0][0])
        raise DatasetError(f"{where}: row {row} of '{name}' has {lengths[row]} values, expected {width}")
    return numbers(arr).astype(np.float64, copy=False).reshape(-1, width)  # a copy: writable


def _owners(column: pa.ChunkedArray, ids: pa.ChunkedArray, where: Path) -> NDArray[np.int64]:
    """``(n,)`` the index in ``ids`` (the examples' id column) of each sample's example id (as integer
    codes: no Python string per sample); a sample of an example not in ``ids`` is an error naming the
    first such id. The ids stay Arrow's: an array built from Python objects imports pandas (0.2 s)."""
    import pyarrow.compute as pc

    codes = pc.index_in(column, value_set=ids.combine_chunks().cast(pa.string()))
    if codes.null_count:
        stray = sorted(str(s) for s in pc.unique(column.filter(pc.is_null(codes))).to_pylist())
        raise DatasetError(f"{where}: samples of unknown example '{stray[0]}'")
    return numbers(codes).astype(np.int64)  # ChunkedArray.to_numpy imports pandas
