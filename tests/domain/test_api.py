"""The documented Python API, used as a notebook would: only names that ``import pipeline`` exposes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import pipeline as pl


def test_api_names_are_documented():
    for name in pl.__all__:
        obj = getattr(pl, name)
        assert obj.__doc__, name
    with pytest.raises(AttributeError):
        pl.not_an_api_name  # noqa: B018


def test_ten_thousand_goals_some_outside_the_support(tmp_path):
    demos = pl.simulate_grid(1.0)
    demos.write(tmp_path / "demos")
    lib = pl.Library.build(pl.Demonstrations.read(tmp_path / "demos"))
    lib.save(tmp_path / "lib")
    lib = pl.Library.load(tmp_path / "lib")
    rng = np.random.default_rng(3)
    goals = np.column_stack([rng.uniform(-2.0, 9.0, 10_000), rng.uniform(-3.0, 5.0, 10_000)])
    goals[17] = [np.nan, 1.0]
    batch = pl.synthesize_many(lib, goals)
    table = batch.table()
    assert len(table) == 10_000 and set(table["status"]) == {"ok", "refused"}
    inside = (goals[:, 0] >= 1.2) & (goals[:, 0] <= 5.2) & (goals[:, 1] >= 0.1) & (goals[:, 1] <= 2.1)
    assert batch.ok[inside].all()  # every goal inside the examples' area is synthesized
    far = (goals[:, 0] < -1.0) | (goals[:, 0] > 8.0) | (goals[:, 1] < -2.0) | (goals[:, 1] > 4.0)
    assert not batch.ok[far].any() and far.sum() > 1000
    assert "finite" in batch.reasons[17] and batch.refusals[17] is pl.Refusal.INVALID_GOAL
    refused = table[table.status == "refused"]
    # refusals group by code: a handful of kinds, not one message per goal
    assert table.refusal.nunique() <= 12 and refused.reason.nunique() > 1000
    assert set(refused.refusal) <= {str(r) for r in pl.Refusal} and table.refusal[table.status == "ok"].isna().all()
    assert batch.refusal_counts() == refused.refusal.value_counts().to_dict()
    assert (refused.reason.str.len() > 0).all() and refused.duration_s.isna().all()
    ok = table[table.status == "ok"]
    assert ok[["duration_s", "release_time_s", "release_x_m", "landing_error_m"]].notna().all().all()
    # the goals inside the area land near their goals: within the README's 1 m-grid figures (mean 0.96 cm)
    assert float(np.mean(batch.landing_error[inside])) < 0.02
    # a goal's movement is the same whether synthesized alone or in the batch
    k = int(np.nonzero(inside)[0][0])
    alone = pl.synthesize_many(lib, goals[k]).movement(0)
    assert alone.duration == pytest.approx(batch.durations[k], rel=1e-12)
    with pytest.raises(pl.SynthesisError) as err:
        batch.movement(17)
    assert err.value.code is pl.Refusal.INVALID_GOAL
    assert len(repr(batch)) < 2000 and "refused" in repr(batch) and "<table>" in batch._repr_html_()


def test_objects_for_notebooks(tmp_path, demos_1m, library_05m):
    """Short reprs (570,740 characters before), HTML summaries, pandas views, one naming, the version."""
    movement = pl.synthesize_many(library_05m, [3.1, 1.25]).movement(0)
    for obj in (demos_1m, library_05m, movement, pl.synthesize_many(library_05m, [[3.1, 1.25], [40.0, 40.0]])):
        assert len(repr(obj)) < 2000 and repr(obj).startswith("<") and "\n" not in repr(obj), repr(obj)[:200]
        assert obj._repr_html_().startswith("<b>") and len(obj._repr_html_()) < 4000
    assert "of 45 examples" in repr(library_05m) and "goals basket_x 1.2..5.2 m" in repr(library_05m)
    ex, lib = demos_1m.to_pandas(), library_05m.to_pandas()
    assert len(ex) == len(demos_1m) and {"example_id", "goal_basket_x", "duration_s"} <= set(ex.columns)
    assert len(lib) == len(library_05m) and np.allclose(lib.fit_rms, library_05m.fit_rms)
    path = movement.to_pandas(100.0)
    assert list(path.columns) == ["t_s", "x", "y", "z", "dx", "dy", "dz"]
    assert movement.duration - 0.01 <= path.t_s.iloc[-1] <= movement.duration
    demos_1m.save(tmp_path / "d")  # load/save on both objects (read/write kept)
    assert pl.Demonstrations.load(tmp_path / "d").ids == demos_1m.ids
    assert pl.__version__ and pl.__version__[0].isdigit() and "__version__" in pl.__all__
    with pytest.raises(pl.PipelineError, match="grid spacing must be a positive number of metres, got 0"):
        pl.simulate_grid(0)


def test_batch_agrees_with_single_goals(library_05m):
    goals = np.array([[2.0, 1.0], [4.4, 0.3], [30.0, 30.0]])
    batch = pl.synthesize_many(library_05m, goals)
    assert batch.ok.tolist() == [True, True, False]
    for k in range(2):
        one = pl.synthesize_many(library_05m, goals[k : k + 1])
        assert np.allclose(one.coefficients[0], batch.coefficients[k], atol=1e-12)
        assert one.durations[0] == pytest.approx(batch.durations[k], rel=1e-12)


def test_flight_aim_scales_the_timing_only(demos_1m, tmp_path):
    """The aim keeps the shape and the release phase, scales T by a few percent at most, and puts the
    landing at the goal's distance along the throw; ``aim="none"`` is the paper's timing as it was."""
    from pipeline.core.ballistics import landing_point

    aimed = pl.Library.build(demos_1m)
    plain = pl.Library.build(demos_1m, pl.BuildOptions(aim="none"))
    assert aimed.manifest.timing.aim == "flight" and plain.manifest.timing.aim == "none"
    assert aimed.manifest.choices["aim"].startswith("flight: a throw")
    rng = np.random.default_rng(5)
    goals = np.column_stack([rng.uniform(1.3, 5.1, 200), rng.uniform(0.2, 2.0, 200)])
    a, b = pl.synthesize_many(aimed, goals, max_miss=np.inf), pl.synthesize_many(plain, goals, max_miss=np.inf)
    assert a.ok.all() and b.ok.all()
    assert np.allclose(a.coefficients, b.coefficients)  # same shape
    assert np.allclose(a.release_times / a.durations, b.release_times / b.durations)  # same release phase
    scale = b.durations / a.durations
    assert 0.9 < scale.min() and scale.max() < 1.1 and np.ptp(scale) > 1e-3  # T did change, by little
    land = landing_point(*a.release, demos_1m.goal_height)
    v = a.release_velocity[:, :2] / np.linalg.norm(a.release_velocity[:, :2], axis=1, keepdims=True)
    assert np.allclose(np.sum((land - goals) * v, axis=1), 0.0, atol=1e-9)  # no error along the throw
    assert np.mean(a.landing_error) < np.mean(b.landing_error) / 5
    aimed.save(tmp_path / "lib")  # the aim travels with the library
    again = pl.synthesize_many(pl.Library.load(tmp_path / "lib"), goals, max_miss=np.inf)
    assert np.allclose(again.durations, a.durations, rtol=1e-12)


def test_the_api_keeps_the_output_policy_of_the_cli(tmp_path, library_05m, demos_1m, monkeypatch):
    """Library.save and Demonstrations.write never replace a user's folder or file, nor an output of
    another kind; an earlier output of the same kind, an empty folder or overwrite=True may be replaced."""
    from pipeline.io.atomic import OutputError

    user = tmp_path / "userdir"
    (user / "sub").mkdir(parents=True)
    (user / "thesis.txt").write_text("years of work")
    for write in (library_05m.save, demos_1m.write):
        with pytest.raises(OutputError, match="exists and is not an output of this tool"):
            write(user)
    assert (user / "thesis.txt").read_text() == "years of work" and (user / "sub").is_dir()
    paper = tmp_path / "paper.pdf"
    paper.write_text("pdf")
    with pytest.raises(OutputError):
        library_05m.save(paper)
    assert paper.read_text() == "pdf"
    lib_dir, demos_dir = library_05m.save(tmp_path / "lib"), demos_1m.write(tmp_path / "demos")
    library_05m.save(lib_dir)  # its own earlier output: replaced
    with pytest.raises(OutputError, match="holds a demonstrations output, not library"):
        library_05m.save(demos_dir)
    with pytest.raises(OutputError, match="holds a library output, not demonstrations"):
        demos_1m.write(lib_dir)
    (tmp_path / "empty").mkdir()
    demos_1m.write(tmp_path / "empty")
    link = tmp_path / "link"
    link.symlink_to(user, target_is_directory=True)
    with pytest.raises(OutputError):
        demos_1m.write(link)
    assert (user / "thesis.txt").is_file()
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    (tmp_path / "home").mkdir()
    (tmp_path / "home" / ".bashrc").write_text("x")
    with pytest.raises(OutputError):
        library_05m.save("~")  # the home folder, not a folder named ~
    assert not (Path.cwd() / "~").exists() and (tmp_path / "home" / ".bashrc").read_text() == "x"
    library_05m.save(user, overwrite=True)  # as --force
    assert not (user / "thesis.txt").exists()


def test_long_calls_show_progress_and_give_the_same_results(demos_1m, library_05m, capsys):
    seen = []

    def wrap(it, desc, total):
        seen.append((desc, total))
        return it

    rng = np.random.default_rng(11)
    goals = np.column_stack([rng.uniform(0, 7, 9000), rng.uniform(-1, 3, 9000)])
    plain, shown = pl.synthesize_many(library_05m, goals), pl.synthesize_many(library_05m, goals, progress=wrap)
    assert ("synthesize", 3) in seen and shown.refusals == plain.refusals and shown.reasons == plain.reasons
    assert np.array_equal(shown.coefficients, plain.coefficients, equal_nan=True)
    assert np.array_equal(shown.landing, plain.landing, equal_nan=True)
    lib = pl.Library.build(demos_1m, pl.BuildOptions(kernel_neighbors=2), progress=wrap)
    assert any(d == "common knots" for d, _ in seen)
    rows = pl.leave_one_out(lib, progress=True)  # a bar on stderr
    assert len(rows) == 4 * len(lib) and "leave-one-out" in capsys.readouterr().err


def test_every_error_of_the_api_is_a_pipeline_error(library_05m, demos_1m):
    batch = pl.synthesize_many(library_05m, [3.1, 1.25])
    for call, why in (
        (lambda: pl.synthesize_many(library_05m, "abc"), "goals must be numbers"),
        (lambda: pl.synthesize_many(library_05m, [3, 1], max_miss=-1), "max miss must be a positive number"),
        (lambda: pl.synthesize_many(library_05m, [3, 1], method="fast"), "unknown method 'fast'"),
        (lambda: batch.movement(5), "goal 5 is not in this batch of 1 goal"),
        (lambda: batch.movement(0).sample_times(0), "sample rate must be a number"),
        (lambda: demos_1m.subset([1000]), "subset: indices must lie in"),
        (lambda: pl.coverage(library_05m, margin=-5), "coverage: margin must be"),
        (lambda: pl.coverage(library_05m, resolution=0), "coverage: resolution must be"),
        (lambda: pl.BuildOptions(aim="sideways"), "unknown aim 'sideways'; choose one of auto, flight, none"),
        (lambda: pl.simulate_grid("a"), "grid spacing must be a positive number"),
    ):
        with pytest.raises(pl.PipelineError, match=why):
            call()


def test_each_synthesized_goal_says_how_sure_it_is(tmp_path, library_05m):
    """The 90 % landing radius: learned once from the library's leave-one-out, carried by the manifest of
    a saved library, in Batch.table() and the MCAP metadata, larger where the goal extrapolates."""
    import json

    from mcap.reader import make_reader

    u = pl.landing_uncertainty(library_05m)
    assert u is not None and u.n_folds >= 40 and 0.8 <= u.coverage <= 1.0
    batch = pl.synthesize_many(library_05m, [[3.1, 1.25], [5.4, 2.2], [40.0, 40.0]])
    r = batch.landing_radius
    assert np.isfinite(r[:2]).all() and np.isnan(r[2]) and r[1] > r[0] > 0  # outside the area: less sure
    assert np.allclose(batch.table().landing_radius_90_m.to_numpy()[:2], r[:2])
    library_05m.save(tmp_path / "plain")  # learned again when used
    assert json.loads((tmp_path / "plain" / "manifest.json").read_text())["landing_uncertainty"] is None
    pl.with_uncertainty(library_05m).save(tmp_path / "lib")  # as `pipeline build` saves it
    doc = json.loads((tmp_path / "lib" / "manifest.json").read_text())
    assert doc["landing_uncertainty"]["ratio"] == u.ratio and doc["format_version"] == 6
    again = pl.Library.load(tmp_path / "lib")
    assert again.manifest.uncertainty == u
    path = pl.write_movement_mcap(batch.movement(0), tmp_path / "t.mcap")
    with open(path, "rb") as f:
        meta = next(m.metadata for m in make_reader(f).iter_metadata() if m.name == "synthesis")
    assert float(meta["landing_radius_90_m"]) == pytest.approx(r[0], rel=1e-12)


def test_the_api_refuses_the_grids_the_cli_refuses():
    """`simulate_grid` keeps the CLI's bound on the spacing (baskets closer than it would merge)."""
    from pipeline.cli import simulate
    from pipeline.domain.designed import MIN_SPACING_M

    grid = next(p for p in simulate.params if p.name == "spacing")
    assert grid.type.lo == MIN_SPACING_M and f"at least {MIN_SPACING_M:g}" in grid.help
    with pytest.raises(pl.PipelineError, match="grid spacing must be at least 0.03 m"):
        pl.simulate_grid(0.02)
