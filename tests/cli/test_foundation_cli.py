import json

import pytest
from typer.main import get_command
from typer.testing import CliRunner

from nkbench import __version__
from nkbench.cli.app import app
from tests.fixtures.datasets import make_dataset

runner = CliRunner()


def all_commands():
    cmd = get_command(app)
    return sorted(cmd.commands)


def test_version_and_root_help():
    r = runner.invoke(app, ["--version"])
    assert r.exit_code == 0 and __version__ in r.output
    r = runner.invoke(app, ["--help"])
    assert r.exit_code == 0
    for name in ("info", "validate", "list"):
        assert name in r.output


@pytest.mark.parametrize("name", all_commands())
def test_every_command_has_help(name):
    r = runner.invoke(app, [name, "--help"])
    assert r.exit_code == 0, r.output
    cmd = get_command(app).commands[name]
    assert cmd.help and len(cmd.help.strip()) > 20
    for p in cmd.params:
        if p.name not in ("help",):
            assert getattr(p, "help", None), f"{name}: option {p.name} has no help text"


def test_info_json_and_validate(tmp_path):
    ds = make_dataset(tmp_path / "ds", n_episodes=6)
    r = runner.invoke(app, ["info", str(ds), "--json"])
    assert r.exit_code == 0, r.output
    obj = json.loads(r.stdout)
    assert obj["spec_version"] == "1.0"
    assert obj["fingerprint"].startswith("sha256:")
    assert obj["splits"]["train"]["episodes"] == 3
    assert obj["splits"]["train"]["steps"] > 0
    r = runner.invoke(app, ["info", str(ds)])
    assert r.exit_code == 0 and "test_seen" in r.output
    r = runner.invoke(app, ["validate", str(ds)])
    assert r.exit_code == 0 and "valid" in r.output


def test_validate_reports_problems_with_exit_1(tmp_path):
    ds = make_dataset(tmp_path / "ds", n_episodes=4)
    info = json.loads((ds / "meta/info.json").read_text())
    info["splits"]["train"]["episodes"] = 99
    (ds / "meta/info.json").write_text(json.dumps(info))
    r = runner.invoke(app, ["validate", str(ds)])
    assert r.exit_code == 1
    assert "records 99 episodes" in r.output


@pytest.mark.parametrize("cmd", ["info", "validate"])
def test_bad_paths_give_one_line_and_exit_1(tmp_path, cmd):
    r = runner.invoke(app, [cmd, str(tmp_path / "missing")])
    assert r.exit_code == 1
    assert "no such directory" in r.output and "Traceback" not in r.output
    (tmp_path / "plain").mkdir()
    r = runner.invoke(app, [cmd, str(tmp_path / "plain")])
    assert r.exit_code == 1 and "not an nkbench dataset" in r.output
    ds = make_dataset(tmp_path / "ds", n_episodes=2)
    info = json.loads((ds / "meta/info.json").read_text())
    info["spec_version"] = "7.0"
    (ds / "meta/info.json").write_text(json.dumps(info))
    r = runner.invoke(app, [cmd, str(ds)])
    assert r.exit_code == 1 and "newer than this nkbench supports" in r.output
    assert len(r.output.strip().splitlines()) <= 2


def test_usage_error_exits_2():
    r = runner.invoke(app, ["info"])
    assert r.exit_code == 2
    r = runner.invoke(app, ["no-such-command"])
    assert r.exit_code == 2


def _rows(output: str) -> dict[str, list[str]]:
    """First column -> the other cells of each table row (markdown or box-drawn)."""
    rows = {}
    for line in output.splitlines():
        cells = [c.strip() for c in line.strip().strip("|│").replace("│", "|").split("|")]
        if len(cells) > 1 and cells[0] and set(cells[0]) != {"-"}:
            rows[cells[0]] = cells[1:]
    return rows


def test_list_models_sources_metrics():
    from nkbench.convert.sources import FORMATS
    from nkbench.metrics import METRICS
    from nkbench.models import MODELS

    r = runner.invoke(app, ["list"], env={"COLUMNS": "200"})
    assert r.exit_code == 0
    for title in ("sources", "models", "metrics"):
        assert title in r.output
    rows = _rows(r.output)
    for name in FORMATS:
        assert name in rows and rows[name][0], name  # every format, with its description
    for name in METRICS.names():
        assert rows[name][0] == METRICS.describe(name)
    models = _rows(runner.invoke(app, ["list", "models"], env={"COLUMNS": "200"}).output)
    assert set(MODELS.names()) <= set(models)
    assert models["random"][:3] == ["Random Action", "10", "built-in"]
    assert models["expert"][:3] == ["Expert (privileged)", "80", "built-in"]
    assert models["postkf"][0] == "<model> + Post-KF"
    ranks = [int(models[n][1]) for n in ("random", "fixed", "cma", "traveluav", "neurokalman")]
    assert ranks == sorted(ranks)  # the paper's row order
    assert "sources" not in runner.invoke(app, ["list", "models"]).output
