"""Segmentation of simulated lab recordings (written and read back by the real writers and readers)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from pipeline.core.session import SessionOptions, simulate_session
from pipeline.core.throw_design import ThrowScenario
from pipeline.domain.demonstrations import Demonstrations
from pipeline.ingest import run as ingest_run
from pipeline.io.topic_map import TopicMap
from pipeline.segment import SegmentError, SegmentOptions, SegmentReport, compare_truth, segment, segment_recording
from pipeline.simulate import simulate_recordings

pytestmark = pytest.mark.slow

MAP = TopicMap.from_dict(
    {"hand": {"topic": "/tf", "child_frame": "mocap/right_hand"}, "ball": {"topic": "/tf", "child_frame": "mocap/ball"},
     "target": {"topic": "/basket/position"}}
)  # fmt: skip


def _segmented(tmp_path, rate, misses=(), seed=0, rest=(0.8, 1.4), noise=0.0015):
    opts = SessionOptions(rate_hz=rate, misses=misses, rest_s=rest, noise_m=noise)
    recs = simulate_recordings(1.0, tmp_path / "rec", throws_per_file=8, options=opts, formats=("mcap",), seed=seed)
    ingest_run(recs, MAP, tmp_path / "ing")
    demos, report = segment(tmp_path / "ing")
    return demos, report, compare_truth(demos, tmp_path / "rec" / "truth.json")


@pytest.mark.parametrize("rate", [500.0, 120.0])
def test_throw_count_release_and_goal_accuracy(tmp_path, rate):
    demos, report, c = _segmented(tmp_path, rate)
    assert c["found"] == c["matched"] == c["true"] == 15
    assert np.max(np.abs(c["release_error_s"])) < 1.0 / rate  # within one sample
    assert np.max(c["goal_error_m"]) < 0.005
    assert all(th.release_method == "ball" for th in report.throws)
    assert sum("not a throw" in r[3] for r in report.rejected) == 15 - 2  # the fetches between throws
    assert report.pivot == pytest.approx(ThrowScenario().base_xy, abs=0.01)
    # every example starts and ends at rest and is traced back to its recording
    for t, v, src in zip(demos.times, demos.velocities, demos.sources, strict=True):
        assert np.linalg.norm(v[0]) < 0.2 and np.linalg.norm(v[-1]) < 0.2 and "#t=" in src and t[0] >= 0


def test_unseen_rates_rest_and_misses_relabeled(tmp_path):
    demos, report, c = _segmented(tmp_path, 200.0, misses=(2, 5), seed=4, rest=(0.4, 0.7), noise=0.002)
    assert c["found"] == 15
    assert np.max(np.abs(c["release_error_s"])) < 1.0 / 200.0
    assert np.max(c["goal_error_m"]) < 0.005  # a miss's goal is where it landed
    assert demos.outcomes.count("relabeled") == 4  # two per file, two files
    text = report.markdown(SegmentOptions())
    assert "misses relabeled with where they landed: 4" in text
    dropped, _ = segment(tmp_path / "ing", SegmentOptions(only_hits=True))
    assert len(dropped) == 11


def test_library_from_segmented_recordings_lands_near_goals(tmp_path):
    from pipeline.core.ballistics import landing_error
    from pipeline.domain.library import BuildOptions, Library
    from pipeline.domain.synthesis import synthesize_many

    opts = SessionOptions(rate_hz=250.0)
    recs = simulate_recordings(0.5, tmp_path / "rec", throws_per_file=15, options=opts, formats=("mcap",))
    ingest_run(recs, MAP, tmp_path / "ing")
    demos, _ = segment(tmp_path / "ing")
    lib = Library.build(demos, BuildOptions(kernel_neighbors=3, timing="local"))
    rng = np.random.default_rng(1)
    goals = np.column_stack([rng.uniform(1.5, 4.9, 40), rng.uniform(0.4, 1.8, 40)])
    p, v = synthesize_many(lib, goals).release
    err = landing_error(p, v, goals, demos.goal_height)
    assert np.mean(err) < 0.05 and np.max(err) < 0.2, (np.mean(err), np.max(err))


def test_bad_input(tmp_path):
    sc = ThrowScenario()
    s = simulate_session(sc.area_grid(1.0)[:2], options=SessionOptions(rate_hz=200.0))
    t, hand, ball = s.t, s.hand, s.ball
    seen = np.isfinite(hand[:, 0])
    rest_only = (t[seen][:400], np.repeat(hand[seen][:1], 400, axis=0))
    rep = SegmentReport()
    assert segment_recording("r", "rec.mcap", rest_only, None, None, np.array([]), SegmentOptions(), rep) == []
    # no ball: the release falls back to the hand's peak speed, flagged as an estimate; no target: no goal
    rep = SegmentReport()
    assert (
        segment_recording("r", "rec.mcap", (t[seen], hand[seen]), None, None, np.array([]), SegmentOptions(), rep) == []
    )
    assert sum("no target is tracked" in r[3] for r in rep.rejected) == 2
    bt = s.basket_t
    target = (bt, s.basket.copy())
    throws = segment_recording(
        "r", "rec.mcap", (t[seen], hand[seen]), None, target, np.array([]), SegmentOptions(), SegmentReport()
    )
    assert [th.release_method for th in throws] == ["peak_speed (estimate)"] * 2
    # a target that jumps during a throw
    moved = s.basket.copy()
    first = s.throws[0]
    moved[(bt > first.release_s) & (bt < first.end_s + 0.2)] += [0.5, 0.0, 0.0]
    rep = SegmentReport()
    segment_recording("r", "rec.mcap", (t[seen], hand[seen]), None, (bt, moved), np.array([]), SegmentOptions(), rep)
    assert any(r[3].startswith("the target moved 0.5") for r in rep.rejected)
    # a long occlusion gap inside a throw, and a short one across the release
    long_gap = seen & ~((t > first.release_s - 0.1) & (t < first.release_s - 0.02))
    rep = SegmentReport()
    short_max = SegmentOptions(max_gap_s=0.05)
    segment_recording("r", "rec.mcap", (t[long_gap], hand[long_gap]), None, target, np.array([]), short_max, rep)
    assert any(r[3].startswith("occlusion gap of 8") and "(max 50 ms" in r[3] for r in rep.rejected)
    rep = SegmentReport()  # by default an 80 ms gap that does not hide the release is bridged
    kept = segment_recording(
        "r", "rec.mcap", (t[long_gap], hand[long_gap]), None, target, np.array([]), SegmentOptions(), rep
    )
    assert len(kept) == 2 and len(rep.gaps) >= 1
    short = seen & ~((t > first.release_s - 0.01) & (t < first.release_s + 0.01))
    vis = np.isfinite(ball[:, 0])
    rep = SegmentReport()
    segment_recording(
        "r", "rec.mcap", (t[short], hand[short]), (t[vis], ball[vis]), target, np.array([]), SegmentOptions(), rep
    )
    assert any(r[3] == "an occlusion gap hides the release" for r in rep.rejected)
    # a release event wins over everything else
    ev = np.array([first.release_s])
    throws = segment_recording(
        "r", "rec.mcap", (t[seen], hand[seen]), None, target, ev, SegmentOptions(), SegmentReport()
    )
    assert throws[0].release_method == "event" and throws[0].release == first.release_s


def test_cli_segment_writes_demonstrations_and_report(tmp_path):
    from click.testing import CliRunner

    from pipeline.cli import cli

    recs = simulate_recordings(
        1.0, tmp_path / "rec", throws_per_file=8, options=SessionOptions(rate_hz=150.0), formats=("mcap",)
    )
    ingest_run(recs, MAP, tmp_path / "ing")
    res = CliRunner().invoke(cli, ["segment", str(tmp_path / "ing"), "--out", str(tmp_path / "demos")])
    assert res.exit_code == 0, res.output
    demos = Demonstrations.read(tmp_path / "demos")
    assert len(demos) == 15 and demos.base_xy is not None
    assert "# Segmentation report" in (tmp_path / "demos" / "report.md").read_text()
    from pipeline.io.tables import read_dataset

    seg = {k: v.to_pydict() for k, v in read_dataset(tmp_path / "demos", "segmentation").items()}
    assert seg["throws"]["example_id"] == demos.ids
    assert sum(seg["recordings"]["throws"]) == 15 and len(seg["recordings"]["recording_id"]) == 2
    assert sum(seg["recordings"]["rejected"]) == len(seg["rejected"]["reason"]) > 0
    assert seg["recordings"]["hand_rate_hz"] == pytest.approx([150.0, 150.0], rel=1e-3)
    # one flat table per throw answers a question in one SELECT, without joins or list columns, and
    # DuckDB reads only the asked recording's partition (its profile counts the files read)
    duckdb = pytest.importorskip("duckdb")
    throws = tmp_path / "demos" / "throws"
    rec = seg["throws"]["recording_id"][0]
    query = (f"SELECT example_id, release_speed_m_s FROM read_parquet('{throws}/*/*.parquet', hive_partitioning=true) "
             f"WHERE recording = '{rec}' AND release_speed_m_s > 5 ORDER BY release_unix_s")  # fmt: skip
    got = duckdb.sql(query).fetchall()
    flat = pd.read_parquet(throws)
    want = flat[(flat.recording_id == rec) & (flat.release_speed_m_s > 5)].sort_values("release_unix_s")
    assert [g[0] for g in got] == want.example_id.tolist() and 0 < len(got) < len(flat)
    assert files_read(duckdb, query) == 1 and len(list(throws.iterdir())) == 2
    flat = flat.drop(columns="recording")  # the partition, as pandas adds it
    assert not any(pd.api.types.is_list_like(v) for v in flat.iloc[0]) and flat.example_id.tolist() == demos.ids
    assert np.allclose(flat.release_unix_s - flat.start_unix_s, flat.release_time_s, atol=1e-6)
    assert np.allclose(flat.end_time_s, demos.durations)
    assert (flat.segmentation == seg["throws"]["release_method"]).all()
    p, v = demos.release_states()
    assert np.allclose(flat.release_speed_m_s, np.linalg.norm(v, axis=1)) and np.all(np.linalg.norm(v, axis=1) > 2)
    res = CliRunner().invoke(cli, ["segment", str(tmp_path / "nope"), "--out", str(tmp_path / "x")])
    assert res.exit_code == 1 and "not a ingested folder" in res.output


def _wrist_only(tmp_path, rate=120.0, gap=None):
    """Two throws recorded as TF of the wrist only (no ball, no basket), under other names."""
    from pipeline.io import mocap_recording as mr

    session = simulate_session(ThrowScenario().area_grid(1.0)[[2, 9]], options=SessionOptions(rate_hz=rate, gaps=0))
    if gap is not None:  # an occlusion of the hand [t0, t1) s into the session
        session.hand[(session.t >= gap[0]) & (session.t < gap[1])] = np.nan
    frames = mr._frames

    def wrist(*args, **kwargs):
        for log, st, kind, payload in frames(*args, **kwargs):
            if kind == "tf":
                payload = [("vicon/RWRA", p) for c, p in payload if c.endswith("right_hand")]
                if not payload:
                    continue
            if kind != "basket":
                yield log, st, kind, payload

    mr._frames = wrist
    try:
        path = mr.write_mcap(session, tmp_path / "wrist.mcap")
    finally:
        mr._frames = frames
    ingest_run([path], TopicMap.from_dict({"hand": {"topic": "/tf", "child_frame": "vicon/RWRA"}}), tmp_path / "ing")
    return session


def test_wrist_only_recordings_segment_with_a_basket_height_or_a_goals_table(tmp_path):
    session = _wrist_only(tmp_path)
    with pytest.raises(
        SegmentError, match=r"the release state needs a basket height \(--basket-height, or --goals-table\)"
    ):
        segment(tmp_path / "ing")
    with pytest.raises(SegmentError, match=r"never descends through the basket height 10 m \(check --basket-height"):
        segment(tmp_path / "ing", SegmentOptions(basket_height=10.0))  # given, but out of reach: not "give it"
    demos, _ = segment(tmp_path / "ing", SegmentOptions(basket_height=0.3))
    truth = np.array([t.landing for t in session.throws])
    # from the wrist's state at the peak-speed release estimate: within the basket radius of the true landing
    assert len(demos) == 2 and np.max(np.linalg.norm(demos.goals - truth, axis=1)) < 0.15
    table = tmp_path / "goals.csv"
    table.write_text("recording_id,throw,basket_x,basket_y,basket_height_m\nwrist,0,3.2,0.1,0.3\nwrist,1,5.2,1.1,0.3\n")
    demos, _ = segment(tmp_path / "ing", SegmentOptions(goals_table=table))
    assert demos.goals.tolist() == [[3.2, 0.1], [5.2, 1.1]] and demos.goal_height == 0.3
    assert demos.outcomes == ["unobserved", "unobserved"]  # no ball: hit or miss is not known
    # and no drag can be fitted: drag-free is assumed, and said, or the ball is given
    demos, report = segment(tmp_path / "ing", SegmentOptions(goals_table=table))
    assert demos.flight.source == "no ball tracked" and demos.flight.model.drag == 0.0
    assert "drag-free assumed: no ball flight is tracked" in report.markdown(SegmentOptions())
    given, _ = segment(tmp_path / "ing", SegmentOptions(goals_table=table, drag=0.0205))
    assert given.flight.source == "given" and given.flight.model.drag == 0.0205


def test_a_long_gap_away_from_the_release_is_bridged(tmp_path):
    session = _wrist_only(tmp_path, rate=100.0)
    t0 = session.throws[0].start_s + 0.05  # 70 ms, early in the wind-up
    _wrist_only(tmp_path / "g", rate=100.0, gap=(t0, t0 + 0.07))
    demos, report = segment(tmp_path / "g" / "ing", SegmentOptions(basket_height=0.3))
    assert len(demos) == 2 and len(report.gaps) >= 1


def test_no_throw_found_still_writes_the_report(tmp_path):
    from click.testing import CliRunner

    from pipeline.cli import cli

    _wrist_only(tmp_path)
    res = CliRunner().invoke(
        cli, ["segment", str(tmp_path / "ing"), "--out", str(tmp_path / "d"), "--min-peak-speed", "50"]
    )
    assert res.exit_code == 1 and "no throw found in 1 recording(s)" in res.output and "report.md" in res.output
    report = (tmp_path / "d" / "report.md").read_text()
    assert "--min-peak-speed" in report and "Rejected candidates" in report


@pytest.mark.parametrize("down", ["lie", "bounce"])
def test_unseen_100hz_set_with_balls_that_land_default_options(tmp_path, down):
    """Vicon-rate recordings whose balls lie or bounce where they land, misses, 1 mm noise; defaults end to end."""
    from pipeline.core.ballistics import landing_error
    from pipeline.domain.library import BuildOptions, Library
    from pipeline.domain.synthesis import synthesize_many

    opts = SessionOptions(rate_hz=100.0, misses=(2, 5), noise_m=0.001, ball_down=down)
    recs = simulate_recordings(0.5, tmp_path / "rec", throws_per_file=12, options=opts, formats=("mcap",), seed=11)
    ingest_run(recs, MAP, tmp_path / "ing")
    demos, _ = segment(tmp_path / "ing")
    c = compare_truth(demos, tmp_path / "rec" / "truth.json")
    assert c["found"] == c["matched"] == c["true"] == 45
    assert np.max(np.abs(c["release_error_s"])) < 1.0 / 100.0  # within one frame
    assert np.max(c["goal_error_m"]) < 0.005  # relabelled goals where the ball crossed the basket height
    assert demos.outcomes.count("relabeled") == 8  # every true miss, no hit taken for one
    lib = Library.build(demos)
    m = lib.manifest
    assert m.fit.kernel_neighbors == 3 and m.timing.mode == "local" and m.timing.aim == "flight"  # from the data
    rng = np.random.default_rng(1)
    goals = np.column_stack([rng.uniform(1.5, 4.9, 40), rng.uniform(0.3, 1.9, 40)])
    batch = synthesize_many(lib, goals, max_miss=np.inf)
    p, v = batch.release
    err = landing_error(p, v, goals, demos.goal_height)  # the simulator's physics: the ball leaves with the hand
    assert np.all(np.isfinite(err)) and np.mean(err) < 0.01, np.mean(err)  # measured 0.73 cm (lie)
    # the paper's timing alone (no aim) misses by more: the flight aim is what gets under 1 cm
    plain = synthesize_many(Library.build(demos, BuildOptions(aim="none")), goals, max_miss=np.inf)
    before = landing_error(*plain.release, goals, demos.goal_height)
    assert np.mean(before) > 1.5 * np.mean(err), (np.mean(before), np.mean(err))


def test_a_tennis_balls_drag_is_fitted_and_its_throws_reach_their_goals(tmp_path):
    """Recordings of a ball with drag (written by the real writers): segmentation fits the drag, the library
    aims with it, and the throws land where the real ball would (judged by the flight it was recorded with)."""
    from pipeline.core.ballistics import BALLS, FlightModel
    from pipeline.domain.library import Library
    from pipeline.domain.synthesis import synthesize_many

    k = BALLS["tennis"]
    opts = SessionOptions(rate_hz=200.0, noise_m=0.001, misses=(1,), ball_down="lie")
    recs = simulate_recordings(1.0, tmp_path / "rec", 8, opts, ("mcap",), 3, ThrowScenario(drag=k))
    ingest_run(recs, MAP, tmp_path / "ing")
    demos, report = segment(tmp_path / "ing")
    c = compare_truth(demos, tmp_path / "rec" / "truth.json")
    assert c["found"] == 15 and np.max(np.abs(c["release_error_s"])) < 1 / 200 and np.max(c["goal_error_m"]) < 0.005
    fl = demos.flight
    assert fl.source == "fitted" and abs(fl.model.drag - k) < 5 * fl.sigma and fl.sigma < 0.01 * k
    assert fl.rms_m < 2.5e-3 < fl.rms_drag_free_m  # the model explains the flights, a drag-free one does not
    text = report.markdown(SegmentOptions())
    assert "## Ball flight" in text and f"k = {fl.model.drag:.5f}" in text
    seg = report.tables(demos.ids)["throws"].to_pydict()
    assert min(seg["flight_samples"]) > 50 and max(seg["flight_rms_m"]) < 4e-3
    demos.write(tmp_path / "dem")
    assert Demonstrations.read(tmp_path / "dem").flight == fl  # the model travels with the written folder

    true = FlightModel(k)
    goals = np.stack(np.meshgrid(np.linspace(1.5, 4.9, 6), np.linspace(0.3, 1.9, 4)), -1).reshape(-1, 2)
    lib = Library.build(demos)
    assert lib.flight == fl.model and "quadratic drag" in lib.manifest.choices["aim"]
    batch = synthesize_many(lib, goals, max_miss=np.inf)
    assert batch.ok.all()
    err = true.landing_error(*batch.release, goals, lib.manifest.goal_height)
    # the prediction written into every file is the real landing (the fitted k is the true one to 0.1 %)
    assert np.max(np.abs(batch.landing_error - err)) < 2e-3
    given, _ = segment(tmp_path / "ing", SegmentOptions(drag=0.0))  # told it is drag-free: the old behaviour
    assert given.flight.source == "given" and given.flight.model.drag == 0.0
    free = synthesize_many(Library.build(given), goals, max_miss=np.inf)
    err_free = true.landing_error(*free.release, goals, lib.manifest.goal_height)
    assert np.mean(err) < 0.02 and np.mean(err) < np.mean(err_free) / 3, (np.mean(err), np.mean(err_free))


def test_reasons_are_summarized_with_their_numbers():
    from pipeline.segment import summarize_reasons

    text = summarize_reasons(
        [
            "peak hand speed 0.31 m/s < 1.5 (not a throw; --min-peak-speed)",
            "peak hand speed 1.22 m/s < 1.5 (not a throw; --min-peak-speed)",
            "lasts 0.244 s < 0.25 s (--min-duration)",
        ]
    )
    assert text == (
        "2 x peak hand speed 0.31-1.22 m/s < 1.5 (not a throw; --min-peak-speed); "
        "1 x lasts 0.244 s < 0.25 s (--min-duration)"
    )
    assert "#" not in text


def test_a_short_precise_throw_is_timed_from_rest_at_its_own_noise_floor():
    """An arm's encoders give a hand path without noise: a 0.26 s throw reaches the 0.1 m/s rest threshold
    late on both sides (0.24 s between them), but it moves for 0.26 s above the track's own floor."""
    from pipeline.core import segmentation as seg

    rate = 500.0
    t = np.arange(0.0, 3.0, 1 / rate)
    tau = np.clip((t - 1.0) / 0.26, 0, 1)
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    hand = np.column_stack([0.45 * s, np.zeros_like(t), np.full_like(t, 1.0)])
    speed = np.linalg.norm(seg.smooth_track(t, hand, SegmentOptions().detect_smooth_s)[1], axis=1)
    ((i0, i1),) = seg.movements(t, speed, 0.5, 0.1, 0.15)
    assert t[i1] - t[i0] < 0.25  # what the hysteresis alone would have judged: rejected
    rep = SegmentReport()
    found = segment_recording("arm", "arm.mcap", (t, hand), None, None, np.array([]),
                              SegmentOptions(basket_height=0.3), rep)  # fmt: skip
    assert len(found) == 1 and not rep.rejected
    short = np.column_stack([0.45 * np.clip((t - 1.0) / 0.1, 0, 1) ** 3, np.zeros_like(t), np.ones_like(t)])
    rep = SegmentReport()
    segment_recording("arm", "arm.mcap", (t, short), None, None, np.array([]), SegmentOptions(basket_height=0.3), rep)
    assert any("above the track's rest speed 0.002 m/s < 0.25 s (--min-duration)" in r[3] for r in rep.rejected)


def files_read(duckdb, query):
    """How many Parquet files DuckDB opened to answer ``query`` (from its JSON profile)."""
    con = duckdb.connect()
    con.sql("PRAGMA enable_profiling='json'")
    profile = json.loads(con.sql(f"EXPLAIN ANALYZE {query}").fetchall()[0][1])

    def scans(node):
        info = node.get("extra_info", {})
        if info.get("Function") == "READ_PARQUET":
            yield int(info["Total Files Read"])
        for child in node.get("children", node.get("operator", [])):
            yield from scans(child)

    (n,) = scans(profile)
    return n
