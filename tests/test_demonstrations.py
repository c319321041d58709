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


def test_damaged_tables_are_named_when_read(tmp_path, demos_1m):
    """A demonstrations folder edited by hand: a repeated example, samples of an unknown example, an example
    without samples; and the examples' samples in another order, which read back to their examples."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    def edited(name, table, change):
        d = tmp_path / name
        demos_1m.write(d)
        pq.write_table(change(pq.read_table(d / table)), d / table)
        return d

    first = demos_1m.ids[0]
    cases = [
        ("examples.parquet", lambda t: pa.concat_tables([t, t.slice(0, 1)]), f"example id '{first}' appears more"),
        ("samples.parquet", lambda t: t.set_column(0, t.schema.field(0), pa.array(["x"] * len(t))),
         "samples of unknown example 'x'"),
        ("samples.parquet", lambda t: t.filter(pc.not_equal(t.column("example_id"), first)),
         f"example '{first}' has no samples"),
    ]  # fmt: skip
    for k, (table, change, why) in enumerate(cases):
        with pytest.raises(DatasetError, match=why):
            Demonstrations.read(edited(f"d{k}", table, change))

    def examples_reversed(t):
        owner = np.asarray(t.column("example_id").to_pylist())
        return t.take(np.concatenate([np.flatnonzero(owner == e) for e in reversed(demos_1m.ids)]))

    back = Demonstrations.read(edited("reordered", "samples.parquet", examples_reversed))
    assert back.ids == demos_1m.ids
    for a, b in zip(back.positions, demos_1m.positions, strict=True):
        assert np.array_equal(a, b)
