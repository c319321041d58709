"""The `pipeline` command end to end, through click's runner, with real files."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from pipeline.cli import cli

pytestmark = pytest.mark.slow


def _run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def test_help_explains_every_command():
    res = _run("--help")
    assert res.exit_code == 0
    for cmd in ("simulate", "build", "synthesize", "benchmark"):
        assert cmd in res.output
        sub = _run(cmd, "--help")
        assert sub.exit_code == 0 and "Usage:" in sub.output


def test_simulate_build_synthesize(tmp_path):
    demos, lib, out = tmp_path / "demos", tmp_path / "lib", tmp_path / "t.mcap"
    res = _run("simulate", "--grid", "1.0", "--out", demos)
    assert res.exit_code == 0 and "wrote 15 demonstrations" in res.output
    res = _run("build", demos, "--out", lib, "--fit", "pos")
    assert res.exit_code == 0 and "converged" in res.output
    assert json.loads((lib / "manifest.json").read_text())["fit"]["rows"] == "pos"
    res = _run("synthesize", lib, "--goal", "3.1,1.25", "--out", out)
    assert res.exit_code == 0 and out.is_file()
    goals = tmp_path / "goals.txt"
    goals.write_text("2.0,0.5\n4.0,1.5\n")
    res = _run("synthesize", lib, "--goals", goals, "--out", tmp_path / "many")
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in (tmp_path / "many").iterdir()) == [
        ".throwlib-output.json", "dataset.json", "index.csv", "index.parquet", "throw_00000.mcap", "throw_00001.mcap"
    ]  # fmt: skip


def test_errors_are_one_line_nonzero_and_leave_nothing(tmp_path):
    res = _run("build", tmp_path / "missing", "--out", tmp_path / "lib")
    assert res.exit_code == 1
    assert res.output.strip().count("\n") == 0
    assert "missing: not a demonstrations folder" in res.output
    assert not (tmp_path / "lib").exists()
    _run("simulate", "--grid", "1.0", "--out", tmp_path / "d")
    _run("build", tmp_path / "d", "--out", tmp_path / "lib")
    res = _run("synthesize", tmp_path / "lib", "--goal", "30,30", "--out", tmp_path / "far.mcap")
    assert res.exit_code == 1 and "outside the support of every example" in res.output
    assert list(tmp_path.glob("far*")) == [] and list(tmp_path.glob(".far*")) == []
    res = _run("synthesize", tmp_path / "lib", "--goal", "3,1,0", "--out", tmp_path / "x.mcap")
    assert res.exit_code == 1 and "has 3 values, the library's goals have 2" in res.output
    res = _run("synthesize", tmp_path / "lib", "--out", tmp_path / "x.mcap")
    assert res.exit_code == 2 and "exactly one of --goal or --goals" in res.output
    res = _run("build", tmp_path / "d", "--out", tmp_path / "lib2", "--frame", "goal_facing", "--pivot", "1")
    assert res.exit_code == 2 and "is not X,Y" in res.output
    (tmp_path / "lib" / "manifest.json").write_text("{")
    res = _run("synthesize", tmp_path / "lib", "--goal", "3,1", "--out", tmp_path / "x.mcap")
    assert res.exit_code == 1 and "manifest.json: not valid JSON" in res.output


def test_synthesize_goals_file_refuses_goal_by_goal(tmp_path, library_dir):
    import pandas as pd

    goals = tmp_path / "goals.csv"
    goals.write_text("basket_x,basket_y\n2.0,0.5\n4.0,x\n40,40\n3.0,1.5\n")
    out, table = tmp_path / "many", tmp_path / "goals.parquet"
    res = _run("synthesize", library_dir, "--goals", goals, "--out", out, "--table", table)
    assert res.exit_code == 1 and "2 of 4 goal(s) refused" in res.output
    assert "goals.csv:3: not a list of numbers" in res.output and "line 4: goal (40, 40)" in res.output
    index = pd.read_parquet(out / "index.parquet")
    assert index.status.tolist() == ["ok", "invalid", "refused", "ok"] and index.line.tolist() == [2, 3, 4, 5]
    assert sorted(p.name for p in out.glob("*.mcap")) == index.file.dropna().tolist()
    csv = pd.read_csv(out / "index.csv")
    assert list(csv.columns[:4]) == ["file", "line", "goal_basket_x", "goal_basket_y"]
    assert list(csv.columns) == list(index.columns) and csv.line.tolist() == index.line.tolist()  # one flat schema
    assert not any(pd.api.types.is_list_like(v) for v in index.iloc[0])  # no list columns
    assert csv.status.tolist() == index.status.tolist() and csv.reason.fillna("").tolist() == index.reason.tolist()
    assert index.refusal.tolist()[1:3] == ["invalid_goal", "outside_support"] and index.refusal.isna()[[0, 3]].all()
    for name in ("goal_basket_y", "release_vz_m_s", "landing_x_m", "duration_s"):  # the exact repr
        assert np.array_equal(csv[name].to_numpy(), index[name].to_numpy(dtype=float), equal_nan=True)
    assert pd.read_parquet(table).status.tolist() == index.status.tolist()
    # --table alone maps an area: the refused goals are rows and a count by code, and the command succeeds
    res = _run("synthesize", library_dir, "--goals", goals, "--table", tmp_path / "only.parquet")
    assert res.exit_code == 0 and (tmp_path / "only.parquet").is_file() and not (tmp_path / "only").exists()
    assert "2 refused (1 invalid_goal, 1 outside_support)" in res.output, res.output
    assert pd.read_parquet(tmp_path / "only.parquet").file.isna().all()


def test_out_never_destroys_a_users_data(tmp_path, library_dir):
    """The cases of a user pointing --out at their own files: refused, nothing on disk changed."""
    import shutil

    from .conftest import REPO

    recs = tmp_path / "myrecs"
    recs.mkdir()
    shutil.copy(REPO / "recordings" / "sim" / "session_00.mcap", recs)
    topic_map = REPO / "recordings" / "sim" / "topic_map.toml"
    mine = tmp_path / "mine"
    (mine / "deep").mkdir(parents=True)
    (mine / "deep" / "thesis.tex").write_text("years of work")
    (tmp_path / "existing.mcap").write_bytes(b"someone's recording")

    def snapshot():
        return sorted((str(p.relative_to(tmp_path)), p.stat().st_size) for p in tmp_path.rglob("*"))

    before = snapshot()
    res = _run("ingest", recs, "--map", topic_map, "--out", recs)
    assert res.exit_code == 1 and "myrecs: is an input of this run" in res.output
    res = _run("ingest", recs / "session_00.mcap", "--map", topic_map, "--out", tmp_path / "existing.mcap")
    assert res.exit_code == 1 and "existing.mcap: exists and is not this tool's ingested output" in res.output
    res = _run("synthesize", library_dir, "--goal", "3,1", "--out", tmp_path / "existing.mcap")
    assert res.exit_code == 1 and "is not this tool's synthesized MCAP output" in res.output
    res = _run("build", library_dir, "--out", mine)
    assert res.exit_code == 1 and "mine: exists and is not an output of this tool" in res.output
    res = _run("report", library_dir, "--out", tmp_path, "--loo", "off")
    assert res.exit_code == 1 and "exists and is not an output of this tool" in res.output
    assert snapshot() == before
    assert "Traceback" not in res.output
    # an earlier output of the same command is replaced; --force replaces a user's folder, never an input
    ing = tmp_path / "ing"
    assert _run("ingest", recs, "--map", topic_map, "--out", ing).exit_code == 0
    assert _run("ingest", recs, "--map", topic_map, "--out", ing).exit_code == 0
    res = _run("segment", ing, "--out", ing)
    assert res.exit_code == 1 and "is an input of this run" in res.output
    res = _run("segment", ing, "--out", ing, "--force")
    assert res.exit_code == 1 and (ing / "recordings").is_dir()
    assert _run("segment", ing, "--out", mine, "--force").exit_code == 0 and not (mine / "deep").exists()


def test_a_reused_goals_folder_holds_only_the_new_run(tmp_path, library_dir):
    goals = tmp_path / "goals.csv"
    goals.write_text("2.0,0.5\n4.0,1.5\n3.0,1.0\n")
    assert _run("synthesize", library_dir, "--goals", goals, "--out", tmp_path / "many").exit_code == 0
    goals.write_text("2.5,0.5\n")
    assert _run("synthesize", library_dir, "--goals", goals, "--out", tmp_path / "many").exit_code == 0
    assert sorted(p.name for p in (tmp_path / "many").glob("*.mcap")) == ["throw_00000.mcap"]


def test_killed_ingest_leaves_no_workers_and_the_next_run_cleans_up(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    from .conftest import REPO

    sim = REPO / "recordings" / "sim"
    cmd = [sys.executable, "-m", "pipeline.cli", "ingest", *map(str, sorted(sim.glob("*.mcap"))), "--map",
           str(sim / "topic_map.toml"), "--out", str(tmp_path / "ing"), "--workers", "2", "--quiet"]  # fmt: skip

    def children(pid):
        out = []
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(stat.parent.name))
        return out

    def running(pid):
        try:
            return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
        except OSError:
            return False

    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    kids: list[int] = []
    while time.monotonic() < deadline and len(kids) < 2 and proc.poll() is None:
        kids = children(proc.pid)
        time.sleep(0.05)
    if len(kids) < 2:
        proc.wait()
        pytest.skip("the run ended before its workers could be seen")
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(running(k) for k in kids):
        time.sleep(0.05)
    alive = [k for k in kids if running(k)]
    assert not alive, alive
    assert subprocess.run(cmd, capture_output=True).returncode == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ing"]


def test_goals_written_by_helper_processes_are_the_same_bytes(tmp_path, library_dir):
    rng = np.random.default_rng(3)
    lines = [f"{x:.3f},{y:.3f}" for x, y in rng.uniform((1.5, 0.3), (5.0, 1.9), (41, 2))]
    lines[5], lines[17] = "40,40", "4.0,x"  # a refused goal and an invalid line among them
    goals = tmp_path / "goals.csv"
    goals.write_text("\n".join(lines) + "\n")
    trees = {}
    for workers in ("1", "3", None):  # None: the default, one process per core here
        out = tmp_path / f"w{workers}"
        res = _run("synthesize", library_dir, "--goals", goals, "--out", out, "--start-time", "0", "--quiet",
                   *(("--workers", workers) if workers else ()))  # fmt: skip
        assert res.exit_code == 1 and "2 of 41 goal(s) refused" in res.output
        # the MCAPs, index.parquet, index.csv and dataset.json
        trees[workers] = {p.name: p.read_bytes() for p in out.iterdir() if p.name != ".throwlib-output.json"}
    assert (
        len(trees["1"]) == 39 + 3 and trees["3"] == trees["1"] and trees[None] == trees["1"]
    )  # MCAPs, index.parquet, index.csv, dataset.json
    res = _run("synthesize", library_dir, "--goals", goals, "--out", tmp_path / "x", "--workers", "0")
    assert res.exit_code == 2 and "--workers" in res.output


def test_version():
    from importlib.metadata import version

    for flag in ("-V", "--version"):
        res = _run(flag)
        assert res.exit_code == 0 and version("throwlib-pipeline") in res.output, res.output


def test_errors_said_once_names_that_say_the_format_and_folders_named_as_what_they_are(tmp_path, library_dir):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"xx")
    res = CliRunner().invoke(cli, ["inspect", str(bad)])
    assert res.exit_code == 1 and res.output.count("not an MCAP file") == 1, res.output
    for args, why in (
        (
            ["--goal", "3,1", "--out", tmp_path / "t.txt"],
            "t.txt: an MCAP file is written, so the name must end in .mcap",
        ),
        (["--goals", tmp_path / "g.csv", "--table", tmp_path / "t.csv"], "t.csv: a Parquet table is written"),
    ):
        (tmp_path / "g.csv").write_text("3,1\n")
        res = _run("synthesize", library_dir, *args)
        assert res.exit_code == 1 and why in res.output, res.output
    assert not (tmp_path / "t.txt").exists() and not (tmp_path / "t.csv").exists()
    res = _run("build", library_dir, "--out", tmp_path / "lib2")
    assert (
        res.exit_code == 1
        and "this is a library folder (written by pipeline build), not a demonstrations" in res.output
    )
    pl_demos = tmp_path / "demos"
    res = _run("simulate", "--grid", "1.0", "--out", pl_demos)
    res = _run("synthesize", pl_demos, "--goal", "3,1", "--out", tmp_path / "x.mcap")
    assert res.exit_code == 1 and "this is a demonstrations folder" in res.output and "not a library" in res.output
