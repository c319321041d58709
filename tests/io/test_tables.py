import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pipeline.io.tables import DatasetError, arrow_array, make_table, numbers, read_dataset, write_atomic_dir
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


_CASES = [
    ([1.0, None, 2.5], pa.float64()),
    (np.arange(4.0), pa.float64()),
    ([1, 2.5], pa.float64()),
    ([np.float64(1.0), None], pa.float64()),
    ([None, None], pa.float64()),
    ([1, 2, None], pa.int64()),
    (np.arange(3), pa.int64()),
    ([True, None, False], pa.bool_()),
    (np.array([True, False, True, True, False, False, True, True, False]), pa.bool_()),
    (["a", None, "é", "", "with, comma"], pa.string()),
    ([[1.0, 2.0], None, [], [3.0]], pa.list_(pa.float64())),
    (np.arange(6.0).reshape(3, 2), pa.list_(pa.float64())),
    ([np.array([1.0, 2.0]), None], pa.list_(pa.float64())),
    ([["a", "b"], None, []], pa.list_(pa.string())),
    ([], pa.float64()),
    ([], pa.string()),
    ([], pa.list_(pa.float64())),
]


@pytest.mark.parametrize(("values", "dtype"), _CASES)
def test_arrays_from_buffers_equal_pyarrows_own(values, dtype):
    """Columns are built from numpy buffers (``pa.array`` imports pandas); they must be the arrays
    ``pa.array`` builds, nulls included, and read back through :func:`numbers` where numeric."""
    ours = arrow_array(values, dtype)
    ours.validate(full=True)
    ref = pa.array(values.tolist() if isinstance(values, np.ndarray) else values, type=dtype)
    assert ours.equals(ref)
    flat = ref.flatten() if pa.types.is_list(dtype) else ref
    if not pa.types.is_string(flat.type) and (flat.null_count == 0 or pa.types.is_floating(flat.type)):
        expected = np.array([np.nan if v is None else v for v in flat.to_pylist()])
        got = numbers(ours)
        assert got.shape == expected.shape and np.array_equal(got, expected.astype(got.dtype), equal_nan=True)


def test_numbers_reads_slices_and_chunks():
    assert np.array_equal(numbers(pa.array([1.0, None, 3.0]).slice(1)), [np.nan, 3.0], equal_nan=True)
    assert numbers(pa.chunked_array([[1, 2], [3]])).tolist() == [1, 2, 3]
    assert numbers(pa.array([[1.0], [2.0, 3.0]]).slice(1)).tolist() == [2.0, 3.0]
    assert numbers(pa.array([[1.0], [2.0, 3.0], [4.0]]).slice(1, 1)).tolist() == [2.0, 3.0]  # from the offsets
    assert numbers(pa.array([[1.0], None, [2.0, 3.0]])).tolist() == [1.0, 2.0, 3.0]  # a null list: flattened
    assert numbers(pa.array([[1.0]]).slice(1)).size == 0
    assert numbers(pa.array([True, False, True]).slice(1)).tolist() == [False, True]
    with pytest.raises(ValueError, match="holds nulls"):
        numbers(pa.array([1, None]))
    with pytest.raises(TypeError, match="not numeric"):
        numbers(pa.array(["a"]))


@pytest.mark.parametrize(
    ("values", "dtype", "message"),
    [
        (["x"], pa.float64(), "expected numbers"),
        ([1.5], pa.int64(), "fractional"),
        ([1], pa.string(), "expected strings, got int 1"),
        ([[1.0], "ab"], pa.list_(pa.float64()), "could not convert"),
        ([1], pa.bool_(), "expected booleans"),
        (np.zeros((2, 2)), pa.float64(), r"one value per row, got an array of shape \(2, 2\)"),
    ],
)
def test_wrong_values_are_schema_errors_naming_the_column(values, dtype, message):
    with pytest.raises((TypeError, ValueError), match=message):
        arrow_array(values, dtype)
    cols = {"example_id": ["a"], "t_s": [0.0], "position": [[0.0, 0.0, 0.0]], "velocity": [None]}
    key = {pa.float64(): "t_s", pa.string(): "example_id"}.get(dtype, "position")
    with pytest.raises(SchemaError, match=f"column '{key}'"):
        make_table("demonstrations", "samples", {**cols, key: values})
    with pytest.raises(SchemaError, match="column.s. extra not in it"):
        make_table("demonstrations", "samples", {**cols, "extra": [1]})
    with pytest.raises(SchemaError, match="columns of different lengths"):
        make_table("demonstrations", "samples", {**cols, "t_s": [0.0, 1.0]})


def test_every_folder_output_carries_its_dataset_card(tmp_path, demos_1m, library_05m):
    """dataset.json: kind, software version, conventions, every file with its hash (and rows, columns with
    units for Parquet), and the sources and options a stage gives, paths relative to the folder."""
    import hashlib
    import json

    import pyarrow.parquet as pq

    from pipeline.io.card import CARD

    demos_1m.write(tmp_path / "demos")
    library_05m.save(tmp_path / "lib")
    for folder, kind in ((tmp_path / "demos", "demonstrations"), (tmp_path / "lib", "library")):
        card = json.loads((folder / CARD).read_text())
        assert card["kind"] == kind and card["software"]["version"] and "REP 103" in card["conventions"]["frames"]
        listed = {e["path"] for e in card["files"]}
        files = {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()}
        assert listed == {f for f in files if not f.startswith(".") and f != CARD}
        for e in card["files"]:
            assert hashlib.sha256((folder / e["path"]).read_bytes()).hexdigest() == e["sha256"]
            if e["path"].endswith(".parquet"):
                assert e["rows"] == pq.read_metadata(folder / e["path"]).num_rows == card["counts"][e["path"]]
        examples = next(e for e in card["files"] if e["path"] == "examples.parquet")
        assert {"name": "duration_s", "type": "double", "unit": "s"} in examples["columns"]
        if kind == "demonstrations":  # a partition's columns carry their units as the table's file would
            part = next(e for e in card["files"] if e["path"].startswith("throws/"))
            assert {"name": "duration_s", "type": "double", "unit": "s"} in part["columns"]
    lib_card = json.loads((tmp_path / "lib" / CARD).read_text())
    assert lib_card["options"]["build"]["velocity_weight"] == library_05m.manifest.fit.velocity_weight
    counts = json.loads((tmp_path / "demos" / CARD).read_text())["counts"]
    assert "throws/recording=__HIVE_DEFAULT_PARTITION__/part-0.parquet" in counts  # designed: no recording
