"""An archive of recordings through the local processes and a real local Ray instance: the same folder
byte for byte, a damaged recording reported while the others finish, a rerun that reads only what is
missing (after a failure or a kill), and per-recording partitions that DuckDB and Polars read in place."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from pipeline.cli import cli
from pipeline.ingest import IngestError, run
from pipeline.io.topic_map import TopicMap

pytestmark = pytest.mark.slow


def _run(*args: object) -> object:
    return CliRunner().invoke(cli, [str(a) for a in args])


@pytest.fixture(scope="module")
def archive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """15 recordings of one throw each, written by ``pipeline simulate --as-recording`` (100 Hz, small)."""
    out = tmp_path_factory.mktemp("archive") / "rec"
    res = _run("simulate", "--grid", "1.0", "--as-recording", "--throws-per-file", "1", "--format", "mcap",
               "--rate", "100", "--out", out)  # fmt: skip
    assert res.exit_code == 0, res.output
    return out


def _files(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _leftovers(parent: Path) -> list[Path]:
    return [p for p in parent.iterdir() if p.name.startswith(".")]


def test_ray_writes_the_same_folder_as_the_local_processes(archive, tmp_path):
    recs = sorted(archive.glob("*.mcap"))[:6]
    res = _run("ingest", *recs, "--map", archive / "topic_map.toml", "--out", tmp_path / "local", "--workers", 2)
    assert res.exit_code == 0, res.output
    res = _run("ingest", *recs, "--map", archive / "topic_map.toml", "--out", tmp_path / "ray", "--executor", "ray",
               "--workers", 2)  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "6 recording(s)" in res.output and "Traceback" not in res.output
    local, ray = _files(tmp_path / "local"), _files(tmp_path / "ray")
    assert sum(f.startswith("positions/recording=") for f in local) == 6 and local == ray
    assert _run("segment", tmp_path / "local", "--out", tmp_path / "local_demos").exit_code == 0
    res = _run("segment", tmp_path / "ray", "--out", tmp_path / "ray_demos", "--executor", "ray", "--workers", 2)
    assert res.exit_code == 0, res.output  # one task per recording, each reading its own partitions
    local, ray = _files(tmp_path / "local_demos"), _files(tmp_path / "ray_demos")
    cards = [json.loads(c.pop("dataset.json")) for c in (local, ray)]
    assert local == ray and cards[0]["files"] == cards[1]["files"]  # the cards' sources name each input folder


def test_a_damaged_recording_is_reported_the_others_finish_and_a_rerun_reads_only_what_is_missing(archive, tmp_path):
    recs = sorted(archive.glob("*.mcap"))[:5]
    bad = tmp_path / "in" / "damaged.mcap"
    bad.parent.mkdir()
    bad.write_bytes(recs[0].read_bytes()[:3000])
    topic_map = TopicMap.load(archive / "topic_map.toml")
    out = tmp_path / "ing"
    with pytest.raises(IngestError, match=r"damaged.mcap: .*truncated.*; the 5 others are kept for a rerun"):
        run([*recs, bad], topic_map, out, executor="ray", workers=2)
    assert not out.exists() and len(_leftovers(tmp_path)) == 1  # hidden, for the rerun
    # the rerun without the damaged file reads nothing again and leaves nothing behind
    again = run(recs, topic_map, out)
    assert again.reused == 5 and not again.errors and not _leftovers(tmp_path)
    assert run(recs, topic_map, tmp_path / "fresh").reused == 0 and _files(tmp_path / "fresh") == _files(out)
    # --keep-going: the damaged file is listed, the others written; a changed file is read again
    res = _run("ingest", *recs, bad, "--map", archive / "topic_map.toml", "--out", out, "--keep-going")
    assert res.exit_code == 0 and "5 reused" in res.output and "failed: " in res.output and "damaged.mcap" in res.output
    touched = tmp_path / "in" / recs[1].name
    touched.write_bytes(recs[1].read_bytes())  # the same content elsewhere: another source, read again
    assert run([recs[0], touched], topic_map, tmp_path / "two").reused == 0


def test_a_killed_run_is_finished_by_the_next_one(archive, tmp_path):
    recs = sorted(archive.glob("*.mcap"))
    out = tmp_path / "ing"
    cmd = [sys.executable, "-m", "pipeline.cli", "ingest", *map(str, recs), "--map", str(archive / "topic_map.toml"),
           "--out", str(out), "--workers", "1", "--quiet"]  # fmt: skip
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    finished: list[Path] = []
    while time.monotonic() < deadline and proc.poll() is None and len(finished) < 3:
        finished = list(tmp_path.glob(".ing.*.partial/recordings/*/_recording.json"))
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert len(finished) >= 3, "the run ended before it could be killed"
    assert not out.exists()  # nothing visible of the killed run
    done = run(recs, TopicMap.load(archive / "topic_map.toml"), out)
    assert len(finished) <= done.reused < len(recs) and len(done.done) == len(recs)
    assert not _leftovers(tmp_path)
    run(recs, TopicMap.load(archive / "topic_map.toml"), tmp_path / "fresh")
    assert _files(out) == _files(tmp_path / "fresh")


def test_duckdb_and_polars_read_one_recording_in_place(archive, tmp_path):
    duckdb = pytest.importorskip("duckdb")
    pl = pytest.importorskip("polars")
    from tests.test_segment import files_read

    recs = sorted(archive.glob("*.mcap"))[:4]
    run(recs, TopicMap.load(archive / "topic_map.toml"), tmp_path / "ing")
    positions = tmp_path / "ing" / "positions"
    t0 = 1_700_000_001  # t_s is the recording's clock: one second of the hand, 1 s after it starts
    query = (f"SELECT count(*), min(t_s), max(t_s) FROM read_parquet('{positions}/*/*.parquet', hive_partitioning=true)"
             f" WHERE recording = 'session_02' AND role = 'hand' AND t_s BETWEEN {t0} AND {t0 + 1}")  # fmt: skip
    ((n, lo, hi),) = duckdb.sql(query).fetchall()
    assert n > 50 and t0 <= lo < hi <= t0 + 1 and files_read(duckdb, query) == 1
    lazy = pl.scan_parquet(positions, hive_partitioning=True).filter(
        (pl.col("recording") == "session_02") & (pl.col("role") == "hand") & pl.col("t_s").is_between(t0, t0 + 1)
    )
    assert lazy.select(pl.len()).collect().item() == n
    card = json.loads((tmp_path / "ing" / "dataset.json").read_text())
    assert "positions/recording=session_02/part-0.parquet" in card["counts"]


def test_synthesize_goals_on_ray_writes_the_same_files(library_dir, tmp_path):
    goals = tmp_path / "goals.csv"
    lines = [f"{1.5 + 0.18 * (k % 20):.2f},{0.3 + 0.1 * (k // 20):.2f}" for k in range(300)] + ["40,40", "not a goal"]
    goals.write_text("\n".join(lines) + "\n")
    common = ["--goals", goals, "--start-time", 0, "--quiet"]
    local = _run("synthesize", library_dir, *common, "--out", tmp_path / "local")
    ray = _run("synthesize", library_dir, *common, "--out", tmp_path / "ray", "--executor", "ray", "--workers", 2)
    assert local.exit_code == ray.exit_code == 1
    assert local.output == ray.output.replace(str(tmp_path / "ray"), str(tmp_path / "local"))
    assert "300 MCAP file(s), 2 refused" in ray.output  # more than one task's worth (RAY_CHUNK = 256)
    assert _files(tmp_path / "local") == _files(tmp_path / "ray")
    res = _run("synthesize", library_dir, "--goal", "3,1", "--out", tmp_path / "t.mcap", "--executor", "ray")
    assert res.exit_code == 2 and "--executor ray goes with --goals" in res.output


def test_retarget_on_ray_writes_the_same_folder(demos_1m, tmp_path):
    demos_1m.write(tmp_path / "d")
    local = _run("retarget", tmp_path / "d", "--out", tmp_path / "local", "--workers", 2)
    ray = _run("retarget", tmp_path / "d", "--out", tmp_path / "ray", "--executor", "ray", "--workers", 2)
    one = _run("retarget", tmp_path / "d", "--out", tmp_path / "one")  # this process alone, as by default
    assert local.exit_code == ray.exit_code == one.exit_code == 0, ray.output
    assert "15 joint-space demonstrations" in ray.output
    assert _files(tmp_path / "local") == _files(tmp_path / "ray") == _files(tmp_path / "one")


def test_recordings_and_output_by_uri(archive, tmp_path):
    """Inputs and --out named by URI go through pyarrow.fs (a local filesystem URI here, as s3:// would)."""
    recs = sorted(archive.glob("*.mcap"))[:3]
    folder = tmp_path / "in"
    folder.mkdir()
    for r in recs:
        (folder / r.name).write_bytes(r.read_bytes())
    (folder / "notes.txt").write_text("not a recording")
    res = _run("ingest", folder.as_uri(), "--map", archive / "topic_map.toml", "--out", (tmp_path / "u").as_uri())
    assert res.exit_code == 0 and "3 recording(s)" in res.output, res.output
    assert _run("ingest", folder, "--map", archive / "topic_map.toml", "--out", tmp_path / "p").exit_code == 0
    by_uri, by_path = _files(tmp_path / "u"), _files(tmp_path / "p")
    assert {k for k in by_uri if k.startswith("positions/")} == {k for k in by_path if k.startswith("positions/")}
    assert all(by_uri[k] == by_path[k] for k in by_uri if k.startswith(("positions/", "accounting/", "gaps/")))
    card = json.loads(by_uri["dataset.json"])
    assert all(s["path"].startswith("file://") and len(s["sha256"]) == 64 for s in card["sources"])
    assert ".throwlib-output.json" in by_uri  # uploaded last, with the card
    # segment writes its demonstrations (throws partitioned by recording) to a URI the same way
    res = _run("segment", tmp_path / "p", "--out", (tmp_path / "demos_uri").as_uri())
    assert res.exit_code == 0, res.output
    assert _run("segment", tmp_path / "p", "--out", tmp_path / "demos").exit_code == 0
    local, remote = _files(tmp_path / "demos"), _files(tmp_path / "demos_uri")
    cards = [json.loads(c.pop("dataset.json")) for c in (local, remote)]
    assert local == remote and cards[0]["files"] == cards[1]["files"]
    assert cards[1]["sources"][0]["path"] == (tmp_path / "p").resolve().as_uri()  # absolute: it was uploaded
    # a user's folder at a URI is refused; a URI that names no filesystem is one line
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep me")
    res = _run("ingest", folder, "--map", archive / "topic_map.toml", "--out", (tmp_path / "mine").as_uri())
    assert res.exit_code == 1 and "is not an output of this tool" in res.output
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep me"
    res = _run("ingest", "nope://bucket/x", "--map", archive / "topic_map.toml", "--out", tmp_path / "n")
    assert res.exit_code == 1 and "nope://bucket/x: cannot be opened" in res.output and "Traceback" not in res.output


def test_leave_one_out_folds_as_tasks_give_the_same_rows(demos_1m, tmp_path):
    """The folds that leave the shared knot search finish as tasks (their shared steps done again there):
    the same rows, in processes and on Ray; and `report` with either gives the same table."""
    import pipeline as pl
    from pipeline.io.executor import make_executor

    lib = pl.Library.build(demos_1m)
    here = pl.leave_one_out(lib, demos_1m)
    for kind in ("local", "ray"):
        with make_executor(kind, 2) as ex:
            assert pl.leave_one_out(lib, demos_1m, executor=ex) == here, kind
    demos_1m.write(tmp_path / "d")
    common = ["--loo", "refit", "--propose", 0, "--quiet"]
    assert _run("report", tmp_path / "d", "--out", tmp_path / "one", *common).exit_code == 0
    res = _run("report", tmp_path / "d", "--out", tmp_path / "ray", *common, "--executor", "ray", "--workers", 2)
    assert res.exit_code == 0, res.output
    assert (tmp_path / "one" / "loo.parquet").read_bytes() == (tmp_path / "ray" / "loo.parquet").read_bytes()
