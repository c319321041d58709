"""The schemas in schemas/ describe exactly what the pipeline writes; plain pandas reads it."""

import json
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq

from pipeline.schema import columns_of, load_schema, schema_dir


def _files(folder, tspec):
    """A table's file, or every partition of a partitioned one."""
    if not tspec.get("partition"):
        return [folder / tspec["file"]]
    key = tspec["partition"].removesuffix("_id")
    return sorted((folder / tspec["file"].removesuffix(".parquet")).glob(f"{key}=*/part-0.parquet"))


def _check_folder(folder, name):
    spec = load_schema(name)
    for table, tspec in spec["tables"].items():
        for path in _files(folder, tspec):
            _check_file(path, name, table)


def _check_file(path, name, table):
    schema = pq.read_schema(path)
    columns = columns_of(name, table, schema.metadata)  # goal_{goal}: a column per goal dimension
    assert schema.names == [c["name"] for c in columns], (name, table)
    df = pd.read_parquet(path)
    for col in columns:
        assert col["unit"] is None or isinstance(col["unit"], str)
        assert col["description"]
        if not col["nullable"]:
            assert not df[col["name"]].isna().any(), (table, col["name"])


def test_every_schema_file_is_valid_json_with_descriptions():
    files = sorted(schema_dir().glob("*.json"))
    assert {f.stem for f in files} >= {"demonstrations", "library", "synthesized"}
    for f in files:
        spec = json.loads(f.read_text())
        assert spec["name"] == f.stem and spec["description"]


def test_demonstrations_folder_matches_schema(tmp_path, demos_1m):
    from pipeline.schema import validate_keys

    demos_1m.write(tmp_path / "d")
    _check_folder(tmp_path / "d", "demonstrations")
    _check_folder(tmp_path / "d", "throws")  # the flat table beside them
    throws = tmp_path / "d" / "throws" / "recording=__HIVE_DEFAULT_PARTITION__" / "part-0.parquet"  # designed
    assert pq.read_schema(throws).names[-4:-2] == ["goal_basket_x", "goal_basket_y"]
    card = json.loads((tmp_path / "d" / "dataset.json").read_text())
    validate_keys(card, load_schema("dataset_card")["card"]["keys"], "dataset.json")
    meta = pq.read_schema(tmp_path / "d" / "examples.parquet").metadata
    for key, text in load_schema("demonstrations")["tables"]["examples"]["metadata"].items():
        assert key.encode() in meta or "absent if" in text


def test_library_folder_matches_schema(library_dir):
    _check_folder(library_dir, "library")
    manifest = json.loads((library_dir / "manifest.json").read_text())
    assert set(load_schema("library")["manifest"]["keys"]) <= set(manifest)
    # readable with plain pandas: coefficients reshape to N x D
    coef = pd.read_parquet(library_dir / "coefficients.parquet")
    assert len(coef.coefficients[0]) == manifest["n_basis"] * len(manifest["position_names"])


def test_ingested_folder_matches_schema_and_reads_per_recording(tmp_path):
    from pipeline.ingest import run
    from pipeline.io.topic_map import TopicMap

    sim = Path(__file__).resolve().parent.parent / "recordings" / "sim"
    run(sorted(sim.glob("session_0[01].mcap")), TopicMap.load(sim / "topic_map.toml"), tmp_path / "ing")
    _check_folder(tmp_path / "ing", "ingested")
    spec = load_schema("ingested")["tables"]
    for table in ("recordings", "positions", "accounting"):  # no joints or release events in these recordings
        assert len(_files(tmp_path / "ing", spec[table])) == 2, table
    # plain pandas reads a partitioned table's folder, the partition as a column
    pos = pd.read_parquet(tmp_path / "ing" / "positions", filters=[("recording", "=", "session_01")])
    assert set(pos.recording_id) == {"session_01"} and len(pos) > 1000
