"""``pipeline simulate``: the designed throws and the recordings made of them."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.core.ballistics import landing_error
from pipeline.core.fit import state_at
from pipeline.core.session import SessionOptions
from pipeline.domain.designed import simulate_grid
from pipeline.simulate import simulate_recordings


@pytest.mark.parametrize(("spacing", "n"), [(1.0, 15), (0.5, 45)])
def test_the_papers_grids_and_their_throws(spacing, n):
    demos = simulate_grid(spacing)
    assert len(demos) == n and demos.goal_names == ["basket_x", "basket_y"]
    assert np.allclose(demos.goals.min(axis=0), [1.2, 0.1]) and np.allclose(demos.goals.max(axis=0), [5.2, 2.1])
    for i in range(n):  # each designed throw lands in its basket
        pr, vr = state_at(demos.times[i], demos.positions[i], demos.velocities[i], demos.release_times[i])
        assert landing_error(pr, vr, demos.goals[i], demos.goal_height)[0] < 5e-3
    with pytest.raises(ValueError, match="positive number of metres"):
        simulate_grid(0.0)


def test_recordings_and_their_truth(tmp_path):
    paths = simulate_recordings(1.0, tmp_path / "r", 8, SessionOptions(rate_hz=100.0), ("mcap",), seed=2)
    assert [p.name for p in paths] == ["session_00.mcap", "session_01.mcap"]
    truth = json.loads((tmp_path / "r" / "truth.json").read_text())
    assert [len(r["throws"]) for r in truth] == [8, 7] and truth[0]["rate_hz"] == 100.0
    assert (tmp_path / "r" / "topic_map.toml").read_text().count('world_frame = "world"') == 1


def test_designed_throws_of_a_real_ball_land_with_its_drag(tmp_path):
    """``--ball tennis``: the thrower aims for the real ball (faster, same direction), the set says so."""
    from click.testing import CliRunner

    from pipeline.cli import cli
    from pipeline.core.ballistics import BALLS, FlightModel
    from pipeline.core.throw_design import ThrowScenario
    from pipeline.domain.demonstrations import Demonstrations

    res = CliRunner().invoke(cli, ["simulate", "--grid", "1.0", "--ball", "tennis", "--out", str(tmp_path / "d")])
    assert res.exit_code == 0, res.output
    demos = Demonstrations.read(tmp_path / "d")
    tennis = FlightModel(BALLS["tennis"])
    assert demos.flight.model == tennis and demos.flight.source == "designed"
    free = simulate_grid(1.0)
    for i in range(len(demos)):
        pr, vr = state_at(demos.times[i], demos.positions[i], demos.velocities[i], demos.release_times[i])
        assert tennis.landing_error(pr, vr, demos.goals[i], demos.goal_height)[0] < 5e-3
        assert landing_error(pr, vr, demos.goals[i], demos.goal_height)[0] > 0.01  # drag-free it would overshoot
    assert np.all(demos.durations < free.durations)  # faster throws
    assert simulate_grid(1.0, ThrowScenario(drag=0.0)).flight.model.drag == 0.0
    both = CliRunner().invoke(cli, ["simulate", "--ball", "tennis", "--drag", "0.01", "--out", str(tmp_path / "x")])
    assert both.exit_code == 2 and "give --ball or --drag, not both" in both.output
    bad = CliRunner().invoke(cli, ["simulate", "--drag", "-1", "--out", str(tmp_path / "x")])
    assert bad.exit_code == 2 and "out of range" in bad.output
    paths = simulate_recordings(
        1.0, tmp_path / "r", 8, SessionOptions(rate_hz=100.0), ("mcap",), 0, ThrowScenario(drag=0.01)
    )
    assert json.loads((tmp_path / "r" / "truth.json").read_text())[0]["drag_per_m"] == 0.01 and len(paths) == 2
