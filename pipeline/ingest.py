"""``pipeline ingest``: recordings (MCAP, ROS 1 bags, ROS 2 bags) -> canonical Parquet (``schemas/ingested.json``).

A topic map names, per role, the topic (and TF child frame) to read. Positions are resolved into
the map's ``world_frame`` through the TF tree (``/tf`` and ``/tf_static``); every message read is
either used or counted as skipped with its reason; gaps in the samples are reported, not filled.
"""

from __future__ import annotations

import json
import os
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from numpy.typing import NDArray

from pipeline.domain.space import RobotSpec, SpaceError
from pipeline.errors import PipelineError
from pipeline.io.atomic import check_output
from pipeline.io.card import source_entry
from pipeline.io.processes import die_with_parent
from pipeline.io.ros.recording import scan
from pipeline.io.tables import make_table, write_dataset
from pipeline.io.topic_map import TopicMap
from pipeline.io.tracks import IngestedRecording, read_recording
from pipeline.progress import Progress, no_progress

SCHEMA = "ingested"


class IngestError(PipelineError, ValueError):
    """Recordings that cannot be ingested."""


def _lists(a: NDArray[np.float64] | None, n: int, width: int) -> pa.Array | NDArray[np.float64]:
    """A ``list<float64>`` column of ``n`` rows of ``width`` values (all null without values)."""
    if a is None:
        return pa.nulls(n, pa.list_(pa.float64()))
    return np.asarray(a, dtype=np.float64).reshape(n, width)


def write_ingested(out: Path, recs: list[IngestedRecording], robot: RobotSpec | None = None) -> Path:
    """Write the tables of ``schemas/ingested.json`` for ``recs`` into folder ``out`` (atomically), with
    ``robot.json`` for a robot's own joint log."""
    recordings = make_table(
        SCHEMA,
        "recordings",
        {
            "recording_id": [r.recording_id for r in recs],
            "source": [r.source for r in recs],
            "sha256": [r.sha256 for r in recs],
            "format": [r.format for r in recs],
            "messages_read": [r.messages_read for r in recs],
            "messages_used": [r.messages_used for r in recs],
            "start_s": [None if r.start_ns is None else r.start_ns / 1e9 for r in recs],
            "end_s": [None if r.end_ns is None else r.end_ns / 1e9 for r in recs],
            "world_frame": [r.world_frame for r in recs],
            "time_sources": [json.dumps(r.time_sources) for r in recs],
            "cut": [r.cut for r in recs],
        },
    )
    pos_parts = []
    for r in recs:
        for role, cols in r.positions.items():
            n = len(cols["t_s"])
            pos_parts.append(
                make_table(
                    SCHEMA,
                    "positions",
                    {
                        "recording_id": [r.recording_id] * n,
                        "role": [role] * n,
                        "t_s": cols["t_s"],
                        "stamp_ns": cols["stamp_ns"],
                        "log_ns": cols["log_ns"],
                        "position": _lists(cols["position"], n, 3),
                        "orientation": _lists(cols["orientation"], n, 4),
                    },
                )
            )
    empty_pos: dict[str, list[Any]] = {c: [] for c in ("recording_id", "role", "t_s", "stamp_ns", "log_ns")}
    empty_pos |= {"position": [], "orientation": []}
    positions = pa.concat_tables(pos_parts) if pos_parts else make_table(SCHEMA, "positions", empty_pos)
    jcols: dict[str, list[Any]] = {k: [] for k in ("recording_id", "t_s", "stamp_ns", "log_ns", "names", "position",
                                                   "velocity")}  # fmt: skip
    for r in recs:
        if r.joints:
            jcols["recording_id"] += [r.recording_id] * len(r.joints["t_s"])
            for k in ("t_s", "stamp_ns", "log_ns", "names", "position", "velocity"):
                jcols[k] += r.joints[k]
    ev = [(r.recording_id, *e) for r in recs for e in r.events]
    acc = [(r.recording_id, *a) for r in recs for a in r.accounting]
    gaps = [(r.recording_id, *g) for r in recs for g in r.gaps]

    def columns_of(rows: list[tuple[Any, ...]], names: list[str]) -> dict[str, list[Any]]:
        return {n: [row[i] for row in rows] for i, n in enumerate(names)}

    tables = {
        "recordings": recordings,
        "positions": positions,
        "joints": make_table(SCHEMA, "joints", jcols),
        "events": make_table(SCHEMA, "events", columns_of(ev, ["recording_id", "role", "t_s", "topic", "msgtype"])),
        "accounting": make_table(
            SCHEMA, "accounting", columns_of(acc, ["recording_id", "topic", "msgtype", "outcome", "reason", "count"])
        ),
        "gaps": make_table(SCHEMA, "gaps", columns_of(gaps, ["recording_id", "role", "start_s", "end_s", "missing"])),
    }
    extra = {"report.md": ingest_report(recs)}
    if robot is not None:
        extra["robot.json"] = json.dumps(robot.to_dict(), indent=2)
    sources = [source_entry(Path(r.source), r.sha256) for r in recs]
    return write_dataset(out, SCHEMA, tables, extra, sources=sources)


def robot_of(topic_map: TopicMap, recs: list[IngestedRecording]) -> RobotSpec | None:
    """The map's ``[robot]`` as a spec, checked against every recording's joints (they must name all of
    the arm's joints)."""
    if topic_map.robot is None:
        return None
    r = topic_map.robot
    try:
        spec = RobotSpec.from_urdf_file(r.urdf, r.ee_frame, r.base, r.yaw, r.inverted, limits_file=r.limits)
        names = spec.arm(str(r.urdf)).joint_names
    except (SpaceError, PipelineError) as exc:
        raise IngestError(str(exc)) from exc
    for rec in recs:
        if not rec.joints or not rec.joints["names"]:
            topic = topic_map.roles["joints"].topic
            skipped = [f"{a.n} skipped: {a.reason}" for a in rec.accounting
                       if a.source == topic and a.outcome != "used"]  # fmt: skip
            why = f" ({'; '.join(skipped)})" if skipped else ""
            raise IngestError(f"{rec.source}: no joint states on the [joints] topic{why}; the [robot] needs them")
        have = set(rec.joints["names"][0])
        missing = [n for n in names if n not in have]
        if missing:
            raise IngestError(
                f"{rec.source}: the joint states lack joint(s) {', '.join(missing[:4])} of {r.urdf.name} "
                f"(they name {', '.join(sorted(have)[:6])}{', ...' if len(have) > 6 else ''})"
            )
    return spec


def ingest_report(recs: list[IngestedRecording]) -> str:
    """Markdown: per recording, messages read/used/skipped by reason, time sources, gaps."""
    lines = ["# Ingest report", ""]
    for r in recs:
        lines += [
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


def collect_inputs(inputs: list[Path]) -> list[Path]:
    """Recordings among the inputs: files, ROS 2 bag folders, and what a reader here reads inside other
    folders (:func:`pipeline.io.ros.recording.scan`); a folder with none is an error that says what it holds."""
    out: list[Path] = []
    for p in inputs:
        found, skipped = scan([p])
        if not found:
            seen = f"; skipped {len(skipped)} file(s): " + ", ".join(f"{q.name} ({why})" for q, why in skipped[:3])
            raise IngestError(
                f"{p}: no recordings (.mcap, .bag, ROS 2 bag folders, .c3d, .bvh, .amc, .trc, Motive or Nexus CSV) "
                f"inside{seen if skipped else ''}"
            )
        out += found
    return out


def _unique_ids(paths: list[Path]) -> list[str]:
    """File stems, or whole names where stems collide (``a.mcap`` beside ``a.bag``), made unique."""
    stems = Counter(p.stem for p in paths)
    ids: list[str] = []
    for p in paths:
        base = p.stem if stems[p.stem] == 1 else p.name
        name, k = base, 1
        while name in ids:
            k += 1
            name = f"{base}_{k}"
        ids.append(name)
    return ids


def _work(args: tuple[Path, dict[str, Any], str, bool]) -> IngestedRecording | str:
    path, map_dict, rid, keep_partial = args
    try:
        return read_recording(path, TopicMap.from_dict(map_dict), rid, keep_partial)
    except PipelineError as exc:
        return str(exc)


def run(
    inputs: list[Path],
    topic_map: TopicMap,
    out: Path,
    keep_going: bool = False,
    workers: int | None = None,
    progress: Progress = no_progress,
    force: bool = False,
    map_path: Path | None = None,
) -> tuple[list[IngestedRecording], list[str]]:
    """Ingest every recording (in parallel across cores) and write one folder; returns (done, errors)."""
    urdf = [p for p in (topic_map.robot.urdf, topic_map.robot.limits) if p is not None] if topic_map.robot else []
    check_output(out, "ingested", [*inputs, *([map_path] if map_path else []), *urdf], force)
    paths = collect_inputs(inputs)
    ids = _unique_ids(paths)
    jobs = [(p, topic_map.to_dict(), rid, keep_going) for p, rid in zip(paths, ids, strict=True)]
    n = workers or min(len(jobs), os.cpu_count() or 1)
    if n > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=n, initializer=die_with_parent) as pool:
            results = list(progress(pool.map(_work, jobs), "ingest", len(jobs)))
    else:
        results = [_work(j) for j in progress(jobs, "ingest", len(jobs))]
    errors = [r for r in results if isinstance(r, str)]
    done = [r for r in results if not isinstance(r, str)]
    if errors and not keep_going:
        raise IngestError(errors[0] + (f" (and {len(errors) - 1} more failed)" if len(errors) > 1 else ""))
    if not done:
        raise IngestError(f"no recording could be ingested: {errors[0] if errors else 'no inputs'}")
    write_ingested(out, done, robot_of(topic_map, done))
    return done, errors
