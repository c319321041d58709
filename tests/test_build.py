import numpy as np
import pytest

from pipeline.core.regression import SynthesisError
from pipeline.domain.demonstrations import Demonstrations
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
    dup = _subset(demos_1m, [0, 1, 2], goals=demos_1m.goals[[0, 1, 1]])
    with pytest.raises(SynthesisError, match="duplicate goals: examples '.*' and '.*' both have goal"):
        Library.build(dup)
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
