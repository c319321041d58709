"""The schemas in schemas/ describe exactly what the pipeline writes; plain pandas reads it."""

import json

import pandas as pd
import pyarrow.parquet as pq

from pipeline.schema import columns_of, load_schema, schema_dir


def _check_folder(folder, name):
    spec = load_schema(name)
    for table, tspec in spec["tables"].items():
        path = folder / tspec["file"]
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
    assert pq.read_schema(tmp_path / "d" / "throws.parquet").names[-4:-2] == ["goal_basket_x", "goal_basket_y"]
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
