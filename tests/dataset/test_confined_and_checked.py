"""A dataset reads only its own files, and eval/train/report read only datasets validate passes.

Each tampered dataset has its fingerprint recomputed by the library's own function (what an
attacker can do), so only the checks themselves can refuse it.
"""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from nkbench.dataset import Dataset
from nkbench.dataset.fingerprint import dataset_fingerprint
from nkbench.dataset.validate import validate
from nkbench.errors import NkbenchError
from tests.models.conftest import write_dataset


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("clean") / "ds", n_episodes=8)


@pytest.fixture
def ds(clean, tmp_path):
    d = tmp_path / "ds"
    shutil.copytree(clean, d)
    return d


def _refingerprint(d) -> None:
    info = json.loads((d / "meta" / "info.json").read_text())
    info["fingerprint"] = dataset_fingerprint(d, info)
    (d / "meta" / "info.json").write_text(json.dumps(info))


def _edit_episodes(d, fn) -> None:
    t = pq.read_table(d / "episodes.parquet")
    pq.write_table(fn(t), d / "episodes.parquet")
    _refingerprint(d)


def _set(t: pa.Table, name: str, values) -> pa.Table:
    i = t.column_names.index(name)
    return t.set_column(i, name, pa.array(values, type=t.schema.field(name).type))


def _steps_files(d) -> list:
    return sorted((d / "steps").rglob("*.parquet"))


def _eval(d, tmp_path, mode="teacher-forced"):
    from nkbench.eval import EvalConfig, evaluate

    cfg = EvalConfig(
        model="fixed", data=d, split="test_seen", out=tmp_path / "run", mode=mode, episodes=2
    )
    return evaluate(cfg)


def _refused(d, tmp_path) -> str:
    assert not validate(d).ok
    with pytest.raises(NkbenchError) as e:
        _eval(d, tmp_path)
    msg = str(e.value)
    assert "\n" not in msg and str(d) in msg
    assert not (tmp_path / "run").exists()
    return msg


# -- item 2: paths confined to the dataset


def test_a_steps_file_outside_the_dataset_is_refused(ds, tmp_path):
    other = tmp_path / "other"
    shutil.copytree(ds, other)
    rel = _steps_files(ds)[0].relative_to(ds).as_posix()
    _edit_episodes(ds, lambda t: _set(t, "steps_file", [f"../other/{rel}"] * t.num_rows))
    msg = _refused(ds, tmp_path)
    assert "steps_file" in msg and "../other" in msg


def test_an_absolute_steps_file_is_refused(ds, tmp_path):
    _edit_episodes(ds, lambda t: _set(t, "steps_file", ["/etc/passwd"] * t.num_rows))
    msg = _refused(ds, tmp_path)
    assert "steps_file" in msg and "/etc/passwd" in msg


def test_a_steps_file_symlinked_out_of_the_dataset_is_refused(ds, tmp_path):
    f = _steps_files(ds)[0]
    outside = tmp_path / "outside.parquet"
    shutil.move(f, outside)
    os.symlink(outside, f)  # the same bytes: the recorded fingerprint still matches them
    msg = _refused(ds, tmp_path)
    assert "outside the dataset" in msg


def test_the_reader_refuses_a_path_out_even_without_validation(ds):
    _edit_episodes(ds, lambda t: _set(t, "steps_file", ["../x.parquet"] * t.num_rows))
    d = Dataset(ds)
    with pytest.raises(NkbenchError, match="steps_file"):
        d.load_batch([0])
    with pytest.raises(NkbenchError, match="scene_id"):
        d.scene_dir("../../etc")


# -- item 3: eval checks what it reads


def _edit_steps(d, column, fn) -> None:
    f = _steps_files(d)[0]
    t = pq.read_table(f)
    i = t.column_names.index(column)
    t = t.set_column(i, column, fn(t.column(column)))
    pq.write_table(t, f, row_group_size=None)
    _refingerprint(d)


def test_nan_positions_are_refused(ds, tmp_path):
    def nan_first(col):
        v = np.stack(col.to_numpy(zero_copy_only=False))
        v[0, 0] = np.nan
        return pa.array(list(v), type=col.type)

    _edit_steps(ds, "position", nan_first)
    assert "position" in _refused(ds, tmp_path)


@pytest.mark.parametrize("value", [1e300, 1e9])
@pytest.mark.filterwarnings("error")
def test_positions_beyond_any_map_are_refused(ds, tmp_path, value):
    # Finite, so a NaN/inf check let them through: the sim's squares of 1e300 overflowed
    # (RuntimeWarnings) and the run recorded ne = NaN with exit 0.
    def far_first(col):
        v = np.stack(col.to_numpy(zero_copy_only=False))
        v[0, 0] = value
        return pa.array(list(v), type=col.type)

    _edit_steps(ds, "position", far_first)
    msg = _refused(ds, tmp_path)
    assert "'position' has values beyond 1e+08 m" in msg


@pytest.mark.parametrize("column", ["target_position", "reference_path"])
def test_episode_points_beyond_any_map_are_refused(ds, tmp_path, column):
    def far(t):
        vals = t.column(column).to_pylist()
        vals[0] = (
            [[1e300, 0.0, 0.0]] * len(vals[0]) if column == "reference_path" else [1e300, 0, 0]
        )
        return _set(t, column, vals)

    _edit_episodes(ds, far)
    assert f"'{column}' has" in _refused(ds, tmp_path)


def test_the_writer_refuses_positions_beyond_any_map():
    from nkbench.dataset.writer import check_record
    from tests.models.conftest import _episode

    rec = _episode(0, "train", 10, np.random.default_rng(0))
    check_record(rec)
    rec.positions[3, 1] = -2e8
    with pytest.raises(NkbenchError, match="position has values beyond 1e.08 m .first at step 3"):
        check_record(rec)


def test_a_negative_path_length_is_refused(ds, tmp_path):
    _edit_episodes(ds, lambda t: _set(t, "ref_path_length_m", [-1.0] * t.num_rows))
    assert "ref_path_length_m" in _refused(ds, tmp_path)


def test_a_huge_instruction_is_refused(ds, tmp_path):
    _edit_episodes(ds, lambda t: _set(t, "instruction", ["go " * 5000] * t.num_rows))
    assert "instruction" in _refused(ds, tmp_path)


def test_a_stale_fingerprint_is_refused(ds, tmp_path):
    t = pq.read_table(ds / "episodes.parquet")
    pq.write_table(_set(t, "instruction", ["fly north"] * t.num_rows), ds / "episodes.parquet")
    assert "fingerprint" in _refused(ds, tmp_path)


def test_train_refuses_too(ds, tmp_path):
    from nkbench.train import TrainConfig, train

    _edit_episodes(ds, lambda t: _set(t, "ref_path_length_m", [float("nan")] * t.num_rows))
    with pytest.raises(NkbenchError) as e:
        train(TrainConfig(model="traveluav", data=ds, out=tmp_path / "ck", steps=1))
    assert "ref_path_length_m" in str(e.value) and "\n" not in str(e.value)
    assert not (tmp_path / "ck").exists()


def test_a_valid_dataset_still_runs(ds, tmp_path):
    run = json.loads((_eval(ds, tmp_path) / "run.json").read_text())
    want = json.loads((ds / "meta" / "info.json").read_text())["fingerprint"]
    assert run["dataset"]["fingerprint"] == want


def test_index_columns_of_a_wrong_type_are_reported_not_raised(ds):
    # A string timestamp column reached np.diff (TypeError; fuzz validate surface, seed 3,
    # mutant 175); a null row_group reached int(None).
    _edit_steps(ds, "timestamp", lambda col: pa.array([str(v) for v in col.to_pylist()]))
    _edit_episodes(
        ds, lambda t: _set(t, "row_group", [None] + t.column("row_group").to_pylist()[1:])
    )
    # reference_path as text reached .offsets (AttributeError; seed 3, mutant 16)
    _edit_episodes(
        ds,
        lambda t: t.set_column(
            t.column_names.index("reference_path"),
            "reference_path",
            pa.array([str(v) for v in t.column("reference_path").to_pylist()]),
        ),
    )
    problems = [str(p) for p in validate(ds).problems]
    assert any("'reference_path' has type string" in p for p in problems), problems
    assert any("'timestamp' has type string" in p for p in problems), problems
    assert any("'row_group' has 1 nulls" in p for p in problems), problems


# -- text that is not UTF-8 (a flipped byte in a string column): the parquet reads, its values
# do not (a UnicodeDecodeError deep in a reader, or wrong text through pandas)


def _not_utf8(col: pa.ChunkedArray) -> pa.Array:
    """``col`` with a 0xFF byte before every value: bytes Arrow reads but no UTF-8 decodes."""
    raw = pa.array(
        [None if v is None else b"\xff" + v.encode() for v in col.to_pylist()], pa.binary()
    )
    return pa.Array.from_buffers(pa.string(), len(raw), raw.buffers(), raw.null_count)


def _damage_text(path, name: str) -> None:
    t = pq.read_table(path)
    i = t.column_names.index(name)
    pq.write_table(t.set_column(i, t.schema.field(name), _not_utf8(t.column(name))), path)


@pytest.mark.parametrize("column", ["instruction", "split", "steps_file", "episode_id"])
def test_episode_text_that_is_not_utf8_is_refused(ds, tmp_path, column):
    _damage_text(ds / "episodes.parquet", column)
    _refingerprint(ds)
    problems = [p.message for p in validate(ds).problems]
    assert any(f"column {column!r} is damaged" in p and "UTF8" in p for p in problems)
    msg = _refused(ds, tmp_path)
    assert "episodes.parquet" in msg and column in msg
    with pytest.raises(NkbenchError, match=column):
        Dataset(ds)


def test_step_text_that_is_not_utf8_is_refused(ds, tmp_path):
    for f in _steps_files(ds):
        _damage_text(f, "hint")
    _refingerprint(ds)
    problems = [p for p in validate(ds).problems if "'hint' is damaged" in p.message]
    assert problems and problems[0].file.startswith("steps/")
    msg = _refused(ds, tmp_path)
    assert "hint" in msg and ".parquet" in msg


def _damage_column_name(path, name: str) -> None:
    """Flip the last byte of a column name in the file's footer (not UTF-8 any more)."""
    data = path.read_bytes()
    assert name.encode() in data
    path.write_bytes(data.replace(name.encode(), name.encode()[:-1] + b"\xff"))


@pytest.mark.parametrize("where", ["episodes", "steps"])
def test_a_column_name_that_is_not_utf8_is_refused(ds, tmp_path, where):
    # The footer's names are decoded on open: once a UnicodeDecodeError out of validate.
    files = [ds / "episodes.parquet"] if where == "episodes" else _steps_files(ds)
    for f in files:
        _damage_column_name(f, "episode_index")
    _refingerprint(ds)
    problems = [p for p in validate(ds).problems if "unreadable parquet" in p.message]
    assert problems and problems[0].file.endswith(".parquet")
    msg = _refused(ds, tmp_path)
    assert "unreadable" in msg and ".parquet" in msg
