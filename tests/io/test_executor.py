"""The executors: every job's result once, under its index; the shared value given to each task; the
errors a user sees when an executor cannot start."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from pipeline.cli import cli
from pipeline.io.executor import ExecutorError, LocalExecutor, TaskFailure, make_executor


def scaled(job: int, shared: dict[str, int]) -> tuple[int, int]:
    return job * shared["factor"], os.getpid()


def crash_on_three(job: int, shared: None) -> int:
    if job == 3:
        os._exit(1)  # a worker that dies (killed, out of memory), not an exception
    return job


@pytest.mark.parametrize("workers", [1, 2])
def test_local_executor_gives_every_result_under_its_index(workers):
    with LocalExecutor(workers) as ex:
        got = dict(ex.run(scaled, list(range(20)), {"factor": 3}))
    assert {i: v for i, (v, _) in got.items()} == {i: 3 * i for i in range(20)}
    pids = {pid for _, pid in got.values()}
    assert (pids == {os.getpid()}) if workers == 1 else (os.getpid() not in pids)


@pytest.mark.slow
def test_ray_executor_isolates_a_task_whose_worker_dies():
    with make_executor("ray", 2) as ex:
        got = dict(ex.run(crash_on_three, list(range(6))))
        again = dict(ex.run(scaled, [1, 2], {"factor": 5}))  # the same cluster goes on after a lost worker
    assert {i: v for i, (v, _) in again.items()} == {0: 5, 1: 10}
    assert isinstance(got.pop(3), TaskFailure) and got == {i: i for i in (0, 1, 2, 4, 5)}


def test_executor_errors_are_one_line(monkeypatch, tmp_path):
    with pytest.raises(ExecutorError, match="unknown executor 'dask'"):
        make_executor("dask")
    with pytest.raises(ExecutorError, match="--ray-address goes with --executor ray"):
        make_executor("local", address="127.0.0.1:6379")
    with pytest.raises(ExecutorError, match="--workers must be at least 1"):
        LocalExecutor(0)
    monkeypatch.setitem(sys.modules, "ray", None)  # as where Ray is not installed
    with pytest.raises(
        ExecutorError, match=r"needs Ray, which is not installed: pip install 'throwlib-pipeline\[ray\]'"
    ):
        make_executor("ray")
    sim = Path(__file__).resolve().parents[2] / "recordings" / "sim"
    res = CliRunner().invoke(cli, ["ingest", str(sim / "session_00.mcap"), "--map", str(sim / "topic_map.toml"),
                                   "--out", str(tmp_path / "o"), "--executor", "ray"])  # fmt: skip
    assert res.exit_code == 1 and "needs Ray" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "o").exists()
