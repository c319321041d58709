"""`pipeline report`: HTML + Markdown for demonstration sets and libraries, checked in a real browser."""

from __future__ import annotations

import re

import numpy as np
import pytest
from click.testing import CliRunner

from pipeline.cli import cli
from pipeline.io.browser import check_page, find_chromium, screenshot
from pipeline.report import ReportError, ReportOptions, run

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A set the project has not seen: segmented from recordings at 200 Hz with misses and gaps."""
    from pipeline.core.session import SessionOptions
    from pipeline.ingest import run as ingest_run
    from pipeline.io import mocap_recording
    from pipeline.io.topic_map import TopicMap
    from pipeline.segment import SegmentOptions
    from pipeline.segment import run as segment_run
    from pipeline.simulate import simulate_recordings

    d = tmp_path_factory.mktemp("recorded")
    opts = SessionOptions(rate_hz=200.0, misses=(3,), noise_m=0.002)
    recs = simulate_recordings(0.5, d / "rec", throws_per_file=15, options=opts, formats=("mcap",), seed=11)
    ingest_run(recs, TopicMap.from_dict(_toml(mocap_recording.TOPIC_MAP)), d / "ing")
    segment_run(d / "ing", d / "demos", SegmentOptions())
    return d / "demos"


def _toml(text):
    import tomllib

    return tomllib.loads(text)


def test_report_of_a_library_and_joint_demonstrations_side_by_side(tmp_path, library_dir, demos_1m):
    from pipeline.domain.retargeting import RetargetOptions
    from pipeline.retarget import run as retarget_run

    demos_1m.write(tmp_path / "d")
    retarget_run(tmp_path / "d", tmp_path / "joint", RetargetOptions())
    sets = run([library_dir, tmp_path / "joint"], tmp_path / "rep", ReportOptions(loo="shared"))
    assert [s.kind for s in sets] == ["library", "demonstrations"]
    out = tmp_path / "rep"
    page = (out / "index.html").read_text()
    md = (out / "summary.md").read_text()
    images = re.findall(r"<img src='([^']+)'", page)
    assert images and all((out / src).is_file() for src in images)
    for key in ("velocity", "timing", "fit", "coverage", "loo"):
        assert f"set1_{key}.png" in images and f"set2_{key}.png" in images
    assert "set2_ik.png" in images and "set2_limits.png" in images and "set1_ik.png" not in images
    assert "worst IK residual (mm)" in md and "Joint limits exceeded in joint" in page
    from pipeline.io.tables import read_dataset

    loo = read_dataset(out, "evaluation")["loo"].to_pylist()
    assert len(loo) == 4 * (45 + 15) and {r["set"] for r in loo} == {"library", "joint"}
    joint_lin = [r for r in loo if r["set"] == "joint" and r["method"] == "linear"]
    assert all(r["landing_error_m"] is not None for r in joint_lin)
    assert np.median([r["landing_error_m"] for r in joint_lin]) < 0.4  # 15 examples 1 m apart: coarse
    # evaluation.mcap: both sets' folds, one after the other; the joint set's arms as two prefixed TF trees
    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_typestore

    std = get_typestore(Stores.ROS2_HUMBLE)
    sets_seen, roots = [], set()
    with open(out / "evaluation.mcap", "rb") as f:
        for _, ch, m in make_reader(f).iter_messages(topics=["/evaluation/fold", "/tf_static"]):
            if ch.topic == "/evaluation/fold":
                sets_seen.append(
                    __import__("json").loads(std.deserialize_cdr(m.data, "std_msgs/msg/String").data)["set"]
                )
            else:
                roots |= {t.child_frame_id for t in std.deserialize_cdr(m.data, "tf2_msgs/msg/TFMessage").transforms}
    assert sets_seen == ["library"] * 45 + ["joint"] * 15
    assert {"recorded/base_link", "synthesized/base_link"} <= roots


def test_leave_one_out_on_an_unseen_recorded_set_needs_no_simulator(tmp_path, recorded, monkeypatch):
    import pipeline.core.session
    import pipeline.core.throw_design
    import pipeline.domain.designed
    import pipeline.simulate

    def forbidden(*args, **kwargs):
        raise AssertionError("the report must not simulate anything")

    for mod, name in (
        (pipeline.core.throw_design, "design_throw"),
        (pipeline.core.throw_design, "design_release"),
        (pipeline.simulate, "simulate_grid"),
        (pipeline.domain.designed, "simulate_grid"),
        (pipeline.core.session, "simulate_session"),
    ):
        monkeypatch.setattr(mod, name, forbidden)
    from pipeline.domain.library import BuildOptions

    opts = ReportOptions(build=BuildOptions(kernel_neighbors=3, timing="local"))
    (s,) = run([recorded], tmp_path / "rep", opts)
    assert s.loo_mode == "refit" and s.segmentation is not None
    lin = [r for r in s.loo if r.method == "linear" and not r.refused]
    assert len(lin) >= 40 and np.median([r.landing_error_m for r in lin]) < 0.05
    md = (tmp_path / "rep" / "summary.md").read_text()
    assert "| throws found / candidates rejected | 45 /" in md and "| release detection | ball 45 |" in md
    assert "relabeled 3" in md and "| hand rate (Hz) | 200 |" in md
    assert "Candidates rejected, by reason" in md


@pytest.mark.skipif(find_chromium() is None, reason="Chromium is not installed (Debian: apt-get install chromium)")
def test_report_opens_in_headless_chromium_with_every_figure(tmp_path, recorded):
    from pipeline.domain.library import BuildOptions

    run([recorded], tmp_path / "rep", ReportOptions(loo="shared", build=BuildOptions(kernel_neighbors=3)))
    page = tmp_path / "rep" / "index.html"
    check = check_page(page)
    n_img = len(re.findall(r"<img ", page.read_text()))
    assert check.ok and check.total == n_img >= 5 and not check.broken and check.title.startswith("Library report")
    # the check itself fails on a missing figure
    (tmp_path / "rep" / "set1_coverage.png").unlink()
    bad = check_page(page)
    assert not bad.ok and bad.broken == ("set1_coverage.png",)
    shot = screenshot(page, tmp_path / "shot.png", height=3000)
    import matplotlib.image

    img = matplotlib.image.imread(shot)
    assert img.shape[:2] == (3000, 1400) and img.std() > 0.05  # not a blank page


def test_bad_inputs(tmp_path, library_dir):
    with pytest.raises(ReportError, match="nope: not a demonstrations or library folder"):
        run([tmp_path / "nope"], tmp_path / "rep")
    with pytest.raises(ReportError, match="no tables.json"):
        run([library_dir], tmp_path / "rep", ReportOptions(loo="off", benchmark=tmp_path))
    with pytest.raises(ReportError, match="refit needs the library's demonstrations"):
        run([library_dir], tmp_path / "rep", ReportOptions(loo="refit"))
    assert not (tmp_path / "rep").exists()
    res = CliRunner().invoke(cli, ["report", str(tmp_path / "nope"), "--out", str(tmp_path / "rep")])
    assert res.exit_code == 1 and res.output.count("\n") == 1 and "not a demonstrations or library folder" in res.output
    assert not (tmp_path / "rep").exists()


def test_cli_report_prints_the_headline(tmp_path, library_dir):
    res = CliRunner().invoke(cli, ["report", str(library_dir), "--out", str(tmp_path / "rep"), "--quiet"])
    assert res.exit_code == 0, res.output
    assert "leave-one-out (shared) linear: landing error mean" in res.output and "index.html" in res.output


def test_the_readme_figures_of_the_shipped_recordings(tmp_path):
    """README: segmentation finds all 45 throws; leave-one-out (linear) lands 1.2 cm from the held-out goal
    on average (5.6 cm at worst), nearest 2.0 cm (3.6, 11.8 and 28.2 cm with the paper's timing alone, `--aim
    none`). Asserted within 2x."""
    from pipeline.domain.evaluation import loo_summary
    from pipeline.domain.library import BuildOptions
    from pipeline.ingest import run as ingest_run
    from pipeline.io.topic_map import TopicMap
    from pipeline.segment import SegmentOptions
    from pipeline.segment import run as segment_run

    from .conftest import REPO

    sim = REPO / "recordings" / "sim"
    ingest_run(sorted(sim.glob("*.mcap")), TopicMap.load(sim / "topic_map.toml"), tmp_path / "ing")
    demos, _ = segment_run(tmp_path / "ing", tmp_path / "demos", SegmentOptions())
    assert len(demos) == 45
    opts = ReportOptions(build=BuildOptions(kernel_neighbors=3, timing="local"), methods=("linear", "nearest"))
    (s,) = run([tmp_path / "demos"], tmp_path / "rep", opts)
    summary = {r["method"]: r for r in loo_summary(s.loo)}
    assert 1.24 / 2 < summary["linear"]["landing_mean_m"] * 100 < 1.24 * 2, summary["linear"]
    assert 5.6 / 2 < summary["linear"]["landing_max_m"] * 100 < 5.6 * 2, summary["linear"]
    assert 1.97 / 2 < summary["nearest"]["landing_mean_m"] * 100 < 1.97 * 2, summary["nearest"]
    # evaluation.mcap: every fold of the default method, read back with mcap and the ROS 2 definitions
    _check_evaluation_mcap(tmp_path / "rep", s, demos)
    # how sure: the 90 % radius holds for 85-95 % of the held-out throws; where to demonstrate next
    from pipeline.report import calibration_rows
    from pipeline.synthesize import read_goals

    rows = calibration_rows(s)
    assert [r[0].split(" (")[0] for r in rows] == [
        "the library's radius model",
        "learned from these refit folds, each held out in turn",
    ]
    held = [float(r[2].rstrip("%")) / 100 for r in rows]
    assert all(0.85 <= h <= 0.95 for h in held), rows
    md = (tmp_path / "rep" / "summary.md").read_text()
    assert "## How sure: the 90 % landing radius of demos" in md and "## Where to demonstrate next in demos" in md
    proposed = read_goals(tmp_path / "rep" / "next_goals.csv", 2)
    assert proposed.goals.shape == (5, 2) and not any(proposed.errors)  # a goals file synthesize reads


def test_repeated_targets_show_their_spread(tmp_path, demos_1m):
    from pipeline.report import repeat_spread

    idx = [i for i in range(len(demos_1m)) for _ in range(2)]
    rep = demos_1m.subset(idx)
    rep.ids = [f"{e}_{k}" for k, e in enumerate(rep.ids)]
    rep.release_times = rep.release_times + np.tile([0.0, 0.004], len(demos_1m))  # a repeat 4 ms later
    rep.write(tmp_path / "rep")
    (s,) = run([tmp_path / "rep"], tmp_path / "out", ReportOptions(loo="off"))
    rows = repeat_spread(s)
    assert len(rows) == 15 and all(r[1] == "2" and r[3] == "2.0" for r in rows)  # std of (0, 4) ms
    assert all(float(r[4]) > 0 for r in rows)  # a later release lands elsewhere
    assert "Repeated targets in rep" in (tmp_path / "out" / "summary.md").read_text()


def test_report_reads_a_librarys_demonstrations_only_beside_it(tmp_path, demos_1m):
    import json
    import shutil

    from pipeline.domain.library import Library
    from pipeline.report import ReportOptions, load_set

    demos_1m.write(tmp_path / "a" / "demos")
    Library.build(demos_1m, source=tmp_path / "a" / "demos").save(tmp_path / "a" / "lib")
    assert load_set(tmp_path / "a" / "lib", ReportOptions()).demos is not None  # beside it: read
    shutil.copytree(tmp_path / "a" / "demos", tmp_path / "elsewhere" / "demos")
    manifest = tmp_path / "a" / "lib" / "manifest.json"
    doc = json.loads(manifest.read_text())
    doc["source"] = "../../elsewhere/demos"  # edited to point out of the library's parent
    manifest.write_text(json.dumps(doc))
    assert load_set(tmp_path / "a" / "lib", ReportOptions()).demos is None  # never opened


def _check_evaluation_mcap(rep, s, demos):
    import json

    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_typestore

    from pipeline.schema import load_schema

    std = get_typestore(Stores.ROS2_HUMBLE)
    spec = load_schema("evaluation_mcap")
    types = {t["topic"]: t["type"] for t in spec["topics"]}
    msgs: dict[str, list] = {}
    with open(rep / "evaluation.mcap", "rb") as f:
        reader = make_reader(f)
        for _, ch, m in reader.iter_messages():
            assert ch.topic in types, ch.topic
            msgs.setdefault(ch.topic, []).append((m.log_time, std.deserialize_cdr(m.data, types[ch.topic])))
        f.seek(0)
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
        f.seek(0)
        attached = {a.name for a in make_reader(f).iter_attachments()}
    rows = [r for r in s.loo if r.method == "linear"]
    folds = [json.loads(m.data) for _, m in msgs["/evaluation/fold"]]
    assert [f["example_id"] for f in folds] == [r.example_id for r in rows] == list(demos.ids)  # every fold, in order
    for f, r, (_, e) in zip(folds, rows, msgs["/evaluation/landing_error_m"], strict=True):
        assert f["landing_error_m"] == (r.landing_error_m if np.isfinite(r.landing_error_m) else None)
        assert e.data == r.landing_error_m or (np.isnan(e.data) and np.isnan(r.landing_error_m))
    starts = [t for t, _ in msgs["/evaluation/fold"]]
    assert starts == sorted(starts) and len(set(starts)) == len(starts)  # one after the other
    stated = json.loads(meta["evaluation"]["sets"])["demos"]
    summary = (rep / "summary.md").read_text()
    mean, worst = stated["landing_mean_m"] * 100, stated["landing_max_m"] * 100
    assert f"| linear | {len(rows)} | {stated['refused']} | {mean:.2f} |" in summary  # summary.md's figures
    assert f"| {worst:.2f} |" in summary
    assert attached == {"loo.parquet"} and len(json.loads(meta["evaluation"]["folds"])) == len(rows)
    assert len(msgs["/evaluation/recorded/ball"]) > 10 * len(rows)  # the ball as tracked, each fold
    labels = [m.text for _, ma in msgs["/evaluation/markers"] for m in ma.markers if m.ns == "label"]
    assert labels[0].startswith(f"fold 1/{len(rows)}: {rows[0].example_id}, landing error")
    layout = json.loads((rep / "evaluation.layout.json").read_text())
    assert "3D!evaluation" in layout["configById"] and layout["configById"]["Table!folds"]["topicPath"] in msgs
    from .test_replay import check_entities, read_rrd

    ents = read_rrd(rep / "evaluation.rrd")  # Rerun's own reader: both throws of every fold
    check_entities(ents)
    for group in ("recorded", "synthesized"):
        found = {p.split("/")[3] for p in ents if p.startswith(f"/world/{group}/") and p.endswith("/hand")}
        assert len(found) == len(rows) - (group == "synthesized") * sum(1 for r in rows if r.refused)
