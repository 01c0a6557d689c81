"""Model cards: a model registered outside nkbench gets a correct, correctly ranked row; a
wrapper of the privileged expert is privileged too and never bolded."""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import pytest

from nkbench.eval import EvalCaches, EvalConfig, evaluate
from nkbench.model_card import ModelCard
from nkbench.models import MODELS
from nkbench.models.core import NavModule
from nkbench.models.factory import model_class
from nkbench.models.fixed_action import FixedAction
from nkbench.report import build_report
from nkbench.report.leaderboard import display_rows


class StraightLine(FixedAction):
    """A test model: the fixed action under another name, ranked between Fixed and CMA."""

    name = "test_straight"
    card = ModelCard("Straight Line", paper_name="Straight Line (ours)", rank=25)


@dataclasses.dataclass
class GuidedConfig:
    inner: str = "expert"
    inner_config: dict[str, Any] = dataclasses.field(default_factory=dict)
    k: int = 7


class Guided(NavModule):
    """A test wrapper: passes its inner model's actions through unchanged."""

    name = "test_guided"
    card = ModelCard("Guided {inner}", rank=65, wraps=True)
    trainable = False
    config_class = GuidedConfig

    def __init__(self, config: GuidedConfig) -> None:
        super().__init__(config)
        self.inner = model_class(config.inner).from_config(dict(config.inner_config))

    def init_state(self, context):
        return self.inner.init_state(context)

    def step(self, obs, state):
        return self.inner.step(obs, state)

    def forward_sequence(self, batch):
        return self.inner.forward_sequence(batch)


@pytest.fixture
def test_models(monkeypatch):
    for cls in (StraightLine, Guided):
        monkeypatch.setitem(MODELS._entries, cls.name, cls)
    return StraightLine, Guided


def test_registered_models_get_their_rows_rank_and_privilege(scene_ds, tmp_path, test_models):
    caches = EvalCaches()
    runs = []
    for model in ("expert", "test_guided", "test_straight", "fixed", "random"):
        cfg = EvalConfig(
            model=model, data=scene_ds, split="test_seen", out=tmp_path / model, episodes=6
        )
        runs.append(evaluate(cfg, caches=caches))
    guided = json.loads((tmp_path / "test_guided" / "run.json").read_text())["model"]["card"]
    assert guided["display_name"] == "Guided Expert" and guided["inner"] == "expert"
    assert guided["privileged"] is True  # inherited from the wrapped expert
    straight = json.loads((tmp_path / "test_straight" / "run.json").read_text())["model"]["card"]
    assert straight["rank"] == 25 and straight["privileged"] is False

    res = build_report(runs, tmp_path / "report", figures=False, seed=0)
    table = next(t for t in res.tables if t.id.startswith("main_test_seen"))
    # Cards' ranks: Random 10 < Fixed 20 < test model 25 < wrapper 65 < Expert 80.
    assert [r.method for r in table.rows] == [
        "Random Action",
        "Fixed Action",
        "Straight Line (ours)",
        "Guided Expert",
        "Expert",
    ]
    by_name = {r.method: r for r in table.rows}
    assert by_name["Guided Expert"].privileged and by_name["Expert"].privileged
    assert not by_name["Straight Line (ours)"].privileged

    # The wrapper flies exactly like the expert (the best rows), yet is never bold; the
    # measured, unprivileged rows still are ranked.
    def values(row):
        return {k: c.value for k, c in row.cells.items()}

    assert values(by_name["Guided Expert"]) == values(by_name["Expert"])
    _, shown = display_rows(table)
    bold = {cells[1][0]: any(b for _, b in cells) for cells in shown}
    assert not bold["Guided Expert"] and not bold["Expert"]
    assert any(bold[m] for m in ("Random Action", "Fixed Action", "Straight Line (ours)"))
    md = (tmp_path / "report" / "leaderboard.md").read_text()
    guided_line = next(line for line in md.splitlines() if "| Guided Expert |" in line)
    assert "**" not in guided_line
