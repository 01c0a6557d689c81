"""Bring your own model: the example package installs, then trains, evaluates and reports
through the CLI exactly as a user would (subprocesses, entry point discovery, no network)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "examples" / "external_model"


def _nkbench(args: list[str], pythonpath: list[Path], cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(str(p) for p in pythonpath)}
    env.pop("COLUMNS", None)
    return subprocess.run(
        [sys.executable, "-m", "nkbench", *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        timeout=300,
    )


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The example package pip-installed (no deps, no index, no build isolation) into a
    target folder; the source is copied first so the build leaves nothing in the repo."""
    root = tmp_path_factory.mktemp("ext")
    src = root / "src"
    shutil.copytree(EXAMPLE, src, ignore=shutil.ignore_patterns("build", "*.egg-info"))
    target = root / "site"
    res = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--no-index"]
        + ["--no-build-isolation", "--quiet", "--target", str(target), str(src)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    if res.returncode != 0:
        pytest.fail(f"pip could not install the example package: {res.stderr[-1500:]}")
    assert (target / "nkbench_example_model").is_dir()
    return target


def test_example_model_trains_evaluates_and_reports_through_the_cli(installed, tmp_path):
    from tests.fixtures.scene_datasets import make_scene_dataset

    path = [installed, REPO]
    ds = make_scene_dataset(tmp_path / "ds", n_episodes=6)
    res = _nkbench(["list", "models"], path, tmp_path)
    assert res.returncode == 0, res.stderr
    row = next(ln for ln in res.stdout.splitlines() if ln.startswith("| example_gru |"))
    assert "entry point of nkbench-example-model 0.1.0" in row
    assert "| neurokalman | built-in |" in res.stdout

    ckpt = tmp_path / "ckpt"
    train = ["train", "--model", "example_gru", "--data", str(ds), "--out", str(ckpt)]
    res = _nkbench([*train, "--steps", "4", "--set", "dagger_rounds=0"], path, tmp_path)
    assert res.returncode == 0, res.stderr
    cfg = json.loads((ckpt / "config.json").read_text())
    assert cfg["model"] == "example_gru" and cfg["config"]["feature_dim"] == 34
    assert cfg["model_source"]["import"] == "nkbench_example_model.model:ExampleGRU"
    assert cfg["model_source"]["origin"].startswith("entry point of nkbench-example-model")

    run = tmp_path / "run"
    ev = ["eval", "--model", "example_gru", "--checkpoint", str(ckpt), "--data", str(ds)]
    res = _nkbench([*ev, "--split", "test_seen", "--out", str(run), "--json"], path, tmp_path)
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert summary["model"] == "example_gru" and summary["complete"]
    assert summary["metrics"]["Full"]["episodes"] == summary["episodes"] > 0
    meta = json.loads((run / "run.json").read_text())
    assert meta["model"]["checkpoint_hash"] == f"sha256:{cfg['weights_sha256']}"

    res = _nkbench(["report", str(run), "--out", str(tmp_path / "rep"), "--json"], path, tmp_path)
    assert res.returncode == 0, res.stderr
    rep = json.loads(res.stdout)
    methods = [r["method"] for t in rep["tables"] for r in t["rows"]]
    assert methods and all("example_gru" in m or "ExampleGRU" in m for m in methods)
    assert (tmp_path / "rep" / "report.html").is_file()

    # Without the package the checkpoint is refused in one line that says what to pass.
    res = _nkbench([*ev, "--split", "test_seen", "--out", str(tmp_path / "r2")], [REPO], tmp_path)
    assert res.returncode == 1 and "Traceback" not in res.stderr
    assert "unknown model 'example_gru'" in res.stderr


def test_import_spec_model_without_packaging(tmp_path, monkeypatch):
    """`--model pkg.module:Class` from the Python path: library API, same registry."""
    monkeypatch.syspath_prepend(str(EXAMPLE / "src"))
    from nkbench.eval import EvalConfig, evaluate
    from nkbench.models import build_model, check_model, load_checkpoint, model_origin
    from nkbench.train import TrainConfig, train
    from tests.fixtures.scene_datasets import make_scene_dataset

    spec = "nkbench_example_model.model:ExampleGRU"
    assert check_model(build_model(spec)) == []
    ds = make_scene_dataset(tmp_path / "ds", n_episodes=6)
    ckpt = train(TrainConfig(model=spec, data=ds, out=tmp_path / "ck", steps=2, dagger_rounds=0))
    assert json.loads((ckpt / "config.json").read_text())["model"] == "example_gru"
    assert model_origin("example_gru").startswith(("import ", "entry point"))
    assert load_checkpoint(ckpt, model=spec).name == "example_gru"
    run = evaluate(
        EvalConfig(model=spec, checkpoint=ckpt, data=ds, split="test_seen", out=tmp_path / "r")
    )
    assert json.loads((run / "run.json").read_text())["model"]["name"] == "example_gru"


def test_bad_model_specs_are_one_line_errors():
    from nkbench.errors import RegistryError
    from nkbench.models import model_name

    with pytest.raises(RegistryError, match="cannot import no_such_pkg"):
        model_name("no_such_pkg.mod:Model")
    with pytest.raises(RegistryError, match="has no attribute 'Nope'"):
        model_name("nkbench.models.traveluav_baseline:Nope")
    with pytest.raises(RegistryError, match="not a nkbench.models.NavModule subclass"):
        model_name("nkbench.models.traveluav_baseline:TravelUAVConfig")
    with pytest.raises(RegistryError, match="unknown model 'nope'.*pkg.module:Class"):
        model_name("nope")
