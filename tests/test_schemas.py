"""The schemas in schemas/ describe exactly what the pipeline writes; plain pandas reads it."""

import json

import pandas as pd
import pyarrow.parquet as pq

from pipeline.schema import load_schema, schema_dir


def _check_folder(folder, name):
    spec = load_schema(name)
    for table, tspec in spec["tables"].items():
        path = folder / tspec["file"]
        schema = pq.read_schema(path)
        assert schema.names == [c["name"] for c in tspec["columns"]], (name, table)
        df = pd.read_parquet(path)
        for col in tspec["columns"]:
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
    demos_1m.write(tmp_path / "d")
    _check_folder(tmp_path / "d", "demonstrations")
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
