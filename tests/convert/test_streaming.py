"""Streaming convert: tracks read again in the writing pass give the dataset held ones give,
and labels / long row groups computed in blocks equal one block."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

import nkbench.convert.api as api
import nkbench.dataset.episode_record as episode
import nkbench.dataset.writer as writer
from nkbench.convert import convert_logs
from nkbench.convert.sources.text import write_euroc, write_tum

from .conftest import assert_valid, flight


def _fingerprint(path) -> str:
    return json.loads((path / "meta" / "info.json").read_text())["fingerprint"]


@pytest.mark.parametrize("resample", ["none", "time:0.3", "distance:2"])
def test_rereading_sources_gives_the_same_dataset(tmp_path, monkeypatch, resample):
    srcs = []
    for i in range(4):
        t, pos, q = flight(90 + 10 * i, seed=i)
        write = write_tum if i % 2 else write_euroc
        srcs.append(write(tmp_path / f"run{i}.{'txt' if i % 2 else 'csv'}", t, pos, q))
    held = convert_logs(srcs, tmp_path / "held", resample=resample)
    # Keep no track between the passes: every source is read twice.
    monkeypatch.setattr(api, "CACHE_POSES", 0)
    reread = convert_logs(srcs, tmp_path / "reread", resample=resample)
    assert _fingerprint(tmp_path / "held") == _fingerprint(tmp_path / "reread")
    assert [(f.source, f.episodes, f.steps, f.warnings) for f in held.files] == [
        (f.source, f.episodes, f.steps, f.warnings) for f in reread.files
    ]
    assert held.episodes == 4 and held.spacing_m == reread.spacing_m
    assert_valid(tmp_path / "reread")


def test_blocked_labels_and_row_group_chunks_change_no_value(tmp_path, monkeypatch):
    t, pos, q = flight(3000, seed=5)
    src = write_tum(tmp_path / "long.txt", t, pos, q)
    convert_logs([src], tmp_path / "one")
    monkeypatch.setattr(episode, "LABEL_CHUNK", 7)
    monkeypatch.setattr(writer, "WRITE_CHUNK_ROWS", 1024)
    convert_logs([src], tmp_path / "blocks")
    a = pq.read_table(tmp_path / "one" / "steps")
    b = pq.read_table(tmp_path / "blocks" / "steps")
    assert a.num_rows == 3000 and a.equals(b)
    files = list((tmp_path / "blocks" / "steps").rglob("*.parquet"))
    assert [pq.ParquetFile(f).metadata.num_row_groups for f in files] == [1]
    assert_valid(tmp_path / "blocks")
    lab = pq.read_table(tmp_path / "one" / "steps", columns=["lookahead"])
    assert np.isfinite(np.stack(lab.column(0).to_numpy(zero_copy_only=False))).all()
