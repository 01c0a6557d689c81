"""Hostile runs given to `report`: refused in one line, whatever order, nothing half-written."""

from __future__ import annotations

import json
import shutil

import pytest

from nkbench.errors import NkbenchError
from nkbench.report import build_report
from nkbench.report.runs import load_run
from tests.report.factory import RunSpec, write_run


@pytest.fixture(scope="module")
def runs(golden, tmp_path_factory):
    ds, _ = golden
    root = tmp_path_factory.mktemp("hostile")
    a = write_run(root / "a", ds, RunSpec("TravelUAV", "traveluav", drift=0.8))
    b = write_run(root / "b", ds, RunSpec("NeuroKalman", "neurokalman", drift=0.2))
    return ds, root, a, b


def _one_line(e) -> str:
    msg = str(e.value)
    assert "\n" not in msg
    return msg


@pytest.mark.parametrize(
    ("override", "kind"),
    [
        ({"fingerprint": "sha256:" + "e" * 64}, "dataset fingerprints"),
        ({"sim": "kinematic-v2"}, "sim versions"),
        ({"metrics_version": "nkbench-metrics-v0"}, "metric versions"),
    ],
)
def test_two_setups_in_one_row_are_refused_in_either_order(runs, tmp_path, override, kind):
    ds, _, a, _ = runs
    # The same method, split and level as `a`: the two runs meet in one row ("duplicate").
    odd = write_run(tmp_path / "odd", ds, RunSpec("TravelUAV", "traveluav", drift=0.8, **override))
    for order in ([a, odd], [odd, a]):
        with pytest.raises(NkbenchError) as e:
            build_report(order, tmp_path / "out", figures=False)
        msg = _one_line(e)
        assert f"different {kind}" in msg and "--allow-mixed" in msg
        assert not (tmp_path / "out").exists()
    res = build_report([a, odd], tmp_path / "out", figures=False, allow_mixed=True)
    assert json.loads(res.files["json"].read_text())["mixed"] is True


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("dataset", ["not", "an", "object"]),
        ("model", "traveluav"),
        ("settings", 7),
        ("sim", {"name": 3}),
        ("seed", "zero"),
        ("metrics_version", None),
        ("complete", "yes"),
    ],
)
def test_bad_values_in_run_json_are_one_line(runs, tmp_path, key, value):
    _, _, a, _ = runs
    bad = tmp_path / "bad"
    shutil.copytree(a, bad)
    meta = json.loads((bad / "run.json").read_text())
    meta[key] = value
    (bad / "run.json").write_text(json.dumps(meta))
    with pytest.raises(NkbenchError) as e:
        build_report([bad], tmp_path / "out", figures=False)
    assert "run.json" in _one_line(e)
    assert not (tmp_path / "out").exists()


_CARD = {"name": "traveluav", "display_name": "TravelUAV", "rank": 30}
_SELECTION = {"enabled": True, "rule": {"metric": "sr"}, "curve": [{"step": 10, "val_sr": 5.0}]}


@pytest.mark.parametrize(
    ("key", "value", "problem"),
    [
        # each a traceback before (fuzz report surface, seed 12, mutants 288, 601, 757)
        ("selection", 5, "model.selection is not an object"),
        ("selection", {**_SELECTION, "curve": [5]}, "selection.curve[0] is not an object"),
        ("selection", {**_SELECTION, "curve": [{"val_sr": 1}]}, "curve[0].step is not a number"),
        ("selection", {**_SELECTION, "chosen": {"step": "x"}}, "chosen.step = 'x' is not a"),
        ("selection", {**_SELECTION, "rule": 3}, "selection.rule is not an object"),
        ("selection", {**_SELECTION, "stopped": {"reason": 4}}, "stopped.reason = 4 is not a"),
        ("checkpoint_hash", 7, "model.checkpoint_hash = 7 is not a text"),
        ("config", [1], "model.config is not an object"),
        ("card", {"display_name": "TravelUAV"}, "model.card.name: missing"),
        ("card", {"name": "traveluav"}, "model.card.display_name: missing"),
        (
            "card",
            {**_CARD, "ablations": [{"name": "memory"}]},
            "model.card.ablations[0].default: missing",
        ),
    ],
)
def test_bad_model_records_in_run_json_are_one_line(runs, tmp_path, key, value, problem):
    _, _, a, _ = runs
    bad = tmp_path / "bad"
    shutil.copytree(a, bad)
    meta = json.loads((bad / "run.json").read_text())
    meta["model"]["checkpoint_hash"] = "sha256:" + "a" * 64  # selection is read per checkpoint
    meta["model"][key] = value
    (bad / "run.json").write_text(json.dumps(meta))
    with pytest.raises(NkbenchError) as e:
        build_report([bad], tmp_path / "out", figures=False)
    msg = _one_line(e)
    assert "run.json" in msg and problem in msg
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name", ["steps.parquet", "episodes.parquet", "run.json"])
def test_a_truncated_run_file_leaves_no_report(runs, tmp_path, name):
    _, _, a, b = runs
    bad = tmp_path / "bad"
    shutil.copytree(a, bad)
    data = (bad / name).read_bytes()
    (bad / name).write_bytes(data[: len(data) // 2])
    with pytest.raises(NkbenchError) as e:
        build_report([b, bad], tmp_path / "out")
    assert name in _one_line(e)
    assert not (tmp_path / "out").exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".out")] == []


def test_a_report_into_an_existing_folder_keeps_other_files(runs, tmp_path):
    _, _, a, b = runs
    build_report([a, b], tmp_path / "out", figures=False)
    (tmp_path / "out" / "notes.txt").write_text("the user's own file")
    res = build_report([a], tmp_path / "out", figures=False)
    assert res.files["json"].is_file() and res.files["json"].parent == tmp_path / "out"
    assert (tmp_path / "out" / "notes.txt").read_text() == "the user's own file"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


@pytest.mark.parametrize(
    ("column", "value"),
    [
        ("sr", 5.0),
        ("sr", float("inf")),
        ("spl", -0.5),
        ("ne", -1.0),
        ("ne", float("inf")),
        ("ndtw", float("nan")),
        ("path_length", float("-inf")),
        # Finite but beyond any run: the bootstrap's mean of two overflowed (a RuntimeWarning
        # and an inf interval; fuzz report surface, seed 12, mutant 625).
        ("ade", 1.7e308),
        ("ref_path_length", 1e300),
        ("ne", 2e12),
    ],
)
@pytest.mark.filterwarnings("error")
def test_impossible_metric_values_are_refused(runs, tmp_path, column, value):
    import pyarrow as pa
    import pyarrow.parquet as pq

    _, _, a, _ = runs
    bad = tmp_path / "bad"
    shutil.copytree(a, bad)
    table = pq.read_table(bad / "episodes.parquet")
    vals = table.column(column).to_pylist()
    vals[0] = value  # a non-null value: NaN here is a stored NaN, not a missing cell
    i = table.column_names.index(column)
    table = table.set_column(i, column, pa.array(vals, type=pa.float64()))
    pq.write_table(table, bad / "episodes.parquet")
    with pytest.raises(NkbenchError) as e:
        build_report([bad], tmp_path / "out", figures=False)
    msg = _one_line(e)
    assert "episodes.parquet" in msg and column in msg
    assert not (tmp_path / "out").exists()


def _edit_steps(run, column, fn) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pq.read_table(run / "steps.parquet")
    vals = table.column(column).to_pylist()
    vals[0] = fn(vals[0])
    i = table.column_names.index(column)
    table = table.set_column(i, column, pa.array(vals, type=table.schema.field(column).type))
    pq.write_table(table, run / "steps.parquet")


@pytest.mark.parametrize(
    ("column", "fn", "problem"),
    [
        ("position", lambda p: [float("nan"), 0.0, 0.0], "holds nan"),
        ("position", lambda p: [1e300, 0.0, 0.0], "holds 1e+300"),
        ("est_position", lambda p: [float("inf"), 0.0, 0.0], "holds inf"),
        ("yaw", lambda y: 1e300, "holds 1e+300"),
        ("flown", lambda f: [[1e300, 0.0, 0.0], *f[1:]], "holds 1e+300"),
        # the MCAP export's math.cos raised ValueError (a traceback) on it
        ("flown_yaw", lambda f: [float("inf"), *f[1:]], "holds inf"),
        ("step", lambda s: -5, "holds -5"),
        ("episode_index", lambda i: 999, "holds 999, an episode episodes.parquet does not have"),
    ],
)
@pytest.mark.filterwarnings("error")
def test_impossible_step_values_are_refused_by_exports_and_figures(
    runs, tmp_path, column, fn, problem
):
    # Before, the exports wrote NaN and 1e300 into TUM / TravelUAV files with exit 0.
    from nkbench.report.export_mcap import export_mcap
    from nkbench.report.export_traj import export_trajectories

    ds, _, a, _ = runs
    bad = tmp_path / "bad"
    shutil.copytree(a, bad)
    _edit_steps(bad, column, fn)
    exports = [lambda: export_mcap(bad, tmp_path / "x.mcap", dataset=ds)]
    if column not in ("flown", "flown_yaw"):  # trajectory files hold decision poses only
        exports.append(lambda: export_trajectories(bad, tmp_path / "traj", dataset=ds))
    for export in exports:
        with pytest.raises(NkbenchError) as e:
            export()
        msg = _one_line(e)
        assert f"steps.parquet: column {column} {problem}" in msg
    assert not (tmp_path / "x.mcap").exists() and not (tmp_path / "traj").exists()


@pytest.mark.parametrize("name", ["run.json", "episodes.parquet", "steps.parquet"])
def test_a_run_file_that_is_a_symlink_out_of_the_run_is_refused(runs, tmp_path, name):
    from nkbench.report.runs import load_run

    _, _, a, _ = runs
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    shutil.copy(a / name, outside / name)  # a genuine file: only where it lies is wrong
    run = tmp_path / "run"
    shutil.copytree(a, run)
    (run / name).unlink()
    (run / name).symlink_to(outside / name)
    with pytest.raises(NkbenchError) as e:
        load_run(run).steps(["episode_index"])
    msg = _one_line(e)
    assert f"'{name}' leads outside the run" in msg
    # A symlink inside the run folder (and a run folder reached through a link) still loads.
    (run / name).unlink()
    shutil.copy(outside / name, run / f".{name}")
    (run / name).symlink_to(run / f".{name}")
    link = tmp_path / "link"
    link.symlink_to(run)
    assert len(load_run(link).steps(["episode_index"])) > 0


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("fraction", [0.1, 0.2]),
        ("fraction", 5.0),
        ("data_fraction", {"x": 1}),
        ("subset_seed", "0"),
        ("init", 3),
        ("memory", [5]),  # a card knob (NeuroKalman's M) read from settings
    ],
)
def test_settings_the_report_reads_must_have_their_type(runs, tmp_path, key, value):
    # A list in settings.fraction once failed deep in a table builder as a TypeError.
    _, _, _, b = runs
    bad = tmp_path / "bad"
    shutil.copytree(b, bad)
    meta = json.loads((bad / "run.json").read_text())
    meta["settings"][key] = value
    (bad / "run.json").write_text(json.dumps(meta))
    with pytest.raises(NkbenchError) as e:
        build_report([bad], tmp_path / "out", figures=False)
    msg = _one_line(e)
    assert "run.json" in msg and key in msg
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name", ["episodes.parquet", "steps.parquet"])
def test_run_text_that_is_not_utf8_is_refused(runs, tmp_path, name):
    import pyarrow as pa
    import pyarrow.parquet as pq

    _, _, a, _ = runs
    bad = tmp_path / "bad"
    shutil.copytree(a, bad)
    table = pq.read_table(bad / name)
    col = next(f.name for f in table.schema if pa.types.is_string(f.type))
    raw = pa.array([b"\xff" + str(v).encode() for v in table.column(col).to_pylist()])
    text = pa.Array.from_buffers(pa.string(), len(raw), raw.buffers())
    i = table.column_names.index(col)
    pq.write_table(table.set_column(i, table.schema.field(col), text), bad / name)
    with pytest.raises(NkbenchError) as e:
        if name == "episodes.parquet":
            build_report([bad], tmp_path / "out", figures=False)
        else:  # the report reads no step text; the exporters and inspect read the hints
            load_run(bad).steps(["episode_index", "hint"])
    msg = _one_line(e)
    assert name in msg and f"column {col!r} is damaged" in msg
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name", ["episodes.parquet", "steps.parquet"])
def test_a_run_column_name_that_is_not_utf8_is_refused(runs, tmp_path, name):
    _, _, a, _ = runs
    bad = tmp_path / "bad"
    shutil.copytree(a, bad)
    data = (bad / name).read_bytes()
    (bad / name).write_bytes(data.replace(b"episode_index", b"episode_inde\xff"))
    with pytest.raises(NkbenchError) as e:
        build_report([bad], tmp_path / "out", figures=name == "steps.parquet")
    msg = _one_line(e)
    assert name in msg and ("unreadable" in msg or "not UTF-8" in msg)
    assert not (tmp_path / "out").exists()
