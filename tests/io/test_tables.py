import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pipeline.io.tables import DatasetError, make_table, read_dataset, write_atomic_dir
from pipeline.schema import SchemaError


def test_failed_write_leaves_nothing_and_keeps_the_old_folder(tmp_path):
    out = tmp_path / "ds"
    write_atomic_dir(out, lambda d: (d / "a.txt").write_text("old"), "ds")

    def boom(d):
        (d / "a.txt").write_text("new")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        write_atomic_dir(out, boom, "ds")
    assert (out / "a.txt").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_schema_mismatches_are_named(tmp_path):
    with pytest.raises(SchemaError, match="cannot build table 'samples' of schemas/demonstrations.json"):
        make_table("demonstrations", "samples", {"example_id": ["a"]})
    good = make_table(
        "demonstrations",
        "samples",
        {"example_id": ["a"], "t_s": [0.0], "position": [[0.0, 0.0, 0.0]], "velocity": [None]},
    )
    folder = tmp_path / "demos"
    folder.mkdir()
    pq.write_table(good, folder / "samples.parquet")
    with pytest.raises(DatasetError, match=r"examples.parquet: missing; .* is not a complete demonstrations folder"):
        read_dataset(folder, "demonstrations")
    bad = pa.table({"example_id": ["a"], "t_s": ["zero"], "position": [[0.0]], "velocity": [None]})
    pq.write_table(bad, folder / "samples.parquet")
    pq.write_table(pa.table({"x": [1]}), folder / "examples.parquet")
    with pytest.raises(SchemaError, match="examples.parquet: missing column"):
        read_dataset(folder, "demonstrations")
    (folder / "examples.parquet").write_text("not parquet")
    with pytest.raises(DatasetError, match="examples.parquet: not a readable Parquet file"):
        read_dataset(folder, "demonstrations")
    with pytest.raises(DatasetError, match="not a demonstrations folder"):
        read_dataset(tmp_path / "nope", "demonstrations")
