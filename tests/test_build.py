import numpy as np
import pytest

from pipeline.core.regression import SynthesisError
from pipeline.domain.demonstrations import Demonstrations
from pipeline.domain.designed import simulate_grid
from pipeline.domain.library import BuildError, BuildOptions, Library
from pipeline.io.tables import DatasetError


def _subset(demos, idx, **changes):
    d = demos.__dict__
    pick = lambda v: [v[i] for i in idx] if isinstance(v, list) else v[idx]  # noqa: E731
    fields = {
        k: (pick(d[k]) if k in ("ids", "sources", "outcomes", "times", "positions", "velocities") else d[k]) for k in d
    }
    for k in ("goals", "durations", "release_times", "miss_distances"):
        fields[k] = d[k][idx]
    fields.update(changes)
    return Demonstrations(**fields)


def test_library_round_trip(tmp_path, library_05m):
    library_05m.save(tmp_path / "lib")
    back = Library.load(tmp_path / "lib")
    assert back.ids == library_05m.ids and np.array_equal(back.knots, library_05m.knots)
    assert np.array_equal(back.regressor.gram, library_05m.regressor.gram)
    q = [[3.3, 1.4]]
    assert np.array_equal(back.regressor.solve(q)[0], library_05m.regressor.solve(q)[0])
    assert np.allclose(back.timing(q), library_05m.timing(q))
    m = back.manifest
    assert m.fit.converged and m.fit.max_error <= m.fit.knot_tolerance
    assert m.provenance.n_examples == 45 and m.sample_rate_hz == pytest.approx(500.0)
    assert back.fit_max.max() < 1e-3


def test_bad_demonstrations(demos_1m):
    with pytest.raises(BuildError, match="a library needs at least 2 examples, got 1"):
        Library.build(_subset(demos_1m, [0]))
    one = _subset(demos_1m, [0, 1, 2], goals=demos_1m.goals[[1, 1, 1]])
    with pytest.raises(SynthesisError, match="share one goal"):
        Library.build(one)
    with pytest.raises(BuildError, match="no velocities in the samples; use --fit pos"):
        Library.build(_subset(demos_1m, [0, 1, 2], velocities=None))
    with pytest.raises(BuildError, match="no thrower base is known for the goal_facing frame"):
        Library.build(_subset(demos_1m, [0, 1, 2], base_xy=None), BuildOptions(frame="goal_facing"))
    assert Library.build(_subset(demos_1m, [0, 1, 2], base_xy=None)).frame.kind == "world"  # auto
    with pytest.raises(BuildError, match="unknown fit 'acc'; choose one of pos, pos\\+vel"):
        Library.build(demos_1m, BuildOptions(fit="acc"))
    lib = Library.build(_subset(demos_1m, [0, 1, 2], base_xy=None), BuildOptions(frame="world", fit="pos"))
    assert lib.frame.kind == "world"


def test_tampered_library_is_refused(tmp_path, library_05m):
    library_05m.save(tmp_path / "lib")
    (tmp_path / "lib" / "coefficients.parquet").unlink()
    with pytest.raises(DatasetError, match="coefficients.parquet: missing"):
        Library.load(tmp_path / "lib")


def test_repeated_throws_at_one_target_build_and_synthesize(demos_1m):
    """Labs throw several times at each basket: examples at the same goal (to tracking noise) all count."""
    from pipeline.domain.synthesis import synthesize_many

    idx = [i for i in range(len(demos_1m)) for _ in range(3)]
    rep = _subset(demos_1m, idx, goals=demos_1m.goals[idx] + np.random.default_rng(1).normal(0, 0.002, (len(idx), 2)))
    rep.ids = [f"{e}_{k}" for k, e in enumerate(rep.ids)]
    lib = Library.build(rep)
    base = Library.build(demos_1m)
    assert len(lib.ids) == 45
    assert np.allclose(lib.regressor.scales[::3], base.regressor.scales, atol=0.02)  # radii from other targets
    goals = np.array([[2.3, 0.7], [4.1, 1.6]])
    err = synthesize_many(lib, goals).landing_error
    assert np.all(err < 2 * synthesize_many(base, goals).landing_error + 0.01)


def test_the_build_frees_the_recorded_samples_it_no_longer_needs(monkeypatch):
    """Once the samples are in the library frame, a build holds nothing of the demonstrations' own arrays:
    a caller that keeps no reference (as ``pipeline build``) has them freed during the knot search."""
    import gc
    import weakref

    from pipeline.domain import library as library_module

    refs: dict[str, weakref.ref] = {}
    to_frame, search = library_module.library_samples, library_module._common_knots

    def samples(demos, frame):
        refs["demos"] = weakref.ref(demos)
        return to_frame(demos, frame)

    def knots(*args, **kwargs):
        gc.collect()
        refs["alive"] = refs["demos"]()
        return search(*args, **kwargs)

    monkeypatch.setattr(library_module, "library_samples", samples)
    monkeypatch.setattr(library_module, "_common_knots", knots)
    lib = Library.build(simulate_grid(1.0))
    assert refs["alive"] is None and len(lib.ids) == 15
