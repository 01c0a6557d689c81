import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nkbench.dataset import Dataset, DatasetWriter, EpisodeRecord
from nkbench.dataset.validate import validate
from nkbench.errors import DatasetError
from nkbench.geometry import quat_from_yaw
from tests.fixtures.datasets import VIEWS, make_dataset

finite = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)


@st.composite
def episodes(draw):
    n_eps = draw(st.integers(1, 4))
    out = []
    for i in range(n_eps):
        t = draw(st.integers(1, 12))
        pos = np.array(draw(st.lists(st.tuples(finite, finite, finite), min_size=t, max_size=t)))
        yaw = np.array(draw(st.lists(st.floats(-3.1, 3.1), min_size=t, max_size=t)))
        dts = np.array(draw(st.lists(st.floats(0.01, 10.0), min_size=t, max_size=t)))
        feats = np.array(
            draw(st.lists(st.floats(-10, 10, width=32), min_size=t * 20, max_size=t * 20)),
            dtype=np.float32,
        ).reshape(t, 5, 4)
        split = draw(st.sampled_from(["train", "test_seen", "x_1"]))
        out.append(
            EpisodeRecord(
                split=split,
                episode_id=f"e{i}",
                timestamps=np.cumsum(dts),
                positions=pos,
                orientations=quat_from_yaw(yaw),
                features=feats,
                instruction=draw(st.text(max_size=30)),
                target_position=None,
            )
        )
    return out


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(eps=episodes())
def test_write_read_round_trip(tmp_path_factory, eps):
    path = tmp_path_factory.mktemp("rt") / "ds"
    with DatasetWriter(path, views=VIEWS) as w:
        for e in eps:
            w.add_episode(e)
    ds = Dataset(path)
    assert len(ds) == len(eps)
    loaded = ds.load_episodes(list(range(len(eps))))
    for src, got in zip(eps, loaded, strict=True):
        assert got.episode_id == src.episode_id
        assert got.meta["split"] == src.split
        assert got.meta["instruction"] == src.instruction
        np.testing.assert_array_equal(got.positions, src.positions)
        np.testing.assert_array_equal(got.timestamps, src.timestamps)
        np.testing.assert_allclose(got.orientations, src.orientations)
        np.testing.assert_array_equal(got.features, src.features)
        np.testing.assert_allclose(got.lookahead, src.lookahead)
        assert got.stop[-1] and not got.stop[:-1].any()
    rep = validate(path)
    assert rep.ok, rep.problems


def test_batch_padding_and_filters(tmp_path):
    path = make_dataset(tmp_path / "ds", n_episodes=8)
    ds = Dataset(path)
    train = ds.episodes(split="train")
    assert set(train["split"]) == {"train"}
    assert len(ds.episodes(difficulty="easy")) + len(ds.episodes(difficulty="hard")) == 8
    b = ds.load_batch(train["episode_index"].tolist())
    assert b.positions.shape[0] == len(train)
    assert b.mask.sum() == train["n_steps"].sum()
    assert b.features.shape[2:] == (5, 4)
    assert b.lookahead.shape[2:] == (7, 3)
    assert ((b.hints >= 0) == b.mask).all()
    tt = b.to_torch()
    assert tt["positions"].shape == b.positions.shape
    with pytest.raises(DatasetError, match="no split 'nope'"):
        ds.episodes(split="nope")


def test_one_row_group_per_episode_and_kv_metadata(tmp_path):
    path = make_dataset(tmp_path / "ds", n_episodes=5)
    ds = Dataset(path)
    for rel in {f for s in ds.info["splits"].values() for f in s["files"]}:
        pf = pq.ParquetFile(path / rel)
        eps = ds.episodes()
        assert pf.metadata.num_row_groups == int((eps["steps_file"] == rel).sum())
        assert pf.schema_arrow.metadata[b"nkbench.spec_version"] == b"1.0"
        assert pf.metadata.row_group(0).column(0).compression == "ZSTD"
    assert pq.read_schema(path / "episodes.parquet").metadata[b"nkbench.spec_version"] == b"1.0"


def test_same_input_same_fingerprint(tmp_path):
    a = Dataset(make_dataset(tmp_path / "a", seed=3)).fingerprint
    b = Dataset(make_dataset(tmp_path / "b", seed=3)).fingerprint
    c = Dataset(make_dataset(tmp_path / "c", seed=4)).fingerprint
    assert a == b != c


def test_writer_is_atomic_and_refuses_overwrite(tmp_path):
    path = make_dataset(tmp_path / "ds")
    before = Dataset(path).fingerprint
    with pytest.raises(DatasetError, match="already exists"):
        DatasetWriter(path)
    with pytest.raises(RuntimeError), DatasetWriter(path, overwrite=True, views=VIEWS) as w:
        w.add_episode(
            EpisodeRecord(
                "train", "x", np.arange(3.0), np.zeros((3, 3)), quat_from_yaw(np.zeros(3))
            )
        )
        raise RuntimeError("killed mid-write")
    assert Dataset(path).fingerprint == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]
    with DatasetWriter(path, overwrite=True) as w:
        w.add_episode(
            EpisodeRecord(
                "train", "x", np.arange(3.0), np.zeros((3, 3)), quat_from_yaw(np.zeros(3))
            )
        )
    assert len(Dataset(path)) == 1


def test_opens_without_nkbench_in_pandas_pyarrow_polars_duckdb(tmp_path):
    path = make_dataset(tmp_path / "ds", n_episodes=4)
    steps = pd.read_parquet(path / "steps")
    assert set(steps["split"].astype(str)) == {"train", "test_seen"}
    assert len(steps["position"].iloc[0]) == 3
    import polars as pl

    df = pl.read_parquet(path / "steps" / "split=train" / "*.parquet")
    assert df.schema["features"] == pl.Array(pl.Float32, 20)
    assert df.schema["lookahead"] == pl.Array(pl.Float32, 21)
    import duckdb

    con = duckdb.connect()
    (n,) = con.execute(
        f"select count(*) from read_parquet('{path}/steps/*/*.parquet', hive_partitioning=true)"
    ).fetchone()
    assert n == len(steps)
    typ, n3 = con.execute(
        f"select typeof(start_position), len(start_position) "
        f"from read_parquet('{path}/episodes.parquet') limit 1"
    ).fetchone()
    assert typ.startswith("DOUBLE[") and n3 == 3
