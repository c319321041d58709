"""``pipeline ingest``: recordings (MCAP, ROS 1 bags, ROS 2 bags) -> canonical Parquet (``schemas/ingested.json``).

A topic map names, per role, the topic (and TF child frame) to read. Positions are resolved into
the map's ``world_frame`` through the TF tree (``/tf`` and ``/tf_static``); every message read is
either used or counted as skipped with its reason; gaps in the samples are reported, not filled.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
from collections import Counter
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import pyarrow as pa
from numpy.typing import NDArray

from pipeline.errors import PipelineError
from pipeline.io.atomic import adopt_leftovers, check_output, read_marker, write_text_atomic
from pipeline.io.card import file_entry, sha256_of, source_entry
from pipeline.io.executor import Executor, TaskFailure, make_executor
from pipeline.io.ros.recording import scan
from pipeline.io.tables import (
    make_table,
    parquet_bytes,
    partition_dir,
    partition_file,
    partition_values,
    write_atomic_dir,
)
from pipeline.io.topic_map import TopicMap
from pipeline.io.tracks import IngestedRecording, read_recording
from pipeline.io.uri import UriError, fetched, is_uri, list_recordings, published
from pipeline.progress import Progress, no_progress
from pipeline.schema import load_schema

if TYPE_CHECKING:
    from pipeline.domain.space import RobotSpec

SCHEMA = "ingested"


class IngestError(PipelineError, ValueError):
    """Recordings that cannot be ingested."""

    resumable = False
    """True where the run's finished recordings were kept for a rerun (:mod:`pipeline.io.atomic`)."""


def _lists(a: NDArray[np.float64] | None, n: int, width: int) -> pa.Array | NDArray[np.float64]:
    """A ``list<float64>`` column of ``n`` rows of ``width`` values (all null without values)."""
    if a is None:
        return pa.nulls(n, pa.list_(pa.float64()))
    return np.asarray(a, dtype=np.float64).reshape(n, width)


def recording_tables(r: IngestedRecording) -> dict[str, pa.Table]:
    """The rows of one recording in every table of ``schemas/ingested.json`` (each table's partition)."""
    rid = r.recording_id
    recordings = make_table(
        SCHEMA,
        "recordings",
        {
            "recording_id": [rid],
            "source": [r.source],
            "sha256": [r.sha256],
            "format": [r.format],
            "messages_read": [r.messages_read],
            "messages_used": [r.messages_used],
            "start_s": [None if r.start_ns is None else r.start_ns / 1e9],
            "end_s": [None if r.end_ns is None else r.end_ns / 1e9],
            "world_frame": [r.world_frame],
            "time_sources": [json.dumps(r.time_sources)],
            "cut": [r.cut],
        },
    )
    pos_parts = []
    for role, cols in r.positions.items():
        n = len(cols["t_s"])
        pos_parts.append(
            make_table(
                SCHEMA,
                "positions",
                {
                    "recording_id": [rid] * n,
                    "role": [role] * n,
                    "t_s": cols["t_s"],
                    "stamp_ns": cols["stamp_ns"],
                    "log_ns": cols["log_ns"],
                    "position": _lists(cols["position"], n, 3),
                    "orientation": _lists(cols["orientation"], n, 4),
                },
            )
        )
    joints = None
    if r.joints:
        names = ("t_s", "stamp_ns", "log_ns", "names", "position", "velocity")
        joints = make_table(SCHEMA, "joints", {"recording_id": [rid] * len(r.joints["t_s"]),
                                               **{k: list(r.joints[k]) for k in names}})  # fmt: skip

    def columns_of(rows: list[tuple[Any, ...]], names: list[str]) -> dict[str, list[Any]]:
        return {n: [row[i] for row in rows] for i, n in enumerate(names)}

    tables = {
        "recordings": recordings,
        "positions": pa.concat_tables(pos_parts) if pos_parts else None,
        "joints": joints,
        "events": make_table(SCHEMA, "events", columns_of([(rid, *e) for e in r.events],
                                                          ["recording_id", "role", "t_s", "topic", "msgtype"])),
        "accounting": make_table(SCHEMA, "accounting", columns_of(
            [(rid, *a) for a in r.accounting], ["recording_id", "topic", "msgtype", "outcome", "reason", "count"])),
        "gaps": make_table(SCHEMA, "gaps", columns_of([(rid, *g) for g in r.gaps],
                                                      ["recording_id", "role", "start_s", "end_s", "missing"])),
    }  # fmt: skip
    return {k: t for k, t in tables.items() if t is not None and t.num_rows}


def robot_of(topic_map: TopicMap) -> tuple[RobotSpec, list[str]] | None:
    """The map's ``[robot]`` as a spec with the arm's joint names, or None without one."""
    if topic_map.robot is None:
        return None
    from pipeline.domain.space import RobotSpec, SpaceError  # Pinocchio and numba: only for a robot

    r = topic_map.robot
    try:
        spec = RobotSpec.from_urdf_file(r.urdf, r.ee_frame, r.base, r.yaw, r.inverted, limits_file=r.limits)
        return spec, list(spec.arm(str(r.urdf)).joint_names)
    except (SpaceError, PipelineError) as exc:
        raise IngestError(str(exc)) from exc


def check_joints(rec: IngestedRecording, topic_map: TopicMap, names: list[str]) -> None:
    """Refuse a recording whose joint states do not name every joint of the map's ``[robot]``."""
    urdf = topic_map.robot.urdf.name if topic_map.robot is not None else "the URDF"
    if not rec.joints or not rec.joints["names"]:
        topic = topic_map.roles["joints"].topic
        skipped = [f"{a.n} skipped: {a.reason}" for a in rec.accounting if a.source == topic and a.outcome != "used"]
        why = f" ({'; '.join(skipped)})" if skipped else ""
        raise IngestError(f"{rec.source}: no joint states on the [joints] topic{why}; the [robot] needs them")
    have = set(rec.joints["names"][0])
    missing = [n for n in names if n not in have]
    if missing:
        raise IngestError(
            f"{rec.source}: the joint states lack joint(s) {', '.join(missing[:4])} of {urdf} "
            f"(they name {', '.join(sorted(have)[:6])}{', ...' if len(have) > 6 else ''})"
        )


def report_section(r: IngestedRecording) -> str:
    """Markdown of one recording: messages read/used/skipped by reason, time sources, gaps."""
    lines = [
        f"## {r.recording_id}",
        "",
        f"- source: `{r.source}` ({r.format}, sha256 {r.sha256[:16]}…)",
        f"- messages read {r.messages_read}, used {r.messages_used}, skipped {r.messages_read - r.messages_used}",
    ]
    if r.cut:
        lines.append(f"- **cut short or damaged {r.cut}**: the messages before it were read (--keep-going)")
    for role, ts in r.time_sources.items():
        n = len(r.positions[role]["t_s"]) if role in r.positions else None
        count = f", {n} samples" if n is not None else ""
        lines.append(f"- {role}: time from {ts['source']} stamps ({ts['reason']}){count}")
    role_gaps = Counter(g[0] for g in r.gaps)
    for role, n in sorted(role_gaps.items()):
        missing = sum(g[3] for g in r.gaps if g[0] == role)
        lines.append(f"- {role}: {n} gap(s), {missing} sample(s) missing at the nominal rate (kept as gaps)")
    lines += ["", "| topic | type | outcome | reason | messages |", "|---|---|---|---|---|"]
    lines += [f"| {t} | {mt} | {o} | {why} | {n} |" for t, mt, o, why, n in r.accounting]
    lines.append("")
    return "\n".join(lines)


def collect_inputs(inputs: list[Path | str]) -> list[Path | str]:
    """Recordings among the inputs: files, ROS 2 bag folders, and what a reader here reads inside other
    folders (:func:`pipeline.io.ros.recording.scan`); a folder with none is an error that says what it holds.
    A URI (:mod:`pipeline.io.uri`) names a recording or a folder of MCAP files, ROS 1 bags and ROS 2 bags."""
    out: list[Path | str] = []
    for p in inputs:
        if is_uri(p):
            try:
                out += list_recordings(str(p))
            except UriError as exc:
                raise IngestError(str(exc)) from None
            continue
        p = Path(p)
        found, skipped = scan([p])
        if not found:
            seen = f"; skipped {len(skipped)} file(s): " + ", ".join(f"{q.name} ({why})" for q, why in skipped[:3])
            raise IngestError(
                f"{p}: no recordings (.mcap, .bag, ROS 2 bag folders, .c3d, .bvh, .amc, .trc, Motive or Nexus CSV) "
                f"inside{seen if skipped else ''}"
            )
        out += found
    return out


def _name(p: Path | str) -> PurePosixPath:
    return PurePosixPath(str(p).rstrip("/")) if is_uri(p) else PurePosixPath(Path(p).name)


def _unique_ids(paths: list[Path | str]) -> list[str]:
    """File stems, or whole names where stems collide (``a.mcap`` beside ``a.bag``), made unique."""
    stems = Counter(_name(p).stem for p in paths)
    ids: list[str] = []
    for p in paths:
        own = _name(p)
        base = own.stem if stems[own.stem] == 1 else own.name
        name, k = base, 1
        while name in ids:
            k += 1
            name = f"{base}_{k}"
        ids.append(name)
    return ids


@dataclass(frozen=True)
class RecordingSummary:
    """What one recording of an ingest run gave (its rows are in the folder's partitions)."""

    recording_id: str
    source: str
    sha256: str
    format: str
    messages_read: int
    messages_used: int
    joint_samples: int
    cut: str | None = None
    """Where the file is cut short or damaged (read up to there with ``keep_going``), or None."""
    reused: bool = False
    """Taken over from an earlier run over the same content and options, not read again."""


class IngestRun(NamedTuple):
    """The recordings an ingest run wrote (in id order) and the failures of the others, one line each."""

    done: list[RecordingSummary]
    errors: list[str]

    @property
    def reused(self) -> int:
        return sum(r.reused for r in self.done)


@dataclass(frozen=True)
class _Shared:
    map_dict: dict[str, Any]
    keep_partial: bool
    joint_names: list[str] | None


@dataclass(frozen=True)
class _Ingested:
    summary: RecordingSummary
    files: dict[str, bytes]
    """Each table's partition as Parquet bytes, by path in the folder (encoded by the worker)."""
    entries: list[dict[str, Any]]
    """Their dataset-card entries."""
    report: str


SECONDS_PER_MB = 0.4
"""About what ingesting takes per MB of recording, one core (``benchmark scale``): to batch small files."""

RECORD = "_recording.json"
"""Beside a recording's row: what a rerun needs to reuse it, and its section of report.md."""


def ingest_one(job: tuple[str, str], shared: _Shared) -> _Ingested | str:
    """One task: read recording ``job = (path, recording_id)`` into its tables, or say why it cannot be."""
    path, rid = job
    topic_map = TopicMap.from_dict(shared.map_dict)
    try:
        if is_uri(path):
            with fetched(path) as local:  # the readers seek: a local copy, named as the URI says
                try:
                    rec = dataclasses.replace(read_recording(local, topic_map, rid, shared.keep_partial), source=path)
                except PipelineError as exc:
                    return str(exc).replace(str(local), path)
        else:
            rec = read_recording(Path(path), topic_map, rid, shared.keep_partial)
        if shared.joint_names is not None:
            check_joints(rec, topic_map, shared.joint_names)
    except PipelineError as exc:
        return str(exc)
    joints = len(rec.joints["t_s"]) if rec.joints else 0
    summary = RecordingSummary(rid, rec.source, rec.sha256, rec.format, rec.messages_read, rec.messages_used, joints,
                               rec.cut)  # fmt: skip
    files = {partition_file(Path(), SCHEMA, table, rid).as_posix(): parquet_bytes(tab, SCHEMA, table, path)
             for table, tab in recording_tables(rec).items()}  # fmt: skip
    return _Ingested(summary, files, [file_entry(rel, data) for rel, data in files.items()], report_section(rec))


def _options_digest(topic_map: TopicMap) -> str:
    """What a recording's rows depend on besides its content (``keep_going`` only matters for a damaged
    file, which is reused only with ``keep_going``)."""
    doc = {"map": topic_map.to_dict(), "schema": load_schema(SCHEMA)["version"]}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


def _record(path: Path | str, done: _Ingested, digest: str) -> dict[str, Any]:
    local = not is_uri(path)
    return {"source_resolved": str(Path(path).resolve()) if local else path,
            "bytes": _size(Path(path)) if local else None, "options_sha256": digest,
            "summary": dataclasses.asdict(done.summary), "report": done.report, "files": done.entries}  # fmt: skip


def _size(path: Path) -> int:
    return path.stat().st_size if path.is_file() else sum(p.stat().st_size for p in path.iterdir() if p.is_file())


def _tables_dir(folder: Path, rid: str) -> list[Path]:
    return [partition_dir(folder, spec, rid) for spec in load_schema(SCHEMA)["tables"].values()]


def _reusable(folders: list[Path], digest: str) -> dict[str, tuple[Path, dict[str, Any]]]:
    """Per recording id, a folder (a killed run's or the earlier output) holding it complete for ``digest``."""
    spec = load_schema(SCHEMA)["tables"]["recordings"]
    found: dict[str, tuple[Path, dict[str, Any]]] = {}
    for folder in folders:
        for rid in partition_values(folder, spec):
            try:
                meta = json.loads((partition_dir(folder, spec, rid) / RECORD).read_text(encoding="utf-8"))
            except (OSError, ValueError):
                continue  # not finished when its run was killed
            if isinstance(meta, dict) and meta.get("options_sha256") == digest and rid not in found:
                found[rid] = (folder, meta)
    return found


def _reuse(
    path: Path | str,
    rid: str,
    hit: tuple[Path, dict[str, Any]] | None,
    into: Path,
    keep_going: bool,
    known: dict[str, dict[str, Any]],
) -> RecordingSummary | None:
    """Link the partitions of recording ``rid`` from an earlier run into ``into`` if they were made from
    this very file (path, size and content hash), adding their card entries to ``known``; None if not."""
    if hit is None or is_uri(path):  # a URI's content is read again: no cheap check of it here
        return None
    path, (folder, meta) = Path(path), hit
    try:
        if meta["summary"]["cut"] is not None and not keep_going:
            return None  # read up to its damage with --keep-going: without it, it is refused
        if meta["source_resolved"] != str(path.resolve()) or meta["bytes"] != _size(path):
            return None
        if meta["summary"]["sha256"] != sha256_of(path):
            return None
        summary = RecordingSummary(**{**meta["summary"], "reused": True})
        known.update((e["path"], e) for e in meta.get("files", []))
    except (OSError, KeyError, TypeError):
        return None
    for src, dst in zip(_tables_dir(folder, rid), _tables_dir(into, rid), strict=True):
        if src.is_dir():
            dst.mkdir(parents=True, exist_ok=True)
            for f in src.iterdir():
                try:
                    os.link(f, dst / f.name)
                except OSError:
                    shutil.copy2(f, dst / f.name)
    return summary


def _write_recording(into: Path, path: Path | str, done: _Ingested, digest: str) -> None:
    rid = done.summary.recording_id
    for rel, data in done.files.items():
        (into / rel).parent.mkdir(parents=True, exist_ok=True)
        (into / rel).write_bytes(data)
    meta = _record(path, done, digest)  # last: the recording is complete
    spec = load_schema(SCHEMA)["tables"]["recordings"]
    write_text_atomic(partition_dir(into, spec, rid) / RECORD, json.dumps(meta, separators=(",", ":")) + "\n")


def run(
    inputs: list[Path] | list[Path | str],
    topic_map: TopicMap,
    out: Path | str,
    keep_going: bool = False,
    workers: int | None = None,
    progress: Progress = no_progress,
    force: bool = False,
    map_path: Path | None = None,
    executor: str | Executor = "local",
    ray_address: str | None = None,
) -> IngestRun:
    """Ingest every recording, one task each on ``executor`` (``local`` processes or ``ray``), into folder
    ``out``, one partition per recording.

    Each recording's partitions are written as its task finishes. A recording that fails is listed with
    its reason while the others go on; without ``keep_going`` the run then fails, leaving what it
    finished for the next run. A rerun (after a failure, a kill or over an earlier output) reuses every
    recording whose file, content hash and options are unchanged and reads only the others.
    ``out`` appears when complete, swapped in whole (:mod:`pipeline.io.atomic`).

    Inputs and ``out`` may be URIs (``s3://...``, :mod:`pipeline.io.uri`): each task copies its recording
    from there; the folder is built here and uploaded, its card last (a rerun reads every URI again)."""
    if is_uri(out):
        try:
            with published(str(out), SCHEMA, force) as local:
                return run(inputs, topic_map, local, keep_going, workers, progress, False, map_path, executor,
                           ray_address)  # fmt: skip
        except UriError as exc:
            raise IngestError(str(exc)) from None
    out = Path(out)
    urdf = [p for p in (topic_map.robot.urdf, topic_map.robot.limits) if p is not None] if topic_map.robot else []
    local_inputs = [Path(p) for p in inputs if not is_uri(p)]
    check_output(out, "ingested", [*local_inputs, *([map_path] if map_path else []), *urdf], force)
    paths = collect_inputs(list(inputs))
    ids = _unique_ids(paths)
    robot = robot_of(topic_map)
    shared = _Shared(topic_map.to_dict(), keep_going, robot[1] if robot else None)
    digest = _options_digest(topic_map)
    done: dict[str, RecordingSummary] = {}
    reports: dict[str, str] = {}
    failed: list[tuple[int, str]] = []
    errors: list[str] = []
    known: dict[str, dict[str, Any]] = {}  # card entries the workers computed
    adopted = adopt_leftovers(out)
    try:
        earlier = [*adopted, *([out] if out.is_dir() and read_marker(out) else [])]
        reusable = _reusable(earlier, digest)

        def fill(tmp: Path) -> None:
            todo: list[tuple[int, tuple[str, str]]] = []
            for i, (p, rid) in enumerate(zip(paths, ids, strict=True)):
                summary = _reuse(p, rid, reusable.get(rid), tmp, keep_going, known)
                if summary is None:
                    todo.append((i, (str(p), rid)))
                else:
                    done[rid] = summary
                    reports[rid] = str(reusable[rid][1]["report"])
            runner = executor if isinstance(executor, Executor) else make_executor(executor, workers, ray_address)
            try:
                sizes = [_size(Path(job[0])) if not is_uri(job[0]) else 1e6 for _, job in todo]
                per_job = SECONDS_PER_MB * float(np.mean(sizes)) / 1e6 if sizes else 0.0
                results = runner.run(ingest_one, [job for _, job in todo], shared, per_job)
                for k, result in progress(results, "ingest", len(todo)):
                    i, (path, rid) = todo[k]
                    if isinstance(result, _Ingested):
                        _write_recording(tmp, path, result, digest)
                        known.update((e["path"], e) for e in result.entries)
                        done[rid], reports[rid] = result.summary, result.report
                    else:
                        failed.append((i, result.reason if isinstance(result, TaskFailure) else result))
            finally:
                if runner is not executor:
                    runner.close()
            errors.extend(e if str(paths[i]) in e else f"{paths[i]}: {e}" for i, e in sorted(failed))
            if errors and not keep_going:
                more = f" (and {len(errors) - 1} more failed)" if len(errors) > 1 else ""
                kept = f"; the {len(done)} others are kept for a rerun" if done else ""
                error = IngestError(errors[0] + more + kept)
                error.resumable = bool(done)  # what finished stays for the rerun (pipeline.io.atomic)
                raise error
            if not done:
                raise IngestError(f"no recording could be ingested: {errors[0] if errors else 'no inputs'}")
            text = "\n".join(["# Ingest report", "", *(reports[rid] for rid in sorted(done))])
            (tmp / "report.md").write_text(text)
            if robot is not None:
                (tmp / "robot.json").write_text(json.dumps(robot[0].to_dict(), indent=2))

        def sources() -> list[dict[str, Any]]:
            return [source_entry(done[rid].source, done[rid].sha256) for rid in sorted(done)]

        write_atomic_dir(out, fill, SCHEMA, sources, resumable=True, known=known)
    except BaseException as exc:
        # what an earlier run left is dropped only once this run's own temporary holds it: when it is kept
        if isinstance(exc, KeyboardInterrupt) or getattr(exc, "resumable", False):
            _drop(adopted)
        raise
    _drop(adopted)
    return IngestRun([done[rid] for rid in sorted(done)], errors)


def _drop(folders: list[Path]) -> None:
    for folder in folders:
        shutil.rmtree(folder, ignore_errors=True)
