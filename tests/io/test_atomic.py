"""The output policy: a run never destroys what is not its own earlier output, and leaves nothing half-written."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from pipeline.io.atomic import MARKER, OutputError, atomic_dir, check_output, clean_leftovers, fill_dir, read_marker


def _tree(root):
    return sorted((str(p.relative_to(root)), p.read_bytes() if p.is_file() else None) for p in root.rglob("*"))


def test_a_users_folder_a_file_an_input_and_its_parent_are_refused(tmp_path):
    user = tmp_path / "mine"
    (user / "sub").mkdir(parents=True)
    (user / "notes.txt").write_text("precious")
    (tmp_path / "file.mcap").write_bytes(b"precious")
    before = _tree(tmp_path)
    with pytest.raises(OutputError, match="mine: exists and is not an output of this tool"):
        check_output(user, "library")
    with pytest.raises(OutputError, match="file.mcap: exists and is not this tool's library output"):
        check_output(tmp_path / "file.mcap", "library")
    with pytest.raises(OutputError, match="is an input of this run"):
        check_output(user, "library", [user], force=True)  # --force never overrides an input
    with pytest.raises(OutputError, match="is a parent of the input"):
        check_output(tmp_path, "library", [user / "notes.txt"], force=True)
    assert _tree(tmp_path) == before
    check_output(user, "library", force=True)  # a user's folder only with --force
    check_output(tmp_path / "new", "library")
    (tmp_path / "empty").mkdir()
    check_output(tmp_path / "empty", "library")


def test_an_earlier_output_of_the_same_kind_is_replaced_in_one_swap(tmp_path):
    out = tmp_path / "lib"
    fill_dir(out, lambda d: (d / "a").write_text("1"), "library")
    assert read_marker(out)["kind"] == "library" and (out / MARKER).is_file()
    check_output(out, "library")
    with pytest.raises(OutputError, match="holds a library output, not report"):
        check_output(out, "report")
    fill_dir(out, lambda d: (d / "b").write_text("2"), "library")
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "b"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lib"]  # no temporaries, no backups


def test_a_failed_fill_keeps_the_old_output(tmp_path):
    out = tmp_path / "lib"
    fill_dir(out, lambda d: (d / "a").write_text("1"), "library")
    with pytest.raises(RuntimeError), atomic_dir(out, "library") as tmp:
        (tmp / "half").write_text("x")
        raise RuntimeError("killed")
    assert (out / "a").read_text() == "1" and sorted(p.name for p in tmp_path.iterdir()) == ["lib"]


def test_leftovers_of_killed_runs_are_cleaned(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    pid = int(dead.stdout)
    (tmp_path / f".lib.{pid}.abc123.partial").mkdir()
    (tmp_path / f".lib.{pid}.x.old").mkdir()
    (tmp_path / f".lib.{os.getpid()}.mine.partial").mkdir()  # a live process's: kept
    (tmp_path / f".other.{pid}.abc.partial").mkdir()  # another output's: kept
    clean_leftovers(tmp_path / "lib")
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        f".lib.{os.getpid()}.mine.partial",
        f".other.{pid}.abc.partial",
    ]
