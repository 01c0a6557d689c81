from __future__ import annotations

from typer.testing import CliRunner

from nkbench.cli.app import app
from nkbench.dataset import Dataset

runner = CliRunner()


def test_synth_command_writes_a_valid_dataset(tmp_path, tiny):
    out = tmp_path / "d"
    r = runner.invoke(app, ["synth", "--preset", "tiny", "--seed", "0", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert Dataset(out).fingerprint == tiny.fingerprint
    assert "test_unseen_object" in r.output
    r = runner.invoke(app, ["validate", str(out)])
    assert r.exit_code == 0, r.output
    # Existing output without --overwrite: one clear line, exit 1.
    r = runner.invoke(app, ["synth", "--preset", "tiny", "--out", str(out)])
    assert r.exit_code == 1 and "already exists" in r.output


def test_unknown_preset_is_a_clean_error(tmp_path):
    r = runner.invoke(app, ["synth", "--preset", "huge", "--out", str(tmp_path / "x")])
    assert r.exit_code == 1
    assert "unknown synth preset 'huge'" in r.output and "tiny" in r.output


def test_help_lists_options():
    r = runner.invoke(app, ["synth", "--help"])
    assert r.exit_code == 0
    for opt in ("--preset", "--seed", "--out", "--overwrite", "--logs", "--logs-out"):
        assert opt in r.output
