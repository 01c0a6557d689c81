"""The spec JSON files are coherent and the code's schemas come from them."""

import json
from pathlib import Path

import pyarrow as pa
import pytest

from nkbench.spec import load_table_spec, parse_arrow_type, schema_for
from nkbench.spec.schema import spec_dir

ROOT = Path(__file__).resolve().parents[1]
TABLES = ["episodes", "steps", "scenes", "run_episodes", "run_steps"]


def test_package_reads_the_top_level_data_specs():
    assert spec_dir().resolve() == (ROOT / "data_specs").resolve()


@pytest.mark.parametrize("table", TABLES)
def test_every_column_has_a_valid_type_and_description(table):
    spec = load_table_spec(table)
    assert spec.columns
    for c in spec.columns:
        assert c.description, f"{table}.{c.name} lacks a description"
        parse_arrow_type(c.type, {"K": 7, "V": 5, "D": 8})


def test_schema_matches_json_column_for_column():
    raw = json.loads((ROOT / "data_specs" / "steps.json").read_text())
    schema = schema_for("steps", {"K": 7, "V": 5, "D": 8}, ["velocity", "features", "hint"])
    want = [
        c["name"]
        for c in raw["columns"]
        if c["required"] or c["name"] in ("velocity", "features", "hint")
    ]
    assert schema.names == want
    assert schema.field("lookahead").type == pa.list_(pa.float32(), 21)
    assert schema.field("features").type == pa.list_(pa.float32(), 40)
    assert schema.field("position").type == pa.list_(pa.float64(), 3)


def test_info_and_run_documents_list_fields():
    for name in ("info", "run"):
        raw = json.loads((ROOT / "data_specs" / f"{name}.json").read_text())
        assert all(f["description"] for f in raw["fields"])
