import numpy as np
import pytest

from pipeline.domain.demonstrations import Demonstrations
from pipeline.io.tables import DatasetError


def test_round_trip(tmp_path, demos_1m):
    demos_1m.write(tmp_path / "d")
    back = Demonstrations.read(tmp_path / "d")
    assert back.ids == demos_1m.ids and back.goal_names == ["basket_x", "basket_y"]
    assert back.base_xy == (-0.5, 0.1) and back.goal_height == 0.3
    for a, b in zip(back.positions, demos_1m.positions, strict=True):
        assert np.array_equal(a, b)
    assert np.array_equal(back.release_times, demos_1m.release_times)


def test_bad_examples_are_named(tmp_path, demos_1m):
    d = Demonstrations(**{**demos_1m.__dict__, "ids": ["a"] * len(demos_1m)})
    with pytest.raises(DatasetError, match="example id 'a' appears more than once"):
        d.write(tmp_path / "x")
    times = list(demos_1m.times)
    times[2] = times[2][::-1].copy()
    d = Demonstrations(**{**demos_1m.__dict__, "times": times})
    with pytest.raises(DatasetError, match=f"example '{demos_1m.ids[2]}' needs at least 2 samples with increasing"):
        d.write(tmp_path / "x")
    assert not (tmp_path / "x").exists()
