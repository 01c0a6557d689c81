import json

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from nkbench.dataset.validate import validate
from nkbench.errors import DatasetError, SpecError
from tests.fixtures.datasets import make_dataset


@pytest.fixture
def ds(tmp_path):
    return make_dataset(tmp_path / "ds", n_episodes=6, steps=(5, 12))


def first_steps_file(path):
    info = json.loads((path / "meta/info.json").read_text())
    return info["splits"]["train"]["files"][0]


def rewrite(path, rel, fn):
    """Rewrite a parquet file row group by row group through ``fn(table, group) -> table``."""
    pf = pq.ParquetFile(path / rel)
    tables = [fn(pf.read_row_group(i), i) for i in range(pf.metadata.num_row_groups)]
    schema = tables[0].schema
    with pq.ParquetWriter(path / (rel + ".new"), schema) as w:
        for t in tables:
            w.write_table(t.cast(schema))
    (path / (rel + ".new")).replace(path / rel)


def messages(rep):
    return [str(p) for p in rep.problems]


def test_valid_dataset_passes(ds):
    rep = validate(ds)
    assert rep.ok, messages(rep)


def test_truncated_parquet(ds):
    rel = first_steps_file(ds)
    data = (ds / rel).read_bytes()
    (ds / rel).write_bytes(data[: len(data) // 2])
    msgs = messages(validate(ds))
    assert any(m.startswith(rel) and "unreadable parquet" in m for m in msgs), msgs


def test_dropped_column(ds):
    rel = first_steps_file(ds)
    rewrite(ds, rel, lambda t, g: t.drop_columns(["timestamp"]))
    msgs = messages(validate(ds))
    assert any(rel in m and "required column 'timestamp' is missing" in m for m in msgs), msgs


def test_nan_position(ds):
    rel = first_steps_file(ds)

    def poison(t, g):
        if g != 1:
            return t
        pos = t.column("position").combine_chunks().flatten().to_numpy().copy()
        pos[4] = np.nan
        arr = pa.FixedSizeListArray.from_arrays(pa.array(pos), 3)
        return t.set_column(t.schema.get_field_index("position"), t.schema.field("position"), arr)

    rewrite(ds, rel, poison)
    msgs = messages(validate(ds))
    assert any(rel in m and "'position' has NaN/inf in 1 rows" in m for m in msgs), msgs


def test_shuffled_timestamps(ds):
    rel = first_steps_file(ds)

    def shuffle(t, g):
        ts = t.column("timestamp").to_numpy()[::-1].copy()
        return t.set_column(t.schema.get_field_index("timestamp"), "timestamp", pa.array(ts))

    rewrite(ds, rel, shuffle)
    msgs = messages(validate(ds))
    assert any(rel in m and "timestamps are not strictly increasing" in m for m in msgs), msgs


def test_wrong_counts_in_info(ds):
    info_path = ds / "meta/info.json"
    info = json.loads(info_path.read_text())
    info["splits"]["train"]["episodes"] += 1
    info["splits"]["test_seen"]["steps"] -= 2
    info_path.write_text(json.dumps(info))
    msgs = messages(validate(ds))
    assert any("split 'train' records" in m and "episodes" in m for m in msgs), msgs
    assert any("split 'test_seen' records" in m and "steps" in m for m in msgs), msgs
    assert any("fingerprint mismatch" in m for m in msgs), msgs


def test_wrong_type_and_allowed_values(ds):
    t = pq.read_table(ds / "episodes.parquet")
    diff = pc.if_else(pc.equal(t.column("difficulty"), "easy"), "medium", t.column("difficulty"))
    t = t.set_column(t.schema.get_field_index("difficulty"), "difficulty", diff)
    t = t.set_column(
        t.schema.get_field_index("n_steps"), "n_steps", t.column("n_steps").cast(pa.int64())
    )
    pq.write_table(t, ds / "episodes.parquet")
    msgs = messages(validate(ds))
    assert any("'difficulty' has values ['medium']" in m for m in msgs), msgs
    assert any("'n_steps' has type int64, the spec says int32" in m for m in msgs), msgs


def test_row_group_mismatch(ds):
    t = pq.read_table(ds / "episodes.parquet")
    n = t.column("n_steps").to_numpy().copy()
    n[0] += 1
    t = t.set_column(
        t.schema.get_field_index("n_steps"), t.schema.field("n_steps"), pa.array(n, pa.int32())
    )
    pq.write_table(t, ds / "episodes.parquet")
    msgs = messages(validate(ds))
    assert any("episode 0: episodes.parquet says" in m for m in msgs), msgs


def test_missing_path_not_a_dataset_and_newer_version(ds, tmp_path):
    with pytest.raises(DatasetError, match="no such directory"):
        validate(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="not an nkbench dataset"):
        validate(tmp_path / "empty")
    info_path = ds / "meta/info.json"
    info = json.loads(info_path.read_text())
    info["spec_version"] = "2.0"
    info_path.write_text(json.dumps(info))
    with pytest.raises(SpecError, match="newer than this nkbench supports"):
        validate(ds)
