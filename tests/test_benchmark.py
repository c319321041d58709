import json

import numpy as np
import pytest

from pipeline.benchmark import merge_bench, speed, tables_markdown, ude2007
from pipeline.domain.paper import CELLS, PAPER_CARTESIAN_CM

pytestmark = pytest.mark.slow


def test_small_protocol_run_writes_tables_and_figures(tmp_path):
    rows = ude2007(tmp_path / "u", grids=(1.0,), test_spacing=0.25, bench_json=tmp_path / "b.json",
                   profile_txt=tmp_path / "p.txt")  # fmt: skip
    (entry,) = json.loads((tmp_path / "b.json").read_text())
    assert entry["name"] == "ude2007_protocol_s" and entry["detail"]["conditions"] == 8  # spaces x fits x frames
    assert entry["value"] > 0 and entry["baseline_value"] > entry["detail"]["conditions_sum_s"] > 0
    assert (tmp_path / "p.txt").read_text().startswith("# Profile of pipeline benchmark ude2007: its heaviest")
    # the conditions run in worker processes; one process gives the same rows
    serial = ude2007(tmp_path / "s", grids=(1.0,), test_spacing=0.25, joint_space=False, workers=1)
    assert [r for r in rows if r["space"] == "cartesian"] == serial
    assert len(rows) == 2 * 2 * 2 * 4 + 2  # spaces x fits x frames x methods, and the flight-aimed default per space
    aimed = [r for r in rows if r["aim"] == "flight"]
    rows = [r for r in rows if r["aim"] == "none"]
    assert {r["n_examples"] for r in rows} == {15} and {r["n_test"] for r in rows} == {153}
    defaults = [r for r in rows if r["default"]]
    assert [(r["space"], r["method"], r["frame"]) for r in defaults] == [
        ("cartesian", "linear", "goal_facing"),
        ("joint", "linear", "goal_facing"),
    ]
    for r in rows:
        assert set(CELLS) <= set(r) and r["space"] in ("cartesian", "joint")
    by = {(r["method"], r["fit"], r["frame"]): r for r in rows if r["space"] == "cartesian"}
    # the paper's method in the paper's setting errs by centimetres, like the paper's Table I
    paper = by[("constant", "pos+vel", "world")]
    assert 0.3 < paper["mean_full_cm"] / PAPER_CARTESIAN_CM["pos+vel"][1.0]["mean_full_cm"] < 3
    # the README's headline for the 1.0 m grid (13041 test goals): default 0.96 cm mean, paper's method 13.61 cm;
    # on this coarser test grid within 2x of both
    cart = next(r for r in defaults if r["space"] == "cartesian")
    assert 0.96 / 2 < cart["mean_full_cm"] < 0.96 * 2, cart
    assert 13.61 / 2 < paper["mean_full_cm"] < 13.61 * 2, paper
    # the default beats nearest-example reuse by far
    assert defaults[0]["mean_full_cm"] < by[("nearest", "pos+vel", "world")]["mean_full_cm"] / 5
    # the flight aim fixes the range; on designed throws in the goal-facing plane little is left
    for r in aimed:
        same = next(d for d in defaults if d["space"] == r["space"])
        assert r["mean_full_cm"] < same["mean_full_cm"] / 10, (r, same)
    saved = json.loads((tmp_path / "u" / "tables.json").read_text())
    assert sorted(map(json.dumps, saved)) == sorted(map(json.dumps, rows + aimed))
    md = (tmp_path / "u" / "tables.md").read_text()
    assert "| 1 | **paper** | world | 9.85 | 6.37 | 37.71 | 13.23 | |" in md
    assert "With `build`'s default flight aim" in md
    # the robot experiment within the arm's limits, beside the paper's 3.36 cm
    robot = json.loads((tmp_path / "u" / "robot.json").read_text())
    line = {r["aim"]: r for r in robot if r["protocol"] == "line"}
    assert line["none"]["n_examples"] == 5 and line["none"]["n_test"] == 71
    assert 0.5 < line["none"]["mean_cm"] < 3.36 * 2 and line["flight"]["mean_cm"] < line["none"]["mean_cm"]
    assert all(r["over_limits"] == 0 for r in robot)
    assert "| line | 5 | 71 | none | 1 |" in md and "| 3.36 |" in md
    for png in ("fig2_velocity_profiles.png", "fig3_error_heatmap.png"):
        assert (tmp_path / "u" / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_markdown_ratio_row():
    row = {
        "method": "linear",
        "space": "cartesian",
        "fit": "pos+vel",
        "frame": "goal_facing",
        "grid_m": 0.5,
        "n_test": 1,
        "n_knots": 3,
        "default": True,
        "aim": "none",
        "mean_full_cm": 1.125,
        "mean_reduced_cm": 0.7,
        "max_full_cm": 6.895,
        "max_reduced_cm": 3.005,
    }
    assert "| 0.5 | 2.0x | 2.0x | 2.0x | 2.0x |" in tables_markdown([row])


def test_merge_bench_replaces_same_name(tmp_path):
    f = tmp_path / "bench.json"
    merge_bench(f, [{"name": "a", "value": 1}, {"name": "b", "value": 2}])
    merge_bench(f, [{"name": "a", "value": 3}])
    assert sorted((e["name"], e["value"]) for e in json.loads(f.read_text())) == [("a", 3), ("b", 2)]


def test_speed_entries_are_well_formed(tmp_path):
    entries = speed(tmp_path / "bench.json", n_goals=40, n_naive=2, grid=1.0)
    for e in entries:
        assert set(e) >= {"name", "value", "unit", "baseline", "baseline_value", "ratio"}
        assert e["value"] > 0 and e["baseline_value"] > 0 and np.isfinite(e["ratio"])
    for e in entries[:2]:
        d = e["detail"]  # batched and naive solve the same problem: within what float64 guarantees of it
        assert d["max_difference"] <= d["difference_bound"] < 1e-6
        assert d["flops_per_goal"] > 0 and d["peak_gflops"] > 0 and 0 < d["peak_fraction"] < 1
        assert d["gflops"] == pytest.approx(d["flops_per_goal"] / e["value"] / 1e9)
    assert entries[1]["detail"]["flops_per_goal"] > 4 * entries[0]["detail"]["flops_per_goal"]  # P = 3 vs 1
    enc = entries[2]
    assert enc["name"] == "mcap_per_sample_encoding" and enc["detail"]["bytes_identical"] is True


def test_the_flop_model_of_a_goal_solve():
    from pipeline.benchmark import synthesis_flops

    # constant model, 1 example, a diagonal Gram (band 1), 1 dimension: moments 2 N + 2 N, Cholesky 2 N, solves 4 N
    assert synthesis_flops(10, 1, 1, 1, 1.0) == 2 * 10 + 2 * 10 + 10 * 1 * 2 + 4 * 10
    base = synthesis_flops(29, 6, 3, 3, 5.0)
    extra = synthesis_flops(29, 6, 3, 3, 6.0) - base  # one more supporting example: its moments only
    assert extra == pytest.approx(2 * (6 * 29 * 6 + 3 * 29 * 3))


def test_ingest_speed_entry(tmp_path):
    from pipeline.benchmark import ingest_speed
    from pipeline.core.session import SessionOptions, simulate_session
    from pipeline.core.throw_design import ThrowScenario
    from pipeline.io import mocap_recording

    s = simulate_session(ThrowScenario().area_grid(1.0)[:1], options=SessionOptions(rate_hz=100.0))
    path = mocap_recording.write_mcap(s, tmp_path / "a.mcap")
    (tmp_path / "map.toml").write_text(mocap_recording.TOPIC_MAP)
    (e,) = ingest_speed(tmp_path / "b.json", [path], tmp_path / "map.toml", repeats=1)
    assert e["name"] == "ingest_mcap_per_message" and e["unit"] == "s/message"
    assert e["detail"]["messages"] > 0 and e["value"] > 0 and e["baseline_value"] > 0


def test_ik_speed_entry(tmp_path):
    from pipeline.benchmark import ik_speed

    (e,) = ik_speed(tmp_path / "b.json", grid=1.0, n_cold=5)
    assert e["name"] == "retarget_ik_per_sample" and e["detail"]["worst_residual_m"] < 1e-4
    assert e["detail"]["samples"] > 0 and e["value"] > 0 and e["baseline_value"] > 0


def test_profile_says_where_the_time_goes(tmp_path):
    from pipeline.benchmark import profiled
    from pipeline.io.atomic import OutputError

    def work() -> int:
        return sum(i * i for i in range(20000))

    assert profiled("a test", tmp_path / "p.txt", work) == work()
    text = (tmp_path / "p.txt").read_text()
    assert text.startswith("# Profile of a test") and "Ordered by: cumulative time" in text and "work" in text
    assert profiled("again", tmp_path / "p.txt", work) == work()  # our own earlier profile is replaced
    (tmp_path / "notes.txt").write_text("my notes\n")
    with pytest.raises(OutputError, match="notes.txt"):
        profiled("a test", tmp_path / "notes.txt", work)
    assert (tmp_path / "notes.txt").read_text() == "my notes\n"


def test_the_proposed_demonstrations_beat_random_and_regular_ones(tmp_path):
    """Five throws added where the report proposes lower the area's mean and max landing error more than
    five at random (the mean of the draws) or on a regular refinement."""
    from pipeline.benchmark import next_demonstrations

    d = next_demonstrations(tmp_path / "next", draws=4)
    assert d["proposed"]["mean_cm"] < min(d["random"]["mean_cm"], d["regular"]["mean_cm"]) < d["before"]["mean_cm"]
    assert d["proposed"]["max_cm"] < min(d["random"]["max_cm"], d["regular"]["max_cm"])
    assert "| proposed (the report's next goals) |" in (tmp_path / "next" / "next.md").read_text()
