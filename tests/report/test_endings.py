"""The report counts why episodes ended (TravelUAV's endings), per closed-loop run."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from nkbench.report.endings import endings, render_endings_markdown
from nkbench.report.runs import Run


def _run(mode: str, reasons: list[str], level: str = "L1") -> Run:
    meta = {
        "model": {"name": "traveluav", "label": "TravelUAV", "config": {}},
        "split": "test_seen",
        "level": level,
        "mode": mode,
        "localization": "odometry",
        "stop_policy": "detector",
        "assistant": "traveluav-code",
    }
    eps = pd.DataFrame({"stop_reason": reasons, "episode_index": range(len(reasons))})
    return Run(Path("r"), meta, eps)


def test_counts_per_reason_and_protocol_in_the_label():
    runs = [
        _run("closed-loop", ["stop", "no_progress", "no_progress", "collision", "proximity"]),
        _run("teacher-forced", ["end_of_data"] * 3),
        _run("closed-loop", ["no_motion", "max_steps"], level="L3"),
    ]
    recs = endings(runs)
    assert len(recs) == 2  # teacher-forced runs have no endings
    first = recs[0]
    assert first["counts"] == {"stop": 1, "collision": 1, "no_progress": 2, "proximity": 1}
    assert sum(first["counts"].values()) == first["episodes"] == 5
    assert "stop=detector" in first["protocol"] and "assistant=traveluav-code" in first["protocol"]
    md = render_endings_markdown(recs)
    assert "## Endings" in md and "no_progress" in md and "| 2 |" in md
    assert render_endings_markdown([]) == ""
