"""eval refuses a checkpoint trained on data unlike the dataset it is given (one line)."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from nkbench.cli.app import app
from nkbench.dataset.layout import layout_differences
from nkbench.errors import EvalError
from nkbench.eval import EvalConfig, evaluate
from nkbench.train import TrainConfig, train
from tests.fixtures.scene_datasets import make_scene_dataset


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("datacheck")
    a = make_scene_dataset(root / "a", n_episodes=6)
    ckpt = train(TrainConfig(model="traveluav", data=a, out=root / "ck", steps=1, dagger_rounds=0))
    return root, a, ckpt


def _eval(ckpt, data, out, **kw):
    return evaluate(
        EvalConfig(model="traveluav", checkpoint=ckpt, data=data, split="test_seen", out=out, **kw)
    )


def test_same_data_passes_and_is_recorded(setup):
    root, a, ckpt = setup
    cfg = json.loads((ckpt / "config.json").read_text())
    assert cfg["data"]["layout"]["spacing_m"] == 2.0 and cfg["data"]["layout"]["k"] == 7
    run = _eval(ckpt, a, root / "same")
    meta = json.loads((run / "run.json").read_text())
    assert meta["compatibility"] == {"checked": True, "mismatches": [], "allowed": False}
    assert meta["settings"]["allow_mismatch"] is False


@pytest.fixture(scope="module")
def other_spacing(setup):
    """A dataset with 0.4 m lookahead spacing and the run allowed on it."""
    root, _, ckpt = setup
    b = make_scene_dataset(root / "b", n_episodes=6, spacing_m=0.4)
    return b, _eval(ckpt, b, root / "allowed", allow_mismatch=True)


def test_other_spacing_is_refused_then_allowed_and_recorded(setup, other_spacing):
    root, _, ckpt = setup
    b, run = other_spacing
    with pytest.raises(EvalError) as e:
        _eval(ckpt, b, root / "refused")
    msg = str(e.value)
    assert "lookahead spacing 2 m vs 0.4 m" in msg and "--allow-mismatch" in msg
    assert "\n" not in msg and not (root / "refused").exists()
    meta = json.loads((run / "run.json").read_text())
    assert meta["compatibility"]["allowed"] is True
    assert meta["compatibility"]["mismatches"] == ["lookahead spacing 2 m vs 0.4 m"]
    assert meta["settings"]["allow_mismatch"] is True


def test_other_vocabulary_is_refused_through_the_cli(setup):
    root, _, ckpt = setup
    c = make_scene_dataset(root / "c", n_episodes=6, instruction="Vuela al coche rojo mediano {i}.")
    args = ["eval", "--model", "traveluav", "--checkpoint", str(ckpt), "--data", str(c)]
    args += ["--split", "test_seen", "--out", str(root / "cli")]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 1
    err = [ln for ln in res.output.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and "vocabulary: the model knows" in err[0] and "uses 0%" in err[0]
    assert "Traceback" not in res.output
    res = CliRunner().invoke(app, [*args, "--allow-mismatch", "--json"])
    assert res.exit_code == 0, res.output


def test_layout_differences_name_each_field():
    base = {
        "k": 7,
        "fly": 5,
        "spacing_m": 2.0,
        "views": {"names": ["front", "down"], "feature_dim": 34, "channels": [["depth", 8]]},
    }
    assert layout_differences(base, base) == []
    other = {
        "k": 5,
        "fly": 3,
        "spacing_m": 2.0000001,
        "views": {"names": ["front"], "feature_dim": 16, "channels": [["depth", 8]]},
    }
    diffs = layout_differences(base, other)
    assert diffs[:2] == ["lookahead K 7 vs 5", "waypoints flown per decision 5 vs 3"]
    assert "feature size 34 vs 16" in diffs and any(d.startswith("view layout") for d in diffs)
    assert not any("spacing" in d for d in diffs)  # within the float tolerance
    # A dataset without view features fits any view layout (the model sees no views).
    assert layout_differences(base, {**base, "views": None}) == []
    chans = {**base, "views": {**base["views"], "channels": [["depth", 4], ["semantic", 4]]}}
    assert layout_differences(base, chans) == ["view channels [depth:8] vs [depth:4, semantic:4]"]


def test_report_warns_about_allowed_mismatches(setup, other_spacing):
    from nkbench.report import build_report

    root, _, _ = setup
    _, run = other_spacing
    res = build_report([run], root / "rep", formats=("md",), ci=False, figures=False)
    assert any("--allow-mismatch" in w and "spacing" in w for w in res.warnings)


class _StubDataset:
    """What compare() reads of a dataset: info.json and the instructions per split."""

    def __init__(self, instructions: dict[str, list[str]]) -> None:
        import pandas as pd

        self.info = {"lookahead": {"k": 7, "fly": 5, "spacing_m": 2.0}, "views": None}
        rows = [(s, t) for s, texts in instructions.items() for t in texts]
        self._eps = pd.DataFrame(rows, columns=["split", "instruction"])

    def episodes(self, split=None):
        return self._eps if split is None else self._eps[self._eps["split"] == split]


def test_vocabulary_low_data_and_bigger_vocabularies_are_not_mismatches():
    from nkbench.eval.data_check import compare

    specials = ["<pad>", "<unk>", "<num>"]
    ds = _StubDataset(
        {
            "train": ["fly to the red car", "go past the tall blue tower near a bench"],
            "test_seen": ["go past the tall blue tower near a bench and a green tree"],
        }
    )
    # Trained on a small subset: knows few of the split's words, but all its words are here.
    small = {"vocab": [*specials, "fly", "to", "the", "red", "car"]}
    assert compare({}, small, ds, "test_seen") == []
    # Trained on a bigger dataset: most of its words never occur here, but it knows these.
    words = [
        "go",
        "past",
        "the",
        "tall",
        "blue",
        "tower",
        "near",
        "a",
        "bench",
        "and",
        "green",
        "tree",
    ]
    big = {"vocab": [*specials, *words, *[f"w{i}" for i in range(100)]]}
    assert compare({}, big, ds, "test_seen") == []
    # Another language: neither side overlaps.
    other = {"vocab": [*specials, "vuela", "al", "coche", "rojo"]}
    (msg,) = compare({}, other, ds, "test_seen")
    assert msg.startswith("vocabulary: the model knows 0% of the split's instruction words")
    # A split without instructions (a converted log) for a model that learned words.
    assert compare({}, small, _StubDataset({"test_seen": [""]}), "test_seen") == [
        "vocabulary: the split has no instructions, the model learned 5 words"
    ]
