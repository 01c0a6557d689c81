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


def test_list_models_sources_metrics():
    r = runner.invoke(app, ["list"])
    assert r.exit_code == 0
