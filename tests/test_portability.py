"""Artifacts describe themselves: build, report and replay work from any working directory, and a
robot's URDF travels inside the artifacts (the file retarget read is never opened again)."""

from __future__ import annotations

import json
import shutil

import pytest
from click.testing import CliRunner

from pipeline.cli import cli
from pipeline.core.kinematics import DEFAULT_URDF

pytestmark = pytest.mark.slow


def _ok(*args):
    res = CliRunner().invoke(cli, [str(a) for a in args])
    assert res.exit_code == 0, res.output
    return res.output


def test_retarget_build_report_replay_from_other_working_directories(tmp_path, monkeypatch, demos_1m):
    work, elsewhere = tmp_path / "work", tmp_path / "elsewhere"
    (work / "robots").mkdir(parents=True)
    elsewhere.mkdir()
    shutil.copy(DEFAULT_URDF, work / "robots" / "my_arm.urdf")
    demos_1m.write(work / "demos")
    monkeypatch.chdir(work)  # relative paths, as a user types them
    _ok("retarget", "demos", "--urdf", "robots/my_arm.urdf", "--ee-frame", "hand", "--out", "joint")
    _ok("build", "demos", "--out", "lib", "--fit", "pos")
    (work / "robots" / "my_arm.urdf").unlink()  # the robot now lives in the artifacts only

    monkeypatch.chdir(elsewhere)
    _ok("build", work / "joint", "--out", "joint_lib", "--fit", "pos")
    manifest = json.loads((elsewhere / "joint_lib" / "manifest.json").read_text())
    assert manifest["robot"]["urdf"] == "my_arm.urdf" and manifest["robot"]["urdf_text"].lstrip().startswith("<")
    assert json.loads((work / "lib" / "manifest.json").read_text())["source"] == "../demos"
    out = _ok("report", work / "lib", "--out", "rep", "--quiet")
    assert "leave-one-out (refit)" in out  # the demonstrations were found from the library's own folder
    _ok("replay", work / "joint", "--out", "j.rrd")
    _ok("replay", work / "lib", "--out", "l.rrd")
    assert (elsewhere / "j.rrd").stat().st_size > 0


def test_a_stored_urdf_path_is_never_opened(tmp_path, demos_1m):
    """Demonstrations whose robot names a file but carries no text are refused, not read."""
    import pyarrow.parquet as pq

    from pipeline.domain.demonstrations import Demonstrations
    from pipeline.domain.retargeting import retarget
    from pipeline.io.tables import DatasetError

    joint, _, _ = retarget(demos_1m)
    joint.write(tmp_path / "j")
    path = tmp_path / "j" / "examples.parquet"
    tab = pq.read_table(path)
    meta = dict(tab.schema.metadata)
    robot = json.loads(meta[b"robot"])
    robot.pop("urdf_text")
    robot["urdf"] = "/etc/passwd"
    meta[b"robot"] = json.dumps(robot).encode()
    pq.write_table(tab.replace_schema_metadata(meta), path)
    with pytest.raises(DatasetError, match="carries no URDF text"):
        Demonstrations.read(tmp_path / "j")
